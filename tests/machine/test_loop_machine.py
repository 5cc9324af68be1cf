"""Machine-level loop, the parts that need no simulation: the flexible-corner foot law, the
housing surrogate, order demodulation, the held-out split, the candidate registry and the
sensor candidates' fits on synthetic signals, the virtual rig's truth-side effects."""
import math

import numpy as np
import pytest

from washlab.machine.model.spec import ComponentChoice
from washlab.machine.loop import residual as lr
from washlab.machine.loop.candidates import CANDIDATES, get_candidate
from washlab.machine.forces.corner import CornerFoot, with_housing_corners
from washlab.machine.loop.housing import HousingSurrogate
from washlab.machine.loop.lsq import autocorrelation_time as _tau
from washlab.machine.loop.context import Context, LoopMachineOptions, Model

from machine_helpers import paper_spec


LINEAR = ComponentChoice("foot", "foot_linear", dict(k_z=2e6, c_z=0.0, k_x=0.0, k_y=0.0, c_x=0.0, c_y=0.0), "")


def test_corner_foot_is_two_springs_in_series():
    law = CornerFoot(LINEAR, k_c=5e5, c_c=0.0)
    k_series = 1.0 / (1.0 / 2e6 + 1.0 / 5e5)
    s = law.initial_state(None, 1e-3)
    assert law.force(s, 1e-3, 0.0) == pytest.approx(k_series * 1e-3, rel=1e-9)
    # a slow ramp of the housing compression: quasi-static, the series stiffness again
    z_old = 1e-3
    for k in range(1, 50):
        z = 1e-3 + 1e-6 * k
        s = law.exact_update(s, z_old, z, 1e-3)
        z_old = z
    assert law.force(s, z_old, 0.0) == pytest.approx(k_series * z_old, rel=1e-6)


def test_corner_damper_carries_a_fast_step():
    """With a corner dashpot, a sudden compression first loads the foot through c_c: the
    force right after a fast step exceeds the static series force."""
    law = CornerFoot(LINEAR, k_c=5e5, c_c=2e3)
    s = law.initial_state(None, 1e-3)
    s1 = law.exact_update(s, 1e-3, 1.1e-3, 1e-3)
    static = 1.0 / (1.0 / 2e6 + 1.0 / 5e5) * 1.1e-3
    assert law.force(s1, 1.1e-3, 0.0) > 1.05 * static


def test_maxwell_fast_path_matches_the_generic_one():
    spec = paper_spec()
    choice = spec.components["foot_LF"]
    fast, slow = CornerFoot(choice, k_c=4.5e4, c_c=150.0), CornerFoot(choice, k_c=4.5e4, c_c=150.0)
    slow.maxwell = False
    assert fast.maxwell
    z = 4.5e-3
    a, b = fast.initial_state(None, z), slow.initial_state(None, z)
    for k in range(20):
        zn = z + 2e-4 * math.sin(0.7 * k)
        a, b = fast.exact_update(a, z, zn, 1e-3), slow.exact_update(b, z, zn, 1e-3)
        z = zn
        assert fast.force(a, z, 0.0) == pytest.approx(slow.force(b, z, 0.0), rel=1e-7, abs=1e-6)


def test_with_housing_corners_fills_the_four_feet():
    spec = with_housing_corners(paper_spec(), 4.5e4, 150.0)
    for s in ("LF", "LB", "RF", "RB"):
        c = spec.components[f"foot_{s}"]
        assert isinstance(c.law, CornerFoot) and c.params["k_c"] == 4.5e4
        assert {"k_x", "k_y", "c_x", "c_y"} <= set(c.params)


def test_housing_surrogate_frequencies_and_limit():
    h = HousingSurrogate.from_spec(paper_spec())
    rigid = np.array(h.frequencies())
    kc = 4.5e4
    soft = np.array(h.frequencies(kc))
    # identical feet: every mode scales with the square root of the series stiffness
    ratio = math.sqrt(1.0 / (1.0 / h.k_f[0] + 1.0 / kc) / h.k_f[0])
    assert soft == pytest.approx(rigid * ratio, rel=1e-6)
    rng = np.random.default_rng(1)
    t = np.arange(4000) * 1e-3
    forces = 180.0 + 30.0 * np.sin(2 * np.pi * 9.0 * t)[None, :] * np.array([[1.0], [0.6], [-0.4], [0.9]])
    forces = forces + rng.normal(0, 0.1, forces.shape)
    base = h.prepare(forces, 1e-3)
    dF_stiff, _ = h.change(base, 1e9, 0.0)
    dF_soft, dX_soft = h.change(base, kc, 50.0)
    assert np.max(np.abs(dF_stiff)) < 0.02 * np.max(np.abs(dF_soft))
    assert np.max(np.abs(dF_soft)) > 5.0          # 9 Hz lies near the softened housing's rocking
    assert np.max(np.abs(dX_soft)) > 0.0


