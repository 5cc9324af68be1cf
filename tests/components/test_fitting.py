"""The fitter's own behaviour: Eq. (19) objective, leave-one-out, bad input, data handling."""
import types

import numpy as np
import pytest

from washlab.components.fitting.forward import CycleData, denoised_velocity, get_component
from washlab.components.errors import ModelInputError
from washlab.components.fitting.fit import FitOptions, fit_model
from washlab.components.fitting.problem import Problem
from washlab.components.published import published
from washlab.components.registry import get_model
from washlab.components.fitting.synthetic import BUSHING_CAMPAIGN, STRUT_CAMPAIGN, synthetic_cycles


def _strut(model="haversine", seed=2, campaign=STRUT_CAMPAIGN):
    truth = dict(published("section_4_2", model).params, k_s=2900.0, force_offset=0.5)
    return truth, synthetic_cycles("strut", model, truth, campaign, seed=seed)


def test_the_fit_minimises_eq_19_not_its_square():
    """Least squares minimises sum E_j^2; the re-weighted passes reach a (local) minimum
    of sum E_j = M E_M (Eq. 19): no small step of any parameter lowers E_M there."""
    _, cycles = _strut()
    plain = fit_model("strut", "bingham", cycles, options=FitOptions(loo=False, irls_passes=1))
    eq19 = fit_model("strut", "bingham", cycles, options=FitOptions(loo=False, irls_passes=4))
    assert eq19.E_M <= plain.E_M + 1e-12
    sq = lambda f: sum(e ** 2 for e in f.E_j.values())
    assert sq(plain) <= sq(eq19) + 1e-12
    problem = Problem(get_component("strut"), get_model("strut_damper", "bingham"), cycles)
    base = problem.errors(eq19.values).mean()
    for name in ("F0", "C", "k_s", "force_offset"):
        for sign in (-1, 1):
            v = dict(eq19.values)
            v[name] += sign * 1e-3 * max(abs(v[name]), 1.0)
            assert problem.errors(v).mean() >= base - 1e-9, name


def test_leave_one_out_is_close_for_the_right_model_and_worse_for_a_wrong_one():
    _, cycles = _strut(campaign=STRUT_CAMPAIGN[:6])
    right = fit_model("strut", "haversine", cycles)
    wrong = fit_model("strut", "coulomb", cycles)
    assert set(right.loo_E_j) == {c.name for c in cycles}
    assert right.loo_E_M == pytest.approx(right.E_M, rel=0.25)
    # held-out prediction cannot beat the fit on the same data by much
    assert right.loo_E_M >= right.E_M * 0.98
    assert wrong.loo_E_M > 3 * right.loo_E_M


def test_standard_errors_and_correlations_are_reported():
    _, cycles = _strut()
    fit = fit_model("strut", "bingham", cycles, options=FitOptions(loo=False))
    for name in ("F0", "C", "k_s"):
        assert fit.stderr[name] is not None and 0 < fit.stderr[name] < 0.05 * abs(fit.values[name])
    assert 0 < fit.stderr["force_offset"] < 1.0
    assert fit.stderr["z0"] is None                      # held
    assert all(-1 <= c <= 1 for c in fit.correlations.values())
    assert fit.raw and all(hasattr(r, "covar") for r in fit.raw)


def test_a_parameter_without_support_is_held_with_a_note():
    truth = dict(published("table_7", "bushing_lower").params)
    cycles = synthetic_cycles("bushing", "bushing", truth, BUSHING_CAMPAIGN[:1], seed=1,
                              conditions=[{"bushing_axis": "x'"}])
    fit = fit_model("bushing", "bushing", cycles, options=FitOptions(loo=False))
    assert fit.values["K_x"] == pytest.approx(truth["K_x"], rel=0.02)
    assert not fit.vary["K_y"] and any("K_y" in n for n in fit.notes)
    assert fit.stderr["K_y"] is None


def test_bushing_cycles_must_say_their_axis():
    truth = dict(published("table_7", "bushing_lower").params)
    cycles = synthetic_cycles("bushing", "bushing", truth, BUSHING_CAMPAIGN[:1], seed=1,
                              conditions=[{"bushing_axis": "x'"}])
    del cycles[0].conditions["bushing_axis"]
    with pytest.raises(ModelInputError, match="exp01.*bushing_axis"):
        fit_model("bushing", "bushing", cycles)


def test_bad_input_is_refused_with_a_clear_message():
    _, cycles = _strut()
    with pytest.raises(ModelInputError, match="valid models"):
        fit_model("strut", "dahl", cycles)
    with pytest.raises(ModelInputError, match="valid components"):
        fit_model("gearbox", "coulomb", cycles)
    with pytest.raises(ModelInputError, match="no cycles"):
        fit_model("strut", "coulomb", [])
    flat = CycleData("flat", cycles[0].z, np.full(cycles[0].n, 3.0), cycles[0].dt)
    with pytest.raises(ModelInputError, match="flat"):
        fit_model("strut", "coulomb", [flat])
    with pytest.raises(ModelInputError, match="bad"):
        CycleData("bad", np.ones(10), np.ones(9), 1e-3)
    with pytest.raises(ModelInputError, match="unknown parameter 'F1'"):
        fit_model("strut", "coulomb", cycles, start={"F1": 3.0})


def test_from_cycle_needs_a_uniform_phase_grid():
    n = 64
    phase = np.arange(n) / n
    good = types.SimpleNamespace(name="c1", phase=phase, frequency=5.0,
                                 displacement=np.sin(2 * np.pi * phase),
                                 force=np.cos(2 * np.pi * phase), conditions={})
    data = CycleData.from_cycle(good)
    assert data.dt == pytest.approx(1 / (5.0 * n))
    bad = types.SimpleNamespace(**{**vars(good), "phase": np.sort(np.random.default_rng(0).random(n))})
    with pytest.raises(ModelInputError, match="c1.*not uniform"):
        CycleData.from_cycle(bad)


def test_denoised_velocity_is_exact_for_clean_harmonics_and_quieter_on_noise():
    n, f = 256, 13.0
    phase = np.arange(n) / n
    z = 0.005 * np.sin(2 * np.pi * phase) + 0.0004 * np.sin(6 * np.pi * phase)
    dt = 1 / (f * n)
    exact = 2 * np.pi * f * (0.005 * np.cos(2 * np.pi * phase) + 3 * 0.0004 * np.cos(6 * np.pi * phase))
    assert np.allclose(denoised_velocity(z, dt), exact, atol=1e-9 * np.ptp(exact))
    noisy = z + 5e-6 * np.random.default_rng(1).standard_normal(n)
    central = (np.roll(noisy, -1) - np.roll(noisy, 1)) / (2 * dt)
    err_spec = np.sqrt(np.mean((denoised_velocity(noisy, dt) - exact) ** 2))
    err_cd = np.sqrt(np.mean((central - exact) ** 2))
    assert err_spec < 0.3 * err_cd
