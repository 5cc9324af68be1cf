"""The ingest's samples streamed from the raw file into the archive's chunks.

`read_raw(map_samples=True)` leaves a plain-case TDMS file's samples in the file
(rigs/formats/tdms_samples.py: read on demand). `SampleStream` hands them to the archive writer
(`write_recording(samples=...)`) as row sources: when the writer assembles a chunk, each
run of a signal's blocks is read from the file into a small buffer and converted there
(the channel map's steps, as `ChannelMap.to_si` takes them), the buffer's preview windows
are reduced while it is in the CPU cache, and the buffer is copied into the chunk. So the
samples are read from the file once and never copied into whole-signal arrays, and the
previews take no second pass over memory. The drum speed needs the whole pulse train: the
writer's helper thread computes it from a converted copy of the tacho signal alone.

The archive is the one the copying path writes, byte for byte: the conversion is the same
element-wise steps, and each complete preview window is reduced from its samples lying
contiguous in the buffer, row by row as `previews.preview_windows` reduces them. A signal
with non-finite samples is refused (`NonFiniteSamples`) before the archive is renamed.
"""
from __future__ import annotations

from concurrent.futures import Executor, Future
from pathlib import Path
from typing import Any

import numpy as np

from washlab.rigs.archive.previews import PREVIEW_RATE, TACHO_SIGNAL, check_finite, preview_table, tacho_speed
from washlab.rigs.formats.tdms_samples import MappedSamples
from washlab.rigs.timing import phase
from washlab.rigs.recording import Recording, Signal
from washlab.rigs.formats.units import UNITS

# samples converted at a time: 256 kB, so that the buffer stays in a core's L2 cache
# while its previews are reduced and it is copied into the chunk
TILE_SAMPLES = 32 * 1024

Steps = list[tuple[np.ufunc, float]]


def conversion_steps(mapping, unit: str) -> Steps:
    """The steps of `mapping.to_si` (a channel map's ChannelMapping) for raw `unit`:
    si = to_si(raw * scale + offset, unit), identity steps left out."""
    _, factor, shift = UNITS[unit.strip()]
    steps = ((np.multiply, mapping.scale, 1.0), (np.add, mapping.offset, 0.0),
             (np.multiply, factor, 1.0), (np.add, shift, 0.0))
    return [(ufunc, operand) for ufunc, operand, identity in steps if operand != identity]


def convert(raw: MappedSamples, lo: int, hi: int, steps: Steps, out: np.ndarray) -> None:
    """Raw samples lo..hi-1 in SI, into `out` (float64, hi - lo samples): the values of
    `np.asarray(raw, float64)` then `steps`, each step as one ufunc call."""
    if raw.dtype == np.float64:
        raw.read(lo, hi, out)                  # read straight into the buffer
    else:                                      # other types cast
        values = np.empty(hi - lo, raw.dtype)
        raw.read(lo, hi, values)
        np.copyto(out, values, casting="unsafe")
    for ufunc, operand in steps:
        ufunc(out, operand, out=out)


