"""A lean MCAP writer for archives of many equal-sized block messages.

The python mcap library's `Writer` costs tens of microseconds per message (a BytesIO
record builder, per-message index bookkeeping), which made message handling the largest
part of an ingest. This writer produces the same MCAP records (spec:
https://mcap.dev/spec): schemas and channels, zstd chunks with their message indexes,
metadata, attachments, a summary (schemas, channels, statistics, chunk, attachment and
metadata indexes, summary offsets) and every CRC: chunk, attachment, data section and
summary. The small records are written with the mcap library's own record classes; only
the hot paths (message records, message indexes, the chunk header) are packed here. The
tests read its files back with the mcap library, CRC validation on.

Each chunk's bytes are assembled once, straight from the message tables (a message whose
payload ends in a large array, such as a SampleBlock's samples, is given as a small table
of everything before the array plus the array itself, so the samples are copied exactly
once, into the chunk: rigs/archive/message_tables.py). The CRCs are ISA-L's crc32 (the
same CRC-32 as zlib's, several times faster here); compression and writing run in a
background thread.
"""
from __future__ import annotations

import struct
from concurrent.futures import ThreadPoolExecutor
from typing import BinaryIO

import numpy as np
import zstandard
from isal.isal_zlib import crc32
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (Attachment, AttachmentIndex, Channel, ChunkIndex, DataEnd, Footer,
                          Header, Metadata, MetadataIndex, Schema, Statistics, SummaryOffset)

from washlab.rigs.archive.message_tables import MessageRows
from washlab.rigs.timing import phase

MAGIC = b"\x89MCAP0\r\n"
_INDEX_ENTRY = np.dtype([("log_time", "<u8"), ("offset", "<u8")])


def _sync_file_range():
    """Linux's sync_file_range(2) (start writing a range of a file to disk, not waiting),
    or None where libc has none."""
    try:
        import ctypes
        func = ctypes.CDLL(None, use_errno=True).sync_file_range
    except (OSError, AttributeError, ImportError):
        return None
    func.argtypes = [ctypes.c_int, ctypes.c_longlong, ctypes.c_longlong, ctypes.c_uint]
    return func


START_WRITEBACK = _sync_file_range()
SYNC_FILE_RANGE_WRITE = 2


def _itemsize(table) -> int:
    return table.itemsize if isinstance(table, MessageRows) else table.dtype.itemsize


def _parts(table) -> tuple[np.ndarray, np.ndarray | None]:
    return (table.head, table.tail) if isinstance(table, MessageRows) else (table, None)


class _Prepared:
    """One table of messages as bytes, set up once for copying runs of its rows into chunks:
    the per-run work is then a few slices (a chunk holds a run of every table)."""

    __slots__ = ("cid", "width", "head_width", "head", "tail", "log", "entries")

    def __init__(self, cid: int, table: np.ndarray | MessageRows) -> None:
        head, tail = _parts(table)
        self.cid, self.width, self.head_width = cid, _itemsize(table), head.dtype.itemsize
        self.head = np.ascontiguousarray(head).view(np.uint8).reshape(head.size, self.head_width)
        self.tail = (tail.reshape(head.size, -1).view(np.uint8) if isinstance(tail, np.ndarray)
                     else tail)
        self.log = np.ascontiguousarray(head["_log"])
        # message index entries; write_tables fills in each row's offset in its chunk
        self.entries = np.empty(head.size, dtype=_INDEX_ENTRY)
        self.entries["log_time"] = self.log