def test_demodulate_recovers_order_one_on_a_ramp():
    t = np.arange(0.0, 4.0, 1e-3)
    angle = 0.5 * (2 * np.pi * 5.0) * t ** 2          # ramp to 20 Hz
    amp = 2.0 + 0.5 * t
    x = amp * np.cos(angle + 0.7) + 0.3 * np.cos(3 * angle)
    z = lr.demodulate(x, angle, 1.0)
    mid = (t > 1.5) & (t < 3.5)
    assert np.abs(z[mid]) == pytest.approx(amp[mid], rel=0.02)
    assert np.angle(z[mid]) == pytest.approx(np.full(mid.sum(), 0.7), abs=0.02)


def test_holdout_splits_a_turning_run_and_blocks_a_ramp():
    t = np.linspace(0, 5, 5001)
    up_down = np.interp(t, [0, 2, 2.5, 5], [0, 90, 90, 10])
    train, hold, how = lr.holdout(t, up_down)
    assert "run-down" in how and train[t < 2.2].all() and hold[t > 2.3].all()
    ramp = np.interp(t, [0, 5], [0, 100])
    train, hold, how = lr.holdout(t, ramp)
    assert "alternate" in how and train[t < 0.99].all() and hold[(t > 1.01) & (t < 1.99)].all()


def test_autocorrelation_time():
    rng = np.random.default_rng(0)
    white = rng.normal(size=20000)
    assert _tau(white) == pytest.approx(1.0, abs=0.1)
    smooth = np.convolve(white, np.ones(20) / 20, mode="same")
    assert _tau(smooth) > 10.0


@pytest.mark.parametrize("name", list(CANDIDATES))
def test_registry_entries(name):
    c = get_candidate(name)
    assert c.signature and c.augments and c.level in ("machine", "sensor")
    for p in c.params:
        assert p.lower <= p.default <= p.upper and p.unit
    if c.level == "machine":
        assert c.internal is not None and c.external is not None


def test_unknown_candidate_lists_the_valid_ones():
    from washlab.components.errors import ModelInputError
    with pytest.raises(ModelInputError, match="sensor_gain"):
        get_candidate("flux_capacitor")


def _synthetic_pair(meas_of, seed=2):
    """A Pair of synthetic 'simulated' signals and a measurement made from them."""
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, 5.0, 1e-3)
    speed = np.interp(t, [0, 2.4, 2.7, 4.7, 5.0], [0, 90, 90, 15, 15])
    angle = np.concatenate([[0.0], np.cumsum(0.5 * (speed[1:] + speed[:-1]) * 1e-3)])
    chans = ("disp_x", "disp_y", "disp_z", "force_LF", "force_LB", "force_RF", "force_RB")
    sim = {}
    for i, c in enumerate(chans):
        a = 1e-3 * (1 + i) if c.startswith("disp") else 20.0 + 5 * i
        sim[c] = a * np.sin(angle + 0.4 * i) * (1 + 0.5 * np.sin(0.8 * t)) + (180.0 if c.startswith("force") else 0.0)
    meas = meas_of(t, {k: v.copy() for k, v in sim.items()})
    noise = {c: (2e-5 if c.startswith("disp") else 0.3) for c in chans}
    meas = {c: meas[c] + rng.normal(0, noise[c], t.size) for c in chans}
    kinds = {c: ("displacement" if c.startswith("disp") else "force") for c in chans}
    train, hold, how = lr.holdout(t, speed)
    from washlab.machine.validation.envelope import load_validation_settings
    s = load_validation_settings()
    weights = {c: (1.0 if kinds[c] == "displacement" else s.k_d) for c in chans}
    p = lr.Pair(t, chans, kinds, meas, sim, speed, angle, noise, weights, train, hold, how, s)
    return p, Context(p, Model(None, None), sim, LoopMachineOptions(), None)


