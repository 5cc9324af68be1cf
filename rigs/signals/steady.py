"""Steady-state detection for periodically excited rigs.

The rigs drive a specimen periodically (foot and strut rigs at a declared excitation
frequency; the bushing static rig with a slow periodic angle sweep) and record a ramp-in,
a steady part, a ramp-out and sometimes a settling stretch. This module finds the steady
part and its exact period, from the fits of the displacement's fundamental in period
blocks (rigs/signals/fundamental.py: the coarse frequency, the block fits, the refined
period):

- The steady part: the longest run of blocks in which the displacement amplitude, the
  force amplitude and the local frequency (slope of the block phases) all stay within a
  band. The band half-width is the named tolerance, widened to `NOISE_SIGMAS` times the
  block-to-block noise when the data are noisier than that.
- Its period refined over the run, the run is cut in whole periods and its ends settled:
  an end period must match its inner neighbours (`_settle_edges`).
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np
from scipy.ndimage import median_filter

from washlab.rigs.errors import SteadyStateError
from washlab.rigs.signals.fundamental import Blocks, coarse_frequency, fit_blocks, refine_frequency

# Steady means: block amplitudes within +-AMPLITUDE_TOL (relative) of each other's band
# and the local frequency within +-FREQUENCY_TOL. A kinematic rig holds both far tighter;
# a ramp or a settling transient leaves the band within a period or two.
AMPLITUDE_TOL = 0.01
FREQUENCY_TOL = 0.005
# With noisy data the band widens to this many standard deviations of the block-to-block
# scatter (estimated from second differences, which a linear ramp does not inflate) ...
NOISE_SIGMAS = 4.0
# ... but a recording that would need a band wider than this has no measurable steady part.
MAX_TOL = 0.10
# The steady part must be at the working level, not the quiet tail after a ramp-out.
PLATEAU_FRACTION = 0.5
# The run's ends are then settled in whole periods: an end period must lie within
# EDGE_SIGMAS noise deviations (at least EDGE_TOL, relative) of its inner neighbours: the
# band allows slow wander inside the steady part, but the last percent of a taper is not
# steady.
EDGE_SIGMAS = 4.0
EDGE_TOL = 0.001
EDGE_NEIGHBOURS = 5           # inner periods an end period is compared with
# Fewer samples per period than this cannot resolve a loop shape.
MIN_SAMPLES_PER_PERIOD = 8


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

    @property
    def t_ref(self) -> float:
        """The displacement's fundamental crosses upward at t_ref + n / frequency."""
        return self.start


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


def _noise(series: np.ndarray) -> float:
    """Standard deviation of block-to-block scatter, blind to ramps.

    Second differences cancel a linear trend; their lower quartile (0.3186 sigma sqrt 6
    for white noise) ignores the curved ends of ramps even when ramps are most blocks.
    """
    if series.size < 5:
        return 0.0
    d2 = np.abs(np.diff(series, 2))
    return float(np.quantile(d2, 0.25) / (0.3186 * np.sqrt(6.0)))


