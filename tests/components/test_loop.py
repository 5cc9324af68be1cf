"""Candidate-effect registry and residual search of the loop (issue 9), on synthetic
cycles of library models (fast): every registry entry, the play operator, a known effect
added to library-model cycles is named and recovered, a clean library campaign accepts
nothing."""
import numpy as np
import pytest

from washlab.components.fitting.forward import CycleData, evaluate_law, make_groups
from washlab.components.fitting.fit import FitOptions, fit_model
from washlab.components.loop.effects import (EFFECTS, MACHINE_CANDIDATES, effects_for,
                                             get_effect, play_operator, prepare, acceleration)
from washlab.components.errors import ModelInputError
from washlab.components.loop.signature import describe, signature
from washlab.components.loop.candidate import Candidate, LoopOptions, fit_candidate
from washlab.components.loop.search import run_loop
from washlab.components.registry import FAMILIES, get_model
from washlab.components.fitting.synthetic import STRUT_CAMPAIGN, synthetic_cycles

CAMPAIGN = [STRUT_CAMPAIGN[i] for i in (1, 3, 6, 8)]     # 3-12 mm, 2-13 Hz
TRUTH = {"F0": 20.0, "C": 300.0, "k_s": 2900.0, "force_offset": 5.0}
NOISE = 0.005


def _cycles(extra=None, seed=1):
    cycles = synthetic_cycles("strut", "bingham", TRUTH, CAMPAIGN, n_phase=128,
                              force_noise=NOISE, seed=seed)
    if extra is None:
        return cycles
    return [CycleData(c.name, c.z, c.force + extra(c), c.dt, c.conditions) for c in cycles]


def _loop(cycles, model="bingham"):
    fit = fit_model("strut", model, cycles, options=FitOptions(loo=False))
    noise = {c.name: NOISE for c in cycles}
    return run_loop("strut", fit.spec, fit.values, fit.vary, cycles, list(range(len(cycles))),
                    noise_E_j=noise)


SWITCHED_OFF_IN_THE_LIMIT = {"contact_backlash": {"contact_stiffness": 1e13},
                             "fixture_mode": {"fixture_frequency": 1e7}}


@pytest.mark.parametrize("name", list(EFFECTS))
def test_every_effect_entry_is_complete_and_switches_off(name):
    eff = EFFECTS[name]
    assert eff.description and eff.signature
    model_params = {p.name for fam in FAMILIES.values() for m in fam.values() for p in m.params}
    assert not set(eff.param_names) & model_params, "effect parameter names must be unique"
    assert set(eff.linear) <= set(eff.param_names)
    scales = {"amp_min": 2e-3, "amp_max": 2e-2, "v_min": 0.1, "v_max": 1.0,
              "f_min": 1.0, "f_max": 30.0, "force": 100.0, "force_peak": 200.0,
              "z_peak": 2e-2}
    for gp in eff.grid(scales):
        for k, v in gp.items():
            p = next(q for q in eff.params if q.name == k).resolve(scales)
            assert p.lower <= v <= p.upper
    # at its neutral values (0 for the linear ones) the augmented law is the base law
    spec = get_model("strut_damper", "bingham")
    cycles = _cycles()
    g = make_groups(cycles)[0]
    # the strut rig's spring and geometry: effects on the whole specimen see them
    values = {"F0": np.array([20.0]), "C": np.array([300.0]), "k_s": np.array([2900.0]),
              "z0": np.array([0.11]), "spring_length_mid": np.array([0.072])}
    off = {p.name: np.array([0.0 if p.name in eff.linear else p.default]) for p in eff.params}
    off.update({k: np.array([v]) for k, v in eff.neutral.items()})
    # effects that switch off only in a limit: a rigid contact, a mode far above the cycle
    off.update({k: np.array([v]) for k, v in SWITCHED_OFF_IN_THE_LIMIT.get(name, {}).items()})
    values.update(off)
    aux = prepare(g, np.arange(len(g.index)))
    base = evaluate_law(spec, values, g)
    got = eff.apply(lambda gg, vals=None: evaluate_law(spec, values if vals is None else vals, gg),
                    values, g, aux)
    if name in ("backlash", "elastic_backlash"):   # play 0: the contact can only push
        assert np.all(np.abs(got) <= np.abs(base) + 1e-9)
    elif name == "contact_backlash":
        # the end's rate by second-order backward differences (the base law takes the
        # spectral rate): 1 % of the force at 128 points per period
        np.testing.assert_allclose(got, base, atol=0.01 * np.abs(base).max())
    else:
        np.testing.assert_allclose(got, base, atol=1e-9)


