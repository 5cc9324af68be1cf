"""The optional effects: the registry, and that each acts physically where it should.

Each test runs a bench twice with the same random draws, once clean and once with the
effect, so that the difference is the effect (plus at most ADC steps)."""
import numpy as np
import pytest

from washlab.rigs.errors import RecordingError
from washlab.rigs.virtual import benches
from washlab.rigs.virtual.effects import EFFECTS, effect
from washlab.rigs.virtual.excitation import Periodic
from washlab.rigs.virtual.sensors import RATES
from washlab.rigs.virtual.truth import FootTruth, StrutTruth

REQUIRED = {"breakaway", "backlash", "inertia", "warmup", "fixture_resonance", "crosstalk"}


def hooks(*names, **params):
    out = {}
    for name in names:
        spec = EFFECTS[name]
        obj = spec.build(spec.resolve(params.get(name, {}), "test"))
        if spec.hook == "friction":
            out.setdefault("friction", []).append(obj)
        else:
            out[spec.hook] = obj
    return out


def strut(frequency, amplitude, h=None, periods=6, seed=1):
    run = benches.run_strut(truth=StrutTruth(), frequency=frequency, amplitude=amplitude,
                            steady_periods=periods, ramp_periods=1, hold=0.05,
                            specimen="s", hooks=h or {}, rng=np.random.default_rng(seed))
    x, f = (c.values for c in run.channels)
    return x * 1e-3, f, run


def test_registry_documents_every_required_effect():
    assert REQUIRED <= set(EFFECTS)
    for spec in EFFECTS.values():
        assert spec.doc and spec.rigs and spec.params
        assert set(spec.rigs) <= {"foot", "strut", "bushing"}
        defaults = spec.resolve({}, "test")
        for p in spec.params:
            assert p.lower <= defaults[p.name] <= p.upper and p.unit is not None


def test_effect_parameters_are_checked():
    with pytest.raises(RecordingError, match="valid effects: breakaway"):
        effect("stiction")
    with pytest.raises(RecordingError, match="its parameters are: mass"):
        EFFECTS["inertia"].resolve({"weight": 1.0}, "c.toml")
    with pytest.raises(RecordingError, match="outside"):
        EFFECTS["inertia"].resolve({"mass": -1.0}, "c.toml")


def test_inertia_adds_m_times_acceleration():
    _, clean, run = strut(30.0, 2e-3)
    _, loaded, _ = strut(30.0, 2e-3, hooks("inertia", inertia={"mass": 0.5}))
    exc = Periodic(30.0, 2e-3, 6, 1, 1, hold_before=0.05, hold_after=0.05)
    a = exc.sample(RATES["strut"]).a
    lsb = benches.SENSORS["strut"]["force"].lsb
    np.testing.assert_allclose(loaded - clean, 0.5 * a, atol=2 * lsb)
    assert np.max(np.abs(0.5 * a)) > 30.0      # 0.5 kg x (2 pi 30)^2 x 2 mm = 35 N


def test_crosstalk_mixes_a_fraction_of_the_displacement_voltage():
    x, clean, _ = strut(1.0, 20e-3, periods=2)
    _, mixed, _ = strut(1.0, 20e-3, hooks("crosstalk", crosstalk={"fraction": 0.01}), periods=2)
    fs_f = benches.SENSORS["strut"]["force"].full_scale
    fs_x = benches.SENSORS["strut"]["displacement"].full_scale
    lsb = benches.SENSORS["strut"]["force"].lsb
    exc = Periodic(1.0, 20e-3, 2, 1, 1, hold_before=0.05, hold_after=0.05)
    true_x = exc.sample(RATES["strut"]).x
    np.testing.assert_allclose(mixed - clean, 0.01 * fs_f * true_x / fs_x, atol=2 * lsb)


