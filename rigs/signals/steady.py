"""Steady-state detection for periodically excited rigs.

The rigs drive a specimen periodically (foot and strut rigs at a declared excitation
frequency; the bushing static rig with a slow periodic angle sweep) and record a ramp-in,
a steady part, a ramp-out and sometimes a settling stretch; a standard short test holds
no more than 2 periods ramping up, 3 steady and 2 ramping down. This module finds the
steady part and its exact period, from the fits of the displacement's fundamental in
period blocks (rigs/signals/fundamental.py: the coarse frequency, the block fits, the
refined period):

1. The excitation's plateau: the longest run of blocks in which the displacement
   amplitude and the local frequency (slope of the block phases) stay within the named
   tolerances, widened to `noise_sigmas` times what the sample noise alone scatters them
   by. The plateau is that run, grown while the displacement amplitude stays within
   `max_tol` of it: the blocks the period-to-period scatter is measured on, never the
   ramps around them.
2. The scatter there: of a plateau long enough (`MIN_SCATTER_BLOCKS`), from second
   differences (`block_noise`); for the force also from like blocks of the run (whole
   and half periods, `like_scatter`), the larger taken: real friction scatters by about a
   percent from stroke to stroke, which a few second differences may not show. The bands widen to `noise_sigmas` times it; an
   excitation band (displacement amplitude, frequency) that would have to be wider than
   `max_tol` is refused, naming the plateau's periods; the force's band takes its scatter
   in, however large (real friction and its chatter scatter; the cycle's spread shows it).
3. The steady part: the longest run of blocks in which displacement amplitude, force
   amplitude and local frequency all stay within their bands.
4. Its period refined over the run, the run is cut in whole periods and its ends settled
   (rigs/signals/edges.py): an end period must match its inner neighbours.
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import numpy as np
from scipy.ndimage import median_filter

from washlab.rigs.errors import SteadyStateError
from washlab.rigs.signals.edges import like_scatter, block_noise, settle_edges
from washlab.rigs.signals.fundamental import Blocks, coarse_frequency, fit_blocks, refine_frequency
from washlab.rigs.signals.settings import (AMPLITUDE_TOL, FREQUENCY_TOL, SteadySettings)

__all__ = ["AMPLITUDE_TOL", "FREQUENCY_TOL", "SteadyWindow", "find_steady", "longest_run",
           "sample_noise", "describe_stop", "periods_text", "percent"]

# The steady part must be at the working level, not the quiet tail after a ramp-out.
PLATEAU_FRACTION = 0.5
# Fewer samples per period than this cannot resolve a loop shape.
MIN_SAMPLES_PER_PERIOD = 8
# A plateau of this many blocks shows its own scatter in second differences (6 of them: a
# ramp's curved end touches at most two on each side, which their lower quartile ignores).
MIN_SCATTER_BLOCKS = 8
# Block series are median-filtered over this many blocks against a single odd block (a
# glitch); a short record (fewer than SHORT_RECORD blocks) over 3, so that a plateau of
# 3 periods between ramps is not filtered away.
MEDIAN_BLOCKS, SHORT_RECORD = 5, 15
SERIES = ("displacement amplitude", "force amplitude", "frequency")


@dataclass
class SteadyWindow:
    start: float              # s, start of the first complete steady period
    stop: float               # s, end of the last: start + n_periods / frequency
    n_periods: int            # complete steady periods
    frequency: float          # refined frequency, Hz
    frequency_stderr: float   # its standard error from the phase regression, Hz
    coarse_frequency: float   # the spectral estimate the blocks started from, Hz
    blocks: Blocks            # coarse blocks over the whole recording (diagnostics)
    steady: np.ndarray        # (K,) bool: the coarse blocks of the stationary run
    periods: Blocks           # period-aligned blocks at the refined frequency
    steady_periods: np.ndarray    # bool, which of them are averaged
    tolerances: dict          # the band half-widths actually used
    stops: list = field(default_factory=list)   # why the steady part ends: before, after

    @property
    def t_ref(self) -> float:
        """The displacement's fundamental crosses upward at t_ref + n / frequency."""
        return self.start

    @property
    def first_period(self) -> int:
        """0-based index, among `periods`, of the first steady period."""
        return int(np.argmax(self.steady_periods))


