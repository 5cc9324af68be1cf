"""The base parameters an accepted machine-level effect interacts with (issue 18):
which are free, how a spec takes them, how they are chosen from data (no spin run here:
the paper machine's records and synthetic sensitivity columns). The spin-run case, an
extra unbalance fitted on a variant whose strut springs are 15 % stiff:
test_loop_machine_base_refit.py."""
from types import SimpleNamespace

import numpy as np
import pytest

from washlab.components.registry import get_model
from washlab.machine.loop import base_params as bp

from machine_helpers import paper_spec


def test_free_base_params_are_the_records_varying_parameters_once_per_record():
    spec = paper_spec()
    free = bp.free_base_params(spec)
    names = [q.name for q in free]
    assert len(names) == len(set(names))
    feet = [q for q in free if q.group == "foot_*"]
    assert {q.param for q in feet} == {p.name for p in get_model("foot", spec.components["foot_LF"].model).params
                                       if p.vary and spec.components["foot_LF"].params[p.name] != 0.0}
    assert feet[0].slots == ("foot_LF", "foot_LB", "foot_RF", "foot_RB")
    # a held parameter (Param.vary False) is never free: the bushings' dampings, the feet's lateral laws
    assert not any(q.param in ("C_x", "C_y", "k_x", "c_x") for q in free)
    for q in free:
        assert q.lower < 0.0 < q.upper and q.lower >= -bp.BOX and q.upper <= bp.BOX


def test_with_base_sets_the_value_on_every_slot_of_the_record():
    spec = paper_spec()
    free = bp.free_base_params(spec)
    k0 = next(q for q in free if q.name == "base:foot_*.k0")
    moved = bp.with_base(spec, [k0], [0.2])
    for slot in k0.slots:
        assert moved.components[slot].params["k0"] == pytest.approx(1.2 * spec.components[slot].params["k0"])
        assert moved.components[slot].params["k1"] == spec.components[slot].params["k1"]
    assert spec.components["foot_LF"].params["k0"] == k0.nominal            # the spec itself unchanged


def test_records_whose_slots_mask_alike_keep_names_of_their_own():
    """The front struts on one spring record and the back ones on another are two groups
    whose slots both mask to strut_*.spring: each is named by its slots, and no name is
    shared (a shared name merged the two parameters in the refit's vector)."""
    import dataclasses
    spec = paper_spec()
    # where one record holds all four, the masked name stands
    assert "base:strut_*.spring.k_s" in [q.name for q in bp.free_base_params(spec)]
    comps = dict(spec.components)
    back = comps["strut_LB.spring"]
    other = dataclasses.replace(back, params={k: 1.1 * v for k, v in back.params.items()})
    comps["strut_LB.spring"] = comps["strut_RB.spring"] = other
    free = bp.free_base_params(dataclasses.replace(spec, components=comps))
    names = [q.name for q in free]
    assert len(names) == len(set(names)), names
    springs = {q.slots for q in free if q.param == "k_s"}
    assert springs == {("strut_LF.spring", "strut_RF.spring"), ("strut_LB.spring", "strut_RB.spring")}
    assert "base:strut_LF.spring+strut_RF.spring.k_s" in names


def _columns(seed=3, n=4000):
    rng = np.random.default_rng(seed)
    t = np.linspace(0, 4, n)
    J_e = np.stack([np.sin(7 * t) * t, np.cos(3 * t)], axis=1)
    return rng, t, J_e


def test_interaction_needs_a_correlation_and_a_residual_that_asks_for_the_parameter():
    rng, t, J_e = _columns()
    other = np.sin(23 * t + 1.0)                                   # a column of its own shape
    other /= np.linalg.norm(other)
    # partly the effects' shape: R = 0.8 on their span (other is nearly orthogonal to it)
    mixed = 0.8 * J_e[:, 0] / np.linalg.norm(J_e[:, 0]) + 0.6 * other
    noise = 1e-3 * rng.normal(0, 1.0 / np.sqrt(t.size), t.size)
    sigma = np.array([1e-5, 1e-5])
    # the residual a base parameter off by 0.05 leaves, at the effects' best fit without it
    for col, corr_min, corr_max in ((mixed, 0.78, 0.82), (other, 0.0, 0.1)):
        r = 0.05 * col + noise
        d = np.linalg.lstsq(J_e, r, rcond=None)[0]               # the effects absorb what they can
        r_fit = r - J_e @ d
        got = bp.interaction(J_e, col, r_fit, sigma)
        assert corr_min <= got["correlation"] <= corr_max
        if col is mixed:
            # freed, it takes back what the effects had absorbed
            assert got["shift_sigma"] > 10 and got["base_step_internal"] == pytest.approx(-0.05, rel=0.05)
        else:
            assert got["shift_sigma"] < 1.0
    # the same correlated column where the residual does not ask for it: no shift
    assert bp.interaction(J_e, mixed, noise, sigma)["shift_sigma"] < 2.0
    # a column the effects explain to R > 0.95 (here 0.98) cannot be told from them
    assert not bp.interaction(J_e, J_e @ [0.3, -2.0] + 0.2 * other * np.linalg.norm(J_e @ [0.3, -2.0]), noise, sigma)["identifiable"]


def test_choose_frees_the_cause_not_a_stand_in_and_respects_the_limits():
    """Forward selection on the residual removed: the parameter that caused the residual is
    freed first, a stand-in correlated with it is then not separable beside it."""
    rng, t, J_e = _columns()
    unit = lambda v: v / np.linalg.norm(v)
    e0 = unit(J_e[:, 0])
    own = [unit(np.sin(f * t + p)) for f, p in ((23, 1.0), (31, 0.3), (41, 2.0))]
    cause = unit(0.7 * e0 + 0.7 * own[0])
    stand_in = unit(0.75 * e0 + 0.6 * own[0] + 0.25 * own[1])      # R 0.98 on [effects, cause]
    other = unit(0.6 * e0 + 0.8 * own[2])                            # interacts, the residual does not ask
    weak = unit(0.1 * e0 + own[1])                                   # R 0.1: does not interact
    J_b = np.column_stack([stand_in, cause, other, weak])
    r = 0.05 * cause + 1e-4 * rng.normal(0, 1.0 / np.sqrt(t.size), t.size)
    d = np.linalg.lstsq(J_e, r, rcond=None)[0]
    r = r - J_e @ d                                                  # the effects fitted without it
    sigma = np.array([1e-5, 1e-5])
    options = SimpleNamespace(joint_base_max=2, joint_base_min_correlation=0.3, joint_base_min_shift=2.0)
    screened = [{"name": n} for n in ("stand_in", "cause", "other", "weak")]
    chosen = bp.choose(J_e, J_b, r, sigma, screened, options)
    assert chosen == [1], screened
    by = {s["name"]: s for s in screened}
    assert by["stand_in"]["shift_sigma"] > 2 and "not separable" in by["stand_in"]["reason"]
    assert "correlation" in by["weak"]["reason"] and "standard errors" in by["other"]["reason"]
    assert by["cause"]["chosen"] and by["cause"]["chosen_round"] == 1 and by["cause"]["gain"] > 0.9
    none = [{"name": n} for n in ("stand_in", "cause", "other", "weak")]
    assert bp.choose(J_e, J_b, r, sigma, none, SimpleNamespace(**{**options.__dict__, "joint_base_max": 0})) == []
    assert not any(s["chosen"] for s in none)
