"""Tachometer: pulse detection with hysteresis, speed from pulse times."""
from __future__ import annotations

import numpy as np
import pytest

from washlab.rigs.signals.tacho import _median, pulse_times, revolution_speed, speed_from_pulses, thresholds


def _train(edges, rate, n, high=10.0, width=0.3e-3, noise=0.0, seed=0):
    """A 0/`high` V pulse train with rising edges at `edges` (s), smoothed over 3 samples."""
    t = np.arange(n) / rate
    x = np.zeros(n)
    for e in edges:
        x += high * ((t >= e) & (t < e + width))
    x = np.convolve(x, np.ones(3) / 3, mode="same")
    return x + noise * np.random.default_rng(seed).normal(size=n)


def test_pulse_times_are_found_to_a_fraction_of_a_sample():
    rate = 10_000.0
    edges = np.cumsum(np.full(50, 1 / 240.0)) + 0.0123456
    times = pulse_times(_train(edges, rate, 3000), rate)
    assert times.size == edges.size
    # the smoothed edge crosses mid-level one sample before the edge sample
    assert np.max(np.abs(times - edges)) < 1.0 / rate


def test_hysteresis_ignores_noise_on_slow_edges():
    rate, f = 10_000.0, 100.0                             # an inductive sensor's smooth wave
    t = np.arange(2050) / rate
    x = 5.0 - 5.0 * np.cos(2 * np.pi * f * t) + 0.3 * np.random.default_rng(4).normal(size=t.size)
    times = pulse_times(x, rate)
    # one per period, at the rising mid-level crossings 2.5 ms + k 10 ms, none from noise
    assert times.size == 21
    assert np.allclose(times, 0.0025 + np.arange(21) / f, atol=3e-4)
    # a single threshold at the middle counts the noise crossings as extra pulses
    single = np.count_nonzero((x[1:] >= 5.0) & (x[:-1] < 5.0))
    assert single > 25


def test_flat_train_has_no_pulses():
    rng = np.random.default_rng(1)
    assert pulse_times(0.3 + 0.01 * rng.normal(size=5000), 1000.0).size == 0
    assert pulse_times(np.full(100, 2.0), 1000.0).size == 0


def test_uneven_teeth_cancel_over_a_revolution():
    ppr, rev_per_s = 24, 15.0
    offsets = np.sort(np.random.default_rng(2).uniform(0, 1, ppr))   # uneven tooth positions
    edges = np.concatenate([(k + offsets) / rev_per_s for k in range(10)])
    t, omega = speed_from_pulses(edges, pulses_per_rev=ppr)
    assert np.allclose(omega, 2 * np.pi * rev_per_s, rtol=1e-12)
    assert np.all((t > edges[0]) & (t < edges[-1]))


def test_speed_follows_a_ramp():
    rate, ppr = 20_000.0, 4
    t = np.arange(int(4 * rate)) / rate
    revs = 0.5 * 5.0 * t ** 2 + 2.0 * t                   # speed 2 + 5 t rev/s
    x = np.where((revs * ppr) % 1.0 < 0.4, 5.0, 0.0)
    tt, omega = revolution_speed(x, rate, pulses_per_rev=ppr, t0=100.0)
    want = 2 * np.pi * (2.0 + 5.0 * (tt - 100.0))
    assert tt.size > 30 and np.all(np.diff(tt) > 0)
    assert np.max(np.abs(omega - want) / want) < 2e-3


def test_pulses_per_rev_must_be_a_positive_integer():
    with pytest.raises(ValueError, match="positive integer"):
        speed_from_pulses(np.arange(10.0), pulses_per_rev=0)
    with pytest.raises(ValueError, match="positive integer"):
        speed_from_pulses(np.arange(10.0), pulses_per_rev=2.5)


def _reference_pulse_times(values, rate, low, high, t0=0.0):
    """The edge search written sample by sample (the definition the vectorised one follows)."""
    middle = 0.5 * (low + high)
    out, state, last_low = [], 0, None
    for i, v in enumerate(values):
        if v >= high:
            if state == -1:
                j = last_low + 1
                while not (values[j] >= middle and values[j - 1] < middle):
                    j += 1
                a, b = values[j - 1], values[j]
                out.append(t0 + (j - 1 + (middle - a) / (b - a)) / rate)
            state = 1
        elif v <= low:
            state, last_low = -1, i
    return np.array(out)


@pytest.mark.parametrize("seed", range(4))
def test_vectorised_edges_equal_the_sample_by_sample_definition(seed):
    rng = np.random.default_rng(seed)
    rate = 10_000.0
    edges = np.cumsum(rng.uniform(2e-3, 6e-3, 60))
    # noise large enough to chatter around both levels, slow edges, a dropout inside the band
    x = _train(edges, rate, int(edges[-1] * rate) + 100, noise=0.8 * (seed + 1), seed=seed)
    x[500:700] = 5.0
    low, high = 3.0, 7.0
    want = _reference_pulse_times(x, rate, low, high, t0=2.5)
    got = pulse_times(x, rate, t0=2.5, low=low, high=high)
    assert want.size > 30 and np.array_equal(got, want)
    # the levels found from a less noisy train itself
    x = _train(edges, rate, int(edges[-1] * rate) + 100, noise=0.3, seed=seed)
    low, high = thresholds(x)
    want = _reference_pulse_times(x, rate, low, high)
    assert want.size == edges.size and np.array_equal(pulse_times(x, rate), want)


def test_edges_at_the_ends_of_the_train():
    rate = 1000.0
    x = np.array([9.0, 9.0, 0.0, 0.0, 9.0, 0.0, 5.0, 9.0, 0.0])   # starts high, ends low
    assert np.array_equal(pulse_times(x, rate, low=3.0, high=7.0),
                          _reference_pulse_times(x, rate, 3.0, 7.0))
    assert pulse_times(x, rate, low=3.0, high=7.0).size == 2
    assert pulse_times(np.full(10, 9.0), rate, low=3.0, high=7.0).size == 0


@pytest.mark.parametrize("n", [1, 2, 7, 1000, 1001])
def test_fast_median_is_numpys(n):
    x = np.random.default_rng(n).normal(size=n)
    assert _median(x) == np.median(x)
    x[0] = np.nan
    assert np.isnan(_median(x))