def longest_run(series: list[np.ndarray], widths: list[float],
                valid: np.ndarray) -> tuple[int, int]:
    """The longest run [i, j) of valid blocks in which each series spans at most its width."""
    best = (0, 0)
    lo = 0
    maxq = [deque() for _ in series]
    minq = [deque() for _ in series]
    for hi in range(valid.size):
        if not valid[hi]:
            lo = hi + 1
            for q in (*maxq, *minq):
                q.clear()
            continue
        for s, qmax, qmin in zip(series, maxq, minq):
            while qmax and s[qmax[-1]] <= s[hi]:
                qmax.pop()
            qmax.append(hi)
            while qmin and s[qmin[-1]] >= s[hi]:
                qmin.pop()
            qmin.append(hi)
        while any(s[qmax[0]] - s[qmin[0]] > w for s, w, qmax, qmin
                  in zip(series, widths, maxq, minq)):
            lo += 1
            for qmax, qmin in zip(maxq, minq):
                if qmax[0] < lo:
                    qmax.popleft()
                if qmin[0] < lo:
                    qmin.popleft()
        if hi + 1 - lo > best[1] - best[0]:
            best = (lo, hi + 1)
    return best


def sample_noise(y: np.ndarray) -> float:
    """Standard deviation of the sample noise of `y`, from third differences.

    A third difference cancels offset, drift and the slow part of the waveform; its lower
    quartile (0.3186 sigma sqrt 20 for white noise) comes from where the waveform's own
    third difference is small (quiet holds, and around every extremum of the excitation).
    """
    d3 = np.abs(np.diff(y, 3))
    return float(np.quantile(d3, 0.25) / (0.3186 * np.sqrt(20.0))) if d3.size >= 8 else 0.0


def periods_text(blocks: Blocks, i: int, j: int) -> str:
    """'period 3 (1.2-1.7 s)' or 'periods 3-5 (1.2-2.7 s)' for blocks [i, j), counted from 1."""
    span = f"{float(blocks.edges[i]):.4g}-{float(blocks.edges[j]):.4g} s"
    if j - i == 1:
        return f"period {i + 1} ({span})"
    return f"periods {i + 1}-{j} ({span})"


def percent(value: float, other: float | None = None) -> str:
    """A relative value as a percentage to 3 significant digits ('0.462%', '1.00%', '117%');
    with `other` (a limit it is compared with), with as many more as tell the two apart."""
    x = 100 * abs(value)
    digits = max(0, 2 - int(np.floor(np.log10(x)))) if x > 0 else 2
    if other is not None:
        while digits < 8 and f"{100 * value:.{digits}f}" == f"{100 * other:.{digits}f}":
            digits += 1
    return f"{100 * value:.{digits}f}%"


def describe_stop(blocks: Blocks, stop: dict | None, side: str) -> str:
    """Why the steady part does not reach the period `side` ("before"/"after") it."""
    if stop is None:
        return f"the recording {'starts' if side == 'before' else 'ends'} there"
    k = stop["period"]
    rad = stop["measure"].startswith("phase")
    value = f"{stop['value']:.3g} rad" if rad else percent(stop["value"], stop["threshold"])
    limit = f"{stop['threshold']:.3g} rad" if rad else percent(stop["threshold"])
    verb = "would span" if stop.get("test") == "band" else "differs by"
    return (f"{periods_text(blocks, k, k + 1)} {side} it: its {stop['measure']} {verb} "
            f"{value}, beyond the limit of {limit}")


