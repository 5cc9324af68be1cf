"""The ends of a steady part, settled in whole periods, and the scatter they are judged by.

The steady-state detection (rigs/signals/steady.py) finds a stationary run of period
blocks; here its ends are settled: an end period, and each half of it, must continue its
inner neighbours' fundamental (log amplitudes of displacement and force, and phase; the
halves displacement and phase only: a friction reversal's placement in a half period
moves the half's force fit far more, and less normally, than the whole period's) within
`edge_sigmas` deviations of the period-to-period scatter. The scatter is the
larger of what the sample noise alone gives (through the block fit's covariance) and
what the run itself shows:

- a run long enough to show it (`LONG_RUN` core periods): the scatter of its inner
  periods measured as an end is tested, against the median of their neighbours on either
  side, the run's drift taken off (`neighbour_scatter`): a slow wander of the stroke
  counts as well as a jitter from period to period;
- a shorter run: the scatter of like blocks (whole periods, first halves, second halves)
  pooled (`like_scatter`), over the periods at the run's displacement level (within the
  detection band, `plateau_periods`), but at least `edge_tol` (2 pi `edge_tol` for the
  phase), which a few periods may by chance not show; for displacement and phase their
  median (a period partly in a ramp does not widen the limit that is to cut it), for the
  force their root mean square. Real friction varies by about a percent from stroke to
  stroke, far beyond the sample noise, and of 3 periods two may agree and one differ by
  that; its halves scatter more than its whole periods. So this errs on the side of
  keeping a period: a short run's ends are cut by the displacement, which a ramp moves
  (it is smooth on a kinematic rig), and by a force change beyond the friction's own
  scatter.

`why_not` says, for a period just outside a settled run, which measure keeps it out, by
how much and against what limit: the refusals name it.
"""
from __future__ import annotations

import numpy as np

from washlab.rigs.signals.fundamental import Blocks
from washlab.rigs.signals.settings import SteadySettings

EDGE_NEIGHBOURS = 5           # inner periods an end period is compared with
# A run shows its own period-to-period scatter (second differences of its inner periods,
# lower quartile) from this many inner periods on; below, like blocks are pooled.
LONG_RUN = 7
MEASURES = ("displacement amplitude", "force amplitude", "phase")
# A group of like blocks this long has drift worth cancelling and enough second differences
# (3) for a median; a shorter one is read from its first differences.
DRIFT_BLOCKS = 5


def block_noise(series: np.ndarray) -> float:
    """Standard deviation of block-to-block scatter, blind to ramps.

    Second differences cancel a linear trend; their lower quartile (0.3186 sigma sqrt 6
    for white noise) ignores the curved ends of ramps while they are a minority."""
    if series.size < 5:
        return 0.0
    d2 = np.abs(np.diff(series, 2))
    return float(np.quantile(d2, 0.25) / (0.3186 * np.sqrt(6.0)))


def like_scatter(groups: list[np.ndarray], robust: bool = True) -> float:
    """Standard deviation of the scatter of a few blocks, from differences within each
    group of like blocks (whole periods, first halves, second halves), pooled: second
    differences (sigma sqrt 6 for white scatter, blind to a steady drift) where a group
    has `DRIFT_BLOCKS` blocks or more, else first differences (sigma sqrt 2: twice as many
    of them in a short group). `robust`: their median (0.6745 of the deviation), which
    one odd block does not move; else their root mean square, which it does."""
    scaled = [np.abs(np.diff(g, 2)) / np.sqrt(6.0) if g.size >= DRIFT_BLOCKS else
              np.abs(np.diff(g)) / np.sqrt(2.0) for g in groups if g.size >= 2]
    pooled = np.concatenate(scaled) if scaled else np.zeros(0)
    if pooled.size == 0:
        return 0.0
    return float(np.median(pooled) / 0.6745 if robust else np.sqrt(np.mean(pooled ** 2)))


def neighbour_scatter(series: np.ndarray, core: np.ndarray, slope: float) -> float:
    """Standard deviation of a block against the median of its EDGE_NEIGHBOURS neighbours
    on one side (fewer near the core's ends), the run's drift (`slope` per block index)
    taken off, over the `core` blocks and both sides: the robust (median) scale of what
    `Matcher.excess` measures, which a transient over less than half the core (a settling
    force) does not widen."""
    k, n = EDGE_NEIGHBOURS, core.size
    values, place = series[core].astype(float), core.astype(float)
    devs = []
    if n > k:                                  # full sides at once
        med = np.median(np.lib.stride_tricks.sliding_window_view(values, k), axis=1)
        where = np.median(np.lib.stride_tricks.sliding_window_view(place, k), axis=1)
        devs += [values[:-k] - med[1:] - slope * (place[:-k] - where[1:]),
                 values[k:] - med[:-1] - slope * (place[k:] - where[:-1])]
    for p in range(n):                         # the shorter sides near the ends
        for side in ([] if p >= k else [slice(0, p)]) + ([] if n - 1 - p >= k else
                                                          [slice(p + 1, n)]):
            if side.stop > side.start:
                devs.append(np.atleast_1d(values[p] - np.median(values[side])
                                          - slope * (place[p] - np.median(place[side]))))
    return float(np.median(np.abs(np.concatenate(devs))) / 0.6745) if devs else 0.0


