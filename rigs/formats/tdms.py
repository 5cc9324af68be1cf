"""The TDMS reader (npTDMS): every group and channel of a LabVIEW TDMS file.

Per channel wf_increment, wf_start_time, wf_start_offset and unit_string; file and group
properties. npTDMS reads a truncated or damaged file as far as it can and only logs a
warning, so warnings count as errors. npTDMS reads the metadata and the segment index; in
the plain case LabVIEW writes (contiguous little-endian numbers, unscaled;
rigs/formats/tdms_samples.py) the samples are then read straight into each channel's
array, or for the ingest (`map_samples=True`) left in the file, read on demand; otherwise
npTDMS decodes them. The sha256 is taken in a thread meanwhile (raw_file.FileHasher).
"""
from __future__ import annotations

import logging
import os
import struct
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from washlab.rigs.errors import RecordingError
from washlab.rigs.formats.raw_file import FileHasher, RawChannel, RawFile, plain_value
from washlab.rigs.formats.tdms_samples import (FileBytes, mapped_channel_data, sample_dtype,
                                               segment_runs, stray_samples)
from washlab.rigs.timing import phase


class _Collect(logging.Handler):
    def __init__(self) -> None:
        super().__init__(logging.WARNING)
        self.messages: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        text = record.getMessage().split(", will attempt")[0].split(". Will attempt")[0]
        self.messages.append(text.split(", retrying")[0][:200])


@contextmanager
def _nptdms_warnings():
    """Collect npTDMS's warnings (and keep them off the console) while reading."""
    from nptdms.log import log_manager      # npTDMS takes 70 ms to import: only for TDMS files

    collect = _Collect()
    loggers = [logging.getLogger("nptdms"), *log_manager.loggers.values()]
    for log in loggers:
        log.addHandler(collect)
        log.removeHandler(log_manager.console_handler)
    try:
        yield collect.messages
    finally:
        for log in loggers:
            log.removeHandler(collect)
            if log is not loggers[0]:
                log.addHandler(log_manager.console_handler)


def _short_channels(groups) -> str:
    """Channels with fewer samples than the longest one of their group."""
    short = []
    for group, members in groups:
        longest = max((v.size for _, v in members), default=0)
        short += [f"{group.name}/{c.name}" for c, v in members if v.size < longest]
    return ", ".join(short)


def read_tdms(path: Path, map_samples: bool = False) -> RawFile:
    """A TDMS file, its sha256 beside it: the samples read straight into arrays or left
    in the file (the plain case, see `raw.read_raw`), else streamed chunk by chunk
    (npTDMS `data_chunks`), each channel's chunks joined once into its array.
    """
    try:
        handle = open(path, "rb")
    except OSError as exc:
        raise RecordingError(path, f"cannot read: {exc.strerror or exc}") from None
    data = FileBytes(path) if map_samples and hasattr(os, "preadv") else None
    hasher = FileHasher(path, None if data is None else data.size)
    hasher.start()
    try:
        with handle:
            check_segments(path, handle.fileno())
            tdms, groups = _parse_tdms(path, handle, data)
    except BaseException:
        hasher.join()
        raise
    channels = []
    for group, members in groups:
        for chan, values in members:
            props = dict(chan.properties)
            inc = props.get("wf_increment")
            start = props.get("wf_start_time")
            channels.append(RawChannel(
                chan.name, values, group.name,
                unit=props.get("unit_string"),
                increment=None if inc is None else float(inc),
                start_time=None if start is None else np.datetime64(start, "ns"),
                start_offset=float(props.get("wf_start_offset", 0.0) or 0.0),
                properties={k: plain_value(v) for k, v in props.items()}))
    return RawFile(path, "tdms", channels, {k: plain_value(v) for k, v in tdms.properties.items()},
                   {g.name: {k: plain_value(v) for k, v in g.properties.items()} for g, _ in groups},
                   hashing=hasher)


_LEAD_IN = 28                                 # bytes: tag, ToC mask, version, two offsets
_TOC_META_DATA, _TOC_RAW_DATA, _TOC_BIG_ENDIAN = 1 << 1, 1 << 3, 1 << 6
_SIZE_UNSET = 0xFFFF_FFFF_FFFF_FFFF             # a segment whose writer never finished it