def find_steady(t: np.ndarray, x: np.ndarray, force: np.ndarray,
                declared: float | None, *, amplitude_tol: float = AMPLITUDE_TOL,
                frequency_tol: float = FREQUENCY_TOL) -> SteadyWindow:
    """The steady part of a periodically excited recording and its refined period.

    `t`, `x`, `force`: one uniform time base (s), displacement and force (or angle and
    torque). Raises SteadyStateError if no periodic excitation or steady part is found.
    """
    rate = 1.0 / (t[1] - t[0])
    f0 = coarse_frequency(t, x, declared)
    if rate / f0 < MIN_SAMPLES_PER_PERIOD:
        raise SteadyStateError(f"only {rate / f0:.3g} samples per period at {f0:.4g} Hz "
                               f"(at least {MIN_SAMPLES_PER_PERIOD} needed)")
    blocks = fit_blocks(t, x, force, f0, t[0], t[-1] + 1 / rate)
    k = blocks.amp_x.size
    size = min(5, k if k % 2 else k - 1)
    tiny = np.finfo(float).tiny
    log_ax = np.log(np.maximum(blocks.amp_x, tiny))
    log_af = np.log(np.maximum(blocks.amp_f, tiny))
    rel_f = blocks.local_frequency / f0
    level = np.max(median_filter(blocks.amp_x, size, mode="nearest"))
    valid = blocks.amp_x >= PLATEAU_FRACTION * level
    raw = [log_ax, log_af, rel_f]
    tols = [amplitude_tol, amplitude_tol, frequency_tol]
    names = ["displacement amplitude", "force amplitude", "frequency"]
    series, widths, used = [], [], {}
    for name, s, tol in zip(names, raw, tols):
        noise = NOISE_SIGMAS * _noise(s[valid]) if valid.sum() >= 5 else 0.0
        if noise > MAX_TOL:
            raise SteadyStateError(f"no steady part: the {name} varies by "
                                   f"{noise / NOISE_SIGMAS:.1%} from period to period, beyond "
                                   f"what a steady part may scatter ({MAX_TOL / NOISE_SIGMAS:.1%})")
        half = max(tol, noise)
        used[name] = half
        series.append(median_filter(s, size, mode="nearest") if size >= 3 else s)
        widths.append(2 * half)
    i, j = longest_run(series, widths, valid)
    steady = np.zeros(k, dtype=bool)
    steady[i:j] = True
    if j - i < 1:
        raise SteadyStateError("no stretch where amplitude and frequency are stationary")
    start, stop = float(blocks.edges[i]), float(blocks.edges[j])
    f = float(np.mean(blocks.local_frequency[i:j]))
    f, stderr, t_ref = refine_frequency(t, x, force, f, start, stop)
    # the same run, now in whole periods at the refined frequency, its ends settled
    n_lo, periods, halves = _aligned_periods(t, x, force, f, t_ref)
    i = int(np.ceil((start - t_ref) * f - 1e-6)) - n_lo
    j = int(np.floor((stop - t_ref) * f + 1e-6)) - n_lo
    if j - i < 1:
        raise SteadyStateError(f"the stationary stretch ({start:.4g} to {stop:.4g} s) holds no "
                               f"complete period")
    i, j = _settle_edges(periods, halves, i, j, (sample_noise(x), sample_noise(force)),
                         (widths[0], widths[1]))
    first = float(periods.edges[i])
    if j - i >= 2:
        f, stderr, t_ref = refine_frequency(t, x, force, f, first, float(periods.edges[j]))
        first = t_ref + np.round((first - t_ref) * f) / f
    mask = np.zeros(periods.amp_x.size, dtype=bool)
    mask[i:j] = True
    return SteadyWindow(float(first), float(first + (j - i) / f), j - i, f, stderr, f0,
                        blocks, steady, periods, mask, used)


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


def sample_noise(y: np.ndarray) -> float:
    """Standard deviation of the sample noise of `y`, from third differences.

    A third difference cancels offset, drift and the slow part of the waveform; its lower
    quartile (0.3186 sigma sqrt 20 for white noise) comes from where the waveform's own
    third difference is small (quiet holds, and around every extremum of the excitation).
    """
    d3 = np.abs(np.diff(y, 3))
    return float(np.quantile(d3, 0.25) / (0.3186 * np.sqrt(20.0))) if d3.size >= 8 else 0.0


def _settle_edges(periods: Blocks, halves: Blocks, i: int, j: int,
                  noise: tuple[float, float], bands: tuple[float, float]) -> tuple[int, int]:
    """Shrink, then grow, the run [i, j) of periods so that each end period, and each half
    of it, matches its inner neighbours' fundamental (amplitudes and phase) within
    EDGE_SIGMAS of the period-to-period noise. Comparing with neighbours, not with the
    whole run, lets a steady part wander slowly within its band; the halves catch a
    period that is partly ramp. Growing never takes the log amplitudes of displacement
    and force beyond the detection `bands` (their widths). `noise`: sample noise of
    displacement and force."""
    # a run too short to show its own scatter takes it from all periods at its level
    level = np.median(periods.amp_x[i:j])
    at_level = np.flatnonzero(periods.amp_x >= PLATEAU_FRACTION * level)
    whole = _Matcher(periods, range(i, j), noise, at_level)
    first = _Matcher(halves, range(2 * i, 2 * j, 2), noise, 2 * at_level)
    second = _Matcher(halves, range(2 * i + 1, 2 * j, 2), noise, 2 * at_level + 1)

    def ok(k: int, inner: range) -> bool:
        return (whole.ok(k, list(inner)) and first.ok(2 * k, [2 * m for m in inner])
                and second.ok(2 * k + 1, [2 * m + 1 for m in inner]))

    while j - i > 1 and not ok(i, range(i + 1, min(j, i + 1 + EDGE_NEIGHBOURS))):
        i += 1
    while j - i > 1 and not ok(j - 1, range(max(i, j - 1 - EDGE_NEIGHBOURS), j - 1)):
        j -= 1
    def in_band(lo: int, hi: int) -> bool:
        return all(np.ptp(s[lo:hi]) <= w for s, w in zip(whole.series[:2], bands))

    # growing compares with the settled ends, not with periods just added: a gentle ramp
    # must not creep in one small step at a time
    left, right = range(i, min(j, i + EDGE_NEIGHBOURS)), range(max(i, j - EDGE_NEIGHBOURS), j)
    while i > 0 and ok(i - 1, left) and in_band(i - 1, j):
        i -= 1
    while j < periods.amp_x.size and ok(j, right) and in_band(i, j + 1):
        j += 1
    return i, j