def theil_sen(u: np.ndarray, y: np.ndarray, most: int = 200) -> float:
    """Median of the pairwise slopes (on at most `most` evenly chosen points)."""
    if u.size < 5:
        return 0.0
    pick = np.unique(np.linspace(0, u.size - 1, min(most, u.size)).round().astype(int))
    u, y = u[pick].astype(float), y[pick]
    a, b = np.triu_indices(u.size, 1)
    return float(np.median((y[b] - y[a]) / (u[b] - u[a])))


def log_series(blocks: Blocks) -> list[np.ndarray]:
    """The series an end is judged by: log amplitudes of displacement and force, phase."""
    tiny = np.finfo(float).tiny
    return [np.log(np.maximum(blocks.amp_x, tiny)), np.log(np.maximum(blocks.amp_f, tiny)),
            blocks.phase]


class Matcher:
    """Tests a block against the median of given blocks, per series.

    The limit of each series is `edge_sigmas` times its block-to-block scatter (at least
    `edge_tol`; see the module's docstring for the scatter), the displacement's at most
    `cap` (the half-width of the detection band). A steady drift of the run (its
    robust Theil-Sen slope, which a ramp's tail at one end does not move) is allowed for
    over the distance to the neighbours."""

    def __init__(self, blocks: Blocks, run: range, noise: tuple[float, float],
                 settings: SteadySettings, scatter: list[float], cap: float,
                 judge_force: bool = True):
        self.series = log_series(blocks)
        amp_x = np.exp(self.series[0])
        amp_f = np.exp(self.series[1])
        idx = np.asarray(run)
        unit = np.median(blocks.unit_sigma[idx])
        from_samples = [noise[0] * unit / np.median(amp_x[idx]),
                        noise[1] * unit / np.median(amp_f[idx]),
                        noise[0] * unit / np.median(amp_x[idx])]
        tol = settings.edge_tol
        floors = [tol, tol, 2 * np.pi * tol]
        # the difference to the median of EDGE_NEIGHBOURS others carries their noise too
        widen = np.sqrt(1 + 1.2533 ** 2 / EDGE_NEIGHBOURS)
        self.slopes = [theil_sen(idx, s[idx]) for s in self.series]
        core = idx[1:-1] if idx.size >= LONG_RUN else idx
        if core.size >= LONG_RUN:
            # the run's end blocks are the ones under test: left out of its scatter, which
            # is read as the test reads an end (against the median of its neighbours), so
            # that a slow wander of the run counts as well as a period-to-period jitter
            own = [neighbour_scatter(s, core, slope) / widen
                   for s, slope in zip(self.series, self.slopes)]
        else:
            own = [max(floor, sc) for floor, sc in zip(floors, scatter)]
        self.limits = [max(floor, settings.edge_sigmas * widen * max(sigma, o))
                       for sigma, floor, o in zip(from_samples, floors, own)]
        # a steady stroke stays within its band: a run of ramp (the top of a ramp up and
        # down) must not pass for steady by its own large scatter
        self.limits[0] = max(floors[0], min(self.limits[0], cap))
        if not judge_force:
            self.limits[1] = np.inf

    def excess(self, k: int, inner: list[int]) -> list[tuple[float, float]]:
        """(deviation, allowed) of block k from the median of `inner`, per series."""
        distance = abs(k - float(np.median(inner)))
        return [(float(abs(s[k] - np.median(s[inner]))), float(lim + abs(slope) * distance))
                for s, lim, slope in zip(self.series, self.limits, self.slopes)]

    def ok(self, k: int, inner: list[int]) -> bool:
        if not 0 <= k < self.series[0].size:
            return False
        if not inner:
            return True
        return all(d <= a for d, a in self.excess(k, inner))