class _SignalStream:
    """One signal: its samples converted run by run in order, its preview windows
    reduced as they fill up (a window cut by the end of a run waits at the buffer's
    front for the rest of its samples)."""

    def __init__(self, name: str, raw: MappedSamples, steps: Steps, rate: float, t0: float):
        self.name, self.raw, self.steps, self.rate, self.t0 = name, raw, steps, rate, t0
        self.width = max(1, int(round(rate / PREVIEW_RATE)))      # as previews.preview_windows
        self.n_full = raw.size // self.width
        self.mins, self.sums, self.maxs = (np.empty(self.n_full) for _ in range(3))
        self.buffer = np.empty(self.width + TILE_SAMPLES + 1024)
        self.kept = 0           # samples of an unfinished window at the buffer's front
        self.windows = 0        # windows reduced
        self.next = 0           # the next sample to convert

    def take(self, lo: int, hi: int, size: int, out: np.ndarray) -> None:
        """Samples lo..hi-1 (whole rows of `size` samples) into `out` (uint8, one row of
        size * 8 bytes per block)."""
        if lo != self.next:
            raise RuntimeError(f"{self.name}: samples {lo}.. asked for before {self.next}..")
        per = max(1, TILE_SAMPLES // size) * size
        with np.errstate(over="ignore", invalid="ignore"):   # non-finite samples: refused later
            for a in range(lo, hi, per):
                b = min(hi, a + per)
                piece = self.buffer[self.kept:self.kept + b - a]
                convert(self.raw, a, b, self.steps, piece)
                row = (a - lo) // size
                out[row:row + (b - a) // size] = piece.view(np.uint8).reshape(-1, size * 8)
                self._reduce(self.kept + b - a)
        self.next = hi

    def _reduce(self, filled: int) -> None:
        width = self.width
        n = filled // width
        if n:
            full, d = self.buffer[:n * width].reshape(n, width), self.windows
            np.minimum.reduce(full, axis=1, out=self.mins[d:d + n])
            np.add.reduce(full, axis=1, out=self.sums[d:d + n])
            np.maximum.reduce(full, axis=1, out=self.maxs[d:d + n])
            self.windows += n
            self.buffer[:filled - n * width] = self.buffer[n * width:filled]
        self.kept = filled - n * width

    def previews(self) -> dict[str, np.ndarray]:
        """The preview windows, as `previews.preview_windows` of the SI signal gives them."""
        if self.next != self.raw.size:
            raise RuntimeError(f"{self.name}: samples {self.next}.. were never written")
        return preview_table(self.t0, self.rate, self.width, self.mins, self.sums, self.maxs,
                             self.buffer[:self.kept])

    def si(self) -> np.ndarray:
        """All samples in SI, as a new array."""
        out = np.empty(self.raw.size)
        with np.errstate(over="ignore", invalid="ignore"):
            convert(self.raw, 0, self.raw.size, self.steps, out)
        return out


class _Rows:
    """A block table's samples as a `message_tables.RowSource`."""

    def __init__(self, stream: _SignalStream, first: int, count: int, size: int) -> None:
        self.stream, self.first, self.size = stream, first, size
        self.shape = (count, size * 8)

    def fill(self, first: int, last: int, out: np.ndarray) -> None:
        with phase("stream"):
            self.stream.take(self.first + first * self.size, self.first + last * self.size,
                             self.size, out)


class SampleStream:
    """The SI samples of a recording's signals, still raw in the file.

    sources: {signal name: (raw samples, conversion steps)} for every signal of the
    recording (whose arrays are placeholders; rate and t0 are taken from it).
    """

    def __init__(self, recording: Recording, sources: dict[str, tuple[MappedSamples, Steps]]):
        if set(sources) != set(recording.signals):
            raise ValueError("a sample stream needs a source for every signal")
        self._streams = {name: _SignalStream(name, raw, steps, recording[name].rate,
                                             recording[name].t0)
                         for name, (raw, steps) in sources.items()}

    def rows(self, name: str, first: int, count: int, size: int) -> _Rows:
        """The tails of `count` blocks of `size` samples from sample `first` of `name`."""
        return _Rows(self._streams[name], first, count, size)

    def si(self, name: str) -> np.ndarray:
        return self._streams[name].si()

    def previews(self) -> dict[str, dict[str, np.ndarray]]:
        """Every signal's preview windows, once all its samples are written."""
        return {name: s.previews() for name, s in self._streams.items()}

    def overview(self, recording: Recording, ppr: int | None, path: Path,
                 helper: Executor) -> "_Overview":
        """What `previews.overview` gives, once the samples are written: the drum speed
        starts now in `helper`; the previews come from the stream."""
        speed = None
        if ppr is not None:
            tacho = recording[TACHO_SIGNAL]
            speed = helper.submit(self._speed, tacho.rate, tacho.t0, ppr, path)
        return _Overview(self, recording, speed, path)

    def _speed(self, rate: float, t0: float, ppr: int, path: Path) -> tuple[np.ndarray, np.ndarray]:
        with phase("speed"):
            return tacho_speed(self.si(TACHO_SIGNAL), rate, ppr, t0, path)


class _Overview:
    """The previews (refusing non-finite samples) and the drum speed, as a future's result."""

    def __init__(self, stream: SampleStream, recording: Recording, speed: Future | None,
                 path: Path) -> None:
        self._stream, self._recording, self._speed, self._path = stream, recording, speed, path

    def result(self) -> tuple[dict[str, Any], Any]:
        previews = self._stream.previews()
        for name, preview in previews.items():
            if not all(np.isfinite(preview[k]).all() for k in ("min", "mean", "max")):
                sig = self._recording[name]
                check_finite(name, Signal(name, self._stream.si(name), sig.rate, sig.unit, sig.t0),
                             preview, self._path)
        return previews, None if self._speed is None else self._speed.result()
