"""Round trips (STYLE.md): cycles generated from the paper's own parameter values
(Section 4.2; Tables 5, 6, 7 from data/published/paper.toml) plus noise are fitted back.

The fitter is never given the truth: its start comes from the parameter tables' defaults
and its own global start (grid + linear solve). Noise: 1 % of the force spread and 0.1 %
of the stroke on the displacement, white, per sample (`synthetic_cycles`). Tolerances
are stated per test; where a model's individual parameters are not identifiable from
loops (the Iwan elements, the polynomial terms of K(z)), the test checks what the data do
determine (the force over the cycles, sums, curves).
"""
import numpy as np
import pytest

from washlab.components.fitting.fit import FitOptions, fit_model
from washlab.components.published import published
from washlab.components.registry import get_model
from washlab.components.fitting.synthetic import (BUSHING_CAMPAIGN, FOOT_CAMPAIGN, STRUT_CAMPAIGN,
                                          synthetic_cycles, true_forces)
from washlab.components.laws.feet import foot_elastic

FAST = FitOptions(loo=False)
SPRING = published("table_5", "strut_spring").params


def _strut_truth(entry, set_name="section_4_2"):
    truth = dict(published(set_name, entry).params)
    truth.update(k_s=SPRING["k_s"], force_offset=1.5)
    return truth


def _fit_strut(model, truth, start=None):
    cycles = synthetic_cycles("strut", model, truth, STRUT_CAMPAIGN, seed=11)
    spec = get_model("strut_damper", model)
    for name in spec.param_names:     # the fitter's table start is not the truth
        if spec.param(name).vary:
            assert spec.param(name).default != pytest.approx(truth[name], rel=0.05)
    fit = fit_model("strut", model, cycles, start=start, options=FAST)
    return cycles, fit


def _common_strut_checks(fit, truth):
    assert fit.success
    assert fit.values["k_s"] == pytest.approx(truth["k_s"], rel=0.02)
    assert fit.values["force_offset"] == pytest.approx(truth["force_offset"], abs=1.0)
    assert fit.E_M < 0.08


@pytest.mark.parametrize("model,rel", [("coulomb", 0.02), ("bingham", 0.03),
                                       ("arctan", 0.05), ("haversine", 0.05)])
def test_stateless_dampers_round_trip(model, rel):
    truth = _strut_truth(model)
    _, fit = _fit_strut(model, truth)
    _common_strut_checks(fit, truth)
    for name in get_model("strut_damper", model).param_names:
        assert fit.values[name] == pytest.approx(truth[name], rel=rel), name


@pytest.mark.parametrize("entry", ["damper_LF", "damper_RB"])
def test_table_6_haversine_dampers_round_trip(entry):
    truth = _strut_truth(entry, "table_6")
    _, fit = _fit_strut("haversine", truth)
    _common_strut_checks(fit, truth)
    for name in ("F0", "C", "v_sat"):
        assert fit.values[name] == pytest.approx(truth[name], rel=0.05), name


def test_bouc_wen_round_trip():
    """A is the gauge of Eq. (8) (held): the paper's 10.6 is given as the held value. The
    data determine c, the loading rate beta + gamma and the saturated hysteretic force
    alpha A / (beta + gamma), and the force over the cycles; the unloading rate
    beta - gamma hardly matters at these strokes (the fit reaches a lower E_M than the
    truth with beta - gamma a third off), so it is not checked."""
    truth = _strut_truth("bouc_wen")
    cycles, fit = _fit_strut("bouc_wen", truth, start={"A": truth["A"]})
    _common_strut_checks(fit, truth)
    v = fit.values
    assert v["A"] == truth["A"]
    assert v["c"] == pytest.approx(truth["c"], rel=0.03)
    assert v["beta"] + v["gamma"] == pytest.approx(truth["beta"] + truth["gamma"], rel=0.10)
    assert v["alpha"] * v["A"] / (v["beta"] + v["gamma"]) == pytest.approx(
        truth["alpha"] * truth["A"] / (truth["beta"] + truth["gamma"]), rel=0.03)
    for c, f_true in zip(cycles, true_forces("strut", "bouc_wen", truth, cycles)):
        rms = np.sqrt(np.mean((fit.model_force[c.name] - f_true) ** 2))
        assert rms < 0.03 * np.std(f_true), c.name   # 3 % of the force spread


