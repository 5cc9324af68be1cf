"""Model registries: one explicit dict per family, keyed by the names used on the command
line and in the parameter database.

    >>> get_model("strut_damper", "haversine").equation
    'Eq. (7)'

Each entry is a `ModelSpec`: its law, equation number and parameter table (SI units,
default, bounds, vary). `extra` carries what the fitter needs to know about a law:
`inputs` (what the law is called with), `linear` (parameters the force is affine in, with
the others fixed), `grid` and `derive` (the global start, see `starts.py`); and what the
machine's compiled path needs, `native`: the law written over an `ops` namespace from
which `washlab.machine.native.laws` builds the compiled connector (state first, the
model's parameters keyword-only, `ops=`), or `PER_STEP` for a law the native machine
evaluates once per accepted step. A model without `native` keeps the Python batch path.

    >>> get_model("foot", "foot_maxwell").extra["native"].__name__
    'foot_maxwell_unloaded'
"""
from __future__ import annotations

from washlab.components.laws import bushings
from washlab.components.laws import feet
from washlab.components.laws import friction
from washlab.components.laws import hysteresis
from washlab.components.laws import springs
from washlab.components import starts
from washlab.components.params import ModelSpec, Param, lookup

INF = float("inf")

# a law with a jump at v = 0 (Coulomb, Bingham) has no Newton solution while sticking: the
# native machine evaluates it, as the batch path does, at the last accepted step's velocity
PER_STEP = "per_step"

# ---------------------------------------------------------------- strut dampers
_F0 = Param("F0", "N", 10.0, 0.0, 2000.0, doc="dry friction force")
_C = Param("C", "N s/m", 10.0, 0.0, 1e4, doc="viscous damping coefficient")


def iwan_spec(n: int = 5) -> ModelSpec:
    """The Iwan damper with n Jenkins elements (the registry holds n = 5)."""
    law = hysteresis.IwanDamper(n)
    params = tuple(Param(f"F_f{k}", "N", 10.0, 0.0, 2000.0,
                         doc=f"slip force of Jenkins element {k}") for k in range(1, n + 1))
    # defaults spread over decades so that the elements are distinct
    params += tuple(Param(f"k_{k}", "N/m", float(10.0 ** (6 - 4 * (k - 1) / max(n - 1, 1))),
                          1.0, 1e10, doc=f"spring stiffness of Jenkins element {k}")
                    for k in range(1, n + 1))
    params += (Param("c0", "N s/m", 10.0, 0.0, 1e4, doc="parallel dashpot"),)
    return ModelSpec(
        "iwan", "strut_damper", "Eq. (9-10)",
        f"Iwan model: {n} parallel Jenkins elements (spring + Coulomb slider) and a dashpot",
        params, law, stateful=True,
        extra={"inputs": "z,v,dt", "n_elements": n, "sized": iwan_spec,
               "linear": tuple(f"F_f{k}" for k in range(1, n + 1)) + ("c0",),
               "grid": starts.iwan_grid(n), "derive": starts.iwan_derive(n),
               "reparam": starts.iwan_reparam(n)})


DAMPERS: dict[str, ModelSpec] = {
    "coulomb": ModelSpec(
        "coulomb", "strut_damper", "Eq. (4)", "Coulomb dry friction", (_F0,),
        friction.coulomb_damper, extra={"inputs": "v", "linear": ("F0",), "native": PER_STEP}),
    "bingham": ModelSpec(
        "bingham", "strut_damper", "Eq. (5)", "Bingham plastic: dry friction and a dashpot",
        (_F0, _C), friction.bingham_damper,
        extra={"inputs": "v", "linear": ("F0", "C"), "native": PER_STEP}),
    "arctan": ModelSpec(
        "arctan", "strut_damper", "Eq. (6)", "arctan-smoothed friction and a dashpot",
        (Param("A", "N", 10.0, 0.0, 2000.0, doc="friction force amplitude (x pi/2)"),
         Param("B", "s/m", 50.0, 1e-2, 1e6, doc="sharpness of the smoothed sign"), _C),
        friction.arctan_damper,
        extra={"inputs": "v", "linear": ("A", "C"), "grid": starts.arctan_grid,
               "native": friction.arctan_damper}),
    "haversine": ModelSpec(
        "haversine", "strut_damper", "Eq. (7)",
        "haversine-smoothed friction and a dashpot (saturation as in docs/paper-readings.md)",
        (_F0, _C, Param("v_sat", "m/s", 0.02, 1e-6, 10.0, doc="saturation velocity")),
        friction.haversine_damper,
        extra={"inputs": "v", "linear": ("F0", "C"), "grid": starts.haversine_grid,
               "native": friction.haversine_damper}),
    "bouc_wen": ModelSpec(
        "bouc_wen", "strut_damper", "Eq. (8)", "Bouc-Wen hysteresis and a dashpot",
        (Param("c", "N s/m", 10.0, 0.0, 1e4, doc="parallel dashpot"),
         Param("alpha", "N/m", 1e3, 0.0, 1e9, doc="weight of the hysteretic variable"),
         Param("A", "1", 1.0, 1e-3, 1e3, vary=False,
               doc="gauge of the hysteretic variable: held (see BoucWenDamper)"),
         Param("gamma", "1/m", 0.0, -1e7, 1e7, doc="Wen's gamma (v |x|^n term), 1/m^n"),
         Param("beta", "1/m", 5e3, 0.0, 1e7, doc="Wen's beta (|v| x |x|^(n-1) term), 1/m^n"),
         Param("n", "1", 1.0, 1.0, 4.0, vary=False, doc="exponent; units of beta, gamma 1/m^n")),
        hysteresis.BoucWenDamper(), stateful=True,
        extra={"inputs": "z,v,dt", "linear": ("c", "alpha"), "grid": starts.bouc_wen_grid}),
    "iwan": iwan_spec(5),
}

