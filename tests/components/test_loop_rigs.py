"""The loop's registry and search on foot and bushing cycles (issue 9), fast: the elastic
element's dead zone, a known play added to library-model bushing cycles named and
recovered, the terms the foot and bushing laws already carry flagged not identifiable,
the shape-stability rule, and an acceleration that keeps no noise on short periods."""
import numpy as np
import pytest

from washlab.components.fitting.forward import CycleData, get_component
from washlab.components.fitting.fit import FitOptions, fit_model
from washlab.components.loop.effects import acceleration, dead_zone, get_effect
from washlab.components.loop.augmented import AugmentedProblem
from washlab.components.loop.candidate import Candidate, LoopOptions, duplicate_parameter
from washlab.components.loop.search import run_loop
from washlab.components.loop.selection import unstable_shape
from washlab.components.registry import get_model
from washlab.components.fitting.synthetic import FOOT_CAMPAIGN, synthetic_cycles

DEG = np.pi / 180


def test_dead_zone_opens_only_about_zero_deflection():
    z = np.array([[-3.0, -1.0, -0.4, 0.0, 0.3, 0.5, 2.0]])
    y, side = dead_zone(z, 0.5)
    np.testing.assert_allclose(y, [[-2.5, -0.5, 0.0, 0.0, 0.0, 0.0, 1.5]])
    np.testing.assert_array_equal(side, [[-1, -1, 0, 0, 0, 0, 1]])


def _bushing_cycles(play: float, noise: float = 1e-3, seed: int = 2) -> list[CycleData]:
    """Triangle sweeps (the static rig's) about both axes of a linear bushing behind a
    play; torque noise `noise` times its spread."""
    rng = np.random.default_rng(seed)
    K = {"x": 1600.0, "y": 160.0}
    out = []
    for i, (axis, amp) in enumerate((("x", 3.0), ("y", 5.0), ("x", 6.0), ("y", 6.0))):
        n, rate = 128, 3.0 * DEG
        u = np.arange(n) / n
        tri = np.where(u < 0.25, 4 * u, np.where(u < 0.75, 2 - 4 * u, 4 * u - 4))
        z = amp * DEG * tri
        dt = 4 * amp * DEG / rate / n
        y, side = dead_zone(z[None], 0.5 * play)
        torque = K[axis] * y[0] + 2.0
        torque = torque + noise * np.std(torque) * rng.standard_normal(n)
        out.append(CycleData(f"b{i}", z, torque, dt, {"bushing_axis": f"{axis}'",
                                                      "bushing_type": "lower"}))
    return out


def test_play_added_to_bushing_cycles_is_named_and_recovered():
    play = 0.5 * DEG
    cycles = _bushing_cycles(play)
    fit = fit_model("bushing", "bushing", cycles, options=FitOptions(loo=False))
    res = run_loop("bushing", fit.spec, fit.values, fit.vary, cycles, list(range(4)),
                   noise_E_j={c.name: 1e-3 for c in cycles})
    assert [a.effect.name for a in res["accepted"]] == ["elastic_backlash"], [
        (c.effect.name, c.reason) for c in res["candidates"]]
    # the law is the data's: only the noise stands between
    assert res["accepted"][0].values["elastic_play"] == pytest.approx(play, rel=0.02)


def test_clean_bushing_cycles_accept_nothing():
    cycles = _bushing_cycles(0.0)
    fit = fit_model("bushing", "bushing", cycles, options=FitOptions(loo=False))
    res = run_loop("bushing", fit.spec, fit.values, fit.vary, cycles, list(range(4)),
                   noise_E_j={c.name: 1e-3 for c in cycles})
    assert res["accepted"] == [] and res["status"] in ("noise floor", "unexplained")