def check_segments(path: Path, fd: int) -> None:
    """RecordingError unless the file's segments, walked by their lead-ins, end exactly
    at its size.

    npTDMS reads a multi-segment file cut inside its last segment's lead-in or metadata
    as a shorter file, without a warning (and a file cut inside its first lead-in as one
    without channels); the lead-ins say where each segment ends, so a cut segment, or
    trailing bytes that are not a whole lead-in, show in the sizes alone. A file cut
    inside its first segment is said to hold no complete segment. A segment whose table of
    contents (ToC) says it has no samples, or no metadata, while its lead-in counts bytes
    for them is damaged too: npTDMS would skip those bytes, and read the file without a
    segment's samples (or a segment's new properties) and without a word.
    """
    size = os.fstat(fd).st_size
    at, count = 0, 0
    while at < size:
        lead = _read_at(fd, _LEAD_IN, at)
        if len(lead) < _LEAD_IN and count == 0 and b"TDSm".startswith(lead[:4]):
            raise RecordingError(path, f"truncated TDMS file: its {size} bytes end inside the "
                                       f"{_LEAD_IN}-byte lead-in of its first segment's header, so "
                                       "it holds no complete segment")
        if len(lead) < _LEAD_IN and count:
            raise RecordingError(path, f"truncated TDMS file: the {size - at} byte(s) after "
                                       f"segment {count} (from byte {at}) are not a whole "
                                       f"{_LEAD_IN}-byte segment lead-in")
        if lead[:4] != b"TDSm":
            raise RecordingError(path, f"damaged or not a TDMS file: segment {count + 1} (byte "
                                       f"{at}) starts with {lead[:4]!r}, not b'TDSm'")
        toc = int.from_bytes(lead[4:8], "little")
        next_offset, raw_offset = struct.unpack((">" if toc & _TOC_BIG_ENDIAN else "<") + "QQ",
                                                lead[12:28])
        if next_offset == _SIZE_UNSET:
            raise RecordingError(path, f"truncated TDMS file: segment {count + 1} (byte {at}) "
                                       "was never completed (its length is unset)")
        end = at + _LEAD_IN + next_offset
        if count == 0 and end > size:
            where = "header" if _LEAD_IN + raw_offset > size else "data"
            raise RecordingError(path, f"truncated TDMS file: its {size} bytes end inside its "
                                       f"first segment's {where} (the segment should run to byte "
                                       f"{end}), so it holds no complete segment")
        if end > size or raw_offset > next_offset:
            raise RecordingError(path, f"truncated TDMS file: segment {count + 1} (byte {at}) "
                                       f"ends at byte {end}, but the file has {size} bytes")
        for bit, part, length in ((_TOC_RAW_DATA, "samples", next_offset - raw_offset),
                                  (_TOC_META_DATA, "metadata", raw_offset)):
            if not toc & bit and length:
                raise RecordingError(path, f"damaged TDMS file: segment {count + 1} (byte {at}) "
                                           f"holds {length} bytes of {part}, but its table of "
                                           f"contents says it has no {part}")
        at, count = end, count + 1
    if count == 0:
        raise RecordingError(path, "empty file: not a TDMS file")


def _read_at(fd: int, n: int, offset: int) -> bytes:
    """Up to `n` bytes at `offset`, without moving the file position where pread exists."""
    if hasattr(os, "pread"):
        return os.pread(fd, n, offset)
    here = os.lseek(fd, 0, os.SEEK_CUR)
    os.lseek(fd, offset, os.SEEK_SET)
    try:
        return os.read(fd, n)
    finally:
        os.lseek(fd, here, os.SEEK_SET)