STRUT_SPRINGS: dict[str, ModelSpec] = {
    "strut_spring": ModelSpec(
        "strut_spring", "strut_spring", "Eq. (2)", "strut spring with lift-off",
        (Param("k_s", "N/m", 2900.0, 0.0, 1e6, doc="spring stiffness"),
         Param("z0", "m", 0.110, 0.0, 1.0, vary=False,
               doc="unloaded spring length (the strut rig cannot separate it from its "
                   "mid-position length: held)")),
        springs.strut_spring,
        extra={"inputs": "length", "linear": ("k_s",), "native": springs.strut_spring}),
}

TOP_SPRINGS: dict[str, ModelSpec] = {
    "top_spring": ModelSpec(
        "top_spring", "top_spring", "Eq. (3)", "pre-loaded stabilising top spring",
        (Param("k_t", "N/m", 1500.0, 0.0, 1e6, doc="spring stiffness"),
         Param("x0", "m", 0.134, 0.0, 1.0, doc="unloaded length")),
        springs.top_spring, extra={"inputs": "length", "linear": ("k_t",)}),
}

_LATERAL = (Param("k_x", "N/m", 6.0e5, 0.0, 1e9, vary=False, doc="lateral stiffness x"),
            Param("k_y", "N/m", 6.0e5, 0.0, 1e9, vary=False, doc="lateral stiffness y"),
            Param("c_x", "N s/m", 1500.0, 0.0, 1e6, vary=False, doc="lateral damping x"),
            Param("c_y", "N s/m", 1500.0, 0.0, 1e6, vary=False, doc="lateral damping y"))

FEET: dict[str, ModelSpec] = {
    "foot_linear": ModelSpec(
        "foot_linear", "foot", "Eq. (11)", "linear spring-dashpot foot",
        (Param("k_z", "N/m", 1e6, 0.0, 1e10, doc="vertical stiffness"),
         Param("c_z", "N s/m", 2500.0, 0.0, 1e6, doc="vertical damping")) + _LATERAL,
        feet.foot_linear,
        extra={"inputs": "z,v", "linear": ("k_z", "c_z"), "native": feet.foot_linear}),
    "foot_maxwell": ModelSpec(
        "foot_maxwell", "foot", "Eq. (12-14)",
        "cubic-stiffness foot with a Maxwell element and a parallel dashpot",
        (Param("k0", "N/m", 1e5, -1e10, 1e10, doc="K(z) constant term"),
         Param("k1", "N/m^2", 0.0, -1e15, 1e15, doc="K(z) linear term"),
         Param("k2", "N/m^3", 0.0, -1e20, 1e20, doc="K(z) quadratic term"),
         Param("k3", "N/m^4", 0.0, -1e25, 1e25, doc="K(z) cubic term"),
         Param("k4", "N/m", 1e6, 0.0, 1e10, doc="Maxwell spring"),
         Param("c1", "N s/m", 1000.0, 0.0, 1e7, doc="Maxwell dashpot"),
         Param("c0", "N s/m", 1000.0, 0.0, 1e7, doc="parallel dashpot")) + _LATERAL,
        feet.MaxwellFoot(), stateful=True,
        extra={"inputs": "z,v,dt", "linear": ("k0", "k1", "k2", "k3", "k4", "c0"),
               "grid": starts.maxwell_grid, "derive": starts.maxwell_derive,
               # the branch is a connector of its own (feet.maxwell_branch_deflection)
               "native": feet.foot_maxwell_unloaded}),
}

BUSHINGS: dict[str, ModelSpec] = {
    "bushing": ModelSpec(
        "bushing", "bushing", "Eq. (15)", "linear rotational spring-dashpot bushing",
        (Param("K_x", "N m/rad", 100.0, 0.0, 1e6, doc="static stiffness about x'"),
         Param("K_y", "N m/rad", 100.0, 0.0, 1e6, doc="static stiffness about y'"),
         Param("C_x", "N m s/rad", 1.0, 0.0, 1e4, vary=False,
               doc="damping about x' (not measurable on the static rig: held)"),
         Param("C_y", "N m s/rad", 1.0, 0.0, 1e4, vary=False,
               doc="damping about y' (not measurable on the static rig: held)")),
        bushings.bushing_torque, extra={"inputs": "axis", "linear": ("K_x", "K_y")}),
}

FAMILIES: dict[str, dict[str, ModelSpec]] = {
    "strut_damper": DAMPERS,
    "strut_spring": STRUT_SPRINGS,
    "top_spring": TOP_SPRINGS,
    "foot": FEET,
    "bushing": BUSHINGS,
}


def get_model(family: str, name: str) -> ModelSpec:
    """The registry entry `name` of `family`; ModelInputError listing the valid ones."""
    models = lookup(FAMILIES, family, "model family", "families")
    return lookup(models, name, f"{family} model", "models")


def sized_model(spec: ModelSpec, n: int) -> ModelSpec:
    """`spec` with `n` elements when it is a law built of elements (its entry's
    extra["sized"] makes it, e.g. the Iwan damper's Jenkins elements); `spec` itself when
    it already has n or is not built of elements."""
    if "sized" not in spec.extra or spec.extra.get("n_elements") == n:
        return spec
    return spec.extra["sized"](int(n))
