"""Tachometer trains of a foreign lab: other pulse counts, duty cycles, bounced, missed and
spurious pulses (docs: rigs/signals/tacho.py, repair_pulses)."""
from __future__ import annotations

import numpy as np
import pytest

from washlab.rigs.signals.tacho import pulse_times, repair_pulses, revolution_speed


def _ramp_train(ppr, rate, *, duty, seconds=6.0, w0=2.0, alpha=1.5, missing=(), bounce=(),
                spurious=(), noise=0.0, seed=0):
    """A 24 V proximity switch on a drum at w0 + alpha t rev/s: (train, true rev/s at t)."""
    fine = 8
    tf = np.arange(int(seconds * rate * fine)) / (rate * fine)
    pitch = (w0 * tf + 0.5 * alpha * tf ** 2) * ppr + 0.3
    number = np.floor(pitch)
    frac = pitch - number
    high = frac < duty
    for k in missing:
        high &= number != k
    for k in bounce:                       # the contact drops out a third into the pulse
        high &= ~((number == k) & (frac > duty / 3) & (frac < duty / 2))
    for when in spurious:                  # a pickup spike of two samples between teeth
        high |= (tf >= when) & (tf < when + 2.0 / rate)
    x = 24.0 * high[::fine].astype(float)
    x = x + noise * np.random.default_rng(seed).normal(size=x.size)
    return x, (lambda t: w0 + alpha * t)


@pytest.mark.parametrize("defect", ["bounce", "missing", "spurious"])
def test_one_pulse_per_revolution_survives_a_wrong_pulse(defect):
    rate = 2048.0
    kw = {"bounce": {"bounce": (7,)}, "missing": {"missing": (7,)},
          "spurious": {"spurious": (2.61,)}}[defect]
    x, rev_per_s = _ramp_train(1, rate, duty=0.1, **kw)
    t, w = revolution_speed(x, rate, pulses_per_rev=1)
    want = 2 * np.pi * rev_per_s(t)
    # each value is a mean over one revolution of a ramp: within 1 % of the speed at its
    # middle (before the repair, a bounce read as 17 times the drum's speed)
    assert t.size >= 20
    assert np.max(np.abs(w / want - 1.0)) < 0.01


def test_six_pulses_with_missed_bounced_and_spurious_pulses():
    rate = 5120.0
    x, rev_per_s = _ramp_train(6, rate, duty=0.2, missing=(40, 95), bounce=(60,), spurious=(3.333,),
                               noise=1.0)
    t, w = revolution_speed(x, rate, pulses_per_rev=6)
    assert np.max(np.abs(w / (2 * np.pi * rev_per_s(t)) - 1.0)) < 2e-3


def test_a_clean_run_up_from_standstill_is_left_alone():
    """Starting from rest the pulse intervals shrink fast (1, 0.41, 0.32, ... of the first):
    no pulse may be taken for a spurious or a missing one; nor with uneven teeth."""
    rate, ppr = 10_000.0, 24
    rng = np.random.default_rng(3)
    teeth = np.arange(ppr) + rng.uniform(-0.05, 0.05, ppr)      # +-5 % of a pitch
    angle = np.concatenate([k * ppr + teeth for k in range(40)]) / ppr + 0.1   # revolutions
    for alpha in (0.5, 5.0, 40.0):                             # rev/s^2 from standstill
        times = np.sqrt(2.0 * (angle + 1e-3) / alpha)
        fixed, removed, inserted = repair_pulses(times)
        assert removed.size == 0 and inserted.size == 0
        assert np.array_equal(fixed, times)
    # a stop in the middle (the drum halts 2 s, then turns on) is not a missed pulse either
    times = np.concatenate((np.arange(50) * 0.01, 0.49 + 2.0 + np.arange(50) * 0.01))
    assert repair_pulses(times)[2].size == 0


def test_repair_reports_what_it_changed():
    times = np.arange(40) * 0.01
    bounced = np.sort(np.append(times, 0.2004))        # a second edge 0.4 ms after a pulse
    gap = np.delete(times, [12, 25, 26])               # one missed pulse, then two in a row
    fixed, removed, inserted = repair_pulses(bounced)
    assert np.allclose(fixed, times) and np.allclose(removed, [0.2004])
    fixed, removed, inserted = repair_pulses(gap)
    assert np.allclose(fixed, times) and np.allclose(inserted, [0.12, 0.25, 0.26])
    assert removed.size == 0


def test_a_narrow_duty_cycle_is_still_seen():
    """A once-per-revolution mark 1.5 % of the revolution wide (a reflective tape)."""
    rate = 5120.0
    x, rev_per_s = _ramp_train(1, rate, duty=0.015)
    times = pulse_times(x, rate)
    revs = 2.0 * times + 0.75 * times ** 2 + 0.3       # the pitch count at each edge
    assert times.size == 39 and np.allclose(revs, np.rint(revs), atol=0.02)


def test_a_passive_pickup_whose_pulses_grow_with_speed():
    """A variable-reluctance pickup (24 teeth, 0.05 V per rad/s, 10 mV noise) from
    standstill: at 30 rpm its pulses are a twentieth of those at 600 rpm. Before, the
    thresholds at 30/70 % of the whole train's range lay above every pulse below about
    240 rpm: no speed for the first 3.5 s of a run-up."""
    rate, ppr = 5120.0, 24
    t = np.arange(int(6.0 * rate)) / rate
    alpha = 2.0                                            # rev/s^2 from rest: 0-720 rpm
    revs = 0.5 * alpha * t ** 2
    w = 2 * np.pi * alpha * t
    x = 0.05 * w * np.sin(2 * np.pi * ppr * revs) + 0.01 * np.random.default_rng(2).normal(size=t.size)
    tt, omega = revolution_speed(x, rate, pulses_per_rev=ppr)
    assert tt[0] < 1.3                                     # the first revolution ends at 1 s
    assert tt.size >= int(0.5 * alpha * 6.0 ** 2) - 2      # one value per revolution turned
    assert np.max(np.abs(omega / (2 * np.pi * alpha * tt) - 1.0)) < 5e-3


def test_a_narrow_once_per_revolution_mark_that_misses_one_pulse_is_repaired_not_refused():
    # one sample wide at every speed (1 % duty) is the mark's shape, not undersampling: a
    # single missed pulse is filled in as on any train (found in review: it was refused)
    rate = 2048.0
    x, rev_per_s = _ramp_train(1, rate, duty=0.01, seconds=3.0, w0=20.0, alpha=0.0,
                               missing=(30,))
    t, omega = revolution_speed(x, rate, pulses_per_rev=1)
    err = np.max(np.abs(omega / (2 * np.pi) / rev_per_s(t) - 1.0))
    assert err < 0.01
