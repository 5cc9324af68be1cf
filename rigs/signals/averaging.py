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
   A glitch (a spike in one period) would pull the mean at its phase: with at least
   `ROBUST_PERIODS` periods, a value further than `outlier_sigmas` robust deviations
   (1.4826 MAD over the periods at that phase point) from the median is left out of that
   point's mean and spread, and counted in the provenance.
5. Checks of the cycle: each signal's periodic part must rise above its sensor's noise
   and resolution (rigs/signals/floor.py), the specimen must be passive, and the
   conditions the recording declares and the signals measure (excitation frequency and
   amplitude, a foot's preload) must match what was measured (rigs/signals/declared.py);
   what was compared is in the provenance ("floor", "declared_conditions").

Every tolerance is a field of `AverageSettings` (rigs/signals/settings.py), given whole
(`settings=`) or by keyword. A recording with no steady part, or fewer complete steady
periods than `min_periods`, is refused with a RecordingError naming the file, the
periods, the measure that ends the steady part, its value and the threshold; so is one
where the glitch repair would change more than `max_repair_share` of a signal's samples.
The average stage over files of recordings is rigs/average.py.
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
from washlab.rigs.signals.declared import check_declared
from washlab.rigs.signals.floor import check_changes, check_floor
from washlab.rigs.signals.glitches import Glitches, repair_pair
from washlab.rigs.signals.settings import (DRIFT_ORDER, MIN_PERIODS, N_PHASE, OUTLIER_SIGMAS,
                                           AverageSettings)
from washlab.rigs.signals.steady import (SteadyWindow, describe_stop, find_steady, percent,
                                         periods_text)

__all__ = ["RIG_SIGNALS", "MIN_PERIODS", "N_PHASE", "DRIFT_ORDER", "OUTLIER_SIGMAS",
           "AverageSettings", "Averaged", "average_recording"]

# Values are left out of a phase point's mean only with this many periods or more: the
# robust deviation of 3 or 4 values is the smaller gap between them, no estimate of their
# scatter, and it took friction chatter (not locked to the phase) for glitches; spikes
# are the glitch repair's business then.
ROBUST_PERIODS = 5
# The canonical (displacement, force) pair each periodically excited rig averages.
RIG_SIGNALS: dict[str, tuple[str, str]] = {
    "foot": ("displacement", "force"),
    "strut": ("displacement", "force"),
    "bushing": ("angle", "torque"),
}


@dataclass
class Averaged:
    """An averaged cycle with what it was made from (for figures and diagnostics)."""

    cycle: Cycle
    periods_x: np.ndarray       # (n_periods, n_phase) each period on the grid, drift removed
    periods_f: np.ndarray
    window: SteadyWindow


def average_recording(recording: Recording, *, source: str | Path | None = None,
                      sha256: str | None = None, settings: AverageSettings | None = None,
                      **options: Any) -> Averaged:
    """Average the steady periods of one component-rig recording into a `Cycle`.

    `source` is the recording's file (named in errors and provenance); `sha256` its hash.
    `settings` (or keywords, its field names: min_periods, n_phase, amplitude_tol, ...;
    `outlier_sigmas=None` keeps every value) are the tolerances; see docs/averaging.md.
    """
    where = Path(source) if source is not None else Path(recording.name or "<recording>")
    opts = _settings(settings, options)
    _check_rig(recording, where)
    t, x, force = _common_base(recording, where)
    declared = _declared_frequency(recording.conditions)
    x, force, glitches, win = _steady(t, x, force, declared, where, opts, RIG_SIGNALS[recording.rig])
    # periods touching a held stretch hold made-up samples: they are left out
    keep = _usable_periods(t, win, glitches, opts.min_periods, where)
    dropped = int(win.n_periods - keep.sum())
    n_periods = int(keep.sum())
    phase, grid_t, periods_x, periods_f = _fold(t, x, force, win, keep, opts.n_phase)
    drift = _remove_drift(grid_t, periods_x, periods_f, opts.drift_order, n_periods)
    rate = 1.0 / (t[1] - t[0])
    sigmas = opts.outlier_sigmas or None
    (mean_x, std_x, out_x), (mean_f, std_f, out_f) = (
        _robust_average(p, sigmas, opts.n_phase * win.frequency / rate)
        for p in (periods_x, periods_f))
    outliers = {"sigmas": sigmas, "displacement": out_x, "force": out_f}
    provenance = _provenance(recording, win, source=source, sha256=sha256, declared=declared,
                             drift=drift, settings=opts, outliers=outliers,
                             glitches=glitches, dropped=dropped)
    f = win.frequency
    cycle = Cycle(
        name=recording.name or where.name.split(".")[0], rig=recording.rig, frequency=float(f),
        amplitude=float(0.5 * (mean_x.max() - mean_x.min())),
        phase=phase, time=phase / f, displacement=mean_x, force=mean_f,
        displacement_std=std_x, force_std=std_f, n_periods=int(n_periods),
        conditions=dict(recording.conditions), provenance=provenance)
    # noise first: a cycle of sensor noise may look active, and matches no declaration
    provenance["floor"] = {name: check_floor(where, name, recording[name].unit, mean,
                                             recording[name].values)
                           for name, mean in zip(RIG_SIGNALS[recording.rig], (mean_x, mean_f))}
    _check_passive(cycle, where)
    provenance["declared_conditions"] = check_declared(cycle, where)
    return Averaged(cycle, periods_x, periods_f, win)


def _settings(settings: AverageSettings | None, options: dict[str, Any]) -> AverageSettings:
    """The settings given, with keyword options over them (None for outlier_sigmas: 0)."""
    if options.get("outlier_sigmas", 0.0) is None:
        options = {**options, "outlier_sigmas": 0.0}
    base = (settings or AverageSettings()).as_dict()
    unknown = sorted(set(options) - set(base))
    if unknown:
        raise TypeError(f"average_recording() got unknown option(s) {', '.join(unknown)}")
    return AverageSettings(**{**base, **options})


def _check_rig(recording: Recording, where: Path) -> None:
    if recording.rig not in RIG_SIGNALS:
        raise RecordingError(where, f"rig '{recording.rig}' is not a periodically excited "
                                    f"component rig; averaging applies to {', '.join(RIG_SIGNALS)}")


def _steady(t: np.ndarray, x: np.ndarray, force: np.ndarray, declared: float | None, where: Path,
            settings: AverageSettings, names: tuple[str, str]):
    """Displacement and force with their glitches repaired, the glitches, and the steady
    window found in them; no steady part, or a repair that would change more than
    `max_repair_share` of a signal: a RecordingError naming the file."""
    try:
        if settings.repair_glitches:
            x, force, glitches = repair_pair(t, x, force, declared)
            _check_share(glitches, names, t.size, settings.max_repair_share, where)
        else:
            none = Glitches(np.zeros(0, dtype=int), [])
            glitches = (none, none)
        win = find_steady(t, x, force, declared, settings.steady)
    except SteadyStateError as exc:
        raise RecordingError(where, str(exc)) from None
    return x, force, glitches, win


def _check_share(glitches: tuple[Glitches, Glitches], names: tuple[str, str], n: int,
                 share: float, where: Path) -> None:
    """Refuse a record whose spike repair would change more than `share` of a signal's
    samples (held samples are filled only to find the steady part; the periods holding
    them are left out of the average, so they do not count)."""
    for g, name in zip(glitches, names):
        if g.spikes.size > share * n:
            raise RecordingError(
                where, f"the glitch repair would change {g.spikes.size} of its {n} samples "
                       f"({percent(g.spikes.size / n)}), more than the {percent(share)} a repair may "
                       f"change (max_repair_share): samples that leave the signal and come "
                       f"back this often are part of it (a noisy or failing sensor), not "
                       f"glitches; look at the signal, or average without the repair "
                       f"(--no-glitch-repair)", channel=name)


def _usable_periods(t: np.ndarray, win: SteadyWindow, glitches, min_periods: int,
                    where: Path) -> np.ndarray:
    """Which of the window's complete steady periods hold no held sample; fewer than
    `min_periods` steady periods, or fewer such periods, are refused naming the file,
    the periods and why the steady part ends where it does."""
    f, n_periods = win.frequency, win.n_periods
    i = win.first_period
    steady = f"{periods_text(win.periods, i, i + n_periods)} at {f:.5g} Hz"
    if n_periods < min_periods:
        why = "; ".join(describe_stop(win.periods, stop, side)
                        for stop, side in zip(win.stops, ("before", "after")))
        raise RecordingError(
            where, f"only {n_periods} complete steady period(s), {steady}, fewer than the "
                   f"minimum of {min_periods} (min_periods): the recording has no usable "
                   f"steady part. What ends it: {why}")
    keep = _clear_periods(t, win, n_periods, glitches)
    if keep.sum() < min_periods:
        raise RecordingError(
            where, f"only {int(keep.sum())} of the {n_periods} complete steady periods "
                   f"({steady}) are free of held samples (a data dropout), fewer than the "
                   f"minimum of {min_periods} (min_periods)")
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
                sha256: str | None, declared: float | None, drift: dict,
                settings: AverageSettings, outliers: dict, glitches, dropped: int
                ) -> dict[str, Any]:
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
        "steady_periods": [win.first_period + 1, win.first_period + win.n_periods],
        "settings": settings.as_dict(),
        "phase_origin": "upward crossing of the displacement fundamental",
        "interpolation": "cubic spline of the samples onto the phase grid",
        "drift": drift,
        "min_periods": settings.min_periods,
        "outliers": outliers,
        "glitches": {"displacement": glitches[0].summary(), "force": glitches[1].summary(),
                     "repair": ("spikes interpolated from their neighbours; held stretches "
                                "filled from the adjacent period for the steady detection"
                                if settings.repair_glitches else "none (repair_glitches off)"),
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
        check_changes(where, name, recording[name].unit, values)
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
    if sigmas is None or n < ROBUST_PERIODS:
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
