"""TDMS samples where they lie in the file: the plain case LabVIEW writes.

In the plain case (little-endian, contiguous (not interleaved) numbers, no DAQmx raw data,
no scaling, no truncated segment) every data chunk of a segment holds, channel after
channel, a run of consecutive samples of each channel, at offsets that npTDMS's segment
index gives. Such samples need no decoding: `segment_runs` locates them, and the readers
in raw_formats either copy them into arrays (preadv) or, for the ingest, leave them in the
file (`MappedSamples`), from which they are read run by run and converted to SI on their
way into the archive's chunks (rigs/ingest/stream.py). Anything else gives None, and the file
is read through npTDMS's public `data_chunks`.
"""
from __future__ import annotations

import bisect
import os
import numpy as np
from washlab.rigs.errors import RecordingError

# per data chunk: (file offset, length in bytes, [(channel path, first sample, count)])
Runs = list[tuple[int, int, list[tuple[str, int, int]]]]


def segment_runs(tdms) -> tuple[dict, dict[str, int], Runs] | None:
    """({channel path: npTDMS channel}, {path: sample count}, runs) of a plain-case TDMS
    file opened with npTDMS (metadata only), or None for anything else (or an npTDMS
    whose internals differ)."""
    from nptdms import types
    from nptdms.common import toc_properties

    try:
        segments = tdms._reader._segments
        channels = {c.path: c for g in tdms.groups() for c in g.channels()}
        for chan in channels.values():
            kind = chan.data_type
            if (chan._scaling is not None or kind in (types.String, types.TimeStamp) or kind is None
                    or kind.nptype is None or kind.size is None):
                return None
        runs: Runs = []
        counts = dict.fromkeys(channels, 0)
        for seg in segments:
            if not seg.toc_mask & toc_properties["kTocRawData"]:
                continue
            if (seg.toc_mask & toc_properties["kTocBigEndian"] or seg._have_daqmx_objects()
                    or seg._have_interleaved_data() or seg.final_chunk_lengths_override is not None
                    or seg.segment_incomplete):
                return None
            objects = [o for o in seg.ordered_objects if o.has_data]
            chunk_size = seg._get_chunk_size()
            for k in range(seg.num_chunks):
                start = offset = seg.data_position + k * chunk_size
                parts = []
                for obj in objects:
                    if obj.path not in channels or obj.data_type is not channels[obj.path].data_type:
                        return None
                    parts.append((obj.path, counts[obj.path], obj.number_values))
                    counts[obj.path] += obj.number_values
                    offset += obj.number_values * obj.data_type.size
                if offset > seg.next_segment_pos:
                    return None
                runs.append((start, offset - start, parts))
    except (AttributeError, KeyError, TypeError):
        return None
    return channels, counts, runs


def stray_samples(tdms) -> tuple[int, str] | None:
    """(segment number, object path) of the first samples in a TDMS file opened with
    npTDMS (metadata only) that belong to no channel, or None. An object path damaged out
    of the /'group'/'channel' form (a quote flipped), or a group given samples, makes
    npTDMS list no channel for those samples and skip them, so a channel reads short.
    (None too for an npTDMS whose internals differ.)"""
    try:
        channels = {c.path for g in tdms.groups() for c in g.channels()}
        for k, seg in enumerate(tdms._reader._segments, 1):
            for obj in seg.ordered_objects:
                if obj.has_data and obj.path not in channels:
                    return k, obj.path
    except (AttributeError, TypeError):
        return None
    return None


def sample_dtype(channel) -> np.dtype:
    """The little-endian numpy type of a plain-case channel's samples."""
    return np.dtype(channel.data_type.nptype).newbyteorder("<")


class FileBytes:
    """A file's bytes read on demand (`pread`), from a descriptor kept open: unlike a
    memory map, a file cut short while it is read gives a RecordingError here, not a
    SIGBUS that kills the process."""

    def __init__(self, path) -> None:
        self.path = path
        try:
            self._fd = os.open(path, os.O_RDONLY)
        except OSError as exc:
            raise RecordingError(path, f"cannot read: {exc.strerror or exc}") from None
        self.size = os.fstat(self._fd).st_size

    def read_into(self, offset: int, out: np.ndarray) -> None:
        """out (uint8) <- the file's bytes from `offset`."""
        done, view = 0, memoryview(out).cast("B")
        while done < out.size:
            n = os.preadv(self._fd, [view[done:]], offset + done)
            if n == 0:
                raise RecordingError(self.path, f"the file changed while it was read: {out.size - done} "
                                                f"bytes missing at offset {offset + done} of {self.size}")
            done += n

    def close(self) -> None:
        if getattr(self, "_fd", -1) >= 0:
            os.close(self._fd)
            self._fd = -1

    __del__ = close


class MemoryBytes:
    """Bytes already in memory (an array of uint8), read like FileBytes."""

    def __init__(self, data: np.ndarray) -> None:
        self.data, self.size = data, data.size

    def read_into(self, offset: int, out: np.ndarray) -> None:
        out[:] = self.data[offset:offset + out.size]


class MappedSamples:
    """One channel's samples where they lie in its file, as runs of consecutive samples
    (one per data chunk of a segment); nothing is read until asked for.

    `read(lo, hi, out)` puts samples lo..hi-1 into `out` (an array of their dtype) run by
    run; `array()` (and `np.asarray`) reads them all into one array.
    """

    ndim = 1

    def __init__(self, source, dtype: np.dtype, firsts: list[int], offsets: list[int], size: int) -> None:
        """source: FileBytes, MemoryBytes or an array of the file's bytes; firsts, offsets:
        the first sample and the byte offset of each run; size: samples in all."""
        self.source = MemoryBytes(source) if isinstance(source, np.ndarray) else source
        self.dtype, self.size, self.shape = dtype, size, (size,)
        self._firsts, self._offsets = firsts + [size], offsets

    def read(self, lo: int, hi: int, out: np.ndarray) -> None:
        item = self.dtype.itemsize
        raw = out.view(np.uint8)
        k, at = bisect.bisect_right(self._firsts, lo) - 1, 0
        while lo < hi:
            first, end = self._firsts[k], self._firsts[k + 1]
            stop = min(hi, end)
            self.source.read_into(self._offsets[k] + (lo - first) * item, raw[at:at + (stop - lo) * item])
            at += (stop - lo) * item
            lo, k = stop, k + 1

    def __array__(self, dtype=None, copy=None) -> np.ndarray:
        values = self.array()
        return values if dtype is None else values.astype(dtype, copy=False)

    def array(self) -> np.ndarray:
        out = np.empty(self.size, dtype=self.dtype)
        self.read(0, self.size, out)
        return out


def mapped_channel_data(tdms, data) -> dict[str, MappedSamples] | None:
    """Every channel's samples in `data` (the file's bytes: FileBytes, MemoryBytes) as
    MappedSamples, or None if the file is not the plain case or shorter than its index says."""
    found = segment_runs(tdms)
    if found is None:
        return None
    channels, counts, runs = found
    if any(start + length > data.size for start, length, _ in runs):
        return None
    dtypes = {path: sample_dtype(chan) for path, chan in channels.items()}
    firsts: dict[str, list[int]] = {path: [] for path in channels}
    offsets: dict[str, list[int]] = {path: [] for path in channels}
    for start, _, parts in runs:
        at = start
        for path, first, n in parts:
            if n:
                firsts[path].append(first)
                offsets[path].append(at)
            at += n * dtypes[path].itemsize
    return {path: MappedSamples(data, dtypes[path], firsts[path], offsets[path], counts[path])
            for path in channels}