@pytest.mark.parametrize("component, model, effect, term", [
    ("foot", "foot_maxwell", "missing_stiffness", "k0 z"),
    ("foot", "foot_maxwell", "missing_viscous", "c0 zdot"),
    ("foot", "foot_linear", "missing_stiffness", "k_z z"),
    ("bushing", "bushing", "missing_stiffness", "K theta"),
])
def test_terms_the_law_already_carries_are_flagged_not_identifiable(component, model,
                                                                      effect, term):
    if component == "foot":
        truth = {"k0": 6e5, "k1": 2e9, "k2": 0.0, "k3": 0.0, "k4": 5e5, "c1": 500.0,
                 "c0": 100.0} if model == "foot_maxwell" else {"k_z": 1e6, "c_z": 300.0}
        cycles = synthetic_cycles("foot", model, truth, FOOT_CAMPAIGN[:4], n_phase=64)
    else:
        cycles = _bushing_cycles(0.0)
    spec = get_model(get_component(component).family, model)
    fit = fit_model(component, spec, cycles, options=FitOptions(loo=False))
    eff = get_effect(effect)
    values = dict(fit.values, **{p.name: p.default for p in eff.params})
    prob = AugmentedProblem(get_component(component), spec, eff, cycles, values,
                            np.arange(len(cycles)))
    dup = duplicate_parameter(prob, values, eff, fit.vary)
    assert dup is not None and dup[0] == eff.linear[0], (term, dup)


def test_a_shape_parameter_that_moves_with_the_experiment_left_out_is_unstable():
    opts = LoopOptions()
    c = Candidate(get_effect("elastic_backlash"), 0.5, {})
    c.loo_spread = {"elastic_play": 0.4}
    assert unstable_shape(c, opts) == ("elastic_play", 0.4)
    c.loo_spread = {"elastic_play": 0.1}
    assert unstable_shape(c, opts) is None
    # a shape parameter the data leave loose (standard error beyond its value) may move
    # within 2 standard errors, not beyond (issue 24: a stiff contact's stiffness moved
    # 94-fold on leaving one test out, its standard error 107 times its value)
    k = Candidate(get_effect("contact_backlash"), 0.5, {})
    k.values = {"contact_gap": 1.4e-3, "contact_stiffness": 1.1e6}
    k.stderr = {"contact_gap": 5e-5, "contact_stiffness": 1.2e8}
    k.loo_spread = {"contact_gap": 0.03, "contact_stiffness": 94.0}
    assert unstable_shape(k, opts) is None
    k.loo_spread = {"contact_gap": 0.03, "contact_stiffness": 300.0}
    assert unstable_shape(k, opts) == ("contact_stiffness", 300.0)
    k.loo_spread = {"contact_gap": 0.3, "contact_stiffness": 1.0}   # a determined gap may not
    assert unstable_shape(k, opts) == ("contact_gap", 0.3)
    # nor one known to better than its size: a breakaway distance of 36 +- 22 um moving
    # 44 % (a clean 20 kN damper's model-form error after reversals, issue 24)
    b = Candidate(get_effect("breakaway"), 0.5, {})
    b.values = {"breakaway_force": 664.0, "breakaway_distance": 3.6e-5}
    b.stderr = {"breakaway_force": 24.0, "breakaway_distance": 2.2e-5}
    b.loo_spread = {"breakaway_force": 0.03, "breakaway_distance": 0.44}
    assert unstable_shape(b, opts) == ("breakaway_distance", 0.44)
    # an amplitude (linear) parameter may move: leaving out an end of a drift series does
    w = Candidate(get_effect("warmup"), 0.5, {})
    w.loo_spread = {"drift_per_experiment": 0.9}
    assert unstable_shape(w, opts) is None


def test_acceleration_of_a_short_resampled_period_keeps_no_noise_harmonics():
    """A 200 Hz foot cycle: 50 raw samples per period (10 kHz), laser noise 0.7 um and
    1 um steps on 0.05 mm, 8 periods averaged onto 128 phase points by interpolation, as
    the averaging stage does. The resampling smooths the upper harmonics away, so a noise
    floor read there would let the low noise harmonics through, each times k^2."""
    rng = np.random.default_rng(5)
    f, amp, rate, n_phase, periods = 200.0, 5e-5, 1e4, 128, 8
    t = np.arange(int(periods * rate / f)) / rate
    x = 2.8e-4 + amp * np.sin(2 * np.pi * f * t) + 0.7e-6 * rng.standard_normal(t.size)
    x = np.round(x / 1e-6) * 1e-6
    phase = (t * f) % 1.0
    k = np.floor(t * f).astype(int)
    grid = np.arange(n_phase) / n_phase
    z = np.mean([np.interp(grid, phase[k == p], x[k == p], period=1.0)
                 for p in range(periods)], axis=0)
    a = acceleration(z, 1.0 / (f * n_phase))
    expected = (2 * np.pi * f) ** 2 * amp
    assert 0.5 * np.ptp(a) == pytest.approx(expected, rel=0.05)
