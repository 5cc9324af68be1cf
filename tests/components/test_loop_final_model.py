"""The loop's final model (components/loop/search.py `final_model`): an effect accepted in
an earlier round stays unless the model without it predicts the held-out experiments as
well. On synthetic cycles of library strut models (fast): a needed effect is kept even
where the drop test's standard-error screen is told to doubt every effect, and an effect
the truth does not have is dropped by the held-out comparison."""
import numpy as np
import pytest

from washlab.components.fitting.fit import FitOptions, fit_model
from washlab.components.fitting.synthetic import STRUT_CAMPAIGN, synthetic_cycles
from washlab.components.fitting.forward import CycleData
from washlab.components.loop.candidate import Candidate, LoopOptions, fit_candidate
from washlab.components.loop.effects import get_effect
from washlab.components.loop.search import final_model

CAMPAIGN = [STRUT_CAMPAIGN[i] for i in (1, 3, 6, 8)]     # 3-12 mm, 2-13 Hz
TRUTH = {"F0": 20.0, "C": 300.0, "k_s": 2900.0, "force_offset": 5.0}
MASS = 0.8


def _cycles():
    cycles = synthetic_cycles("strut", "bingham", TRUTH, CAMPAIGN, n_phase=128,
                              force_noise=0.005, seed=3)

    def inertia(c):
        return -MASS * (2 * np.pi / (c.n * c.dt)) ** 2 * (c.z - c.z.mean())
    return [CycleData(c.name, c.z, c.force + inertia(c), c.dt, c.conditions) for c in cycles]


def _rounds(base_model, first, estimate, opts):
    """Round 1 fits `first` on the base; round 2 fits inertia on top of it, jointly."""
    cycles = _cycles()
    order = list(range(len(cycles)))
    fit = fit_model("strut", base_model, cycles, options=FitOptions(loo=False))
    one = Candidate(get_effect(first), 0.5, estimate, round=1)
    fit_candidate("strut", fit.spec, one, fit.values, fit.vary, cycles, order, opts)
    two = Candidate(get_effect("inertia"), 0.5, {"moving_mass": 0.1}, round=2)
    rest = {n: x for n, x in one.values.items() if n not in two.estimate}
    fit_candidate("strut", fit.spec, two, rest, fit.vary, cycles, order, opts,
                  one.composite)
    return fit, cycles, order, one, two


def test_an_effect_the_held_out_experiments_need_is_kept_whatever_its_standard_errors():
    # truth: Bingham + a moving mass; base: Coulomb, so the viscous term is a real missing
    # effect. drop_sigma at 1e9 makes the standard-error screen doubt every effect: the
    # held-out comparison alone decides (the rule before it dropped by that screen alone)
    opts = LoopOptions(drop_sigma=1e9)
    fit, cycles, order, one, two = _rounds("coulomb", "missing_viscous", {"c_extra": 100.0},
                                           opts)
    assert one.values["c_extra"] == pytest.approx(TRUTH["C"], rel=0.2)
    final, dropped = final_model("strut", fit.spec, [one, two], fit.vary, cycles, order, opts)
    assert dropped == []
    assert final is two
    assert "kept:" in one.reason and "without it the held-out E_M is" in one.reason
    # the reason's figures are the comparison made: without the viscous term far worse
    without, with_ = (float(x) for x in _percentages(one.reason))
    assert without > 2 * with_


def test_an_effect_the_truth_lacks_is_dropped_by_the_held_out_comparison():
    # truth: Bingham + a moving mass on a Bingham base; round 1 took a friction asymmetry
    # the truth does not have (symmetric friction): inertia's joint fit leaves it at 0
    opts = LoopOptions(drop_sigma=1e9)
    fit, cycles, order, one, two = _rounds("bingham", "asymmetric_friction",
                                           {"friction_asymmetry": 0.05}, opts)
    final, dropped = final_model("strut", fit.spec, [one, two], fit.vary, cycles, order, opts)
    assert dropped == [one] and not one.accepted
    assert "dropped:" in one.reason
    assert final is not two and final.effect.name == "inertia"
    assert "friction_asymmetry" not in final.values
    assert final.values["moving_mass"] == pytest.approx(MASS, rel=0.05)
    loo = np.mean(list(final.loo_E_j.values()))
    assert loo <= np.mean(list(two.loo_E_j.values()))


def _percentages(text: str) -> list[str]:
    import re
    tail = text.split("without it the held-out E_M is")[1]
    return re.findall(r"([0-9.]+) %", tail)[:2]
