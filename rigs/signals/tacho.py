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

# Repair of the pulse list (`repair_pulses`). A spurious edge (a contact bounce, a pickup
# spike) splits one pulse interval in two; a missed tooth merges two. Both are told from
# the intervals around them where those agree (the drum turns steadily there): the two
# neighbouring intervals lie within NEIGHBOUR_RATIO of each other, and against their
# geometric mean (the local pitch) two intervals that sum to EXTRA_SUM (about 1 pitch
# instead of 2) share a spurious edge, one interval of about n pitches (n up to MAX_MISSING
# + 1, within MISSING_TOLERANCE of n) has n - 1 pulses missing. Uneven teeth (a few per
# cent of a pitch) and the steepest run-up (the interval ratio 0.41 of the second pulse
# after standstill) lie far from these bands; where the neighbours disagree nothing is
# changed.
NEIGHBOUR_RATIO = 1.4
# A pulse one sample wide (at or above the high level) is at the edge of being lost: one
# a little narrower falls between two samples. Where more than MAX_NARROW_SHARE of the
# pulses (of at least MIN_PULSES_JUDGED) are that narrow and more than MAX_MISSED_SHARE of
# them (and at least MIN_MISSED) had to be filled in as missed, the train is undersampled:
# missed pulses come in runs that cannot be filled in (a 60-tooth wheel at 2048 Hz with
# 20 % duty: 3.4 samples per pulse period at 600 rpm; its speed had come out up to 229 rpm
# wrong). A train of pulses 1.25 samples wide loses none and is kept; so is a narrow
# once-per-revolution mark that misses a pulse or two.
MAX_NARROW_SHARE = 0.02
MAX_MISSED_SHARE = 0.01
MIN_MISSED = 5          # a dirty mark that misses one or two pulses is repaired, not refused
MIN_PULSES_JUDGED = 50
EXTRA_SUM = (0.7, 1.4)
MISSING_TOLERANCE = 0.2
MAX_MISSING = 2


class TachoSampling(ValueError):
    """A pulse train sampled too coarsely for its pulses to be counted."""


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


# A passive (variable-reluctance) pickup's pulses grow with the drum speed: thresholds at
# fractions of the whole train's range then lie above every pulse at low speed, which
# goes missing. Where the pulse height varies by more than LEVELS_VARY (95th against 5th
# percentile of the local span, over the stretches that carry pulses) the levels are
# taken locally: from the range over LEVELS_WINDOW seconds around each sample (in blocks
# of a quarter of it). A switching sensor's steady levels keep the global thresholds.
LEVELS_WINDOW = 0.2        # s: holds a pulse period down to 12 pulses/s (30 rpm at 24/rev);
                           # a longer period still has its own pulse within the window
LEVELS_VARY = 2.0


def local_thresholds(values: np.ndarray, rate: float
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """(low, high, middle) switching levels per sample for a train whose pulse height
    varies (low, high = -inf, +inf where the local range is within the noise: no edge
    there), or None if its levels are steady (use `thresholds`)."""
    # scipy.ndimage takes 0.4 s to import; every archive writer imports this module
    from scipy.ndimage import maximum_filter1d, minimum_filter1d

    values = np.asarray(values, dtype=np.float64)
    block = max(2, int(round(LEVELS_WINDOW * rate / 4)))
    n_blocks = values.size // block
    if n_blocks < 8:
        return None
    body = values[:n_blocks * block].reshape(n_blocks, block)
    # the noise from the quietest blocks (at rest or slowest): RMS of sample differences
    rms_step = np.sqrt(np.mean(np.diff(body, axis=1) ** 2, axis=1))
    noise = float(np.percentile(rms_step, 5)) / np.sqrt(2.0)
    hi = maximum_filter1d(body.max(axis=1), 5, mode="nearest")
    lo = minimum_filter1d(body.min(axis=1), 5, mode="nearest")
    span = hi - lo
    active = (span > 0) & (span >= MIN_SPAN_IN_NOISE * noise)
    if np.count_nonzero(active) < 4:
        return None
    p5, p95 = np.percentile(span[active], [5, 95])
    if p95 < LEVELS_VARY * p5:
        return None
    tail = values.size - n_blocks * block      # samples after the last whole block: its levels

    def per_sample(level):
        return np.concatenate((np.repeat(level, block), np.full(tail, level[-1])))

    return (per_sample(np.where(active, lo + LOW_FRACTION * span, -np.inf)),
            per_sample(np.where(active, lo + HIGH_FRACTION * span, np.inf)),
            per_sample(lo + 0.5 * (LOW_FRACTION + HIGH_FRACTION) * span))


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
                low: float | None = None, high: float | None = None,
                widths: list | None = None) -> np.ndarray:
    """Times (s) of the rising edges of a pulse train, with hysteresis.

    values: the pulse train (any unit); rate: samples per second; t0: time of the first
    sample. An edge is a crossing from below `low` to above `high` (defaults from the
    train's own range, see `thresholds`); its time is interpolated linearly where the
    signal passes the middle of the band, so the resolution is finer than one sample.
    widths: a list to extend with each edge's pulse width in samples (the samples at or
    above `high` from the edge on), or None.
    """
    values = np.asarray(values, dtype=np.float64)
    local = local_thresholds(values, rate) if low is None and high is None else None
    if local is not None:
        low, high, middle = local
    elif low is None or high is None:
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
    counted = last_below > last_above               # also excludes "no below" (-1)
    lows = last_below[counted]
    if widths is not None:      # samples at or above `high` from each counted edge on
        run_ends = np.concatenate((np.flatnonzero(above[:-1] & ~above[1:]), [values.size - 1]))
        first = starts[counted]
        widths.extend((run_ends[np.searchsorted(run_ends, first)] - first + 1).tolist())
    if local is not None:
        # the first sample at or above the local middle after each edge's last low sample
        d = values - middle
        up = np.flatnonzero((d[1:] >= 0.0) & (d[:-1] < 0.0)) + 1
        j = up[np.searchsorted(up, lows, side="right")]
        return t0 + (j - 1 - d[j - 1] / (d[j] - d[j - 1])) / rate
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


