"""The lean MCAP writer: what it writes reads back through the mcap library as what the
library's own writer writes, and its bytes do not depend on how the messages are split
into tables nor on the write-behind."""
from __future__ import annotations

import io

import numpy as np
from mcap.reader import NonSeekingReader, make_reader
from mcap.writer import Writer

from washlab.rigs.archive import mcap_writer
from washlab.rigs.archive import schema as archive_schema
from washlab.rigs.archive.mcap_writer import BlockWriter
from washlab.rigs.archive.message_tables import MessageRows, message_table


def _library_view(data: bytes) -> dict:
    """Everything the mcap library's CRC-checking stream reader sees in a file."""
    reader = NonSeekingReader(io.BytesIO(data), validate_crcs=True)
    messages = sorted((c.topic, m.log_time, m.publish_time, m.data) for _, c, m in reader.iter_messages())
    reader = make_reader(io.BytesIO(data), validate_crcs=True)
    summary = reader.get_summary()
    stats = summary.statistics
    return {
        "messages": messages,
        "schemas": sorted((s.name, s.encoding, s.data) for s in summary.schemas.values()),
        "channels": sorted((c.topic, c.message_encoding, summary.schemas[c.schema_id].name,
                            tuple(sorted(c.metadata.items()))) for c in summary.channels.values()),
        "metadata": sorted((m.name, tuple(sorted(m.metadata.items()))) for m in reader.iter_metadata()),
        "attachments": sorted((a.name, a.media_type, a.data) for a in reader.iter_attachments()),
        "counts": (stats.message_count, stats.schema_count, stats.channel_count,
                   stats.attachment_count, stats.metadata_count,
                   stats.message_start_time, stats.message_end_time),
        "per_topic": sorted((summary.channels[cid].topic, n) for cid, n in
                            stats.channel_message_counts.items()),
    }


def test_block_writer_matches_the_mcap_library_writer(tmp_path):
    """Our lean writer and mcap's own Writer, given the same content, read back the same."""
    rng = np.random.default_rng(7)
    payloads = {1: [archive_schema.encode_block(i * 0.1, 10.0, "N", rng.normal(size=16))
                    for i in range(40)],
                2: [archive_schema.encode_block(i * 0.25, 4.0, "m", rng.normal(size=9))
                    for i in range(15)]}
    ours, theirs = io.BytesIO(), io.BytesIO()
    fast = BlockWriter(ours, chunk_size=700, zstd_level=3, library="test")
    lib = Writer(theirs, chunk_size=700, enable_data_crcs=True)
    lib.start(profile="", library="test")
    descriptor = archive_schema.file_descriptor_set()
    for w in (fast, lib):
        add_schema = getattr(w, "add_schema", None) or w.register_schema
        add_channel = getattr(w, "add_channel", None) or w.register_channel
        sid = add_schema(archive_schema.SAMPLE_BLOCK, "protobuf", descriptor)
        add_channel("/force", "protobuf", sid, {"unit": "N"})
        add_channel("/disp", "protobuf", sid, {"unit": "m"})
    tables = []
    for cid, step in ((1, 100_000_000), (2, 250_000_000)):
        table = message_table([("body", f"V{len(payloads[cid][0])}")], len(payloads[cid]))
        table["body"] = payloads[cid]
        table["_log"] = np.arange(len(payloads[cid])) * step
        tables.append((cid, table))
    fast.write_tables(tables)
    merged = sorted((i * step, cid, p) for cid, step in ((1, 100_000_000), (2, 250_000_000))
                    for i, p in enumerate(payloads[cid]))
    for log_time, cid, payload in merged:
        lib.add_message(cid, log_time, payload, log_time)
    for w in (fast, lib):
        w.add_metadata("recording", {"rig": "strut", "x": "1"})
    fast.add_attachment("a.txt", "text/plain", b"hello", log_time=5, create_time=6)
    lib.add_attachment(6, 5, "a.txt", "text/plain", b"hello")
    fast.finish()
    fast.close()
    lib.finish()
    mine, reference = _library_view(ours.getvalue()), _library_view(theirs.getvalue())
    assert len(mine["messages"]) == 55
    assert mine == reference
    # more than one chunk, so the chunking and message indexes were exercised
    assert len(make_reader(io.BytesIO(ours.getvalue())).get_summary().chunk_indexes) > 3


def test_message_rows_give_the_bytes_of_the_full_table():
    """A head table plus its tail array writes exactly what one table with both writes."""
    rng = np.random.default_rng(3)
    values = {1: rng.normal(size=(37, 16)), 2: rng.normal(size=(11, 5))}
    files = []
    for split in (False, True):
        out = io.BytesIO()
        writer = BlockWriter(out, chunk_size=900, zstd_level=1, library="test")
        sid = writer.add_schema("s", "protobuf", b"")
        tables = []
        for cid, vals in values.items():
            writer.add_channel(f"/{cid}", "protobuf", sid, {})
            head_fields = [("start_time", "<f8"), ("tag", "u1")]
            fields = head_fields + ([] if split else [("values", "<f8", (vals.shape[1],))])
            table = message_table(fields, len(vals))
            table["start_time"] = np.arange(len(vals)) * (0.1 * cid)
            table["tag"] = 0x22
            table["_log"] = np.arange(len(vals)) * 100_000_000 * cid
            if split:
                tables.append((cid, MessageRows(table, vals)))
            else:
                table["values"] = vals
                tables.append((cid, table))
        writer.write_tables(tables)
        writer.finish()
        writer.close()
        files.append(out.getvalue())
    assert files[0] == files[1]
    summary = make_reader(io.BytesIO(files[1]), validate_crcs=True).get_summary()
    assert len(summary.chunk_indexes) > 3 and summary.statistics.message_count == 48


def test_write_behind_starts_writeback_and_changes_no_byte(tmp_path, monkeypatch):
    calls = []
    monkeypatch.setattr(mcap_writer, "START_WRITEBACK", lambda fd, offset, n, flags: calls.append(
        (offset, n)))
    files = []
    for behind in (0, 5000):
        with open(tmp_path / f"w{behind}.mcap", "wb") as stream:
            writer = BlockWriter(stream, chunk_size=4000, zstd_level=1, library="t",
                                 write_behind=behind)
            sid = writer.add_schema("s", "protobuf", b"")
            writer.add_channel("/x", "protobuf", sid, {})
            table = message_table([("v", "<f8", (50,))], 200)
            table["v"] = np.random.default_rng(5).normal(size=(200, 50))   # incompressible
            table["_log"] = np.arange(200) * 1000
            writer.write_tables([(1, table)])
            writer.finish()
            writer.close()
        files.append((tmp_path / f"w{behind}.mcap").read_bytes())
    assert files[0] == files[1]
    # contiguous ranges from the start, each at least write_behind long, none beyond the file
    assert len(calls) > 5 and calls[0][0] == 0
    assert all(a + n == b for (a, n), (b, _) in zip(calls, calls[1:]))
    assert all(n >= 5000 for _, n in calls) and calls[-1][0] + calls[-1][1] <= len(files[1])
