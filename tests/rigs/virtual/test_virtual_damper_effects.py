"""The virtual lab's truths for real friction dampers (rigs/virtual/damper_effects.py) and
another lab's strut layout (rigs/virtual/layout.py), fast: each mechanism shows the
property it is there for, and a foreign-layout campaign writes files washlab reads back
through that lab's map in SI."""
import numpy as np
import pytest

from washlab.rigs.archive.read import read_recording
from washlab.rigs.errors import RecordingError
from washlab.rigs.ingest.stage import run_ingest
from washlab.rigs.virtual.campaign import generate
from washlab.rigs.virtual.damper_effects import (ContactGap, DirectionalFriction, FixtureMass,
                                                 Servo, VelocityWeakening)
from washlab.rigs.virtual.truth import StrutTruth, masing

RATE = 2000.0
DAMPER = StrutTruth(k_s=0.0, n_elements=40, friction_force=100.0, viscous_coefficient=0.0)


def _sine(amp=5e-3, f=1.0, periods=2):
    t = np.arange(int(periods * RATE / f)) / RATE
    return t, amp * np.sin(2 * np.pi * f * t), amp * 2 * np.pi * f * np.cos(2 * np.pi * f * t)


def test_contact_gap_carries_nothing_over_the_gap_and_the_same_friction_beyond():
    t, x, v = _sine()
    gap = 1e-3
    f = ContactGap(gap, 1e10, 0.0).force(DAMPER, x, v, 1 / RATE)
    second = t >= 1.0
    assert np.max(f[second]) == pytest.approx(100.0, rel=0.02)
    # zero force over a rod travel of the gap plus the unloading either side
    flat = second & (np.abs(f) < 1e-9)
    assert np.any(flat)
    top = np.argmax(np.where(second, x, -np.inf))
    run = flat & (t > t[top]) & (t < t[top] + 0.5)
    assert np.ptp(x[run]) == pytest.approx(gap, rel=0.1)


def test_directional_friction_slips_at_two_levels():
    t, x, v = _sine()
    k, f = DAMPER.elements()
    out = masing(x, stiffness=k, slip_force=f, modifiers=(DirectionalFriction(0.25),),
                 velocity=v, viscous=np.zeros_like(x), dt=1 / RATE)
    second = t >= 1.0
    assert out[second].max() == pytest.approx(125.0, rel=1e-3)
    assert out[second].min() == pytest.approx(-75.0, rel=1e-3)


def test_velocity_weakening_peaks_after_a_reversal_and_falls_to_the_kinetic_level():
    t, x, v = _sine(amp=10e-3, f=2.0)
    k, f = DAMPER.elements()
    mod = VelocityWeakening(1.6, 6e-3)
    mod.sample_step = 1 / RATE
    out = masing(x, stiffness=k, slip_force=f, modifiers=(mod,), velocity=v,
                 viscous=np.zeros_like(x), dt=1 / RATE)
    second = t >= 0.5
    fast = second & (np.abs(v) > 0.1)
    np.testing.assert_allclose(np.abs(out[fast]), 100.0, rtol=1e-3)
    # the peak at low speed, after reversal: above the kinetic level by a good part of the
    # static excess (the elements, stuck at the reversal, reach their raised limits while
    # the speed grows, so the whole excess of 60 % is not reached at once)
    assert np.max(out[second]) > 115.0


def test_fixture_mass_passes_the_specimen_force_at_low_frequency():
    """A stiff fixture (1 kg at 1 kHz: 2.5 um of deflection at the 100 N friction, 4 % of
    the friction elements' median yield) at 0.2 Hz: the load cell reads the specimen's
    force. (A soft fixture does not: its deflection delays the damper's reversal.)"""
    t, x, v = _sine(f=0.2, periods=2)
    read = FixtureMass(1.0, 1000.0, 0.05, 16).reading(DAMPER, x, v, 1 / RATE)
    plain = DAMPER.damper_force(x, v, 1 / RATE)
    late = t >= 5.0
    assert np.max(np.abs(read - plain)[late]) < 0.05 * np.max(np.abs(plain))


def test_servo_lags_by_two_zeta_over_omega_at_low_frequency():
    t, x, v = _sine(f=0.5, periods=3)
    pos, rate, _ = Servo(8.0, 0.7).follow(x, 1 / RATE)
    late = t >= 2.0
    lag = np.argmax(np.correlate(pos[late], x[late], "full")) - (late.sum() - 1)
    assert lag / RATE == pytest.approx(2 * 0.7 / (2 * np.pi * 8.0), rel=0.05)


LAB = """name = "lab"
seed = 7
start_time = "2026-05-04T09:00:00"

[strut]
steady_periods = 6
ramp_periods = 2
experiments = [{ amplitude_mm = 30.0, frequency_hz = 0.5 }]

[strut.truth]
k_s = 0.0
friction_force = 5000.0
n_elements = 20

[strut.lab]
format = "csv"
rate = 500.0
max_amplitude_mm = 40.0

[strut.lab.displacement]
channel = "Stroke"
unit = "inch"
sign = -1.0
full_scale = 0.0508

[strut.lab.force]
channel = "Load"
unit = "kip"
full_scale = 44482.2
noise = 5.0
"""

MAP = """rig = "strut"
[signals.displacement]
channel = "Stroke"
unit = "inch"
scale = -1.0
[signals.force]
channel = "Load"
unit = "kip"
[conditions]
excitation_frequency = { property = "Excitation_Frequency", unit = "Hz" }
excitation_amplitude = { property = "Excitation_Amplitude", unit = "mm" }
"""


def test_a_foreign_layout_writes_csv_with_a_sidecar_read_back_in_si(tmp_path):
    (tmp_path / "c.toml").write_text(LAB)
    summary = generate(tmp_path / "c.toml", tmp_path / "raw", truth_path=tmp_path / "t.json",
                       progress=False)
    csv = sorted((tmp_path / "raw" / "strut").glob("*.csv"))
    assert summary["files"] == 1 and len(csv) == 1
    assert csv[0].with_name(csv[0].name + ".toml").exists()
    head = csv[0].read_text().splitlines()[0]
    assert head == "Stroke,Load"
    (tmp_path / "map.toml").write_text(MAP)
    ing = run_ingest([tmp_path / "raw" / "strut"], "strut", tmp_path / "map.toml", tmp_path / "rec")
    assert not ing["failed"], ing["failed"]
    # the 30 mm amplitude read back in m, compression positive, 5 kN of friction in N
    rec = read_recording(next((tmp_path / "rec").glob("*.mcap")))
    z, f = rec["displacement"].values, rec["force"].values
    assert 0.5 * np.ptp(z) == pytest.approx(30e-3, rel=0.01)
    assert 0.5 * np.ptp(f) == pytest.approx(5000.0, rel=0.1)


def test_a_bad_lab_table_is_refused_by_name_and_nothing_is_written(tmp_path):
    (tmp_path / "c.toml").write_text(LAB.replace('unit = "kip"', 'unit = "inch"'))
    with pytest.raises(RecordingError, match=r"c\.toml.*\[strut\.lab\.force\] unit 'inch'"):
        generate(tmp_path / "c.toml", tmp_path / "raw", progress=False)
    assert not (tmp_path / "raw").exists()
