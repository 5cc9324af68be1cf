"""Period averaging: a recording's steady periods -> one averaged cycle with spread.

Section 4.2 / Fig. 10a of the paper: the rig signals are too noisy to fit directly, so
several periods are acquired at steady state and force and displacement are averaged over
them. Here:

1. `washlab.rigs.signals.steady.find_steady` finds the steady window and the refined frequency f
   (the declared excitation frequency, refined from the data; the bushing rig declares
   none and it comes from the data alone).
2. Every complete period of the window, t in [t_ref + n/f, t_ref + (n+1)/f), is
   interpolated (cubic spline of the samples) onto a common phase grid
   phase_j = j / n_phase, so a period that is not a whole number of samples folds without
   the jitter of integer-sample folding. Phase 0 is the upward crossing of the
   displacement's fundamental: x ~ x_mean + A sin(2 pi phase).
3. Slow drift: the period means of displacement and force are fitted with a polynomial in
   time of order `drift_order` (0 disables); the polynomial minus its mean is subtracted
   before averaging, so the mean level (a preload, an offset) is kept and only its drift
   goes. The removed drift is recorded in the cycle's provenance.
4. Mean and standard deviation over the periods at each phase point, and their number.
   A glitch (a spike in one period) would pull the mean at its phase: a value further
   than `outlier_sigmas` robust deviations (1.4826 MAD over the periods at that phase
   point) from the median is left out of that point's mean and spread, and counted in
   the provenance.

A recording with no steady part, or fewer complete steady periods than `min_periods`, is
refused with a RecordingError naming the file. The average stage over files of recordings
is rigs/average.py.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy.interpolate import make_interp_spline

from washlab.rigs.errors import RecordingError, SteadyStateError
from washlab.rigs.fileio import washlab_version
from washlab.rigs.recording import Recording
from washlab.rigs.signals.cycles import Cycle
from washlab.rigs.signals.fundamental import coarse_frequency
from washlab.rigs.signals.glitches import Glitches, find_glitches, repair
from washlab.rigs.signals.steady import (AMPLITUDE_TOL, FREQUENCY_TOL, SteadyWindow, find_steady,
                                         sample_noise)

# The canonical (displacement, force) pair each periodically excited rig averages.
RIG_SIGNALS: dict[str, tuple[str, str]] = {
    "foot": ("displacement", "force"),
    "strut": ("displacement", "force"),
    "bushing": ("angle", "torque"),
}
# Fewer steady periods than this average too little noise away to be worth fitting.
MIN_PERIODS = 5
# Phase points per cycle: resolves the sharp force reversal of a friction damper (about
# 1/256 of a period) while staying small next to 10 kHz samples.
N_PHASE = 256
# A quadratic in time follows thermal and sensor drift over a steady window of seconds;
# higher orders would start following the period-to-period scatter.
DRIFT_ORDER = 2
# Gaussian noise passes 6 robust deviations about once in 10^9 values; a glitch does not.
OUTLIER_SIGMAS = 6.0


@dataclass
class Averaged:
    """An averaged cycle with what it was made from (for figures and diagnostics)."""

    cycle: Cycle
    periods_x: np.ndarray       # (n_periods, n_phase) each period on the grid, drift removed
    periods_f: np.ndarray
    window: SteadyWindow


def average_recording(recording: Recording, *, source: str | Path | None = None,
                      sha256: str | None = None, min_periods: int = MIN_PERIODS,
                      n_phase: int = N_PHASE, drift_order: int = DRIFT_ORDER,
                      outlier_sigmas: float | None = OUTLIER_SIGMAS,
                      amplitude_tol: float = AMPLITUDE_TOL,
                      frequency_tol: float = FREQUENCY_TOL,
                      repair_glitches: bool = True) -> Averaged:
    """Average the steady periods of one component-rig recording into a `Cycle`.

    `source` is the recording's file (named in errors and provenance); `sha256` its hash.
    `repair_glitches`: repair spikes and held stretches first (rigs/signals/glitches.py).
    """
    where = Path(source) if source is not None else Path(recording.name or "<recording>")
    _check_arguments(recording, where, min_periods, n_phase)
    t, x, force = _common_base(recording, where)
    declared = _declared_frequency(recording.conditions)
    x, force, glitches, win = _steady(t, x, force, declared, where, repair_glitches,
                                      amplitude_tol, frequency_tol)
    # periods touching a held stretch hold made-up samples: they are left out
    keep = _usable_periods(t, win, glitches, min_periods, where)
    dropped = int(win.n_periods - keep.sum())
    n_periods = int(keep.sum())
    phase, grid_t, periods_x, periods_f = _fold(t, x, force, win, keep, n_phase)
    drift = _remove_drift(grid_t, periods_x, periods_f, drift_order, n_periods)
    rate = 1.0 / (t[1] - t[0])
    (mean_x, std_x, out_x), (mean_f, std_f, out_f) = (
        _robust_average(p, outlier_sigmas, n_phase * win.frequency / rate)
        for p in (periods_x, periods_f))
    outliers = {"sigmas": outlier_sigmas, "displacement": out_x, "force": out_f}
    provenance = _provenance(recording, win, source=source, sha256=sha256, declared=declared,
                             drift=drift, min_periods=min_periods, outliers=outliers,
                             glitches=glitches, dropped=dropped)
    f = win.frequency
    cycle = Cycle(
        name=recording.name or where.name.split(".")[0], rig=recording.rig, frequency=float(f),
        amplitude=float(0.5 * (mean_x.max() - mean_x.min())),
        phase=phase, time=phase / f, displacement=mean_x, force=mean_f,
        displacement_std=std_x, force_std=std_f, n_periods=int(n_periods),
        conditions=dict(recording.conditions), provenance=provenance)
    _check_passive(cycle, where)
    return Averaged(cycle, periods_x, periods_f, win)


def _check_arguments(recording: Recording, where: Path, min_periods: int, n_phase: int) -> None:
    if min_periods < 1:
        raise ValueError(f"min_periods must be at least 1, not {min_periods}")
    if n_phase < 8:
        raise ValueError(f"n_phase must be at least 8, not {n_phase}")
    if recording.rig not in RIG_SIGNALS:
        raise RecordingError(where, f"rig '{recording.rig}' is not a periodically excited "
                                    f"component rig; averaging applies to {', '.join(RIG_SIGNALS)}")


def _steady(t: np.ndarray, x: np.ndarray, force: np.ndarray, declared: float | None, where: Path,
            repair_glitches: bool, amplitude_tol: float, frequency_tol: float):
    """Displacement and force with their glitches repaired, the glitches, and the steady
    window found in them; no steady part: a RecordingError naming the file."""
    try:
        x, force, glitches = _repair_glitches(t, x, force, declared, repair_glitches)
        win = find_steady(t, x, force, declared, amplitude_tol=amplitude_tol,
                          frequency_tol=frequency_tol)
    except SteadyStateError as exc:
        raise RecordingError(where, str(exc)) from None
    return x, force, glitches, win


def _usable_periods(t: np.ndarray, win: SteadyWindow, glitches, min_periods: int,
                    where: Path) -> np.ndarray:
    """Which of the window's complete steady periods hold no held sample; fewer than
    `min_periods` steady periods, or fewer such periods, are refused naming the file."""
    f, n_periods = win.frequency, win.n_periods
    if n_periods < min_periods:
        raise RecordingError(
            where, f"only {n_periods} complete steady period(s) (steady from "
                   f"{win.start:.4g} to {win.stop:.4g} s at {f:.5g} Hz), fewer than the "
                   f"minimum of {min_periods}: the recording has no usable steady part")
    keep = _clear_periods(t, win, n_periods, glitches)
    if keep.sum() < min_periods:
        raise RecordingError(
            where, f"only {int(keep.sum())} of the {n_periods} complete steady periods (from "
                   f"{win.start:.4g} to {win.stop:.4g} s at {f:.5g} Hz) are free of held "
                   f"samples (a data dropout), fewer than the minimum of {min_periods}")
    return keep


def _fold(t: np.ndarray, x: np.ndarray, force: np.ndarray, win: SteadyWindow, keep: np.ndarray,
          n_phase: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The kept periods on a grid of `n_phase` phase points: the phases, the grid's times
    (periods x phases) and the displacement and force there (cubic splines of the samples)."""
    phase = np.arange(n_phase) / n_phase
    grid_t = win.start + (np.flatnonzero(keep)[:, None] + phase[None, :]) / win.frequency
    rate = 1.0 / (t[1] - t[0])
    i0 = max(0, int(np.floor((grid_t[0, 0] - t[0]) * rate)) - 3)
    i1 = min(t.size, int(np.ceil((grid_t[-1, -1] - t[0]) * rate)) + 4)
    periods_x = make_interp_spline(t[i0:i1], x[i0:i1], k=3)(grid_t)
    periods_f = make_interp_spline(t[i0:i1], force[i0:i1], k=3)(grid_t)
    return phase, grid_t, periods_x, periods_f