class BlockWriter:
    """Write an MCAP file to `stream`: add schemas and channels, then messages, then finish."""

    def __init__(self, stream: BinaryIO, *, chunk_size: int, zstd_level: int, library: str,
                 write_behind: int = 0):
        """write_behind: if > 0 and `stream` is a file, every that many bytes the part
        written so far starts going to disk (Linux), so that a final fsync finds little
        left to write; the caller still fsyncs."""
        self._stream = stream
        self._write_behind = write_behind if START_WRITEBACK is not None else 0
        self._synced = 0
        try:
            self._fd = stream.fileno() if self._write_behind else -1
        except (AttributeError, OSError, ValueError):
            self._fd, self._write_behind = -1, 0
        self._chunk_size = chunk_size
        self._compressor = zstandard.ZstdCompressor(level=zstd_level)
        self._pos = 0
        self._crc = 0
        self._schemas: list[Schema] = []
        self._channels: list[Channel] = []
        self._chunk_indexes: list[ChunkIndex] = []
        self._attachment_indexes: list[AttachmentIndex] = []
        self._metadata_indexes: list[MetadataIndex] = []
        self._counts: dict[int, int] = {}
        self._start: int | None = None
        self._end = 0
        self._pool = ThreadPoolExecutor(max_workers=1)
        self._pending: list = []
        self._spare: list[np.ndarray] = []     # chunk buffers free for reuse
        self._emit(MAGIC)
        self._record(Header(profile="", library=library))

    # -- low level
    def _emit(self, data: bytes) -> None:
        with phase("write"):
            self._stream.write(data)
        with phase("crc.data_section"):
            self._crc = crc32(data, self._crc)
        self._pos += len(data)
        if self._write_behind and self._pos - self._synced >= self._write_behind:
            with phase("writeback"):
                self._stream.flush()
                START_WRITEBACK(self._fd, self._synced, self._pos - self._synced,
                                SYNC_FILE_RANGE_WRITE)
            self._synced = self._pos

    def _record(self, record) -> tuple[int, int]:
        self._drain()
        builder = RecordBuilder()
        record.write(builder)
        data = builder.end()
        offset = self._pos
        self._emit(data)
        return offset, len(data)

    # -- definitions
    def add_schema(self, name: str, encoding: str, data: bytes) -> int:
        schema = Schema(id=len(self._schemas) + 1, name=name, encoding=encoding, data=data)
        self._schemas.append(schema)
        self._record(schema)
        return schema.id

    def add_channel(self, topic: str, message_encoding: str, schema_id: int,
                    metadata: dict[str, str]) -> int:
        channel = Channel(id=len(self._channels) + 1, topic=topic, message_encoding=message_encoding,
                          schema_id=schema_id, metadata=dict(metadata))
        self._channels.append(channel)
        self._counts[channel.id] = 0
        self._record(channel)
        return channel.id

    # -- messages
    def write_tables(self, tables: list[tuple[int, np.ndarray | MessageRows]]) -> None:
        """Write message tables [(channel id, table)], chunked by time.

        A table is a `message_table` or a `MessageRows`, holding one channel's messages in
        log-time order, one message per row, with "_log" (log time, ns) and the payload
        fields filled in. The messages of all tables are merged by log time into chunks of
        about `chunk_size` bytes; inside a chunk each table's run of rows is one
        contiguous block of bytes.
        """
        tables = [(cid, t) for cid, t in tables if t.size]
        if not tables:
            return
        for cid, table in tables:
            head, _ = _parts(table)
            head["_op"] = Opcode.MESSAGE
            head["_len"] = _itemsize(table) - 9
            head["_channel"] = cid
            head["_seq"] = 0
            head["_pub"] = head["_log"]
        log_times = np.concatenate([_parts(t)[0]["_log"] for _, t in tables])
        sizes = np.concatenate([np.full(t.size, _itemsize(t)) for _, t in tables])
        order = np.argsort(log_times, kind="stable")
        chunk_of = np.empty(order.size, dtype=np.int64)
        chunk_of[order] = (np.cumsum(sizes[order]) - 1) // self._chunk_size
        starts = np.cumsum([0] + [t.size for _, t in tables])
        n_chunks = int(chunk_of.max()) + 1
        # per table, the first row of every chunk (rows are in log-time order); inside a
        # chunk the tables' runs of rows follow each other in table order, which fixes every
        # message's offset in its chunk and each chunk's size and time range up front
        firsts = np.array([np.searchsorted(chunk_of[a:b], np.arange(n_chunks + 1))
                           for a, b in zip(starts[:-1], starts[1:])])
        prepared = [_Prepared(cid, table) for cid, table in tables]
        counts = np.diff(firsts, axis=1)                                # rows per (table, chunk)
        run_bytes = counts * np.array([t.width for t in prepared])[:, None]
        run_offsets = np.cumsum(run_bytes, axis=0) - run_bytes
        first_log = np.full(counts.shape, np.iinfo(np.int64).max)
        last_log = np.full(counts.shape, -1)
        for k, (t, a, b) in enumerate(zip(prepared, starts[:-1], starts[1:])):
            rows_chunk = chunk_of[a:b]
            t.entries["offset"] = (run_offsets[k, rows_chunk] + t.width
                                   * (np.arange(t.log.size) - firsts[k, rows_chunk]))
            used = counts[k] > 0
            first_log[k, used] = t.log[firsts[k, :-1][used]]
            last_log[k, used] = t.log[firsts[k, 1:][used] - 1]
        sizes_of, starts_of, ends_of = (run_bytes.sum(axis=0).tolist(),
                                        first_log.min(axis=0).tolist(), last_log.max(axis=0).tolist())
        firsts = firsts.tolist()
        for chunk in range(n_chunks):
            runs = [(table, first[chunk], first[chunk + 1])
                    for table, first in zip(prepared, firsts) if first[chunk + 1] > first[chunk]]
            self._chunk(runs, sizes_of[chunk], starts_of[chunk], ends_of[chunk])

    def _chunk(self, runs: list[tuple[_Prepared, int, int]], size: int, start: int, end: int
               ) -> None:
        with phase("chunk.assemble"):
            data, records = self._assemble(runs, size)
        # compression, the data-section CRC and the write run in one background thread
        # (zstd releases the GIL), in submission order, while this thread takes the
        # chunk's own CRC and assembles the next chunk
        future = self._pool.submit(self._compress, data)
        future.add_done_callback(lambda _, base=data.base: self._spare.append(base))
        with phase("crc.chunk"):
            crc = crc32(data)
        self._pending.append(self._pool.submit(self._emit_chunk, future, data.size, crc, records,
                                               start, end))
        if len(self._pending) > 3:
            self._pending.pop(0).result()

    def _assemble(self, runs: list[tuple[_Prepared, int, int]], size: int
                  ) -> tuple[np.ndarray, list[tuple[int, bytes]]]:
        """A chunk of `size` bytes: its records in one buffer (per run, the rows' heads and
        tails) and its message indexes [(channel id, index entries)]."""
        data = self._buffer(size)
        index: dict[int, list[np.ndarray]] = {}
        offset = 0
        for t, a, b in runs:
            rows = b - a
            block = data[offset:offset + rows * t.width].reshape(rows, t.width)
            block[:, :t.head_width] = t.head[a:b]
            if isinstance(t.tail, np.ndarray):
                block[:, t.head_width:] = t.tail[a:b]
            elif t.tail is not None:
                t.tail.fill(a, b, block[:, t.head_width:])
            index.setdefault(t.cid, []).append(t.entries[a:b])
            offset += rows * t.width
        records = []
        for cid, parts in index.items():
            entries = parts[0]                     # one table's rows are in log-time order
            if len(parts) > 1:                     # several tables of one channel: merge
                entries = np.concatenate(parts)
                entries = entries[np.argsort(entries["log_time"], kind="stable")]
            records.append((cid, entries.tobytes()))
            self._counts[cid] += entries.size
        return data, records

    def _compress(self, data: np.ndarray) -> bytes:
        with phase("zstd"):
            return self._compressor.compress(data)

    def _buffer(self, size: int) -> np.ndarray:
        """A chunk buffer of `size` bytes: one a compressed chunk has given back, or a new
        one (reusing a few buffers spares the kernel zeroing fresh pages for every chunk)."""
        while self._spare:
            base = self._spare.pop()
            if base.size >= size:
                return base[:size]
        return np.empty(max(size, self._chunk_size + (64 << 10)), dtype=np.uint8)[:size]

    def _emit_chunk(self, compressing, size: int, crc: int, records: list[tuple[int, bytes]],
                    start: int, end: int) -> None:
        compressed = compressing.result()
        compression = b"zstd"
        chunk_start = self._pos
        # Chunk record: start, end, uncompressed size, uncompressed crc, compression, records
        body = struct.pack("<QQQII", start, end, size, crc, len(compression))
        body += compression + struct.pack("<Q", len(compressed))
        self._emit(struct.pack("<BQ", Opcode.CHUNK, len(body) + len(compressed)) + body)
        self._emit(compressed)
        chunk_length = self._pos - chunk_start
        # the chunk's message index records, one per channel, written in one piece
        offsets, index_start, indexes = {}, self._pos, []
        for cid, entries in records:
            offsets[cid] = index_start + sum(map(len, indexes))
            indexes.append(struct.pack("<BQHI", Opcode.MESSAGE_INDEX, 2 + 4 + len(entries),
                                       cid, len(entries)) + entries)
        self._emit(b"".join(indexes))
        self._chunk_indexes.append(ChunkIndex(
            message_start_time=start, message_end_time=end, chunk_start_offset=chunk_start,
            chunk_length=chunk_length, message_index_offsets=offsets,
            message_index_length=self._pos - index_start, compression="zstd",
            compressed_size=len(compressed), uncompressed_size=size))
        self._start = start if self._start is None else min(self._start, start)
        self._end = max(self._end, end)

    def close(self) -> None:
        """Stop the background thread (after `finish`, or to abandon a file half-way)."""
        self._pool.shutdown(wait=True, cancel_futures=True)
        self._pending.clear()

    def _drain(self) -> None:
        while self._pending:
            self._pending.pop(0).result()

    # -- metadata and attachments
    def add_metadata(self, name: str, values: dict[str, str]) -> None:
        offset, length = self._record(Metadata(name=name, metadata=values))
        self._metadata_indexes.append(MetadataIndex(offset=offset, length=length, name=name))

    def add_attachment(self, name: str, media_type: str, data: bytes, *, log_time: int,
                       create_time: int) -> None:
        offset, length = self._record(Attachment(create_time=create_time, log_time=log_time,
                                                 name=name, media_type=media_type, data=data))
        self._attachment_indexes.append(AttachmentIndex(
            offset=offset, length=length, log_time=log_time, create_time=create_time,
            data_size=len(data), name=name, media_type=media_type))

    # -- the end
    def finish(self) -> None:
        self._drain()
        self._record(DataEnd(data_section_crc=self._crc))
        summary_start = self._pos
        builder = RecordBuilder()
        offsets = []
        groups = [(Opcode.SCHEMA, self._schemas), (Opcode.CHANNEL, self._channels),
                  (Opcode.STATISTICS, [self._statistics()]),
                  (Opcode.CHUNK_INDEX, self._chunk_indexes),
                  (Opcode.ATTACHMENT_INDEX, self._attachment_indexes),
                  (Opcode.METADATA_INDEX, self._metadata_indexes)]
        for opcode, records in groups:
            if not records:
                continue
            group_start = builder.count
            for record in records:
                record.write(builder)
            offsets.append(SummaryOffset(group_opcode=opcode, group_start=summary_start + group_start,
                                         group_length=builder.count - group_start))
        offset_start = summary_start + builder.count
        for offset in offsets:
            offset.write(builder)
        summary = builder.end()
        crc = crc32(summary)
        crc = crc32(struct.pack("<BQQQ", Opcode.FOOTER, 8 + 8 + 4, summary_start, offset_start), crc)
        self._stream.write(summary)
        footer = RecordBuilder()
        Footer(summary_start=summary_start, summary_offset_start=offset_start,
               summary_crc=crc).write(footer)
        self._stream.write(footer.end())
        self._stream.write(MAGIC)

    def _statistics(self) -> Statistics:
        return Statistics(
            message_count=sum(self._counts.values()), schema_count=len(self._schemas),
            channel_count=len(self._channels), attachment_count=len(self._attachment_indexes),
            metadata_count=len(self._metadata_indexes), chunk_count=len(self._chunk_indexes),
            message_start_time=self._start or 0, message_end_time=self._end,
            channel_message_counts=dict(self._counts))