def find_steady(t: np.ndarray, x: np.ndarray, force: np.ndarray, declared: float | None,
                settings: SteadySettings = SteadySettings()) -> SteadyWindow:
    """The steady part of a periodically excited recording and its refined period.

    `t`, `x`, `force`: one uniform time base (s), displacement and force (or angle and
    torque). Raises SteadyStateError, naming the periods, the measure, its value and the
    threshold, if no periodic excitation or steady part is found.
    """
    rate = 1.0 / (t[1] - t[0])
    f0 = coarse_frequency(t, x, declared)
    if rate / f0 < MIN_SAMPLES_PER_PERIOD:
        raise SteadyStateError(f"only {rate / f0:.3g} samples per period at {f0:.4g} Hz "
                               f"(at least {MIN_SAMPLES_PER_PERIOD} needed)")
    blocks = fit_blocks(t, x, force, f0, t[0], t[-1] + 1 / rate)
    halves = fit_blocks(t, x, force, f0, t[0], t[-1] + 1 / rate, span=0.5)
    noise = (sample_noise(x), sample_noise(force))
    widths, used = _bands(blocks, halves, f0, noise, settings)
    smooth, valid = _smoothed(blocks, f0), _valid(blocks)
    i, j = longest_run(smooth, widths, valid)
    steady = np.zeros(blocks.amp_x.size, dtype=bool)
    steady[i:j] = True
    steady_run = (i, j)
    start, stop = float(blocks.edges[i]), float(blocks.edges[j])
    f = float(np.mean(blocks.local_frequency[i:j]))
    f, stderr, t_ref = refine_frequency(t, x, force, f, start, stop)
    # the same run, now in whole periods at the refined frequency, its ends settled
    n_lo, periods, period_halves = _aligned_periods(t, x, force, f, t_ref)
    i = int(np.ceil((start - t_ref) * f - 1e-6)) - n_lo
    j = int(np.floor((stop - t_ref) * f + 1e-6)) - n_lo
    if j - i < 1:
        why = "; ".join(_band_stops(blocks, smooth, widths, valid, *steady_run))
        raise SteadyStateError(f"no steady part: the longest stationary stretch, "
                               f"{periods_text(blocks, *steady_run)}, holds no complete period "
                               f"of the excitation; {why}")
    i, j, stops = settle_edges(periods, period_halves, i, j, noise, (widths[0], widths[1]),
                               settings)
    for stop_, k in zip(stops, (i - 1, j)):
        if stop_ is not None:
            stop_["period"] = k
    first = float(periods.edges[i])
    if j - i >= 2:
        f, stderr, t_ref = refine_frequency(t, x, force, f, first, float(periods.edges[j]))
        first = t_ref + np.round((first - t_ref) * f) / f
    mask = np.zeros(periods.amp_x.size, dtype=bool)
    mask[i:j] = True
    return SteadyWindow(float(first), float(first + (j - i) / f), j - i, f, stderr, f0,
                        blocks, steady, periods, mask, used, stops)


def _log(a: np.ndarray) -> np.ndarray:
    return np.log(np.maximum(a, np.finfo(float).tiny))


def _filter_size(k: int) -> int:
    size = MEDIAN_BLOCKS if k >= SHORT_RECORD else 3
    return size if k >= size else 1


def _series(blocks: Blocks, f0: float) -> list[np.ndarray]:
    return [_log(blocks.amp_x), _log(blocks.amp_f), blocks.local_frequency / f0]


def _smoothed(blocks: Blocks, f0: float) -> list[np.ndarray]:
    size = _filter_size(blocks.amp_x.size)
    return [median_filter(s, size, mode="nearest") if size >= 3 else s
            for s in _series(blocks, f0)]


def _valid(blocks: Blocks) -> np.ndarray:
    size = _filter_size(blocks.amp_x.size)
    level = np.max(median_filter(blocks.amp_x, size, mode="nearest"))
    return blocks.amp_x >= PLATEAU_FRACTION * level


def _bands(blocks: Blocks, halves: Blocks, f0: float, noise: tuple[float, float],
           settings: SteadySettings) -> tuple[list[float], dict[str, float]]:
    """The band widths of displacement amplitude, force amplitude and local frequency (and
    their half-widths by name), from the tolerances and the scatter on the plateau."""
    raw, smooth, valid = _series(blocks, f0), _smoothed(blocks, f0), _valid(blocks)
    tols = [settings.amplitude_tol, settings.amplitude_tol, settings.frequency_tol]
    floors = _sample_scatter(blocks, valid, noise)
    # 1. the excitation's plateau, with what the sample noise alone allows
    first = [max(tol, settings.noise_sigmas * s) for tol, s in zip(tols, floors)]
    i, j = longest_run([smooth[0], smooth[2]], [2 * first[0], 2 * first[2]], valid)
    if j - i < 1:
        raise SteadyStateError("no stretch where amplitude and frequency are stationary")
    plateau = _plateau(raw[0], i, j, valid, settings.max_tol)
    # 2. the period-to-period scatter on it; the force's also from like blocks of the run,
    # whose median does not fall far below the scatter when the plateau is short
    if plateau.size >= MIN_SCATTER_BLOCKS:
        own = [block_noise(s[plateau]) for s in raw]
    else:
        own = [0.0, 0.0, 0.0]
    hf = _log(halves.amp_f)
    own[1] = max(own[1], like_scatter([raw[1][i:j], hf[2 * i:2 * j:2], hf[2 * i + 1:2 * j:2]]))
    widths, used = [], {}
    for name, tol, s, o in zip(SERIES, tols, floors, own):
        scatter = settings.noise_sigmas * max(s, o)
        # an excitation that scatters this much has no measurable steady part; a force
        # that does (friction, chatter) still has one: its band takes the scatter in, and
        # the averaged cycle's spread shows it
        if scatter > settings.max_tol and name != "force amplitude":
            where = periods_text(blocks, int(plateau[0]), int(plateau[-1]) + 1)
            raise SteadyStateError(
                f"no steady part: on the plateau of the excitation, {where}, the {name} "
                f"varies by {percent(scatter / settings.noise_sigmas)} from period to period, "
                f"beyond what a steady part may scatter "
                f"({percent(settings.max_tol / settings.noise_sigmas)}: max_tol / noise_sigmas)")
        used[name] = max(tol, scatter)
        widths.append(2 * used[name])
    return widths, used


