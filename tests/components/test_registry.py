"""One parametrised test over every registry entry (STYLE.md), plus the registry's errors."""
import inspect

import numpy as np
import pytest

from washlab.components.errors import ModelInputError
from washlab.components.laws.ops import NUMPY
from washlab.components.registry import FAMILIES, PER_STEP, get_model, iwan_spec

ENTRIES = [(f, n) for f, models in FAMILIES.items() for n in models]

N = 128
PHASE = np.arange(N) / N
DT = 1.0 / (5.0 * N)


def _inputs(spec):
    """A representative periodic input in the law's units."""
    if spec.family == "foot":
        z = 2.8e-4 + 1e-4 * np.sin(2 * np.pi * PHASE)
    elif spec.family == "bushing":
        z = np.deg2rad(3.0) * np.sin(2 * np.pi * PHASE)
    elif spec.family in ("strut_spring", "top_spring"):
        z = 0.1 + 0.01 * np.sin(2 * np.pi * PHASE)
    else:
        z = 0.01 * np.sin(2 * np.pi * PHASE)
    v = 2 * np.pi * 5.0 * (z.max() - z.mean()) * np.cos(2 * np.pi * PHASE)
    return z, v


def _evaluate(spec, params):
    z, v = _inputs(spec)
    inputs = spec.extra["inputs"]
    if inputs == "v":
        return spec.law(v, **params)
    if inputs == "z,v":
        return spec.law(z, v, **params)
    if inputs == "length":
        return spec.law(z, **params)
    if inputs == "z,v,dt":
        return spec.law.periodic_force(z, v, DT, **params)
    if inputs == "axis":
        tx, ty = spec.law(z, z, v, v, **params)
        return np.concatenate([tx, ty])
    raise AssertionError(f"unknown inputs {inputs}")


def _keyword_parameters(law) -> tuple[str, ...]:
    """The law's keyword-only parameters but `ops` (the namespace it is evaluated over)."""
    sig = inspect.signature(law)
    return tuple(n for n, p in sig.parameters.items() if p.kind is p.KEYWORD_ONLY and n != "ops")


@pytest.mark.parametrize("family,name", ENTRIES)
def test_every_registry_entry(family, name):
    spec = get_model(family, name)
    assert spec.family == family and spec.name == name
    assert spec.equation.startswith("Eq. (")
    # defaults inside the range the bounds can reach (data-scaled bounds: see
    # test_scale_free.py), units given, names unique
    for p in spec.params:
        lo, hi = p.limits
        assert lo <= p.default <= hi, p
        assert p.unit, p
    assert len(set(spec.param_names)) == len(spec.param_names)
    # the parameter table matches the law's signature
    if spec.stateful:
        assert tuple(spec.law.param_names) == spec.param_names
        sig = inspect.signature(spec.law.periodic_force)
        kw = [n for n, p in sig.parameters.items() if p.kind is p.KEYWORD_ONLY]
        if not any(p.kind is p.VAR_KEYWORD for p in sig.parameters.values()):
            assert set(spec.param_names) <= set(kw)
        for method in ("initial_state", "force"):
            assert callable(getattr(spec.law, method))
        assert callable(getattr(spec.law, "state_derivative", None)) or \
            callable(getattr(spec.law, "update", None))
    else:
        assert _keyword_parameters(spec.law) == spec.param_names
    # a native form is a law over `ops` taking the same parameter table
    native = spec.extra.get("native")
    if native is not None and native != PER_STEP:
        assert _keyword_parameters(native) == spec.param_names
        assert inspect.signature(native).parameters["ops"].default is NUMPY
    # linear parameters exist in the table
    assert set(spec.extra.get("linear", ())) <= set(spec.param_names)
    # finite output of the right shape at the defaults
    out = np.asarray(_evaluate(spec, spec.defaults()))
    expected = 2 * N if spec.extra["inputs"] == "axis" else N
    assert out.shape == (expected,)
    assert np.all(np.isfinite(out))


@pytest.mark.parametrize("family,name", ENTRIES)
def test_linear_parameters_enter_affinely(family, name):
    """What the global start relies on: doubling a linear parameter's contribution
    doubles it (force(2p) - force(0) = 2 (force(p) - force(0)))."""
    spec = get_model(family, name)
    derive = spec.extra.get("derive")
    for lin in spec.extra.get("linear", ()):
        vals = [dict(spec.defaults()) for _ in range(3)]
        for k, v in enumerate(vals):
            v[lin] = [0.0, 1.0, 2.0][k] * max(abs(spec.param(lin).default), 1.0)
        if derive:   # Iwan and Maxwell: a fixed slip displacement / relaxation time
            grid = spec.extra["grid"]({"amp_min": 1e-3, "amp_max": 1e-2, "v_min": 0.01,
                                       "v_max": 1.0, "f_min": 5.0, "f_max": 50.0}, {})[0]
            vals = [derive(v, grid) for v in vals]
        f0, f1, f2 = (np.asarray(_evaluate(spec, v)) for v in vals)
        assert np.allclose(f2 - f0, 2 * (f1 - f0), rtol=1e-9, atol=1e-9 * np.max(np.abs(f2)))


def test_unknown_names_list_the_valid_ones():
    with pytest.raises(ModelInputError, match="valid models: coulomb, bingham"):
        get_model("strut_damper", "dahl")
    with pytest.raises(ModelInputError, match="valid families: strut_damper"):
        get_model("gearbox", "x")


def test_iwan_spec_with_other_element_counts():
    spec = iwan_spec(3)
    assert spec.param_names == ("F_f1", "F_f2", "F_f3", "k_1", "k_2", "k_3", "c0")
    with pytest.raises(ModelInputError):
        iwan_spec(0)


def test_native_forms_are_the_paper_default_variants():
    """Which models the compiled machine runs (washlab.machine.native.laws): the stateless
    dampers (Coulomb and Bingham per step), the strut spring, both feet; not the
    hysteretic dampers, whose states evolve inside Newton."""
    native = {(f, n): get_model(f, n).extra.get("native") for f, n in ENTRIES}
    assert [n for (f, n), v in native.items() if f == "strut_damper" and v is not None] == \
        ["coulomb", "bingham", "arctan", "haversine"]
    assert [n for (f, n), v in native.items() if v == PER_STEP] == ["coulomb", "bingham"]
    assert native["foot", "foot_linear"] is get_model("foot", "foot_linear").law
    assert native["foot", "foot_maxwell"].__name__ == "foot_maxwell_unloaded"
    assert native["strut_spring", "strut_spring"] is get_model("strut_spring", "strut_spring").law