def test_registry_lookup_and_machine_candidates_listed():
    with pytest.raises(ModelInputError, match="valid effects"):
        get_effect("gremlins")
    # per rig (docs/loop.md): the static bushing rig has no acceleration and one sweep rate
    # (no inertia, no viscous term), its play is an elastic element's; the preloaded foot
    # has no play, no stiction and no sliding rate law
    assert {e.name for e in effects_for("bushing")} == {"elastic_backlash",
                                                        "missing_stiffness", "warmup"}
    assert {e.name for e in effects_for("foot")} == {"inertia", "missing_stiffness",
                                                     "missing_viscous", "rubber_friction",
                                                     "warmup"}
    # the paper strut's seven and the six of real dampers (issues 18, 24)
    assert len(effects_for("strut_damper")) == 13
    assert set(MACHINE_CANDIDATES) == {"housing_mode", "unbalance", "sensor_error"}


def test_acceleration_of_a_noisy_cycle_keeps_no_amplified_noise():
    n, f = 128, 30.0
    t = np.arange(n) / (n * f)
    w = 2 * np.pi * f
    z = 2e-3 * np.sin(w * t) + 4e-5 * np.sin(2 * w * t)           # 2 % second harmonic
    noisy = z + 3e-7 * np.random.default_rng(0).standard_normal(n)
    exact = -w ** 2 * (2e-3 * np.sin(w * t) + 4 * 4e-5 * np.sin(2 * w * t))
    got = acceleration(noisy, 1.0 / (n * f))
    assert np.max(np.abs(got - exact)) < 0.01 * np.max(np.abs(exact))


def test_play_operator_follows_within_half_the_play():
    z = np.sin(2 * np.pi * np.arange(200) / 200)[None] * 1e-3
    y, side = play_operator(z, 0.2e-3)
    assert np.all(np.abs(y - z) <= 0.2e-3 + 1e-15)
    assert np.ptp(y) == pytest.approx(np.ptp(z) - 0.4e-3, rel=1e-2)
    # in the gap after each reversal the sponge stands still
    assert np.sum(side == 0) > 0 and np.all(np.diff(y[0])[side[0, 1:] == 0] == 0)
    y0, _ = play_operator(z, 0.0)
    np.testing.assert_allclose(y0, z)


def test_inertia_added_to_library_cycles_is_named_and_its_mass_recovered():
    def mass(c):
        a = -(2 * np.pi / (c.n * c.dt)) ** 2 * (c.z - c.z.mean())
        return 0.8 * a
    res = _loop(_cycles(mass))
    assert res["status"] == "accepted"
    assert [a.effect.name for a in res["accepted"]] == ["inertia"]
    assert res["accepted"][-1].values["moving_mass"] == pytest.approx(0.8, rel=0.05)
    loo_after = np.mean(list(res["accepted"][-1].loo_E_j.values()))
    assert loo_after < 0.5 * res["loo_base_E_M"]


def test_missing_viscous_term_found_when_the_base_lacks_it():
    res = _loop(_cycles(), model="coulomb")           # truth: Bingham, base: Coulomb
    assert res["status"] == "accepted"
    assert [a.effect.name for a in res["accepted"]] == ["missing_viscous"]
    best = res["accepted"][-1]
    assert best.values["c_extra"] == pytest.approx(TRUTH["C"], rel=0.1)


def test_a_stiffness_the_rig_spring_already_has_is_not_identifiable():
    cycles = _cycles()
    fit = fit_model("strut", "bingham", cycles, options=FitOptions(loo=False))
    cand = Candidate(get_effect("missing_stiffness"), 0.1, {"k_extra": 100.0})
    fit_candidate("strut", fit.spec, cand, fit.values, fit.vary, cycles,
                  list(range(len(cycles))), LoopOptions())
    assert cand.duplicate is not None and cand.duplicate[0] == "k_extra"
    visc = Candidate(get_effect("inertia"), 0.1, {"moving_mass": 0.1})
    fit_candidate("strut", fit.spec, visc, fit.values, fit.vary, cycles,
                  list(range(len(cycles))), LoopOptions())
    assert visc.duplicate is None          # m zddot differs with frequency: not in the span


def test_clean_library_campaign_accepts_nothing():
    res = _loop(_cycles())
    assert res["accepted"] == []
    assert res["status"] == "noise floor"
    assert all(not c.accepted for c in res["candidates"])