def test_sensor_candidates_recover_synthetic_errors():
    def meas_of(t, s):
        s["force_RF"] = 1.06 * s["force_RF"] + 2.0                       # gain and an offset
        s["disp_z"] = np.interp(t - 0.003, t, s["disp_z"])               # 3 ms late
        s["disp_y"] = s["disp_y"] + 0.2 * (s["disp_x"] - s["disp_x"][0])  # crosstalk
        return s
    p, ctx = _synthetic_pair(meas_of)
    gain, _ = CANDIDATES["sensor_gain"].fit(ctx, {"channel": "force_RF"}, p.train)
    delay, _ = CANDIDATES["sensor_delay"].fit(ctx, {"channel": "disp_z"}, p.train)
    xt, _ = CANDIDATES["sensor_crosstalk"].fit(ctx, {"channel": "disp_y", "source": "disp_x"}, p.train)
    assert gain["gain"] == pytest.approx(1.06, abs=2e-3)
    assert delay["delay"] == pytest.approx(0.003, abs=5e-5)
    assert xt["coefficient"] == pytest.approx(0.2, abs=5e-3)
    # and an untouched channel shows no gain error
    clean, _ = CANDIDATES["sensor_gain"].fit(ctx, {"channel": "force_LB"}, p.train)
    assert clean["gain"] == pytest.approx(1.0, abs=2e-3)


def test_unbalance_surrogate_recovers_a_synthetic_factor():
    """Every channel's order-1 part scaled by one complex factor q: the fit returns the
    extra mass and angle that give q."""
    q = 1.0 + 0.5 * complex(math.cos(2.0), math.sin(2.0))

    def meas_of(t, s):
        return s

    p, ctx = _synthetic_pair(meas_of)
    e = np.exp(1j * p.angle)
    p.meas = {c: p.meas[c] + np.real((q - 1) * lr.demodulate(p.sim[c], p.angle) * e) for c in p.channels}

    class Sc:
        unbalance_mass = 0.3
    ctx.model = Model(None, Sc())
    params, _ = CANDIDATES["extra_unbalance"].fit(ctx, {}, p.train)
    assert params["mass"] == pytest.approx(0.15, rel=0.03)
    assert params["angle"] == pytest.approx(2.0, abs=0.03)


def test_truth_effects_on_signals_and_a_bad_campaign(tmp_path):
    from washlab.rigs.errors import RecordingError
    from washlab.rigs.virtual.machine import effects as me

    t = np.arange(0, 1, 1e-3)
    x = np.sin(2 * np.pi * 5 * t)
    out = me.apply_signals({"sensor_delay": {"channel": "disp_z", "delay_s": 0.01},
                            "sensor_gain": {"channel": "disp_x", "gain": 2.0}},
                           {"disp_z": x, "disp_x": x}, t, 2 * np.pi * 5 * t)
    assert out["disp_z"][100:] == pytest.approx(x[90:-10], abs=1e-9)
    assert out["disp_x"] == pytest.approx(2 * x)
    bad = tmp_path / "bad.toml"
    with pytest.raises(RecordingError, match="bad.toml.*unknown effect"):
        me.check(bad, {"warp_drive": {}})
    with pytest.raises(RecordingError, match="missing gain"):
        me.check(bad, {"sensor_gain": {"channel": "disp_x"}})


