"""The MCAP archive: exact round trips, the mcap library's own view, corruption, previews."""
from __future__ import annotations

import hashlib
import io
import json
import os

import numpy as np
import pytest
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from mcap.reader import NonSeekingReader, make_reader

from washlab.rigs.archive import schema as archive_schema
from washlab.rigs.archive import write as archive_write
from washlab.rigs.archive.previews import PREVIEW_RATE
from washlab.rigs.archive.read import read_attachment, read_preview, read_recording, read_speed
from washlab.rigs.archive.write import BLOCK_SAMPLES, ZSTD_LEVEL, write_recording
from washlab.rigs.errors import RecordingError
from washlab.rigs.recording import Recording, Signal


def _strut(n=5000, rate=2000.0, seed=1):
    rng = np.random.default_rng(seed)
    t = np.arange(n) / rate
    disp = 0.01 * np.sin(2 * np.pi * 3.0 * t) + 1e-5 * rng.normal(size=n)
    force = 150.0 * np.tanh(disp / 0.002) + rng.normal(size=n)
    signals = {"displacement": Signal("displacement", disp, rate, "m", 0.25, "LVDT", "LVDT 1"),
               "force": Signal("force", force, rate, "N", 0.25, "Load_Cell", "cell 2")}
    return Recording("strut", signals, {"excitation_frequency": 3.0, "specimen": "S-7"},
                     {"source_file": "run.tdms", "source_size": 123, "source_sha256": "ab" * 32,
                      "format": "tdms", "time_origin_ns": 1_700_000_000_000_000_000}, "run")


