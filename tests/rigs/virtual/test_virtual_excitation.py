"""Excitations: exact derivatives, the schedule, ramps that start and end at rest."""
import numpy as np
import pytest

from washlab.rigs.virtual.excitation import Periodic, Sweep


def test_periodic_derivatives_are_exact():
    exc = Periodic(7.5, 5e-3, steady_periods=4, ramp_in_periods=2, ramp_out_periods=2,
                   offset=1e-3, preload_time=0.1, hold_before=0.05, hold_after=0.05)
    k = exc.sample(20_000.0)
    dt = k.dt
    v_num = np.gradient(k.x, dt)
    a_num = np.gradient(k.v, dt)
    inner = slice(5, -5)
    assert np.max(np.abs(v_num - k.v)[inner]) < 1e-3 * np.max(np.abs(k.v))
    assert np.max(np.abs(a_num - k.a)[inner]) < 1e-2 * np.max(np.abs(k.a))


def test_periodic_schedule_ramps_and_steady_amplitude():
    exc = Periodic(10.0, 2e-3, steady_periods=6, ramp_in_periods=3, ramp_out_periods=2,
                   offset=0.3e-3, preload_time=0.2, hold_before=0.1, hold_after=0.1)
    rate = 10_000.0
    k = exc.sample(rate)
    sch = k.schedule
    assert sch["steady_start"] == pytest.approx(0.2 + 0.1 + 0.3)
    assert sch["end"] == pytest.approx(sch["steady_end"] + 0.2 + 0.1)
    assert k.t.size == round(sch["end"] * rate)
    assert k.x[0] == 0.0 and k.v[0] == 0.0            # the preload ramp starts unloaded
    steady = (k.t >= sch["steady_start"]) & (k.t < sch["steady_end"])
    assert np.max(k.x[steady]) == pytest.approx(0.3e-3 + 2e-3, rel=1e-4)
    assert np.min(k.x[steady]) == pytest.approx(0.3e-3 - 2e-3, rel=1e-3)
    ramp_in = (k.t > sch["oscillation_start"]) & (k.t < sch["oscillation_start"] + 0.1)
    assert np.max(np.abs(k.x[ramp_in] - 0.3e-3)) < 0.5 * 2e-3   # growing, not yet full
    after = k.t >= sch["oscillation_end"]
    np.testing.assert_allclose(k.x[after], 0.3e-3, atol=1e-12)


def test_sweep_is_a_triangle_at_constant_rate():
    s = Sweep(amplitude=0.1, rate=0.05, cycles=2, hold=1.0)
    k = s.sample(100.0)
    assert np.max(k.x) == pytest.approx(0.1, rel=1e-3)
    assert np.min(k.x) == pytest.approx(-0.1, rel=1e-3)
    moving = k.v != 0
    np.testing.assert_allclose(np.abs(k.v[moving]), 0.05)
    assert k.t[-1] + 0.01 == pytest.approx(2 * 1.0 + 2 * 8.0)


def test_bad_excitation_is_refused():
    with pytest.raises(ValueError, match="frequency"):
        Periodic(0.0, 1e-3, steady_periods=3)
    with pytest.raises(ValueError, match="sweep"):
        Sweep(amplitude=0.1, rate=0.0)
