"""What a viewer plots of a recording without reading its samples: the previews and the drum speed.

- a preview per signal: min, mean and max over windows of 1/PREVIEW_RATE s (topic
  "/preview/<signal>" of the archive, rigs/archive/write.py);
- the drum speed, once per revolution, when the recording has a tachometer pulse train
  (topic "/speed"; rigs/signals/tacho.py measures it).

Both are computed while the samples are written. The previews also prove the samples
finite: NaN and infinity reach a window's min, mean or max, so only a recording whose
previews are not finite has its samples searched (`check_finite`).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from washlab.rigs.errors import NonFiniteSamples, RecordingError
from washlab.rigs.recording import Recording, Signal
from washlab.rigs.signals.tacho import TachoSampling, revolution_speed
from washlab.rigs.timing import phase

PREVIEW_RATE = 10.0           # preview windows per second: enough to see a spin-up envelope
PREVIEW_TILE_BYTES = 256 * 1024   # samples reduced at a time for the previews (fits a core's L2)
TACHO_SIGNAL = "tacho"


def overview(recording: Recording, ppr: int | None, path: Path) -> tuple[dict, tuple | None]:
    """The previews of every signal (refusing non-finite samples) and the drum speed."""
    with phase("previews"):
        previews = {name: preview_windows(sig) for name, sig in recording.signals.items()}
        for name, sig in recording.signals.items():
            check_finite(name, sig, previews[name], path)
    speed = None
    if ppr is not None:
        tacho = recording.signals[TACHO_SIGNAL]
        with phase("speed"):
            speed = tacho_speed(tacho.values, tacho.rate, ppr, tacho.t0, path)
    return previews, speed


def tacho_speed(values: np.ndarray, rate: float, ppr: int, t0: float, path: Path):
    """The drum speed of the tachometer signal (tacho.revolution_speed), a train sampled
    too coarsely to count its pulses refused naming the file."""
    try:
        return revolution_speed(values, rate, pulses_per_rev=ppr, t0=t0)
    except TachoSampling as exc:
        raise RecordingError(path, str(exc), channel=TACHO_SIGNAL) from None


def pulses_per_rev(recording: Recording, path: Path) -> int:
    """The recording's condition tacho_pulses_per_rev, refused unless a positive whole number."""
    ppr = recording.conditions.get("tacho_pulses_per_rev")
    if ppr is None:
        raise RecordingError(path, "a tachometer signal needs the condition tacho_pulses_per_rev "
                                   "to give the drum speed", channel=TACHO_SIGNAL)
    if not (float(ppr) >= 1 and float(ppr) == int(float(ppr))):
        raise RecordingError(path, f"tacho_pulses_per_rev = {ppr} is not a positive whole number",
                             channel=TACHO_SIGNAL)
    return int(float(ppr))


def check_finite(name: str, sig: Signal, preview: dict[str, np.ndarray], path: Path) -> None:
    """Refuse non-finite samples. NaN and infinity reach a window's min, mean or max, so
    finite previews prove finite samples; only otherwise are the samples searched."""
    if all(np.isfinite(preview[k]).all() for k in ("min", "mean", "max")):
        return
    bad = np.flatnonzero(~np.isfinite(sig.values))
    if bad.size:
        first = int(bad[0])
        kind = "NaN" if np.isnan(sig.values[first]) else "infinite"
        raise NonFiniteSamples(path, name, int(bad.size), first, kind, sig.t0 + first / sig.rate)


def preview_windows(sig: Signal) -> dict[str, np.ndarray]:
    """Window start, duration, min, mean and max over windows of 1/PREVIEW_RATE s."""
    width = max(1, int(round(sig.rate / PREVIEW_RATE)))
    n_full = sig.values.size // width
    full = sig.values[:n_full * width].reshape(n_full, width)
    mins, sums, maxs = np.empty(n_full), np.empty(n_full), np.empty(n_full)
    # the three reductions tile by tile, so that the second and third find the tile in
    # the CPU cache (measured: a third less time than three passes over the whole signal)
    rows = max(1, PREVIEW_TILE_BYTES // (8 * width))
    with np.errstate(over="ignore", invalid="ignore"):     # non-finite samples are refused later
        for lo in range(0, n_full, rows):
            tile, hi = full[lo:lo + rows], min(lo + rows, n_full)
            np.minimum.reduce(tile, axis=1, out=mins[lo:hi])
            np.add.reduce(tile, axis=1, out=sums[lo:hi])
            np.maximum.reduce(tile, axis=1, out=maxs[lo:hi])
    return preview_table(sig.t0, sig.rate, width, mins, sums, maxs, sig.values[n_full * width:])


def preview_table(t0: float, rate: float, width: int, mins: np.ndarray, sums: np.ndarray,
                  maxs: np.ndarray, tail: np.ndarray) -> dict[str, np.ndarray]:
    """The preview columns from the full windows' minima, sums and maxima and the samples
    of the last, partial window (`tail`, possibly empty)."""
    with np.errstate(over="ignore", invalid="ignore"):     # non-finite samples are refused later
        means = sums / width                                # as ndarray.mean computes it
        counts = np.full(mins.size, width)
        if tail.size:
            mins, means, maxs = (np.append(mins, tail.min()), np.append(means, tail.mean()),
                                 np.append(maxs, tail.max()))
            counts = np.append(counts, tail.size)
    start = t0 + np.arange(counts.size) * width / rate
    return {"start_time": start, "duration": counts / rate, "min": mins, "mean": means, "max": maxs}