def test_signature_sees_reversal_and_acceleration():
    cycles = _cycles()
    # a residual of a few samples just after each upper reversal
    bump = {}
    for c in cycles:
        lo = int(np.argmax(c.z))
        r = np.zeros(c.n)
        r[(lo + np.arange(4)) % c.n] = -5.0
        bump[c.name] = -r
    sig = signature(cycles, {k: cycles[i].force - bump[k] for i, k in enumerate(bump)},
                    list(range(len(cycles))))
    assert sig["reversal_concentration"] > 3
    assert any("after reversals" in f for f in describe(sig))
    flat = signature(cycles, {c.name: c.force for c in cycles}, list(range(len(cycles))))
    assert describe(flat) == ["no dominant feature: the residual is spread over the cycle"]


def test_shape_profile_reports_the_sum_of_squares_of_the_values_it_returns():
    """An Iwan slider's F_fk is linear only while its element slips: the profile's one-step
    solve of the linear parameters over bound-sized probes mispredicted the sum of squares
    by 1000x, and the shape search then took values whose E_M was 28.7 % for ones of 1.7 %
    (the default grease campaign, docs/notes/loop-component.md)."""
    from washlab.components.fitting.forward import get_component
    from washlab.components.loop.augmented import AugmentedProblem
    from washlab.components.loop.uncertainty import profile

    def grease(c):                                  # a shear-thinning rate term, q = 0.65
        v = (np.roll(c.z, -1) - np.roll(c.z, 1)) / (2 * c.dt)
        return 60.0 * np.sign(v) * np.abs(v) ** 0.65
    cycles = synthetic_cycles("strut", "iwan", {"k_s": 2900.0}, CAMPAIGN, n_phase=128,
                              force_noise=NOISE, seed=1)
    cycles = [CycleData(c.name, c.z, c.force + grease(c), c.dt, c.conditions) for c in cycles]
    fit = fit_model("strut", "iwan", cycles, options=FitOptions(loo=False))
    values = dict(fit.values, c_rate=60.0, q_rate=0.65)
    prob = AugmentedProblem(get_component("strut"), fit.spec, get_effect("rate_dependence"),
                            cycles, values, list(range(len(cycles))))
    prob.vary.update({n: bool(fit.vary.get(n, prob.vary[n])) for n in fit.values})
    trials = np.array([0.9, 1.0, 1.1]) * values["q_rate"]
    ss, fits = profile(prob, values, "q_rate", trials)
    actual = np.array([np.sum(prob.residuals(prob.batch_of([f])) ** 2) for f in fits])
    assert ss == pytest.approx(actual, rel=1e-9)
    held = np.array([np.sum(prob.residuals(prob.batch_of([dict(values, q_rate=t)])) ** 2)
                     for t in trials])
    assert np.all(ss <= held * (1 + 1e-12))       # the solve never makes a trial worse


def test_a_gap_composed_with_a_servo_lag_is_closed_by_the_delayed_rod():
    """contact_backlash steps the base law itself, so composed after actuator_lag it goes
    inside the lag: the rod that closes the gap is the delayed one. (Composed on the
    outside it dropped the lag: on issue 24's real damper the loop's second round then
    fitted the gap without the accepted 32 ms lag and read held-out E_M 7.8 -> 16.1 %.)"""
    import dataclasses
    from washlab.components.loop.effect_base import periodic_shift
    from washlab.components.loop.effects import compose
    spec = get_model("strut_damper", "bingham")
    g = make_groups(_cycles())[0]
    values = {"F0": np.array([20.0]), "C": np.array([300.0]), "k_s": np.array([0.0]),
              "z0": np.array([0.11]), "spring_length_mid": np.array([0.072]),
              "actuator_delay": np.array([4e-3]), "contact_gap": np.array([1e-3]),
              "contact_stiffness": np.array([1e5])}
    aux = {**prepare(g, np.arange(len(g.index))), "law": spec}

    def law(gg, vals=None):
        return evaluate_law(spec, values if vals is None else vals, gg)

    both = compose(get_effect("actuator_lag"), get_effect("contact_backlash"))
    assert both.steps_base_law
    got = both.apply(law, values, g, aux)
    n = g.z.shape[-1]
    frac = np.full((1, g.z.shape[0]), 4e-3) / (n * g.dt[None, :])
    lagged = dataclasses.replace(g, z=periodic_shift(g.z, frac)[0], v=periodic_shift(g.v, frac)[0])
    expected = get_effect("contact_backlash").apply(law, values, lagged, aux)
    np.testing.assert_allclose(got, expected, rtol=1e-12, atol=1e-9)
    # and the lag is there: the gap alone on the recorded rod differs by far more
    alone = get_effect("contact_backlash").apply(law, values, g, aux)
    assert np.max(np.abs(alone - got)) > 0.05 * np.max(np.abs(got))
    with pytest.raises(ModelInputError, match="both step the base law"):
        compose(both, get_effect("contact_backlash"))