class Edges:
    """The three matchers of a run (whole periods, first and second halves) and the band
    a grown run must stay in."""

    def __init__(self, periods: Blocks, halves: Blocks, i: int, j: int,
                 noise: tuple[float, float], bands: tuple[float, float],
                 settings: SteadySettings):
        run = range(i, j)
        lo, hi = plateau_periods(periods, i, j, bands[0] / 2)
        # the displacement's and phase's robustly (one period partly in a ramp must not
        # widen the limit that is to cut it), the force's as the root mean square (with 3
        # periods, two alike and one a percent off is the friction's scatter, not a cut)
        scatter = [like_scatter([w[lo:hi], h[2 * lo:2 * hi:2], h[2 * lo + 1:2 * hi:2]],
                                robust=k != 1)
                   for k, (w, h) in enumerate(zip(log_series(periods), log_series(halves)))]
        self.whole = Matcher(periods, run, noise, settings, scatter, bands[0] / 2)
        # the force is judged by whole periods only: where in a half period a friction
        # reversal falls (its sub-sample placement, a stick-slip) moves the half's force fit
        # far more, and less normally, than the whole period's
        # a half period's fit scatters sqrt 2 more with the sample noise the band allows for
        cap = bands[0] / 2 * np.sqrt(2.0)
        self.first = Matcher(halves, range(2 * i, 2 * j, 2), noise, settings, scatter, cap, False)
        self.second = Matcher(halves, range(2 * i + 1, 2 * j, 2), noise, settings, scatter, cap,
                              False)
        self.bands = bands
        self.n = periods.amp_x.size

    def ok(self, k: int, inner: range) -> bool:
        return (self.whole.ok(k, list(inner)) and self.first.ok(2 * k, [2 * m for m in inner])
                and self.second.ok(2 * k + 1, [2 * m + 1 for m in inner]))

    def in_band(self, lo: int, hi: int) -> bool:
        return all(np.ptp(s[lo:hi]) <= w for s, w in zip(self.whole.series[:2], self.bands))

    def why_not(self, k: int, inner: range, lo: int, hi: int) -> dict | None:
        """The measure that keeps period k (0-based) out of the run [lo, hi) (compared with
        `inner`): {"measure", "value", "threshold"}, values relative (log amplitudes) or in
        rad (phase); None if k lies outside the recording."""
        if not 0 <= k < self.n:
            return None
        found = []
        parts = ((self.whole, k, list(inner), ""),
                 (self.first, 2 * k, [2 * m for m in inner], " of its first half"),
                 (self.second, 2 * k + 1, [2 * m + 1 for m in inner], " of its second half"))
        for matcher, b, others, part in parts:
            if others:
                for name, (dev, allowed) in zip(MEASURES, matcher.excess(b, others)):
                    if not np.isfinite(allowed):
                        continue
                    found.append({"measure": name + part, "value": dev, "threshold": allowed,
                                  "test": "edge"})
        lo, hi = min(lo, k), max(hi, k + 1)
        for name, s, w in zip(MEASURES[:2], self.whole.series[:2], self.bands):
            found.append({"measure": f"{name} band of the steady part with it",
                          "value": float(np.ptp(s[lo:hi])), "threshold": float(w),
                          "test": "band"})
        return max(found, key=lambda r: r["value"] / max(r["threshold"], 1e-300))


def plateau_periods(periods: Blocks, i: int, j: int, half: float) -> tuple[int, int]:
    """The run [i, j) grown while the displacement amplitude stays within `half` (log) of
    the run's median: the periods at the excitation's level, whose force scatter a short
    run is judged by (the ramps lie outside it)."""
    lx = log_series(periods)[0]
    level = float(np.median(lx[i:j]))
    near = np.abs(lx - level) <= half
    while i > 0 and near[i - 1]:
        i -= 1
    while j < lx.size and near[j]:
        j += 1
    return i, j


def settle_edges(periods: Blocks, halves: Blocks, i: int, j: int, noise: tuple[float, float],
                 bands: tuple[float, float], settings: SteadySettings
                 ) -> tuple[int, int, list[dict | None]]:
    """Shrink, then grow, the run [i, j) of periods so that each end period, and each half
    of it, matches its inner neighbours' fundamental (amplitudes and phase). Comparing with
    neighbours, not with the whole run, lets a steady part wander slowly within its band;
    the halves catch a period that is partly ramp. Growing never takes the log amplitudes
    of displacement and force beyond the detection `bands` (their widths). `noise`: sample
    noise of displacement and force. Returns (i, j, why the run stops before i and at j)."""
    edges = Edges(periods, halves, i, j, noise, bands, settings)
    while j - i > 1 and not edges.ok(i, range(i + 1, min(j, i + 1 + EDGE_NEIGHBOURS))):
        i += 1
    while j - i > 1 and not edges.ok(j - 1, range(max(i, j - 1 - EDGE_NEIGHBOURS), j - 1)):
        j -= 1
    # growing compares with the settled ends, not with periods just added: a gentle ramp
    # must not creep in one small step at a time
    left, right = range(i, min(j, i + EDGE_NEIGHBOURS)), range(max(i, j - EDGE_NEIGHBOURS), j)
    while i > 0 and edges.ok(i - 1, left) and edges.in_band(i - 1, j):
        i -= 1
    while j < edges.n and edges.ok(j, right) and edges.in_band(i, j + 1):
        j += 1
    left, right = range(i, min(j, i + EDGE_NEIGHBOURS)), range(max(i, j - EDGE_NEIGHBOURS), j)
    return i, j, [edges.why_not(i - 1, left, i, j), edges.why_not(j, right, i, j)]
