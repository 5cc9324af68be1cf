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

Bounds. No bound is sized for one specimen: a parameter that scales with the specimen
has `Scaled` bounds (`washlab.components.params`), a factor times the data scales of the
cycles being fitted, resolved once per fit; fixed numbers are physical limits (0 for a
force, a stiffness or a damping) or bounds of dimensionless parameters. The factors are
wide on purpose: a bound is a guard against a runaway solve, not a prior, so a value
that ends on one (named in the fit's notes) says the model needs more than any specimen
measured like this would give it. Defaults are representative values (the paper's
orders of magnitude) for the laws' examples and for held parameters; a fit starts every
varying parameter from its global start (`starts.py`), never from a default.

    >>> str(get_model("strut_damper", "bingham").param("C").upper)
    '10 force/v_min'
"""
from __future__ import annotations

from washlab.components.laws import bushings
from washlab.components.laws import feet
from washlab.components.laws import friction
from washlab.components.laws import hysteresis
from washlab.components.laws import springs
from washlab.components import starts
from washlab.components.params import ModelSpec, Param, lookup, scaled

INF = float("inf")

# Data-scaled bounds (names of washlab.components.params.DATA_SCALES). Why these factors:
# - a friction or slip force beyond 10 x the largest force amplitude would have to be
#   cancelled by another term to give the measured force: a runaway, not a specimen;
FRICTION = scaled(10.0, force=1)
# - a dashpot that alone gives 10 x the largest force amplitude at the slowest test's peak
#   rate is far beyond anything the cycles show;
DAMPING = scaled(10.0, force=1, v_min=-1)
# - a stiffness that gives 10 x the largest force (preload included) over the smallest
#   half stroke, likewise (the tangent stiffness of a progressive foot stays below it);
STIFFNESS = scaled(10.0, force_peak=1, amp_min=-1)
# - an offset (a rig's load-cell zero) of 10 x the largest force the cell read.
OFFSET = (scaled(-10.0, force_peak=1), scaled(10.0, force_peak=1))

# a law with a jump at v = 0 (Coulomb, Bingham) has no Newton solution while sticking: the
# native machine evaluates it, as the batch path does, at the last accepted step's velocity
PER_STEP = "per_step"

# ---------------------------------------------------------------- strut dampers
_F0 = Param("F0", "N", 10.0, 0.0, FRICTION, doc="dry friction force")
_C = Param("C", "N s/m", 10.0, 0.0, DAMPING, doc="viscous damping coefficient")


def iwan_spec(n: int = 5) -> ModelSpec:
    """The Iwan damper with n Jenkins elements (the registry holds n = 5)."""
    law = hysteresis.IwanDamper(n)
    params = tuple(Param(f"F_f{k}", "N", 10.0, 0.0, FRICTION,
                         doc=f"slip force of Jenkins element {k}") for k in range(1, n + 1))
    # defaults spread over decades so that the elements are distinct; the upper bound is
    # the largest slip force over the smallest slip displacement the fit allows
    # (starts.iwan_reparam: 1e-9 of the smallest half stroke)
    params += tuple(Param(f"k_{k}", "N/m", float(10.0 ** (6 - 4 * (k - 1) / max(n - 1, 1))),
                          0.0, scaled(1e10, force=1, amp_min=-1),
                          doc=f"spring stiffness of Jenkins element {k}")
                    for k in range(1, n + 1))
    params += (Param("c0", "N s/m", 10.0, 0.0, DAMPING, doc="parallel dashpot"),)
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
        (Param("A", "N", 10.0, 0.0, FRICTION, doc="friction force amplitude (x pi/2)"),
         # B v_max = 1e-3: a straight line through the cycles (a dashpot); B v_min = 1e5:
         # a sign no sample of a cycle can tell from Coulomb's
         Param("B", "s/m", 50.0, scaled(1e-3, v_max=-1), scaled(1e5, v_min=-1),
               doc="sharpness of the smoothed sign"), _C),
        friction.arctan_damper,
        extra={"inputs": "v", "linear": ("A", "C"), "grid": starts.arctan_grid,
               "native": friction.arctan_damper}),
    "haversine": ModelSpec(
        "haversine", "strut_damper", "Eq. (7)",
        "haversine-smoothed friction and a dashpot (saturation as in docs/paper-readings.md)",
        # v_sat from 1e-4 of the slowest peak rate (Coulomb to every sample of a cycle) to
        # 100 x the fastest (never saturated: a dashpot)
        (_F0, _C, Param("v_sat", "m/s", 0.02, scaled(1e-4, v_min=1), scaled(100.0, v_max=1),
                        doc="saturation velocity")),
        friction.haversine_damper,
        extra={"inputs": "v", "linear": ("F0", "C"), "grid": starts.haversine_grid,
               "native": friction.haversine_damper}),
    "bouc_wen": ModelSpec(
        "bouc_wen", "strut_damper", "Eq. (8)", "Bouc-Wen hysteresis and a dashpot",
        (Param("c", "N s/m", 10.0, 0.0, DAMPING, doc="parallel dashpot"),
         # the hysteretic variable saturates at A / (beta + gamma), down to 1/300 of the
         # smallest half stroke on the start grid (starts.bouc_wen_grid): alpha up to
         # 1e4 x force / amp_min covers the largest force at that saturation, and beta,
         # gamma up to 1e6 / amp_min that grid for a held gauge A up to about 1e3. The
         # rates are in 1/m for the held n = 1 (1/m^n in general).
         Param("alpha", "N/m", 1e3, 0.0, scaled(1e4, force=1, amp_min=-1),
               doc="weight of the hysteretic variable"),
         Param("A", "1", 1.0, 1e-3, 1e3, vary=False,
               doc="gauge of the hysteretic variable: held (see BoucWenDamper)"),
         Param("gamma", "1/m", 0.0, scaled(-1e6, amp_min=-1), scaled(1e6, amp_min=-1),
               doc="Wen's gamma (v |x|^n term), 1/m^n"),
         Param("beta", "1/m", 5e3, 0.0, scaled(1e6, amp_min=-1),
               doc="Wen's beta (|v| x |x|^(n-1) term), 1/m^n"),
         Param("n", "1", 1.0, 1.0, 4.0, vary=False, doc="exponent; units of beta, gamma 1/m^n")),
        hysteresis.BoucWenDamper(), stateful=True,
        extra={"inputs": "z,v,dt", "linear": ("c", "alpha"), "grid": starts.bouc_wen_grid}),
    "iwan": iwan_spec(5),
}

STRUT_SPRINGS: dict[str, ModelSpec] = {
    "strut_spring": ModelSpec(
        "strut_spring", "strut_spring", "Eq. (2)", "strut spring with lift-off",
        (Param("k_s", "N/m", 2900.0, 0.0, STIFFNESS, doc="spring stiffness"),
         Param("z0", "m", 0.110, 0.0, INF, vary=False,
               doc="unloaded spring length (the strut rig cannot separate it from its "
                   "mid-position length: held at the specimen's declared value)")),
        springs.strut_spring,
        extra={"inputs": "length", "linear": ("k_s",), "native": springs.strut_spring}),
}

TOP_SPRINGS: dict[str, ModelSpec] = {
    "top_spring": ModelSpec(
        "top_spring", "top_spring", "Eq. (3)", "pre-loaded stabilising top spring",
        (Param("k_t", "N/m", 1500.0, 0.0, STIFFNESS, doc="spring stiffness"),
         Param("x0", "m", 0.134, 0.0, INF, doc="unloaded length")),
        springs.top_spring, extra={"inputs": "length", "linear": ("k_t",)}),
}

# held: the foot rig loads only vertically
_LATERAL = (Param("k_x", "N/m", 6.0e5, 0.0, INF, vary=False, doc="lateral stiffness x"),
            Param("k_y", "N/m", 6.0e5, 0.0, INF, vary=False, doc="lateral stiffness y"),
            Param("c_x", "N s/m", 1500.0, 0.0, INF, vary=False, doc="lateral damping x"),
            Param("c_y", "N s/m", 1500.0, 0.0, INF, vary=False, doc="lateral damping y"))


def _k_term(j: int) -> tuple:
    """Bounds of K(z)'s term k_j (N/m^(j+1)): its share k_j z^j of the stiffness within
    +-STIFFNESS at the largest compression (the terms may cancel each other, not run away)."""
    return (scaled(-10.0, force_peak=1, amp_min=-1, z_peak=-j),
            scaled(10.0, force_peak=1, amp_min=-1, z_peak=-j))

FEET: dict[str, ModelSpec] = {
    "foot_linear": ModelSpec(
        "foot_linear", "foot", "Eq. (11)", "linear spring-dashpot foot",
        (Param("k_z", "N/m", 1e6, 0.0, STIFFNESS, doc="vertical stiffness"),
         Param("c_z", "N s/m", 2500.0, 0.0, DAMPING, doc="vertical damping"),
         # the law about the static point (feet.foot_linear): its line's force at z = 0
         Param("f_z0", "N", 0.0, *OFFSET,
               doc="force of the law's line at zero compression (F_s - k_z z_s)")) + _LATERAL,
        feet.foot_linear,
        extra={"inputs": "z,v", "linear": ("k_z", "c_z", "f_z0"), "native": feet.foot_linear}),
    "foot_maxwell": ModelSpec(
        "foot_maxwell", "foot", "Eq. (12-14)",
        "cubic-stiffness foot with a Maxwell element and a parallel dashpot",
        (Param("k0", "N/m", 1e5, *_k_term(0), doc="K(z) constant term"),
         Param("k1", "N/m^2", 0.0, *_k_term(1), doc="K(z) linear term"),
         Param("k2", "N/m^3", 0.0, *_k_term(2), doc="K(z) quadratic term"),
         Param("k3", "N/m^4", 0.0, *_k_term(3), doc="K(z) cubic term"),
         Param("k4", "N/m", 1e6, 0.0, STIFFNESS, doc="Maxwell spring"),
         # c1 = tau k4: the start grid's longest relaxation time, 100 / (2 pi f_min)
         # (starts.maxwell_grid), times STIFFNESS is 160 force_peak / (amp_min f_min)
         Param("c1", "N s/m", 1000.0, 0.0, scaled(200.0, force_peak=1, amp_min=-1, f_min=-1),
               doc="Maxwell dashpot"),
         Param("c0", "N s/m", 1000.0, 0.0, DAMPING, doc="parallel dashpot")) + _LATERAL,
        feet.MaxwellFoot(), stateful=True,
        extra={"inputs": "z,v,dt", "linear": ("k0", "k1", "k2", "k3", "k4", "c0"),
               "grid": starts.maxwell_grid, "derive": starts.maxwell_derive,
               # the branch is a connector of its own (feet.maxwell_branch_deflection)
               "native": feet.foot_maxwell_unloaded}),
}

BUSHINGS: dict[str, ModelSpec] = {
    "bushing": ModelSpec(
        "bushing", "bushing", "Eq. (15)", "linear rotational spring-dashpot bushing",
        (Param("K_x", "N m/rad", 100.0, 0.0, STIFFNESS, doc="static stiffness about x'"),
         Param("K_y", "N m/rad", 100.0, 0.0, STIFFNESS, doc="static stiffness about y'"),
         Param("C_x", "N m s/rad", 1.0, 0.0, INF, vary=False,
               doc="damping about x' (not measurable on the static rig: held)"),
         Param("C_y", "N m s/rad", 1.0, 0.0, INF, vary=False,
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
