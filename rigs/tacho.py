"""Tachometer processing: pulse times from a pulse train, drum speed from pulse times.

The machine rig's inductive sensor sees the teeth (or holes) of the drive pulley, up to
24 pulses per revolution (Table 1); the count is an experiment condition
(`tacho_pulses_per_rev`). The teeth need not be evenly spaced, so speed is taken over one
full revolution (pulse i to pulse i + pulses_per_rev), which cancels the spacing error.

>>> rate = 10_000.0
>>> t = np.arange(20_000) / rate
>>> train = np.where(np.sin(2 * np.pi * 40.0 * t) > 0.9, 10.0, 0.0)   # 40 pulses/s
>>> times = pulse_times(train, rate)
>>> _, omega = speed_from_pulses(times, pulses_per_rev=4)             # 10 rev/s
>>> round(float(np.median(omega)) / (2 * np.pi), 6)
10.0
"""
from __future__ import annotations

import numpy as np

# The hysteresis band, as fractions of the pulse train's robust range: a rising edge
# counts when the signal goes from below LOW_FRACTION to above HIGH_FRACTION.
LOW_FRACTION = 0.3
HIGH_FRACTION = 0.7
# A train whose robust range is below this many noise standard deviations carries no
# pulses (a drum at rest): without the check the thresholds would sit inside the noise.
MIN_SPAN_IN_NOISE = 10.0
# Levels and noise are estimated from an evenly strided subset of this many samples: a
# pulse train holds millions of samples, and percentiles of all of them cost more than the
# rest of the detection without changing the levels.
ESTIMATE_SAMPLES = 200_000


def thresholds(values: np.ndarray) -> tuple[float, float] | None:
    """(low, high) switching levels for a pulse train, or None if it carries no pulses."""
    values = np.asarray(values, dtype=np.float64)
    if values.size < 3:
        return None
    # the levels and the noise from at most ESTIMATE_SAMPLES samples spread over the train
    stride = max(1, values.size // ESTIMATE_SAMPLES)
    lo, hi = np.percentile(values[::stride], [0.5, 99.5])
    span = hi - lo
    # the same differences as (values[1:] - values[:-1])[::stride], without the full diff
    steps = values[1::stride] - values[:-1:stride]
    noise = 1.4826 * _median(np.abs(steps - _median(steps))) / np.sqrt(2.0)
    if span <= 0 or span < MIN_SPAN_IN_NOISE * noise:
        return None
    return lo + LOW_FRACTION * span, lo + HIGH_FRACTION * span


def _median(x: np.ndarray) -> float:
    """np.median of finite samples (the same value), from one single-pivot partition:
    np.median partitions around both middle elements and checks for NaN, which here took
    several times as long."""
    if not np.isfinite(x).all():
        return float(np.median(x))
    k = x.size // 2
    part = np.partition(x, k)
    return float(part[k]) if x.size % 2 else float((part[:k].max() + part[k]) / 2)


def pulse_times(values: np.ndarray, rate: float, *, t0: float = 0.0,
                low: float | None = None, high: float | None = None) -> np.ndarray:
    """Times (s) of the rising edges of a pulse train, with hysteresis.

    values: the pulse train (any unit); rate: samples per second; t0: time of the first
    sample. An edge is a crossing from below `low` to above `high` (defaults from the
    train's own range, see `thresholds`); its time is interpolated linearly where the
    signal passes the middle of the band, so the resolution is finer than one sample.
    """
    values = np.asarray(values, dtype=np.float64)
    if low is None or high is None:
        found = thresholds(values)
        if found is None:
            return np.empty(0)
        low, high = found if low is None and high is None else (
            low if low is not None else found[0], high if high is not None else found[1])
    # An edge is an "above" sample (>= high) whose last sample outside the band before it
    # was "below" (<= low): samples inside the band keep the state. Only the ends of runs
    # matter, so the search runs on the (few) run ends rather than on every sample.
    above = values >= high
    below = (values <= low) & ~above          # "above" wins should the levels overlap
    # candidates: the first sample of each run of "above" samples
    starts = np.flatnonzero(above[1:] & ~above[:-1]) + 1
    # the last "below" and the last "above" sample before each candidate are ends of runs
    # (-1 in front: none)
    below_ends = np.concatenate(([-1], np.flatnonzero(below[:-1] & ~below[1:])))
    above_ends = np.concatenate(([-1], np.flatnonzero(above[:-1] & ~above[1:])))
    last_below = below_ends[np.searchsorted(below_ends, starts) - 1]
    last_above = above_ends[np.searchsorted(above_ends, starts) - 1]
    lows = last_below[last_below > last_above]      # also excludes "no below" (-1)
    middle = 0.5 * (low + high)
    # the first sample at or above `middle` after each edge's last low sample
    up = np.flatnonzero((values[1:] >= middle) & (values[:-1] < middle)) + 1
    j = up[np.searchsorted(up, lows, side="right")]
    a, b = values[j - 1], values[j]
    return t0 + (j - 1 + (middle - a) / (b - a)) / rate


def speed_from_pulses(times: np.ndarray, *, pulses_per_rev: int) -> tuple[np.ndarray, np.ndarray]:
    """Drum speed over each full revolution: (time s, angular speed rad/s).

    times: pulse times (s), increasing. The speed between pulse i and pulse
    i + pulses_per_rev is 2 pi / (t[i+ppr] - t[i]), placed at the middle of that interval.
    """
    ppr = int(pulses_per_rev)
    if ppr < 1 or ppr != pulses_per_rev:
        raise ValueError(f"pulses per revolution must be a positive integer, not {pulses_per_rev}")
    times = np.asarray(times, dtype=np.float64)
    if times.size <= ppr:
        return np.empty(0), np.empty(0)
    period = times[ppr:] - times[:-ppr]
    return 0.5 * (times[ppr:] + times[:-ppr]), 2.0 * np.pi / period


def revolution_speed(values: np.ndarray, rate: float, *, pulses_per_rev: int,
                     t0: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Speed once per revolution from a pulse train: (time s, rad/s).

    Every pulses_per_rev-th full-revolution estimate is kept, so successive values do not
    share pulses (one speed value per drum revolution).
    """
    t, omega = speed_from_pulses(pulse_times(values, rate, t0=t0), pulses_per_rev=pulses_per_rev)
    step = int(pulses_per_rev)
    return t[::step], omega[::step]