def _remove_drift(grid_t: np.ndarray, periods_x: np.ndarray, periods_f: np.ndarray,
                  drift_order: int, n_periods: int) -> dict[str, Any]:
    """Subtract from the periods (in place) the slow drift of their means, keeping the mean
    level; returns what was removed, for the provenance."""
    order = max(0, min(drift_order, (n_periods - 1) // 2))
    centres = grid_t.mean(axis=1)
    drift = {"order": order, "estimated_from": "period means",
             "time_origin": float(centres.mean())}
    for key, periods in (("displacement", periods_x), ("force", periods_f)):
        trend = _drift_trend(centres, periods.mean(axis=1), order, grid_t)
        periods -= trend - trend.mean()
        drift[key] = {"removed_peak_to_peak": float(np.ptp(trend)) if order else 0.0}
    return drift


def _provenance(recording: Recording, win: SteadyWindow, *, source: str | Path | None,
                sha256: str | None, declared: float | None, drift: dict, min_periods: int,
                outliers: dict, glitches, dropped: int) -> dict[str, Any]:
    """Where the cycle came from and how it was made (the cycle file's provenance)."""
    return {
        "source": str(source) if source is not None else None,
        "sha256": sha256,
        "raw_source": recording.metadata.get("source_file"),
        "raw_sha256": recording.metadata.get("source_sha256"),
        "window_start": win.start,
        "window_stop": win.stop,
        "washlab_version": washlab_version(),
        "signals": list(RIG_SIGNALS[recording.rig]),
        "declared_frequency": declared,
        "coarse_frequency": win.coarse_frequency,
        "frequency_stderr": win.frequency_stderr,
        "stationary_run": [float(win.blocks.edges[np.argmax(win.steady)]),
                           float(win.blocks.edges[len(win.steady) - np.argmax(win.steady[::-1])])],
        "tolerances": win.tolerances,
        "phase_origin": "upward crossing of the displacement fundamental",
        "interpolation": "cubic spline of the samples onto the phase grid",
        "drift": drift,
        "min_periods": min_periods,
        "outliers": outliers,
        "glitches": {"displacement": glitches[0].summary(), "force": glitches[1].summary(),
                     "repair": "spikes interpolated from their neighbours; held stretches "
                               "filled from the adjacent period for the steady detection",
                     "periods_left_out": dropped},
    }


def _common_base(recording: Recording, where: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Time, displacement and force on the displacement's time base."""
    names = RIG_SIGNALS[recording.rig]
    for name in names:
        if name not in recording:
            raise RecordingError(where, f"the {recording.rig} rig needs signal '{name}'; the "
                                        f"recording has: {', '.join(recording.signals) or 'none'}",
                                 channel=name)
        values = recording[name].values
        bad = int(np.count_nonzero(~np.isfinite(values)))
        if bad:
            raise RecordingError(where, f"{bad} non-finite sample(s)", channel=name)
        if values.size < 2 or not recording[name].rate > 0:
            raise RecordingError(where, "fewer than 2 samples or no sample rate", channel=name)
    xs, fs = recording[names[0]], recording[names[1]]
    t = xs.time
    if xs.rate == fs.rate and xs.t0 == fs.t0 and xs.values.size == fs.values.size:
        return t, xs.values, fs.values
    tf = fs.time
    keep = (t >= tf[0]) & (t <= tf[-1])
    if keep.sum() < 2:
        raise RecordingError(where, f"signals '{names[0]}' and '{names[1]}' do not overlap in time")
    t = t[keep]
    return t, xs.values[keep], make_interp_spline(tf, fs.values, k=3)(t)


def _check_passive(cycle: Cycle, where: Path) -> None:
    """Refuse a cycle whose specimen would give out energy and stiffen negatively.

    Both signals are positive in compression (rigs/canonical.py), so a passive specimen
    absorbs work over a cycle (the closed integral of F dz is positive) and its force
    rises with its compression (the in-phase part: positive covariance of F and z). A
    single wrong sign (a tension-positive load cell, an extension-positive transducer)
    turns both negative. A near-pure spring or damper may scatter one of them about zero,
    never both."""
    z = cycle.displacement - cycle.displacement.mean()
    f = cycle.force - cycle.force.mean()
    work = float(np.sum(0.5 * (f + np.roll(f, -1)) * (np.roll(z, -1) - z)))
    stiffness = float(np.mean(f * z))
    if work < 0 and stiffness < 0:
        names = RIG_SIGNALS[cycle.rig]
        raise RecordingError(where, f"the {names[1]} falls as the {names[0]} grows and the specimen "
                                    f"gives out {-work:.3g} J a cycle, which no passive specimen "
                                    f"does: the {names[1]} or the {names[0]} has the wrong sign "
                                    f"(both are positive in compression, or about the bushing's "
                                    f"axis); a sensor that reads the other way needs scale = -1 "
                                    f"in the channel map")


def _repair_glitches(t: np.ndarray, x: np.ndarray, force: np.ndarray, declared: float | None,
                     enabled: bool = True):
    """Displacement and force with spikes and held stretches repaired (rigs/signals/glitches.py),
    and the glitches found in each (none when not `enabled`)."""
    if not enabled:
        none = Glitches(np.zeros(0, dtype=int), [])
        return x, force, (none, none)
    found = (find_glitches(x, sample_noise(x)), find_glitches(force, sample_noise(force)))
    if not any(g.spikes.size or g.held for g in found):
        return x, force, found
    period = None
    if any(g.held for g in found):
        plain = [repair(t, y, g, None) for y, g in zip((x, force), found)]
        period = 1.0 / coarse_frequency(t, plain[0], declared)
    return repair(t, x, found[0], period), repair(t, force, found[1], period), found


def _clear_periods(t: np.ndarray, win: SteadyWindow, n_periods: int, glitches) -> np.ndarray:
    """Which steady periods hold no held sample (within the spline's reach of 3 samples)."""
    keep = np.ones(n_periods, dtype=bool)
    reach = 3.0 * (t[1] - t[0])
    for g in glitches:
        for a, b in g.held:
            lo = int(np.floor((t[a] - reach - win.start) * win.frequency))
            hi = int(np.floor((t[b - 1] + reach - win.start) * win.frequency))
            keep[max(lo, 0):max(hi + 1, 0)] = False
    return keep


def _declared_frequency(conditions: dict[str, Any]) -> float | None:
    value = conditions.get("excitation_frequency")
    try:
        value = float(value)
    except (TypeError, ValueError):
        return None
    return value if np.isfinite(value) and value > 0 else None


def _robust_average(periods: np.ndarray, sigmas: float | None, grid_per_sample: float
                    ) -> tuple[np.ndarray, np.ndarray, int]:
    """Mean and std over the periods at each phase point, glitches left out; and the
    number of values left out. `grid_per_sample`: phase-grid steps per sample interval."""
    n = periods.shape[0]
    if sigmas is None or n < 3:
        return periods.mean(axis=0), periods.std(axis=0, ddof=1 if n > 1 else 0), 0
    median = np.median(periods, axis=0)
    dev = np.abs(periods - median)
    scale = 1.4826 * np.median(dev, axis=0)
    # where the periods agree exactly (quantised or noise-free data) the typical scale
    # holds; at a steep part (a friction jump) periods differ by what the curve does
    # within one sample interval, as each period is sampled at another sub-sample phase
    steep = np.abs(np.roll(median, -1) - np.roll(median, 1)) / 2 * grid_per_sample
    scale = np.maximum(np.maximum(scale, np.median(scale)), steep) + np.finfo(float).tiny
    keep = dev <= sigmas * scale
    count = keep.sum(axis=0)
    mean = np.where(keep, periods, 0.0).sum(axis=0) / count
    var = np.where(keep, (periods - mean) ** 2, 0.0).sum(axis=0) / np.maximum(count - 1, 1)
    return mean, np.sqrt(var), int(keep.size - keep.sum())


def _drift_trend(centres: np.ndarray, means: np.ndarray, order: int,
                 grid_t: np.ndarray) -> np.ndarray:
    """The polynomial drift of the period means, evaluated on the grid times."""
    if order == 0:
        return np.full(grid_t.shape, means.mean())
    origin, scale = centres.mean(), max(np.ptp(centres) / 2, 1e-12)
    coef = np.polyfit((centres - origin) / scale, means, order)
    return np.polyval(coef, (grid_t - origin) / scale)