class _Matcher:
    """Tests a block against the median of given blocks, per series (log amplitudes of
    displacement and force, phase).

    The limit of each series is EDGE_SIGMAS times its block-to-block noise (at least
    EDGE_TOL): the larger of what the sample noise alone gives (from the fit's covariance)
    and the scatter over the `run` blocks, which also holds the rig's own period-to-period
    jitter. A steady drift of the run (its robust Theil-Sen slope, which a ramp's tail at
    one end does not move) is allowed for over the distance to the neighbours."""

    def __init__(self, blocks: Blocks, run: range, noise: tuple[float, float],
                 at_level: np.ndarray | None = None):
        tiny = np.finfo(float).tiny
        amp_x, amp_f = np.maximum(blocks.amp_x, tiny), np.maximum(blocks.amp_f, tiny)
        self.series = [np.log(amp_x), np.log(amp_f), blocks.phase]
        idx = np.asarray(run)
        unit = np.median(blocks.unit_sigma[idx])
        from_samples = [noise[0] * unit / np.median(amp_x[idx]),
                        noise[1] * unit / np.median(amp_f[idx]),
                        noise[0] * unit / np.median(amp_x[idx])]
        floors = [EDGE_TOL, EDGE_TOL, 2 * np.pi * EDGE_TOL]
        # the difference to the median of EDGE_NEIGHBOURS others carries their noise too
        widen = np.sqrt(1 + 1.2533 ** 2 / EDGE_NEIGHBOURS)
        # the run's end blocks are the ones under test: leave them out of its scatter
        core = idx[1:-1] if idx.size >= 7 else idx
        cores = [core, core, core]
        # A short run cannot show its own scatter, and the sub-sample placement of a
        # sharp force feature (a friction reversal) moves a half period's force fit by
        # a percent, far beyond the sample noise: the force amplitude's scatter is then
        # read over all blocks at the run's displacement level too. (Not the displacement's
        # and phase's, which are smooth on a kinematic rig and catch the ramps.)
        if core.size < 7 and at_level is not None:
            cores[1] = np.union1d(idx, at_level[at_level < self.series[0].size])
        self.limits = [max(floor, EDGE_SIGMAS * widen * max(sigma, _noise(s[c])))
                       for s, sigma, floor, c in zip(self.series, from_samples, floors, cores)]
        self.slopes = [_theil_sen(idx, s[idx]) for s in self.series]

    def ok(self, k: int, inner: list[int]) -> bool:
        if not 0 <= k < self.series[0].size:
            return False
        if not inner:
            return True
        distance = abs(k - float(np.median(inner)))
        return all(abs(s[k] - np.median(s[inner])) <= lim + abs(slope) * distance
                   for s, lim, slope in zip(self.series, self.limits, self.slopes))


def _theil_sen(u: np.ndarray, y: np.ndarray, most: int = 200) -> float:
    """Median of the pairwise slopes (on at most `most` evenly chosen points)."""
    if u.size < 5:
        return 0.0
    pick = np.unique(np.linspace(0, u.size - 1, min(most, u.size)).round().astype(int))
    u, y = u[pick].astype(float), y[pick]
    a, b = np.triu_indices(u.size, 1)
    return float(np.median((y[b] - y[a]) / (u[b] - u[a])))
