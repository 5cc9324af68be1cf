"""Glitches of a sampled rig signal: single-sample spikes and held stretches (dropouts).

A spike is one or two samples that leave the signal and come back: they differ from the
samples on both sides, in the same direction, by more than `SPIKE_SIGMAS` sample-noise
deviations and by `SPIKE_CONTRAST` times the signal's own steps next to them. A smooth
extremum (its samples differ from the neighbours by a third of the next steps) and a
sharp step such as a friction reversal (it does not come back) are not spikes.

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
not break the steady part, and leaves every period touching a held stretch out.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# Gaussian sample noise passes 8 deviations about once in 10^15 samples.
SPIKE_SIGMAS = 8.0
# A spike stands out from the signal's own steps beside it by this factor (a sampled
# smooth extremum reaches 1/3).
SPIKE_CONTRAST = 3.0
SPIKE_WIDTHS = (1, 2)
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

    def summary(self) -> dict:
        return {"spikes": int(self.spikes.size), "held_stretches": len(self.held),
                "held_samples": self.n_held}


def find_glitches(y: np.ndarray, noise: float) -> Glitches:
    """Spikes and held stretches of `y`; `noise` is its sample noise (standard deviation)."""
    y = np.asarray(y, dtype=float)
    held = _held(y, noise)
    spikes = _spikes(y, noise)
    if held and spikes.size:
        spikes = spikes[~Glitches(spikes, held).held_mask(y.size)[spikes]]
    return Glitches(spikes, held)


def _spikes(y: np.ndarray, noise: float) -> np.ndarray:
    n = y.size
    found = []
    for w in SPIKE_WIDTHS:
        if n < w + 4:
            continue
        i = np.arange(2, n - w - 1)
        block = np.stack([y[i + k] for k in range(w)])
        lo, hi = block.min(axis=0), block.max(axis=0)
        left, right = y[i - 1], y[i + w]
        up = lo - np.maximum(left, right)
        down = np.minimum(left, right) - hi
        height = np.maximum(up, down)
        outer = np.maximum(np.abs(y[i - 1] - y[i - 2]), np.abs(y[i + w + 1] - y[i + w]))
        inner = np.abs(np.diff(block, axis=0)).max(axis=0) if w > 1 else 0.0
        hit = (height > SPIKE_SIGMAS * noise) & (height > SPIKE_CONTRAST * outer) & \
              (height > SPIKE_CONTRAST * inner)
        for k in range(w):
            found.append(i[hit] + k)
    return np.unique(np.concatenate(found)) if found else np.zeros(0, dtype=int)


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
