"""TDMS samples where they lie in the file: the plain case LabVIEW writes.

In the plain case (little-endian, contiguous (not interleaved) numbers, no DAQmx raw data,
no scaling, no truncated segment) every data chunk of a segment holds, channel after
channel, a run of consecutive samples of each channel, at offsets that npTDMS's segment
index gives. Such samples need no decoding: `segment_runs` locates them, and the readers
in raw_formats either copy them into arrays (preadv) or, for the ingest, leave them in a
memory map of the file (`MappedSamples`), from which they are converted to SI on their way
into the archive's chunks (rigs/ingest_stream.py). Anything else gives None, and the file
is read through npTDMS's public `data_chunks`.
"""
from __future__ import annotations

import bisect
from typing import Iterator

import numpy as np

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


def sample_dtype(channel) -> np.dtype:
    """The little-endian numpy type of a plain-case channel's samples."""
    return np.dtype(channel.data_type.nptype).newbyteorder("<")


class MappedSamples:
    """One channel's samples in a memory map of its file, as runs of consecutive samples
    (one per data chunk of a segment); nothing is read until asked for.

    `views(lo, hi)` gives samples lo..hi-1 as read-only arrays onto the map, run by run;
    `array()` (and `np.asarray`) copies them all into one array.
    """

    ndim = 1

    def __init__(self, data: np.ndarray, dtype: np.dtype, firsts: list[int],
                 offsets: list[int], size: int) -> None:
        """data: the file's bytes (a memory map); firsts, offsets: the first sample and the
        byte offset of each run; size: samples in all."""
        self.dtype, self.size, self.shape = dtype, size, (size,)
        self._firsts = firsts + [size]
        item = dtype.itemsize
        self._runs = [data[at:at + (end - first) * item].view(dtype)
                      for at, first, end in zip(offsets, firsts, self._firsts[1:])]

    def views(self, lo: int, hi: int) -> Iterator[np.ndarray]:
        k = bisect.bisect_right(self._firsts, lo) - 1
        while lo < hi:
            first, end = self._firsts[k], self._firsts[k + 1]
            stop = min(hi, end)
            yield self._runs[k][lo - first:stop - first]
            lo, k = stop, k + 1

    def __array__(self, dtype=None, copy=None) -> np.ndarray:
        values = self.array()
        return values if dtype is None else values.astype(dtype, copy=False)

    def array(self) -> np.ndarray:
        out = np.empty(self.size, dtype=self.dtype)
        at = 0
        for view in self.views(0, self.size):
            out[at:at + view.size] = view
            at += view.size
        return out


def mapped_channel_data(tdms, data: np.ndarray) -> dict[str, MappedSamples] | None:
    """Every channel's samples in `data` (the file's bytes, a memory map) as MappedSamples,
    or None if the file is not the plain case or shorter than its index says."""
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
