"""Scale-free identification (issue 24): no bound or start of any model is sized for one
specimen, so a 20 N damper and a 50 kN one fit alike.

- every fixed bound of the registry is a physical limit (0, infinity) or belongs to a
  dimensionless parameter; every data-scaled bound has its parameter's unit;
- the global start never reads a varying parameter's default;
- the same campaign at three force, stroke and time scales (20 N at 0.6-4 mm and
  0.2-1.3 Hz, 1 kN at 3-20 mm and 2-13 Hz, 50 kN at 6-40 mm and 4.6-30 Hz) fits every
  model of every family to the same E_M, with no parameter on a bound and the values
  scaling as their units say;
- a value forced onto a bound (a truth the model cannot describe) is named.
"""
import doctest
import math
import re
from collections import Counter

import numpy as np
import pytest

from washlab.components import params
from washlab.components.fitting import specimen
from washlab.components.fitting.fit import FitOptions, fit_model
from washlab.components.fitting.forward import COMPONENTS, get_component
from washlab.components.fitting.global_start import linear_starts
from washlab.components.fitting.problem import Problem
from washlab.components.fitting.synthetic import (BUSHING_CAMPAIGN, FOOT_CAMPAIGN,
                                                  STRUT_CAMPAIGN, synthetic_cycles)
from washlab.components.params import Scaled
from washlab.components.published import published
from washlab.components.registry import DAMPERS, FAMILIES, get_model

FAST = FitOptions(loo=False)
# 250 phase points: no sample falls on a reversal, where a Coulomb force's sign would be
# decided by the rounding of a zero velocity (which differs from scale to scale)
N_PHASE = 250

# dimensions (force F, displacement L, time T) of the data scales; on the bushing rig the
# force is a torque and the displacement an angle
SCALE_DIMS = {"force": {"F": 1}, "force_peak": {"F": 1}, "amp_min": {"L": 1},
              "amp_max": {"L": 1}, "z_peak": {"L": 1}, "v_min": {"L": 1, "T": -1},
              "v_max": {"L": 1, "T": -1}, "f_min": {"T": -1}, "f_max": {"T": -1}}


def dims(unit: str, family: str) -> Counter:
    """(F, L, T) exponents of a parameter-table unit ("N s/m", "1/m", "N m/rad")."""
    text = unit.replace("N m", "F").replace("rad", "L") if family == "bushing" else unit
    out: Counter = Counter()
    num, _, den = text.partition("/")
    for part, sign in ((num, 1), (den, -1)):
        for tok in part.split():
            m = re.fullmatch(r"(N|F|m|L|s|1)(?:\^(-?\d+|n))?", tok)
            assert m, (unit, tok)
            base = {"N": "F", "F": "F", "m": "L", "L": "L", "s": "T", "1": None}[m.group(1)]
            if base:   # 1/m^n of Bouc-Wen: n = 1, the held value its bounds are sized for
                out[base] += sign * (1 if m.group(2) in (None, "n") else int(m.group(2)))
    return Counter({k: v for k, v in out.items() if v})


def scaled_dims(bound: Scaled) -> Counter:
    out: Counter = Counter()
    for name, power in bound.powers:
        for k, v in SCALE_DIMS[name].items():
            out[k] += v * power
    return Counter({k: v for k, v in out.items() if v})


def _rows():
    for family, models in FAMILIES.items():
        for spec in models.values():
            for p in spec.params:
                yield family, spec.name, p
    for comp in COMPONENTS.values():
        for p in comp.rig_params:
            yield comp.family, comp.name, p


@pytest.mark.parametrize("family,owner,p", list(_rows()), ids=lambda x: getattr(x, "name", x))
def test_no_bound_is_a_number_sized_for_one_specimen(family, owner, p):
    for bound in (p.lower, p.upper):
        if isinstance(bound, Scaled):
            assert scaled_dims(bound) == dims(p.unit, family), (owner, p.name, str(bound))
        else:
            # a physical limit, or a bound of a dimensionless (gauge, exponent) parameter
            assert bound in (0.0, math.inf, -math.inf) or not dims(p.unit, family), \
                (owner, p.name, bound)