def _band_stops(blocks: Blocks, smooth: list[np.ndarray], widths: list[float],
                valid: np.ndarray, i: int, j: int) -> list[str]:
    """Why the stationary run [i, j) of coarse blocks does not take in its neighbours."""
    out = []
    for k, side in ((i - 1, "before"), (j, "after")):
        if not 0 <= k < valid.size:
            out.append(f"the recording {'starts' if side == 'before' else 'ends'} "
                       f"{side} it")
            continue
        if not valid[k]:
            out.append(f"{periods_text(blocks, k, k + 1)} {side} it is below "
                       f"{PLATEAU_FRACTION:.0%} of the working amplitude")
            continue
        lo, hi = min(i, k), max(j, k + 1)
        spans = [(float(np.ptp(s[lo:hi])), w, name) for s, w, name in zip(smooth, widths, SERIES)]
        span, width, name = max(spans, key=lambda r: r[0] / r[1])
        out.append(f"with {periods_text(blocks, k, k + 1)} {side} it the {name} would span "
                   f"{percent(span, width)}, beyond the band of {percent(width)}")
    return out


def _sample_scatter(blocks: Blocks, valid: np.ndarray, noise: tuple[float, float]) -> list[float]:
    """How much the sample noise alone scatters the block series: log amplitudes from the
    fit's covariance; the local frequency, a central difference of phases one block apart
    on either side, by that of the phase over 2 sqrt 2 pi. Blind to ramps by construction."""
    if not valid.any():
        return [0.0, 0.0, 0.0]
    unit = float(np.median(blocks.unit_sigma[valid]))
    sx = noise[0] * unit / float(np.median(blocks.amp_x[valid]))
    sf = noise[1] * unit / max(float(np.median(blocks.amp_f[valid])), np.finfo(float).tiny)
    return [sx, sf, sx / (2 * np.sqrt(2.0) * np.pi)]


def _plateau(log_ax: np.ndarray, i: int, j: int, valid: np.ndarray, max_tol: float) -> np.ndarray:
    """The blocks of the run [i, j), grown while the displacement amplitude stays within
    `max_tol` of the run's median: a ramp's inner end at most, never the ramp."""
    level = float(np.median(log_ax[i:j]))
    near = valid & (np.abs(log_ax - level) <= max_tol)
    while i > 0 and near[i - 1]:
        i -= 1
    while j < log_ax.size and near[j]:
        j += 1
    return np.arange(i, j)


def _aligned_periods(t, x, force, f: float, t_ref: float) -> tuple[int, Blocks, Blocks]:
    """Blocks of the whole recording cut at t_ref + n / f; returns (first n, blocks).

    A period may reach half a sample beyond the first or last sample (a recording cut
    right at a crossing keeps that period)."""
    rate = 1.0 / (t[1] - t[0])
    n_lo = int(np.ceil((t[0] - 0.5 / rate - t_ref) * f - 1e-9))
    n_hi = int(np.floor((t[-1] + 0.5 / rate - t_ref) * f + 1e-9))
    start, stop = t_ref + n_lo / f, t_ref + n_hi / f
    return (n_lo, fit_blocks(t, x, force, f, start, stop),
            fit_blocks(t, x, force, f, start, stop, span=0.5))