def test_extra_unbalance_truth_and_candidate_agree():
    """The truth side and the candidate turn the same (mass, angle) into the same resultant
    unbalance, at the declared radius from the drum axis."""
    from pathlib import Path

    from washlab.machine.solve.scenarios import load_scenario
    from washlab.rigs.virtual.machine import effects as me

    spec = paper_spec()
    sc = load_scenario(Path(__file__).resolve().parents[2] / "data" / "scenarios" / "effect_ramp.toml")
    centre = np.asarray(spec.bodies["drum"].com, float)
    _, truth = me.apply_machine({"extra_unbalance": {"mass": 0.15, "angle_deg": 120.0}}, spec, sc, centre)
    assert truth.unbalance_mass == pytest.approx(abs(0.3 + 0.15 * np.exp(1j * np.radians(120.0))))
    ctx = Context(None, Model(spec, sc), {}, LoopMachineOptions(), None)
    _, cand = CANDIDATES["extra_unbalance"].apply(ctx, {"mass": 0.15, "angle": math.radians(120.0)}, {})
    assert cand.unbalance_mass == pytest.approx(truth.unbalance_mass)
    assert np.asarray(cand.unbalance_position) == pytest.approx(np.asarray(truth.unbalance_position))
    axis = np.asarray(sc.axis, float)

    def radius(p):
        d = np.asarray(p, float) - centre
        return np.linalg.norm(d - (d @ axis) * axis)
    assert radius(truth.unbalance_position) == pytest.approx(radius(sc.unbalance_position))
    assert not np.allclose(truth.unbalance_position, sc.unbalance_position)


# -- least squares by simulation (washlab.machine.loop.lsq), on synthetic residuals

def _resonance(x, w):
    """Complex response of a unit mass on k = e^x0, c = e^x1 over frequencies w, as reals."""
    k, c = math.exp(x[0]), math.exp(x[1])
    h = w ** 2 / (k - w ** 2 + 1j * w * c)
    return np.concatenate([h.real, h.imag])


def test_levenberg_marquardt_finds_a_resonance_from_far():
    from washlab.machine.loop.lsq import levenberg_marquardt
    w = np.linspace(20.0, 120.0, 400)
    truth = np.log([60.0 ** 2, 12.0])                      # 60 rad/s, damping ratio 0.1
    meas = _resonance(truth, w)
    res = levenberg_marquardt(lambda x: _resonance(x, w) - meas, truth + np.array([-1.2, 0.9]),
                              np.log([1e2, 0.1]), np.log([1e5, 1e3]), xtol=1e-4, max_sims=40)
    assert res["converged"], res["history"]
    assert res["polished"] == pytest.approx(truth, abs=1e-3)
    assert res["n_sims"] < 40


def test_levenberg_marquardt_moves_a_start_that_cannot_be_simulated():
    """A start where the model does not run (e.g. corners too soft to carry the housing)
    moves halfway to the fallback until it runs; a step into that region is rejected."""
    from washlab.machine.loop.lsq import levenberg_marquardt
    w = np.linspace(20.0, 120.0, 400)
    truth = np.log([60.0 ** 2, 12.0])
    meas = _resonance(truth, w)

    def evaluate(x):
        return None if x[0] < math.log(1500.0) else _resonance(x, w) - meas
    res = levenberg_marquardt(evaluate, np.log([400.0, 12.0]), np.log([1e2, 0.1]), np.log([1e5, 1e3]),
                              xtol=1e-4, max_sims=40, fallback=np.log([1e4, 20.0]))
    assert res["history"][0]["kind"] == "failed" and res["failed"]
    assert res["converged"] and res["polished"] == pytest.approx(truth, abs=1e-3)


def test_covariance_matches_the_linear_theory():
    from washlab.machine.loop.lsq import covariance
    rng = np.random.default_rng(4)
    n = 7 * 3000
    A = np.stack([np.sin(np.linspace(0, 40, n)), np.linspace(-1, 1, n)], axis=1)
    sigma = 0.3
    r = rng.normal(0.0, sigma, n)
    cov, info = covariance(A, r, 7)
    expect = np.sqrt(np.diag(sigma ** 2 * np.linalg.inv(A.T @ A)))
    assert np.sqrt(np.diag(cov)) == pytest.approx(expect, rel=0.1)
    assert info["tau_samples"] == pytest.approx(1.0, abs=0.15)
    # a correlated residual (a 20-sample running mean) inflates the covariance
    smooth = np.convolve(rng.normal(0.0, sigma, n), np.ones(20) / 20, mode="same")
    cov_s, info_s = covariance(A, smooth, 7)
    assert info_s["tau_samples"] > 10.0


def test_training_window_end():
    from washlab.machine.loop.lsq import training_end
    p, _ = _synthetic_pair(lambda t, s: s)
    end = training_end(p)
    assert end is not None and float(p.t[p.train][-1]) < end < float(p.t[p.hold][0]) + 0.05
    p.train = np.arange(p.t.size) % 2 == 0                      # interleaved: the whole run
    assert training_end(p) is None