def _direct_channel_data(tdms, handle) -> dict[str, np.ndarray] | None:
    """Every channel's samples read straight from the file into its array, or None.

    In the plain case (see rigs/formats/tdms_samples.py) the samples need no decoding: one
    `preadv` per data chunk reads the channels' runs of samples into their arrays, so the
    samples are copied once, page cache to array (measured: a third less time than copying
    them from a memory map). Anything else, or an npTDMS whose internals differ, gives None
    and the caller reads the file through npTDMS's public `data_chunks` (same values, more
    copies).
    """
    found = segment_runs(tdms)
    if found is None:
        return None
    channels, counts, runs = found
    size = os.fstat(handle.fileno()).st_size
    if not hasattr(os, "preadv") or any(start + length > size for start, length, _ in runs):
        return None                           # (no preadv on Windows: npTDMS reads it)
    out = {path: np.empty(counts[path], dtype=sample_dtype(chan)) for path, chan in channels.items()}
    views = {path: memoryview(values).cast("B") for path, values in out.items()}
    for start, length, parts in runs:
        buffers = [views[path][first * out[path].itemsize:(first + n) * out[path].itemsize]
                   for path, first, n in parts]
        if _read_into(handle.fileno(), buffers, start) != length:
            return None                       # the file is shorter than its index says
    return out


def _read_into(fd: int, buffers: list[memoryview], offset: int) -> int:
    """Fill `buffers` in turn from the file's bytes at `offset` (preadv, repeated after a
    short read); the number of bytes read, less than asked only at the end of the file."""
    done, at = 0, 0
    while at < len(buffers):
        batch = buffers[at:at + _IOV_BATCH]
        n = os.preadv(fd, batch, offset + done)
        if n == 0:
            return done
        done += n
        for buffer in batch:                  # skip the buffers filled; trim a part-filled one
            if n >= len(buffer):
                n -= len(buffer)
                at += 1
            else:
                buffers[at] = buffer[n:]
                break
    return done


_IOV_BATCH = 512                              # buffers per preadv (the limit is 1024 on Linux)


class _Filling:
    """One channel's array, filled chunk by chunk; sized from the metadata up front, so
    each chunk is copied once and its buffer freed for the next one."""

    def __init__(self, channel) -> None:
        self._data = np.empty(len(channel), dtype=channel.dtype)
        self._filled = 0

    def append(self, chunk: np.ndarray | list) -> None:
        if not isinstance(chunk, np.ndarray):       # npTDMS gives a string channel's as a list
            chunk = np.asarray(chunk, dtype=self._data.dtype)
        end = self._filled + chunk.size
        if end > self._data.size or chunk.dtype != self._data.dtype:   # metadata was wrong
            self._data = np.concatenate([self._data[:self._filled], chunk])
        else:
            self._data[self._filled:end] = chunk
        self._filled = end

    def values(self) -> np.ndarray:
        return self._data[:self._filled]


def _parse_tdms(path: Path, handle, data: FileBytes | None = None):
    """(TdmsFile with its metadata, [(group, [(channel, values)])]); RecordingError if damaged.

    npTDMS is given the open file rather than its path, so that it reads the file itself
    and never a `.tdms_index` lying beside it (which may be stale).
    """
    from nptdms import TdmsFile             # npTDMS takes 70 ms to import: only for TDMS files

    with _nptdms_warnings() as problems:
        try:
            with TdmsFile.open(handle) as tdms:
                stray = stray_samples(tdms)
                if stray is not None:
                    raise RecordingError(path, f"damaged TDMS file: segment {stray[0]} holds "
                                               f"samples of {stray[1]!r}, which is no channel "
                                               "(/'group'/'channel'): npTDMS would drop them")
                with phase("read.samples"):
                    direct = (_direct_channel_data(tdms, handle) if data is None
                              else mapped_channel_data(tdms, data))
                if direct is not None:
                    groups = [(g, [(c, direct[c.path]) for c in g.channels()]) for g in tdms.groups()]
                else:
                    arrays = {(g.name, c.name): _Filling(c) for g in tdms.groups()
                              for c in g.channels()}
                    for chunk in tdms.data_chunks():
                        for group in chunk.groups():
                            for chan in group.channels():
                                arrays[group.name, chan.name].append(chan[:])
                    groups = [(g, [(c, arrays[g.name, c.name].values()) for c in g.channels()])
                              for g in tdms.groups()]
        except RecordingError:
            raise
        except Exception as exc:
            raise RecordingError(path, f"damaged or not a TDMS file ({type(exc).__name__}: "
                                       f"{str(exc)[:200]})") from None
    if problems:
        short = _short_channels(groups)
        raise RecordingError(path, "truncated or damaged TDMS file"
                                   f"{f' (cut short: {short})' if short else ''}; npTDMS: {problems[0]}")
    return tdms, groups
