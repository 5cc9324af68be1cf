"""The contour (envelope) function of the paper's Fig. 20.

Validation compares model and measurement by the envelopes of their signals rather than
sample by sample: the two runs share a speed profile, not a phase. The algorithm of Fig. 20:

1. Cut the signal R(t, x) into segments, one per period of the oscillation at the current
   instant. Here the period comes from the instantaneous rotation frequency
   f(t) = |omega(t)| / (2 pi) of the drum (tachometer or speed signal): the phase
   phi(t) = int f dt is accumulated and a new segment starts each time phi passes a
   multiple of `periods_per_segment`.
2. Store the maximum of each segment (the minimum for the lower contour) as a point P.
3. Refine by chords: between each stored point P_i and the next P_{i+1}, find the sample
   furthest above the chord P_i P_{i+1} (below it, for the lower contour) and add it to
   the stored points.

Two readings of Fig. 20 had to be made, as the printed algorithm leaves them open:

- Fig. 20 finds the sample with the largest |V - V_u| (perpendicular distance from the
  chord) and adds it only if it lies above the chord. Between two neighbouring maxima of an
  oscillating signal the sample furthest from the chord is nearly always the trough below
  it, so read literally the step would almost never add a point. We take the sample with the
  largest *signed* height above the chord, as Fig. 20's footnote 2 ("< 0 for the lower
  contour") intends. For a given chord the perpendicular distance is the vertical height
  times a constant (the chord's cosine), so the chosen sample does not depend on the
  relative scaling of the time and value axes.
- Fig. 20 describes one pass. A single pass adds at most one sample per interval, so a
  segment that holds several peaks (harmonics, a long segment near standstill) keeps all
  but one of them below the contour. We repeat the pass on the refined list until no sample
  lies more than `tol` above its chord. That fixed point is unique: between neighbouring
  segment extrema the contour is the upper concave hull of the samples (the lower convex
  hull, for the lower contour). The repetition is bounded twice: it ends when a pass adds
  no sample (a pass adds at least one sample or stops, and there are finitely many), and
  in any case after `max_passes` passes; `Contour.converged` says which. Each pass at most
  doubles the number of points, so a balanced refinement of m samples needs about log2(m)
  passes; the default bound is generous for segments of a few thousand samples.

The defaults used by the validation stage are named in data/validation.toml ([contour]).
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from washlab.machine.errors import MachineInputError

PERIODS_PER_SEGMENT = 1.0   # segment length in periods of the rotation (Fig. 20, step 1)
TOL = 0.0                   # a sample is added when it lies more than TOL above its chord
MAX_PASSES = 32             # bound on the repetitions of the chord step


@dataclass(frozen=True)
class Contour:
    """The upper or lower contour of one signal: points picked from its samples."""

    t: np.ndarray          # (K,) times of the contour points, s, increasing
    values: np.ndarray     # (K,) signal values at those points (signal unit)
    index: np.ndarray      # (K,) sample indices into the signal
    omega: np.ndarray      # (K,) rotation speed at those points, rad/s
    lower: bool            # True for the lower contour
    n_segments: int        # segments of step 1
    passes: int            # chord passes run (step 3)
    converged: bool        # True if the last pass added no point

    def at(self, t: np.ndarray) -> np.ndarray:
        """The contour interpolated linearly at times `t` (NaN outside its span)."""
        t = np.asarray(t, dtype=float)
        out = np.interp(t, self.t, self.values)
        out[(t < self.t[0]) | (t > self.t[-1])] = np.nan
        return out


def rotation_phase(t: np.ndarray, omega: np.ndarray) -> np.ndarray:
    """Revolutions turned since t[0]: the integral of |omega| / (2 pi) dt (trapezoid).

    >>> float(rotation_phase(np.array([0.0, 1.0, 2.0]), np.full(3, 2 * np.pi))[-1])
    2.0
    """
    f = np.abs(omega) / (2.0 * np.pi)
    return np.concatenate(([0.0], np.cumsum(0.5 * (f[1:] + f[:-1]) * np.diff(t))))


def segment_starts(t: np.ndarray, omega: np.ndarray, *,
                   periods_per_segment: float = PERIODS_PER_SEGMENT) -> np.ndarray:
    """Indices of the first sample of each segment (Fig. 20, step 1); starts with 0.

    A segment spans `periods_per_segment` revolutions; the incomplete one at the end of the
    signal is merged into the one before. While the drum stands still the phase does not
    advance and the segment runs on until it does.
    """
    if not periods_per_segment > 0:
        raise MachineInputError(f"periods_per_segment must be positive, got {periods_per_segment}")
    seg = np.floor(rotation_phase(t, omega) / periods_per_segment + 1e-12).astype(np.int64)
    starts = np.concatenate(([0], np.flatnonzero(np.diff(seg)) + 1))
    # the last segment is cut short by the end of the signal and may hold no peak: it
    # joins the segment before it
    return starts[:-1] if starts.size > 1 else starts


def contour(t: np.ndarray, x: np.ndarray, omega: np.ndarray | Callable[[np.ndarray], np.ndarray],
            *, omega_t: np.ndarray | None = None, lower: bool = False,
            periods_per_segment: float = PERIODS_PER_SEGMENT, tol: float = TOL,
            max_passes: int = MAX_PASSES, name: str = "signal") -> Contour:
    """The upper (or lower) contour of the signal `x(t)` by the algorithm of Fig. 20.

    t: (N,) sample times, s, strictly increasing. x: (N,) the signal, any unit.
    omega: the rotation speed, rad/s: an (N,) array on `t`, an array on its own time base
    `omega_t` (a tachometer speed signal, e.g. `washlab.rigs.archive.read.read_speed`;
    interpolated onto `t` and held constant beyond its ends), or a function of time.
    lower: the lower contour (segment minima, samples below the chords).
    periods_per_segment: segment length in revolutions. tol: a sample is added only if it
    lies more than `tol` (unit of x) beyond its chord. max_passes: bound on the chord
    passes (see the module docstring). name: used in error messages.

    Returns a `Contour` whose points are samples of `x`.

    >>> tt = np.linspace(0.0, 2.0, 2001)
    >>> c = contour(tt, 3.0 * np.sin(2 * np.pi * 5 * tt), np.full(tt.size, 2 * np.pi * 5))
    >>> bool(np.allclose(c.values, 3.0, atol=1e-3))
    True
    """
    t, x, w = _checked(t, x, omega, omega_t, name)
    if max_passes < 0:
        raise MachineInputError(f"{name}: max_passes must be >= 0, got {max_passes}")
    y = -x if lower else x            # the lower contour is the upper contour of -x
    starts = segment_starts(t, w, periods_per_segment=periods_per_segment)
    stored = _argmax_per_run(y, starts)
    passes, converged = 0, False
    while passes < max_passes:
        added = _chord_pass(t, y, stored, tol)
        passes += 1
        if added.size == 0:
            converged = True
            break
        stored = np.union1d(stored, added)
    else:
        converged = _chord_pass(t, y, stored, tol).size == 0
    return Contour(t=t[stored], values=x[stored], index=stored, omega=w[stored], lower=lower,
                   n_segments=int(starts.size), passes=passes, converged=converged)


def _chord_pass(t: np.ndarray, y: np.ndarray, stored: np.ndarray, tol: float) -> np.ndarray:
    """One pass of Fig. 20, step 3: per interval, the sample furthest above the chord."""
    if stored.size < 2:
        return stored[:0]
    lo, hi = stored[0], stored[-1]
    j = np.arange(lo, hi + 1)
    k = np.searchsorted(stored, j, side="right") - 1      # interval of each sample
    k = np.minimum(k, stored.size - 2)                     # the last stored point closes the last
    i0, i1 = stored[k], stored[k + 1]
    slope = (y[i1] - y[i0]) / (t[i1] - t[i0])
    height = y[j] - (y[i0] + slope * (t[j] - t[i0]))
    height[stored - lo] = -np.inf      # rounding can lift a chord's own end above it
    run_starts = np.concatenate(([0], np.flatnonzero(np.diff(k)) + 1))
    best = _argmax_per_run(height, run_starts)
    best = best[height[best] > tol]
    return j[best]


def _argmax_per_run(values: np.ndarray, starts: np.ndarray) -> np.ndarray:
    """Index of the first maximum of `values` within each run values[starts[i]:starts[i+1]]."""
    run_max = np.maximum.reduceat(values, starts)
    lengths = np.diff(np.append(starts, values.size))
    run_id = np.repeat(np.arange(starts.size), lengths)
    hits = np.flatnonzero(values == run_max[run_id])
    _, first = np.unique(run_id[hits], return_index=True)
    return hits[first]


def _checked(t, x, omega, omega_t, name):
    t = np.asarray(t, dtype=float)
    x = np.asarray(x, dtype=float)
    if t.ndim != 1 or x.shape != t.shape:
        raise MachineInputError(f"{name}: time and values must be 1-D of one length, "
                                f"got {t.shape} and {x.shape}")
    if t.size < 3:
        raise MachineInputError(f"{name}: a contour needs at least 3 samples, got {t.size}")
    if not (np.all(np.isfinite(t)) and np.all(np.diff(t) > 0)):
        raise MachineInputError(f"{name}: time must be finite and strictly increasing")
    bad = np.flatnonzero(~np.isfinite(x))
    if bad.size:
        raise MachineInputError(f"{name}: {bad.size} non-finite values, the first at "
                                f"t = {t[bad[0]]:.6g} s")
    if callable(omega):
        w = np.asarray(omega(t), dtype=float)
    elif omega_t is not None:
        omega_t = np.asarray(omega_t, dtype=float)
        w = np.asarray(omega, dtype=float)
        if omega_t.ndim != 1 or w.shape != omega_t.shape or omega_t.size < 2 \
                or np.any(np.diff(omega_t) <= 0):
            raise MachineInputError(f"{name}: the speed signal needs increasing times and "
                                    f"one value per time, got {omega_t.shape} and {w.shape}")
        if omega_t[0] >= t[-1] or omega_t[-1] <= t[0]:
            raise MachineInputError(
                f"{name}: the speed signal covers {omega_t[0]:.6g}..{omega_t[-1]:.6g} s, "
                f"the signal {t[0]:.6g}..{t[-1]:.6g} s: they do not overlap")
        # a tachometer speed starts after the first revolution and ends with the last
        # pulse: beyond its ends the speed is held at its first and last value
        w = np.interp(t, omega_t, w)
    else:
        w = np.asarray(omega, dtype=float)
    if w.shape != t.shape:
        raise MachineInputError(f"{name}: speed has shape {w.shape}, the signal {t.shape}")
    if not np.all(np.isfinite(w)):
        raise MachineInputError(f"{name}: the speed signal has non-finite values")
    return t, x, w
