"""Truth models: values from the paper and docs/paper-readings.md, and properties of the laws."""
import numpy as np
import pytest

from washlab.rigs.virtual.truth import (DEG, TABLE7_BUSHINGS, FootTruth, StrutTruth,
                                        bushing_truth, masing)


def sine(f, A, offset=0.0, periods=4, n=400):
    dt = 1.0 / (f * n)
    t = np.arange(periods * n) * dt
    w = 2 * np.pi * f
    return t, offset + A * np.sin(w * t), A * w * np.cos(w * t), dt


def loop_area(x, f):
    return abs(np.sum(0.5 * (f + np.roll(f, 1)) * (x - np.roll(x, 1))))


def test_strut_spring_carries_the_static_load_at_mid_position():
    # docs/paper-readings.md: k_s = 2.9 N/mm, z0 = 110 mm, ~110 N per strut at ~38 mm compression
    s = StrutTruth()
    assert s.spring_force(np.array([0.0]))[0] == pytest.approx(2.9 * 38.0, rel=1e-9)
    # Eq. (2): the slope is k_s while the spring is compressed
    assert np.diff(s.spring_force(np.array([-0.02, 0.02])))[0] == pytest.approx(2900.0 * 0.04)


def test_one_jenkins_element_dissipates_its_parallelogram():
    # one spring k in series with a slider F: loop area 4 F (A - F/k) for amplitude A > F/k
    k, F, A = 2.0e4, 10.0, 2e-3
    _, x, _, _ = sine(1.0, A, periods=3)
    f = masing(x, stiffness=np.array([k]), slip_force=np.array([F]))
    last = slice(-400, None)
    assert loop_area(x[last], f[last]) == pytest.approx(4 * F * (A - F / k), rel=1e-3)
    assert np.max(np.abs(f)) == pytest.approx(F)


def test_strut_friction_plateau_and_velocity_dependence():
    s = StrutTruth()
    # slow, large stroke: the friction part saturates at the sum of the slip forces
    t, z, v, dt = sine(0.01, 20e-3, periods=2)
    friction = s.damper_force(z, v, dt) - s.viscous_force(v)
    assert np.max(friction[-400:]) == pytest.approx(s.friction_force, rel=0.01)
    # the force grows with velocity, but slower than a linear dashpot (q < 1)
    peaks = []
    for f in (1.0, 4.0, 16.0):
        t, z, v, dt = sine(f, 5e-3, periods=3)
        peaks.append(np.max(s.damper_force(z, v, dt)[-400:]))
    assert peaks[0] < peaks[1] < peaks[2]
    grease = np.array(peaks) - s.friction_force
    assert grease[2] / grease[0] < 16.0 ** 0.9


def test_foot_static_compression_matches_table7():
    # docs/paper-readings.md: with Table 7, ~0.28 mm static compression under ~180 N, tangent
    # stiffness ~2300 N/mm there; z K(z) ~20 N at 0.13 mm and ~810 N at 0.43 mm
    foot = FootTruth()
    assert foot.compression_at(180.0) == pytest.approx(0.28e-3, rel=0.02)
    assert foot.tangent_stiffness(0.28e-3) == pytest.approx(2.3e6, rel=0.15)
    assert 10.0 < foot.elastic_force(0.13e-3) < 30.0
    assert 550.0 < foot.elastic_force(0.43e-3) < 1100.0
    # smooth lift-off: no tension, next to nothing beyond contact
    assert foot.elastic_force(-0.1e-3) < 1e-3


def test_foot_stepper_agrees_with_the_vectorised_law():
    foot = FootTruth()
    zp = foot.compression_at(180.0)
    t, z, v, dt = sine(100.0, 0.08e-3, offset=zp, periods=3, n=100)
    whole = foot.force(z, v, dt)
    step = foot.stepper(dt, z[0])
    stepped = np.array([step.step(zi, vi) for zi, vi in zip(z, v)])
    np.testing.assert_allclose(stepped[1:], whole[1:], rtol=1e-9, atol=1e-9)


def test_foot_relaxes_to_its_static_law_and_loses_more_at_high_frequency():
    foot = FootTruth()
    zp = foot.compression_at(180.0)
    # a step held long: the relaxation branches die out
    dt = 1e-4
    z = np.full(2000, zp)
    z[:10] = np.linspace(0.0, zp, 10)
    f = foot.force(z, np.zeros_like(z), dt)
    assert f[-1] == pytest.approx(180.0, rel=1e-6)
    # loss factor (loop area over pi A dF) grows over the rig's 5-200 Hz range
    eta = []
    for fr in (5.0, 50.0, 200.0):
        t, z, v, dt = sine(fr, 0.05e-3, offset=zp, periods=4, n=200)
        force = foot.force(z, v, dt)
        last = slice(-200, None)
        eta.append(loop_area(z[last], force[last]) / (np.pi * 0.05e-3 * np.ptp(force[last]) / 2))
    assert eta[0] < eta[1] < eta[2]
    assert 0.01 < eta[0] and eta[2] < 0.5


@pytest.mark.parametrize("key", sorted(TABLE7_BUSHINGS))
def test_bushing_slope_at_zero_is_table7_and_the_curve_is_progressive(key):
    k_deg, c_deg = TABLE7_BUSHINGS[key]
    b = bushing_truth(*key)
    small = b.elastic_torque(np.array([1e-4]))[0] / 1e-4
    assert small * DEG == pytest.approx(k_deg, rel=1e-6)
    assert b.damping * DEG == pytest.approx(c_deg)
    secant6 = b.elastic_torque(np.array([6 * DEG]))[0] / (6 * DEG)
    assert 1.05 * b.stiffness < secant6 < 1.5 * b.stiffness


def test_unknown_bushing_lists_the_valid_ones():
    with pytest.raises(KeyError, match="lower/x'"):
        bushing_truth("middle", "x'")
