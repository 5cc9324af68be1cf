"""Glitches of a sampled rig signal: single-sample spikes and held stretches (dropouts).

A spike is one or two samples that leave the signal and come back, in quiet
surroundings: they stand off the line between their two neighbours, on the same side, by
more than `SPIKE_SIGMAS` sample-noise deviations and by `SPIKE_CONTRAST` times (a) how far
any of the `SPIKE_CONTEXT` steps on either side leaves the signal's own local step (the
median of those steps) and (b) how far the neighbours' difference leaves it (the signal
comes back where it was going). So a spike is an outlier against both neighbours. Not
spikes: a smooth extremum or slope (the neighbours' line and the local step follow it); a
sharp step such as a friction reversal or a stick-slip drop (a step that stays: the
neighbours differ by it); friction chatter, a run of jumps up and down (the steps around
any one jump are as large as it). A spike at a friction reversal, or within a chatter, is
not found; the robust average at each phase point (rigs/signals/averaging.py) still
leaves it out.

A held stretch is `HOLD_MIN` or more identical samples (a data acquisition that repeated
its last value) while the signal went on moving: it jumps back at the end of the stretch,
by more than `SPIKE_SIGMAS` deviations of a difference of sample noise and `HOLD_FACTOR`
times the signal's quantum (its smallest step), and by `SPIKE_CONTRAST` times its own
steps after the stretch. A
quantised signal resting at an extreme, or a rig at rest before its excitation, repeats
values because it does not move (it was at rest before, or creeps out of them): it is
left alone.

The period averaging (`washlab.rigs.signals.averaging`) repairs spikes by interpolating their
neighbours, fills held stretches from the period before (or after) them so that they do
not break the steady part, and leaves every period touching a held stretch out; it
refuses a record where the repair would change more than a small share of a signal's
samples (rigs/signals/settings.py, MAX_REPAIR_SHARE).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from washlab.rigs.signals.fundamental import coarse_frequency
from washlab.rigs.signals.steady import sample_noise

# Gaussian sample noise passes 8 deviations about once in 10^15 samples.
SPIKE_SIGMAS = 8.0
# A spike stands out from the jumps around it by this factor: within chatter a jump is
# as large as its neighbours'; on a quiet signal the 12 context steps leave their median
# by about 3.7 noise deviations at most, so a spike needs some 11 deviations there.
SPIKE_CONTRAST = 3.0
SPIKE_WIDTHS = (1, 2)
# Steps on each side that tell quiet surroundings from chatter: a chatter's jumps come a
# few samples apart; the local step is their median, which a slope does not move (at few
# samples a period the steps change fast, the surroundings read as rough, and fewer
# spikes are found: the safe side).
SPIKE_CONTEXT = 6
_CHUNK = 1 << 17              # windows evaluated at once (memory: chunk x 2 SPIKE_CONTEXT)
HOLD_MIN = 4
HOLD_FACTOR = 4.0
HOLD_CONTEXT = 8              # steps after a stretch that tell how fast the signal moves


@dataclass
class Glitches:
    """Glitch samples of one signal."""

    spikes: np.ndarray            # indices of spike samples
    held: list[tuple[int, int]]   # [start, stop) of held stretches (the repeated samples)

    def spike_mask(self, n: int) -> np.ndarray:
        mask = np.zeros(n, dtype=bool)
        mask[self.spikes] = True
        return mask

    def held_mask(self, n: int) -> np.ndarray:
        mask = np.zeros(n, dtype=bool)
        for a, b in self.held:
            mask[a:b] = True
        return mask

    @property
    def n_held(self) -> int:
        return int(sum(b - a for a, b in self.held))

    @property
    def n_changed(self) -> int:
        """Samples the repair changes: the spikes, and the held samples it fills."""
        return int(self.spikes.size) + self.n_held

    def summary(self) -> dict:
        return {"spikes": int(self.spikes.size), "held_stretches": len(self.held),
                "held_samples": self.n_held, "samples_changed": self.n_changed}


def find_glitches(y: np.ndarray, noise: float) -> Glitches:
    """Spikes and held stretches of `y`; `noise` is its sample noise (standard deviation)."""
    y = np.asarray(y, dtype=float)
    held = _held(y, noise)
    spikes = _spikes(y, noise)
    if held and spikes.size:
        spikes = spikes[~Glitches(spikes, held).held_mask(y.size)[spikes]]
    return Glitches(spikes, held)


def _spikes(y: np.ndarray, noise: float) -> np.ndarray:
    found = []
    d = np.diff(y)
    for w in SPIKE_WIDTHS:
        rows = d.size - (2 * SPIKE_CONTEXT + w + 1) + 1
        if rows < 1:
            continue
        hit = np.concatenate([_spike_hits(y, d, noise, w, lo, min(_CHUNK, rows - lo))
                              for lo in range(0, rows, _CHUNK)])
        first = np.flatnonzero(hit) + SPIKE_CONTEXT + 1
        found += [first + k for k in range(w)]
    return np.unique(np.concatenate(found)) if found else np.zeros(0, dtype=int)


def _spike_hits(y: np.ndarray, d: np.ndarray, noise: float, w: int, lo: int, n: int
                ) -> np.ndarray:
    """Whether samples i .. i + w - 1 are a spike, for i = SPIKE_CONTEXT + 1 + lo + (0 .. n-1)
    (see the module's docstring). `d`: the steps of `y`."""
    c = SPIKE_CONTEXT
    around = np.lib.stride_tricks.sliding_window_view(y[lo + c:lo + c + n + w + 1], w + 2)
    left, right = around[:, 0], around[:, -1]
    line = left[:, None] + (right - left)[:, None] * (np.arange(1, w + 1) / (w + 1))[None, :]
    resid = around[:, 1:-1] - line
    height = np.abs(resid).min(axis=1)
    hit = (np.all(resid > 0, axis=1) | np.all(resid < 0, axis=1)) & (height > SPIKE_SIGMAS * noise)
    if w > 1:
        hit &= height > SPIKE_CONTRAST * np.ptp(resid, axis=1)
    rows = np.flatnonzero(hit)               # the few that could be spikes: their surroundings
    offsets = np.r_[0:c, c + w + 1:2 * c + w + 1]
    context = d[lo + rows[:, None] + offsets[None, :]]
    slope = np.median(context, axis=1)                     # the signal's own local step
    rough = np.abs(context - slope[:, None]).max(axis=1)   # its largest jump off that step
    bridge = np.abs(right[rows] - left[rows] - (w + 1) * slope)   # it comes back where it went
    hit[rows] = height[rows] > SPIKE_CONTRAST * np.maximum(rough, bridge)
    return hit


def _held(y: np.ndarray, noise: float) -> list[tuple[int, int]]:
    steps = np.abs(np.diff(y))
    same = steps == 0
    if not same.any():
        return []
    moving = steps[steps > 0]
    quantum = float(moving.min()) if moving.size else 0.0
    # a jump back that noise alone gives once in 10^15 differences, and several quanta
    floor = max(SPIKE_SIGMAS * np.sqrt(2.0) * noise, HOLD_FACTOR * quantum)
    edges = np.diff(np.concatenate([[0], same.astype(np.int8), [0]]))
    starts, stops = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    out = []
    for a, b in zip(starts, stops):          # steps a..b-1 are zero: samples a..b repeat
        length = b - a + 1
        if length < HOLD_MIN:
            continue
        if b >= steps.size:
            continue                                     # held to the end: nothing to tell
        before = steps[max(0, a - HOLD_CONTEXT):a]
        if before.size == 0 or not np.median(before) > 0:
            continue                                     # at rest before: not a dropout
        jump = steps[b]                                  # the step out of the stretch
        after = steps[b + 1:b + 1 + HOLD_CONTEXT]
        # the signal went on moving while the value was held: it jumps back, by more than
        # its own steps after the stretch (a resting or quantised signal creeps out of it)
        if jump > floor and (after.size == 0 or jump > SPIKE_CONTRAST * float(np.median(after))):
            out.append((int(a + 1), int(b + 1)))         # the first sample is genuine
    return out


def repair(t: np.ndarray, y: np.ndarray, glitches: Glitches, period: float | None) -> np.ndarray:
    """`y` with spikes interpolated linearly from their neighbours and held stretches
    filled from one period before them (after them near the start), interpolated
    linearly in time; a stretch with neither is interpolated linearly too."""
    y = np.array(y, dtype=float)
    n = y.size
    bad = glitches.spike_mask(n) | glitches.held_mask(n)
    if not bad.any():
        return y
    good = ~bad
    y[bad] = np.interp(t[bad], t[good], y[good])
    if period is None or not glitches.held:
        return y
    for a, b in glitches.held:
        for shift in (-period, period):
            src = t[a:b] + shift
            if src[0] < t[0] or src[-1] > t[-1]:
                continue
            lo, hi = np.searchsorted(t, src[0]) - 1, np.searchsorted(t, src[-1]) + 1
            if bad[max(lo, 0):min(hi + 1, n)].any():
                continue
            y[a:b] = np.interp(src, t, y)
            break
    return y


def repair_pair(t: np.ndarray, x: np.ndarray, force: np.ndarray, declared: float | None
                ) -> tuple[np.ndarray, np.ndarray, tuple[Glitches, Glitches]]:
    """Displacement and force with spikes and held stretches repaired, and the glitches
    found in each. Held stretches are filled from one period before (after) them, the
    period from the displacement's spectral line near `declared` (once its spikes and held
    samples are interpolated)."""
    found = (find_glitches(x, sample_noise(x)), find_glitches(force, sample_noise(force)))
    if not any(g.spikes.size or g.held for g in found):
        return x, force, found
    period = None
    if any(g.held for g in found):
        plain = [repair(t, y, g, None) for y, g in zip((x, force), found)]
        period = 1.0 / coarse_frequency(t, plain[0], declared)
    return repair(t, x, found[0], period), repair(t, force, found[1], period), found