def _cases():
    strut = [("strut", m, _damper_truth(m), STRUT_CAMPAIGN) for m in DAMPERS]
    foot = [("foot", "foot_maxwell", dict(published("table_7", "foot").params), FOOT_CAMPAIGN),
            ("foot", "foot_linear", dict(published("section_4_2", "foot_linear").params,
                                         k_z=2.5 * 987e3), FOOT_CAMPAIGN)]
    # the damping the static rig cannot measure is held at the table's value, in the
    # truth as in the fit
    K = published("table_7", "bushing_lower").params
    bushing = [("bushing", "bushing", {"K_x": K["K_x"], "K_y": K["K_y"], "torque_offset": 0.2},
                BUSHING_CAMPAIGN)]
    return strut + foot + bushing


def _damper_truth(model):
    return dict(published("section_4_2", model).params, k_s=2900.0, force_offset=1.5)


def _conditions(component, campaign, length_scale=1.0):
    if component == "strut":     # the paper's strut, declared at the campaign's scale
        return [{"spring": "strut_spring", "spring_unloaded_length": 0.110 * length_scale,
                 "spring_length_mid": 0.072 * length_scale}] * len(campaign)
    if component == "bushing":
        return [{"bushing_axis": a} for a in ("x'", "y'")]
    return None


@pytest.mark.parametrize("component,model,truth,campaign", _cases(), ids=lambda x: x
                         if isinstance(x, str) else "")
def test_the_global_start_reads_no_default(component, model, truth, campaign):
    """Every varying parameter's start comes from the data: with every default replaced
    by NaN the global start gives the same, finite, candidates."""
    cycles = synthetic_cycles(component, model, truth, campaign, n_phase=64, seed=1,
                              conditions=_conditions(component, campaign))
    spec = get_model(get_component(component).family, model)
    plain = Problem(get_component(component), spec, cycles)
    blind = Problem(get_component(component), spec, cycles)
    blind.values.update({n: float("nan") for n in blind.values if blind.vary[n]})
    a, b = linear_starts(plain), linear_starts(blind)
    assert all(np.isfinite(v) for v in b[0][1].values())
    assert [e for e, _ in a] == [e for e, _ in b]
    assert a[0][1] == b[0][1]


# force, length and time scales against the paper's rig: 20 N, 1 kN, 50 kN
SCALES = {"20N": (1.0, 0.2, 10.0), "1kN": (50.0, 1.0, 1.0), "50kN": (2500.0, 2.0, 1 / 2.3)}


def _unit_of(component, model, name):
    comp = get_component(component)
    for spec in [get_model(comp.family, model)] + comp.companion_specs():
        if name in spec.param_names:
            return spec.family, spec.param(name).unit
    return comp.family, next(p.unit for p in comp.rig_params if p.name == name)


def _factor(component, model, name, s):
    family, unit = _unit_of(component, model, name)
    d = dims(unit, family)
    sF, sL, sT = s
    return sF ** d["F"] * sL ** d["L"] * sT ** d["T"]


def _fit_at(component, model, truth, campaign, key):
    s = SCALES[key]
    _, sL, sT = s
    if component == "bushing":   # an angle has no scale, a static sweep no time scale
        s, sL, sT = (s[0], 1.0, 1.0), 1.0, 1.0
    truth = {n: v * _factor(component, model, n, s) for n, v in truth.items()}
    camp = [(a * sL, f / sT, m * sL) for a, f, m in campaign]
    cycles = synthetic_cycles(component, model, truth, camp, seed=11, n_phase=N_PHASE,
                              conditions=_conditions(component, camp, sL))
    start = {"A": truth["A"]} if model == "bouc_wen" else None    # the held gauge
    return fit_model(component, model, cycles, options=FAST, start=start), s