def _machine(seconds=4.0, rate=5000.0, rpm=600.0, ppr=24):
    n = int(seconds * rate)
    t = np.arange(n) / rate
    phase = (rpm / 60.0) * t * ppr                       # pulses passed
    tacho = np.where(phase % 1.0 < 0.3, 12.0, 0.5)
    signals = {"tacho": Signal("tacho", tacho, rate, "V"),
               "force_LF": Signal("force_LF", 200 + np.sin(t), rate, "N"),
               "motor_speed": Signal("motor_speed", np.full(n // 50, rpm * np.pi / 30), rate / 50,
                                     "rad/s")}
    return Recording("machine", signals, {"tacho_pulses_per_rev": float(ppr), "scenario": "spin"},
                     {}, "spin")


def test_round_trip_is_exact(tmp_path):
    rec = _strut()
    path = write_recording(rec, tmp_path / "run.mcap", channel_map_text="rig = 'strut'\n")
    back = read_recording(path)
    assert back.rig == "strut" and back.name == "run"
    for name, sig in rec.signals.items():
        got = back[name]
        assert got.values.dtype == np.float64
        assert np.array_equal(got.values, sig.values)        # bit for bit
        assert (got.rate, got.unit, got.t0) == (sig.rate, sig.unit, sig.t0)
        assert (got.source_channel, got.sensor) == (sig.source_channel, sig.sensor)
    assert back.conditions == rec.conditions
    assert back.metadata["source_size"] == 123 and back.metadata["source_sha256"] == "ab" * 32
    for key in ("rig", "source_file", "washlab_version", "ingest_time"):
        assert back.metadata[key]
    assert [p.name for p in tmp_path.iterdir()] == ["run.mcap"]   # no temporary left


def test_mixed_rates_and_speed_topic(tmp_path):
    rec = _machine()
    path = write_recording(rec, tmp_path / "m.mcap")
    back = read_recording(path)
    assert back["motor_speed"].rate == 100.0
    assert np.array_equal(back["motor_speed"].values, rec["motor_speed"].values)
    t, omega = read_speed(path)
    assert t.size >= 35                                   # 10 rev/s for 4 s, once per revolution
    assert np.allclose(omega * 30 / np.pi, 600.0, rtol=1e-3)
    assert np.all(np.diff(t) > 0)


def test_tacho_without_pulses_per_rev_is_refused(tmp_path):
    rec = _machine()
    del rec.conditions["tacho_pulses_per_rev"]
    with pytest.raises(RecordingError, match="tacho_pulses_per_rev") as err:
        write_recording(rec, tmp_path / "m.mcap")
    assert "m.mcap" in str(err.value) and "tacho" in str(err.value)
    assert list(tmp_path.iterdir()) == []


def test_mcap_library_reads_it_with_crc_validation(tmp_path):
    rec = _strut(n=5000)
    path = write_recording(rec, tmp_path / "run.mcap")
    data = path.read_bytes()
    # the non-seeking reader also checks the data-section CRC
    counts: dict[str, int] = {}
    sizes = []
    for schema, channel, message in NonSeekingReader(io.BytesIO(data), validate_crcs=True).iter_messages():
        counts[channel.topic] = counts.get(channel.topic, 0) + 1
        if channel.topic == "/force":
            sizes.append(archive_schema.decode_block(message.data)[3].size)
            assert schema.name == "washlab.SampleBlock" and schema.encoding == "protobuf"
    assert counts["/force"] == -(-5000 // BLOCK_SAMPLES)
    assert sizes[:-1] == [BLOCK_SAMPLES] * (len(sizes) - 1) and sum(sizes) == 5000
    n_windows = -(-5000 // round(2000.0 / PREVIEW_RATE))
    assert counts["/preview/force"] == n_windows
    reader = make_reader(io.BytesIO(data), validate_crcs=True)
    summary = reader.get_summary()
    assert {c.compression for c in summary.chunk_indexes} == {"zstd"}
    meta = {m.name: m.metadata for m in reader.iter_metadata()}
    assert meta["recording"]["rig"] == "strut" and meta["conditions"]["specimen"] == "S-7"
    chan = next(c for c in summary.channels.values() if c.topic == "/displacement")
    assert chan.metadata["unit"] == "m" and chan.metadata["source_channel"] == "LVDT"
    assert float(chan.metadata["sample_rate"]) == 2000.0
    names = {a.name for a in reader.iter_attachments()}
    assert "rig.json" in names
    assert json.loads(read_attachment(path, "rig.json"))["rig"] == "strut"


def _protobuf_class(name):
    fds = descriptor_pb2.FileDescriptorSet.FromString(archive_schema.file_descriptor_set())
    pool = descriptor_pool.DescriptorPool()
    for f in fds.file:
        pool.Add(f)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(name))


def test_hand_encoding_is_standard_protobuf():
    block_cls = _protobuf_class("washlab.SampleBlock")
    values = np.random.default_rng(0).normal(size=1024)
    ours = archive_schema.encode_block(1.25, 10_000.0, "m/s^2", values)
    msg = block_cls.FromString(ours)
    assert (msg.start_time, msg.sample_rate, msg.unit) == (1.25, 10_000.0, "m/s^2")
    assert np.array_equal(np.array(msg.values), values)
    theirs = block_cls(start_time=2.5, sample_rate=5.0, unit="N", values=list(values[:7]))
    start, rate, unit, got = archive_schema.decode_block(theirs.SerializeToString())
    assert (start, rate, unit) == (2.5, 5.0, "N") and np.array_equal(got, values[:7])
    preview_cls = _protobuf_class("washlab.Preview")
    payload = archive_schema.encode_fixed_records([np.array([1.0]), np.array([0.05]),
                                                   np.array([-2.0]), np.array([0.5]),
                                                   np.array([3.0])])[0]
    p = preview_cls.FromString(payload)
    assert (p.start_time, p.duration, p.min, p.mean, p.max) == (1.0, 0.05, -2.0, 0.5, 3.0)


def test_previews_are_window_min_mean_max(tmp_path):
    rec = _strut(n=5050)
    path = write_recording(rec, tmp_path / "run.mcap")
    pv = read_preview(path, "force")
    width = round(2000.0 / PREVIEW_RATE)
    x = rec["force"].values
    assert pv["mean"].size == -(-x.size // width)
    assert np.isclose(pv["min"][3], x[3 * width:4 * width].min())
    assert np.isclose(pv["max"][3], x[3 * width:4 * width].max())
    assert np.isclose(pv["mean"][-1], x[(x.size // width) * width:].mean())
    assert np.isclose(pv["start_time"][2], 0.25 + 2 * width / 2000.0)


@pytest.mark.parametrize("start, stop", [(0.25, None), (0.7003, 1.9), (1.0, 1.0005), (None, 0.6),
                                         (2.0, 2.6), (5.0, 6.0)])
def test_time_window_is_trimmed_exactly(tmp_path, start, stop):
    rec = _strut()
    path = write_recording(rec, tmp_path / "run.mcap")
    got = read_recording(path, start=start, stop=stop, signals=["force"])
    want = rec["force"].window(start, stop)
    assert list(got.signals) == ["force"]
    assert np.array_equal(got["force"].values, want.values)
    if want.values.size:
        assert np.isclose(got["force"].t0, want.t0, rtol=0, atol=1e-12)


def test_unknown_signal_names_the_file(tmp_path):
    path = write_recording(_strut(), tmp_path / "run.mcap")
    with pytest.raises(RecordingError, match="run.mcap.*'angle'.*no such signal"):
        read_recording(path, signals=["angle"])
    with pytest.raises(RecordingError, match="run.mcap: no topic /preview/angle"):
        read_preview(path, "angle")
    assert read_speed(path)[0].size == 0            # no tachometer, no speed: empty, not an error


@pytest.mark.parametrize("where", [0.15, 0.4, 0.6, 0.9, 0.985])
def test_one_corrupted_byte_anywhere_is_an_error(tmp_path, where):
    path = write_recording(_strut(), tmp_path / "run.mcap")
    data = bytearray(path.read_bytes())
    i = int(where * len(data))
    data[i] ^= 0x5A
    path.write_bytes(bytes(data))
    with pytest.raises(RecordingError, match="run.mcap"):
        read_recording(path)


@pytest.mark.parametrize("keep", [0.0, 0.3, 0.999])
def test_truncated_archive_is_an_error(tmp_path, keep):
    path = write_recording(_strut(), tmp_path / "run.mcap")
    data = path.read_bytes()
    path.write_bytes(data[:int(keep * len(data))])
    with pytest.raises(RecordingError, match="run.mcap"):
        read_recording(path)


def test_bad_recording_leaves_nothing(tmp_path):
    rec = _strut()
    rec["force"].values[77] = np.nan
    with pytest.raises(RecordingError, match=r"run.mcap: channel 'force': 1 non-finite.*index 77"):
        write_recording(rec, tmp_path / "run.mcap")
    rec = _strut()
    rec.signals["force"] = Signal("force", rec["force"].values, 2000.0, "kN")
    with pytest.raises(RecordingError, match="unit 'kN'"):
        write_recording(rec, tmp_path / "run.mcap")
    assert list(tmp_path.iterdir()) == []


def test_existing_archive_survives_a_failed_rewrite(tmp_path):
    path = write_recording(_strut(seed=1), tmp_path / "run.mcap")
    before = path.read_bytes()
    rec = _strut(seed=2)
    rec["displacement"].values[0] = np.inf
    with pytest.raises(RecordingError):
        write_recording(rec, path)
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["run.mcap"]


def test_attach_raw_and_channel_map(tmp_path):
    raw = tmp_path / "orig.tdms"
    raw.write_bytes(b"\x00raw bytes\xff" * 10)
    text = "rig = 'strut'\n# my map\n"
    rec = _strut()
    rec.metadata = {}
    path = write_recording(rec, tmp_path / "run.mcap", source=raw, channel_map_text=text,
                           attach_raw=raw)
    assert read_attachment(path, "raw/orig.tdms") == raw.read_bytes()
    assert read_attachment(path, "channel_map.toml").decode() == text
    meta = read_recording(path).metadata
    assert meta["source_sha256"] == hashlib.sha256(raw.read_bytes()).hexdigest()
    assert meta["source_file"] == "orig.tdms" and meta["source_size"] == 110


def test_message_indexes_point_at_their_messages(tmp_path):
    """Readers that seek by message index (not the Python one) land on the right records."""
    import struct

    import zstandard
    from mcap.records import Chunk, MessageIndex
    from mcap.stream_reader import StreamReader

    path = write_recording(_machine(seconds=2.0), tmp_path / "m.mcap")
    chunk, checked = None, 0
    for record in StreamReader(io.BytesIO(path.read_bytes()), emit_chunks=True).records:
        if isinstance(record, Chunk):
            chunk = zstandard.ZstdDecompressor().decompress(record.data,
                                                            max_output_size=record.uncompressed_size)
        elif isinstance(record, MessageIndex):
            times = [t for t, _ in record.records]
            assert times == sorted(times)
            for log_time, offset in record.records:
                opcode, _, channel, _, stamp = struct.unpack_from("<BQHIQ", chunk, offset)
                assert (opcode, channel, stamp) == (0x05, record.channel_id, log_time)
                checked += 1
    total = make_reader(io.BytesIO(path.read_bytes())).get_summary().statistics.message_count
    assert checked == total > 50                       # every message is indexed


def test_chunk_crcs_are_real_and_a_corrupted_chunk_is_detected(tmp_path):
    import struct
    import zlib

    import zstandard
    from mcap.exceptions import McapError
    from mcap.records import Chunk, DataEnd
    from mcap.stream_reader import StreamReader

    path = write_recording(_strut(n=300_000), tmp_path / "m.mcap")    # 4.8 MB of samples
    data = path.read_bytes()
    chunks = []
    for record in StreamReader(io.BytesIO(data), emit_chunks=True).records:
        if isinstance(record, Chunk):
            body = zstandard.ZstdDecompressor().decompress(record.data,
                                                           max_output_size=record.uncompressed_size)
            assert record.uncompressed_crc != 0 and record.uncompressed_crc == zlib.crc32(body)
            chunks.append(record)
        elif isinstance(record, DataEnd):
            data_end = record
    summary = make_reader(io.BytesIO(data)).get_summary()
    # the data-section CRC (computed with ISA-L) is zlib's CRC-32 of everything before DataEnd
    (summary_start,) = struct.unpack_from("<Q", data, len(data) - 8 - 29 + 9)   # Footer record
    data_end_at = summary_start - (1 + 8 + 4)
    assert data[data_end_at] == 0x0F
    assert data_end.data_section_crc == zlib.crc32(data[:data_end_at]) != 0
    # one flipped byte in the compressed samples of a chunk
    index = summary.chunk_indexes[len(summary.chunk_indexes) // 2]
    i = index.chunk_start_offset + index.chunk_length - index.compressed_size // 2
    bad = bytearray(data)
    bad[i] ^= 0x01
    path.write_bytes(bytes(bad))
    with pytest.raises((McapError, zstandard.ZstdError, ValueError)):
        reader = make_reader(io.BytesIO(bytes(bad)), validate_crcs=True)
        for _ in reader.iter_messages():
            pass
    with pytest.raises(RecordingError, match="m.mcap"):
        read_recording(path)
    assert len(chunks) == len(summary.chunk_indexes) > 2


def test_archive_is_on_disk_before_it_is_renamed(tmp_path, monkeypatch):
    events = []
    real_fsync, real_replace = os.fsync, os.replace
    monkeypatch.setattr(archive_write.os, "fsync", lambda fd: (events.append(("fsync", os.readlink(
        f"/proc/self/fd/{fd}"))), real_fsync(fd))[1])
    monkeypatch.setattr(archive_write.os, "replace", lambda a, b: (events.append(("replace", str(a))),
                                                                 real_replace(a, b))[1])
    path = write_recording(_strut(), tmp_path / "run.mcap")
    assert [e[0] for e in events] == ["fsync", "replace"]
    assert events[0][1] == events[1][1] != str(path)      # the temporary file, then the rename
    assert read_recording(path)["force"].values.size == 5000


def test_huge_finite_samples_are_archived_and_inf_minus_inf_refused(tmp_path):
    rec = _strut()
    rec["force"].values[:] = 1.5e308                      # a sum overflows; the samples are finite
    back = read_recording(write_recording(rec, tmp_path / "big.mcap"))
    assert np.array_equal(back["force"].values, rec["force"].values)
    rec = _strut()
    rec["force"].values[[300, 301]] = [np.inf, -np.inf]   # one window: its mean is NaN
    with pytest.raises(RecordingError, match=r"channel 'force': 2 non-finite.*index 300"):
        write_recording(rec, tmp_path / "inf.mcap")
    assert not (tmp_path / "inf.mcap").exists()


@pytest.mark.parametrize("level", [None, -7, 3])
def test_compression_levels_round_trip_and_compress_what_repeats(tmp_path, level):
    rec = _strut(n=40_000)
    # a held controller value next to noisy samples: only the held one compresses
    rec.signals["displacement"].values[:] = np.repeat(np.round(rec["displacement"].values[::100], 4), 100)
    kw = {} if level is None else {"compression_level": level}
    path = write_recording(rec, tmp_path / "run.mcap", **kw)
    back = read_recording(path)
    for name in rec.signals:
        assert np.array_equal(back[name].values, rec[name].values)
    reader = make_reader(io.BytesIO(path.read_bytes()), validate_crcs=True)
    chunks = reader.get_summary().chunk_indexes
    assert {c.compression for c in chunks} == {"zstd"}
    assert sum(1 for _ in reader.iter_messages()) > 80
    raw = 2 * 40_000 * 8
    stored = sum(c.compressed_size for c in chunks)
    assert stored < 0.75 * raw                     # the held signal shrinks at every level
    if level is None:
        assert ZSTD_LEVEL == int(ZSTD_LEVEL)