def repair_pulses(times: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pulse times with spurious edges removed and missed pulses filled in:
    (times, removed, inserted), see the module constants for the criteria. A missed pulse
    is put where the neighbouring intervals' trend puts it (`_fill`)."""
    times = np.asarray(times, dtype=np.float64)
    removed: list[np.ndarray] = []
    # spurious edges: edge j splits intervals d[j-1], d[j] whose sum is one local pitch
    for _ in range(8):           # a pass removes every isolated one; neighbours need another
        d = np.diff(times)
        if d.size < 4:
            break
        left, a, b, right = d[:-3], d[1:-2], d[2:-1], d[3:]
        pitch = np.sqrt(left * right)
        steady = np.maximum(left, right) < NEIGHBOUR_RATIO * np.minimum(left, right)
        split = steady & ((a + b) > EXTRA_SUM[0] * pitch) & ((a + b) < EXTRA_SUM[1] * pitch)
        flagged = np.flatnonzero(split)
        if flagged.size == 0:
            break
        # a bounce flags both of its edges (either removal leaves about one pitch): of
        # neighbouring flagged edges the one whose removal leaves the interval nearest
        # the local pitch goes, the other stays
        misfit = np.abs(np.log((a + b)[flagged] / pitch[flagged]))
        taken: set[int] = set()
        for k in flagged[np.argsort(misfit, kind="stable")]:
            if k - 1 not in taken and k + 1 not in taken:
                taken.add(int(k))
        edge = np.array(sorted(taken), dtype=np.int64) + 2   # the edge between a and b
        removed.append(times[edge])
        times = np.delete(times, edge)
    d = np.diff(times)
    inserted = np.empty(0)
    if d.size >= 3:
        left, mid, right = d[:-2], d[1:-1], d[2:]
        pitch = np.sqrt(left * right)
        steady = np.maximum(left, right) < NEIGHBOUR_RATIO * np.minimum(left, right)
        ratio = mid / pitch
        n = np.rint(ratio)
        gap = np.flatnonzero(steady & (n >= 2) & (n <= MAX_MISSING + 1)
                             & (np.abs(ratio / np.maximum(n, 1.0) - 1.0) < MISSING_TOLERANCE)) + 1
        if gap.size:
            inserted = np.concatenate([_fill(times[i], d[i], int(n[i - 1]), d[i - 1], d[i + 1])
                                       for i in gap])
            times = np.sort(np.concatenate((times, inserted)))
    return times, (np.concatenate(removed) if removed else np.empty(0)), inserted


def _fill(start: float, gap: float, n: int, left: float, right: float) -> np.ndarray:
    """The n - 1 pulses missing from an interval of n pitches: the sub-intervals grow
    geometrically from the left neighbour's length to the right one's (a drum speeding up
    or slowing down), scaled to fill the interval."""
    k = np.arange(n)
    parts = left ** ((n - k) / (n + 1)) * right ** ((k + 1) / (n + 1))
    return start + gap * np.cumsum(parts)[:-1] / parts.sum()


def revolution_speed(values: np.ndarray, rate: float, *, pulses_per_rev: int,
                     t0: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Speed once per revolution from a pulse train: (time s, rad/s).

    The pulse times are repaired first (`repair_pulses`: a bounced or spurious edge
    removed, a missed pulse filled in), as one wrong pulse shifts every revolution that
    spans it by a pitch: with one pulse per revolution, a double pulse had read as a speed
    many times the drum's. Every pulses_per_rev-th full-revolution estimate is kept, so
    successive values do not share pulses (one speed value per drum revolution).
    """
    widths: list[int] = []
    times, _, inserted = repair_pulses(pulse_times(values, rate, t0=t0, widths=widths))
    narrow = int(np.count_nonzero(np.asarray(widths) <= 1))
    if (len(widths) >= MIN_PULSES_JUDGED and narrow > MAX_NARROW_SHARE * len(widths)
            and inserted.size >= max(MIN_MISSED, MAX_MISSED_SHARE * len(widths))):
        fewer = " or with fewer pulses per revolution" if pulses_per_rev > 1 else ""
        raise TachoSampling(
            f"{narrow} of its {len(widths)} pulses are one sample wide at {rate:g} Hz and "
            f"{inserted.size} were missed: pulses narrower than a sample fall between samples, "
            "each missed one putting a revolution's speed off by a pitch where it cannot be "
            "filled in; record the tachometer at a higher rate (a pulse wants 2 samples or more "
            f"at the top speed){fewer}")
    t, omega = speed_from_pulses(times, pulses_per_rev=pulses_per_rev)
    step = int(pulses_per_rev)
    return t[::step], omega[::step]