# the same relative error at every scale: the problems are the same up to units, so the
# fits differ by the solver's rounding only; the Iwan elements trade against each other
# on a flat valley where rounding picks another point of it (their E_M agree to 1 %)
SAME_E_M = {"iwan": 0.01}


@pytest.mark.parametrize("component,model,truth,campaign", _cases(), ids=lambda x: x
                         if isinstance(x, str) else "")
def test_a_20_N_and_a_50_kN_specimen_fit_alike(component, model, truth, campaign):
    fits = {key: _fit_at(component, model, truth, campaign, key) for key in SCALES}
    ref, _ = fits["1kN"]
    for key, (fit, s) in fits.items():
        assert fit.success, key
        assert fit.at_bound == {}, (key, fit.notes)
        assert fit.E_M == pytest.approx(ref.E_M, rel=SAME_E_M.get(model, 1e-4)), key
        assert fit.E_M < 0.05, key          # noise is 1 % of the force spread
        if model in ("iwan", "bouc_wen"):
            continue     # their parameters trade (test_roundtrip checks what is determined)
        for name, value in fit.values.items():
            if not fit.vary[name]:
                continue     # held at its table value (or the declared geometry: above)
            expected = ref.values[name] * _factor(component, model, name, s) / \
                _factor(component, model, name, SCALES["1kN"])
            assert value == pytest.approx(expected, rel=1e-3, abs=1e-9 * abs(expected) + 1e-300), \
                (key, name)


def test_a_truth_the_model_cannot_describe_is_named_by_its_error_and_its_elements():
    """A spring-less specimen that is a pure spring (Bouc-Wen without its rates: the
    hysteretic variable follows z) fitted with an Iwan model: every element must slip in
    at least one experiment (the slip displacement at most the largest half stroke), so
    the element that carries the spring ends where it slips in none, at the largest
    experiment's turning point (within 0.5 % of the largest half stroke); the fit misses
    the other experiments' force by more than half its spread, which the error says, and
    the others and the dashpot switch off."""
    none = [{"spring": "none"}] * len(STRUT_CAMPAIGN)
    cycles = synthetic_cycles("strut", "bouc_wen", {"c": 0.0, "alpha": 1e4, "beta": 0.0,
                                                    "gamma": 0.0, "force_offset": 5.0},
                              STRUT_CAMPAIGN, seed=3, conditions=none, n_phase=N_PHASE)
    fit = fit_model("strut", "iwan", cycles, options=FAST)
    assert fit.E_M > 0.5
    slips = {k: fit.values[f"F_f{k}"] / fit.values[f"k_{k}"] for k in range(1, 6)
             if fit.values[f"k_{k}"] > 0}
    carrier = max(slips, key=lambda k: fit.values[f"F_f{k}"])
    assert slips[carrier] == pytest.approx(fit.scales["amp_max"], rel=5e-3)
    assert fit.values[f"k_{carrier}"] == pytest.approx(1e4, rel=0.05)
    # a term the data do not need goes to its lower bound 0 and is named as switched off
    coulomb = synthetic_cycles("strut", "coulomb", {"F0": 300.0, "force_offset": 5.0},
                               STRUT_CAMPAIGN, seed=3, conditions=none, n_phase=N_PHASE)
    fit = fit_model("strut", "bingham", coulomb, options=FAST)
    # listed as switched off, not as on a bound: 0 ends the law's domain, no range held it
    assert fit.at_bound == {} and fit.switched_off == ["C"]
    assert any(n.startswith("C = ") and "switched this term off" in n for n in fit.notes)
    assert fit.values["F0"] == pytest.approx(300.0, rel=0.01)


def test_the_examples_of_the_parameter_tables_and_the_specimen_hold():
    for module in (params, specimen):
        result = doctest.testmod(module, verbose=False)
        assert result.attempted > 0 and result.failed == 0, module.__name__