def test_backlash_leaves_only_the_spring_in_the_dead_zone():
    play = 0.6e-3
    h = hooks("backlash", backlash={"play": play})
    s = StrutTruth()
    exc = Periodic(7.5, 5e-3, 4, 1, 1, hold_before=0.05, hold_after=0.05)
    k = exc.sample(RATES["strut"])
    link = h["damper_link"]
    y, vy, side = link.sponge(k.x, k.v)
    gap = side == 0
    assert gap[len(gap) // 2:].any()
    # sponge travels less than the piston by the play at each reversal
    assert np.ptp(k.x) - np.ptp(y) == pytest.approx(play, rel=1e-6)
    # the bench's force in the gap is the spring force alone (plus sensor errors)
    _, f, run = strut(7.5, 5e-3, h, periods=4)
    _, clean, _ = strut(7.5, 5e-3, periods=4)
    spring = s.spring_force(k.x)
    lsb = benches.SENSORS["strut"]["force"].lsb
    noise = benches.SENSORS["strut"]["force"].noise
    sensor_err = clean - (spring + s.damper_force(k.x, k.v, k.dt))
    np.testing.assert_allclose((f - sensor_err)[gap], spring[gap], atol=2 * lsb)
    assert np.max(np.abs(f - clean)) > 20.0 > 10 * noise


def test_breakaway_overshoots_after_reversal_only():
    s = StrutTruth()
    exc = Periodic(3.0, 5e-3, 4, 1, 1)
    k = exc.sample(RATES["strut"])
    clean = s.damper_force(k.x, k.v, k.dt)
    h = hooks("breakaway", breakaway={"peak_force": 10.0, "slip_distance": 1e-3})
    sticky = s.damper_force(k.x, k.v, k.dt, tuple(h["friction"]))
    d = sticky - clean
    steady = slice(len(d) // 3, 2 * len(d) // 3)
    assert np.max(np.abs(d[steady])) > 0.9 * 10.0
    # the excess acts in the direction of the new motion, just after each reversal
    moving = np.abs(k.v[steady]) > 0
    assert np.all(np.sign(d[steady][moving & (np.abs(d[steady]) > 1.0)])
                  == np.sign(k.v[steady][moving & (np.abs(d[steady]) > 1.0)]))
    # far from the reversals (mid-stroke, full speed) the excess has decayed
    mid = np.abs(k.x) < 0.5e-3
    assert np.max(np.abs(d[steady][mid[steady]])) < 0.02 * s.friction_force


def test_warmup_lowers_friction_as_the_damper_heats():
    s = StrutTruth()
    h = hooks("warmup", warmup={"heat_capacity": 2.0, "thermal_resistance": 10.0})
    mod = h["friction"][0]
    exc = Periodic(2.0, 10e-3, 20, 1, 1)
    k = exc.sample(RATES["strut"])
    warm = s.damper_force(k.x, k.v, k.dt, (mod,))
    clean = s.damper_force(k.x, k.v, k.dt)
    n = int(RATES["strut"] / 2.0)
    first = slice(2 * n, 3 * n)
    last = slice(19 * n, 20 * n)
    assert mod.temperature > 5.0
    assert np.ptp(warm[last]) < np.ptp(warm[first]) < np.ptp(clean[first]) * 1.0001
    # cooling in a pause carries over to the next recording
    t_end = mod.temperature
    mod.rest(30.0)
    assert 0 < mod.temperature < t_end


def foot_run(frequency, amplitude, h=None):
    run = benches.run_foot(truth=FootTruth(), frequency=frequency, amplitude=amplitude,
                           preload=180.0, steady_periods=6, ramp_periods=1,
                           preload_time=0.05, hold=0.02, specimen="f", hooks=h or {},
                           rng=np.random.default_rng(4))
    x, f = (c.values for c in run.channels)
    return x * 1e-3, f


def test_fixture_resonance_grows_towards_the_mode():
    # at 5 Hz only the fixture's static compliance shows (~2 %); at 200 Hz, a third of
    # the 600 Hz mode, the mode's dynamic amplification adds to it
    h = hooks("fixture_resonance")
    lo_clean = foot_run(5.0, 0.1e-3)[1]
    lo_fix = foot_run(5.0, 0.1e-3, h)[1]
    hi_clean = foot_run(200.0, 0.05e-3)[1]
    hi_fix = foot_run(200.0, 0.05e-3, h)[1]
    noise = benches.SENSORS["foot"]["force"].noise
    rel_lo = np.max(np.abs(lo_fix - lo_clean)) / np.ptp(lo_clean)
    rel_hi = np.max(np.abs(hi_fix - hi_clean)) / np.ptp(hi_clean)
    assert rel_lo < 0.04
    assert rel_hi > 0.04 and rel_hi > 1.5 * rel_lo
    assert np.max(np.abs(hi_fix - hi_clean)) > 5 * noise


def test_fixture_static_compliance():
    # quasi-static: the foot sees the actuator motion minus F / k_f
    spec = EFFECTS["fixture_resonance"]
    fix = spec.build(spec.resolve({}, "test"))
    foot = FootTruth()
    zp = foot.compression_at(180.0)
    exc = Periodic(5.0, 0.1e-3, 2, 1, 1, offset=zp, preload_time=0.05, hold_before=0.05)
    k = exc.sample(RATES["foot"])
    z, f = fix.specimen(foot, k.x, k.v, k.dt)
    hold = (k.t > 0.07) & (k.t < 0.1)
    np.testing.assert_allclose(k.x[hold] - z[hold], f[hold] / fix.k, rtol=0.02)


def test_glitches_are_isolated_spikes_on_the_force_channel():
    x0, clean, _ = strut(3.0, 5e-3, periods=10)
    x1, spiky, run = strut(3.0, 5e-3, hooks("glitches", glitches={"rate": 5.0, "size": 0.05}),
                           periods=10)
    np.testing.assert_array_equal(x0, x1)                  # the displacement is untouched
    where = run.realised["force"]["glitch_samples"]
    duration = clean.size / RATES["strut"]
    assert 0.3 * 5.0 * duration < len(where) < 2.0 * 5.0 * duration
    changed = np.flatnonzero(spiky != clean)
    assert set(changed) == set(where)
    np.testing.assert_allclose(np.abs(spiky[where] - clean[where]), 0.05 * 1000.0, atol=0.05)