def test_iwan_round_trip():
    """Five Jenkins elements can be traded against each other; the data fix the force
    over the cycles, the total slip force and the dashpot."""
    truth = _strut_truth("iwan")
    cycles, fit = _fit_strut("iwan", truth)
    _common_strut_checks(fit, truth)
    clean = true_forces("strut", "iwan", truth, cycles)
    for c, f_true in zip(cycles, clean):
        rms = np.sqrt(np.mean((fit.model_force[c.name] - f_true) ** 2))
        assert rms < 0.03 * np.std(f_true), c.name   # 3 % of the force spread
    total = lambda p: sum(p[f"F_f{k}"] for k in range(1, 6))
    assert total(fit.values) == pytest.approx(total(truth), rel=0.03)
    assert fit.values["c0"] == pytest.approx(truth["c0"], rel=0.03)


def test_maxwell_foot_round_trip():
    """Table 7 foot. Over the compressions of a campaign (0.16-0.40 mm) the cubic K(z) is
    determined as a curve, not term by term."""
    truth = dict(published("table_7", "foot").params)
    cycles = synthetic_cycles("foot", "foot_maxwell", truth, FOOT_CAMPAIGN, seed=5)
    fit = fit_model("foot", "foot_maxwell", cycles, options=FAST)
    assert fit.success and fit.E_M < 0.03
    z = np.linspace(0.16e-3, 0.40e-3, 50)
    curve = lambda p: foot_elastic(z, **{k: p[k] for k in ("k0", "k1", "k2", "k3")})   # z K(z)
    assert np.max(np.abs(curve(fit.values) - curve(truth))) < 0.02 * np.ptp(curve(truth))
    for name, rel in (("k4", 0.10), ("c1", 0.10), ("c0", 0.03)):
        assert fit.values[name] == pytest.approx(truth[name], rel=rel), name
    for name in ("k_x", "k_y", "c_x", "c_y"):        # lateral: not fitted on this rig
        assert not fit.vary[name]


def test_linear_foot_round_trip():
    truth = dict(published("section_4_2", "foot_linear").params)
    truth["k_z"] *= 2.5     # a tangent stiffness keeps the compression of the campaign
    cycles = synthetic_cycles("foot", "foot_linear", truth, FOOT_CAMPAIGN, seed=6)
    fit = fit_model("foot", "foot_linear", cycles, options=FAST)
    assert fit.values["k_z"] == pytest.approx(truth["k_z"], rel=0.02)
    assert fit.values["c_z"] == pytest.approx(truth["c_z"], rel=0.05)


@pytest.mark.parametrize("entry", ["bushing_lower", "bushing_upper"])
def test_bushing_round_trip(entry):
    """Table 7 bushings: static stiffness about x' and y' from one slow sweep each."""
    truth = dict(published("table_7", entry).params, torque_offset=0.2)
    cond = [{"bushing_axis": "x'"}, {"bushing_axis": "y'"}]
    cycles = synthetic_cycles("bushing", "bushing", truth, BUSHING_CAMPAIGN, seed=7,
                              conditions=cond)
    fit = fit_model("bushing", "bushing", cycles, options=FAST)
    assert fit.values["K_x"] == pytest.approx(truth["K_x"], rel=0.02)
    assert fit.values["K_y"] == pytest.approx(truth["K_y"], rel=0.02)
    assert not fit.vary["C_x"] and not fit.vary["C_y"]
