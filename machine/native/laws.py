"""The machine's force laws as expressions Exudyn compiles to C++ (exudyn.symbolic).

The laws are written once, in `washlab.components.laws`, over an `ops` namespace
(`washlab.components.laws.ops`). This module makes the connectors' user functions from
them: called with `FLOAT` they evaluate in plain Python floats; called with
`symbolic_ops()` the same bodies build an Exudyn symbolic expression tree, which
`exudyn.utilities.CreateSymbolicUserFunction` turns into a user function evaluated in C++
(no Python call inside Newton). No formula is typed here; which law a model compiles to is
the registry's `native` entry (`washlab.components.registry`).

Covered (the default variants): the strut spring with lift-off (Eq. 2); the stateless
dampers arctan (Eq. 6) and haversine (Eq. 7) compiled, coulomb (Eq. 4) and bingham (Eq. 5)
per step (below); the linear foot (Eq. 11) and the Maxwell foot (Eq. 12-14), its branch a
connector of its own advanced exactly over the step (`feet.maxwell_branch_deflection`, as
`MaxwellFoot.exact_update`); the lateral foot law (Eq. 11). The top springs (Eq. 3) and
bushings (Eq. 15) are linear and run as Exudyn's built-in linear connectors already
(`washlab.machine.forces.elements.top_spring_constants`, `bushing_constants`).

Not covered: Bouc-Wen (Eq. 8) and Iwan (Eq. 9-10), whose internal states evolve with the
trial kinematics inside Newton (an ODE with |v| and a play operator); a machine with
either keeps the Python batch path (`washlab.machine.forces.batch`). Coulomb and Bingham
jump at zero velocity and have no Newton solution while sticking; as in the batch path
they are evaluated at the last accepted step's velocity, i.e. the whole law enters as a
per-step force (the registry's `PER_STEP`), computed by the components/ function itself.
"""
from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np

from washlab.components.laws.feet import foot_lateral, maxwell_branch_deflection
# FLOAT: the plain-float ops the callers of the user functions pass (re-exported for them)
from washlab.components.laws.ops import FLOAT  # noqa: F401
from washlab.components.registry import FAMILIES, PER_STEP, get_model
from washlab.machine.errors import MachineInputError


def _native_models(family: str, per_step: bool | None = None) -> tuple[str, ...]:
    """Models of `family` with a native form (per_step: only those evaluated per step, or
    only those compiled)."""
    out = []
    for name, spec in FAMILIES[family].items():
        native = spec.extra.get("native")
        if native is not None and (per_step is None or (native == PER_STEP) == per_step):
            out.append(name)
    return tuple(out)


NATIVE_DAMPERS = _native_models("strut_damper")
EXPLICIT_DAMPERS = _native_models("strut_damper", per_step=True)   # a jump at v = 0
NATIVE_FEET = _native_models("foot")
NATIVE_STRUT_SPRINGS = _native_models("strut_spring")


def native_law(family: str, model: str):
    """The law over `ops` that the compiled form of `model` is made from (the registry's
    `native` entry), or `PER_STEP`; MachineInputError for a model without one."""
    native = get_model(family, model).extra.get("native")
    if native is None:
        raise MachineInputError(f"{family} model '{model}' has no native law; models with one: "
                                f"{', '.join(_native_models(family))}")
    return native


def symbolic_ops() -> SimpleNamespace:
    """The `ops` namespace of Exudyn's symbolic expressions (see `washlab.components.laws.ops`)."""
    # exudyn is imported where a native machine is built: importing this module (the
    # registry's view of what compiles) does not load it
    import exudyn as exu

    s = exu.symbolic

    def real(x):
        return x if isinstance(x, s.Real) else s.Real(float(x))

    def ite(cond, a, b):
        return s.IfThenElse(real(cond), real(a), real(b))
    return SimpleNamespace(array=lambda x: x, max=s.max, min=s.min, ite=ite, sign=s.sign,
                           abs=s.abs, cos=s.cos, sin=s.sin, exp=s.exp, atan=s.atan,
                           sqrt=s.sqrt, pi=math.pi)


# ---------------------------------------------------------------- force user functions

def strut_function(ops, spring_params, damper_model, damper_params, length_ref, offset,
                   spring_model="strut_spring"):
    """springForceUserFunction of the strut's ObjectConnectorSpringDamper (markers: housing
    P, tub Q; referenceLength = length_ref). Returns the connector tension, -(spring +
    damper) with both laws positive in compression. A per-step damper (Coulomb, Bingham)
    enters through the connector's `force` parameter, set once per step."""
    spring = native_law("strut_spring", spring_model)
    damper = native_law("strut_damper", damper_model)
    ps = {k: float(v) for k, v in spring_params.items()}
    p = {k: float(v) for k, v in damper_params.items()}

    def strut_force(mbs, t, itemNumber, deltaL, deltaL_t, stiffness, damping, force):
        f_spring = spring(length_ref + deltaL - offset, **ps, ops=ops)
        f_damper = force if damper == PER_STEP else damper(-deltaL_t, **p, ops=ops)
        return -(f_spring + f_damper)
    return strut_force


def foot_function(ops, model, params, z_pre, lateral):
    """springForceUserFunction of the foot's ObjectConnectorCartesianSpringDamper (markers:
    ground at R, housing at R): the lateral Eq. (11) and the vertical law without its
    Maxwell branch, compression z = z_pre - displacement_z."""
    vertical = native_law("foot", model)
    p = {k: float(v) for k, v in params.items()}
    lp = {k: float(v) for k, v in lateral.items()}

    def foot_force(mbs, t, itemNumber, displacement, velocity, stiffness, damping, offset):
        Fz = vertical(z_pre - displacement[2], -velocity[2], **p, ops=ops)
        Fx, Fy = foot_lateral(displacement[0], displacement[1], velocity[0], velocity[1],
                              **lp, ops=ops)
        return [Fx, Fy, -Fz]
    return foot_force


def maxwell_branch(ops, z, t, t_n, w_n, z_n, k4, c1):
    """Force k4 w of the Maxwell branch at (t, z), its deflection w = z - u advanced from the
    committed (t_n, w_n, z_n) with z linear over the step (`feet.maxwell_branch_deflection`;
    for no elapsed time the committed state, as `forces.elements.History.trial`)."""
    return k4 * maxwell_branch_deflection(w_n, z - z_n, t - t_n, k4=k4, c1=c1, ops=ops)


def maxwell_function(ops, k4, c1, z_pre):
    """springForceUserFunction of the Maxwell branch's Cartesian connector (same markers as
    the foot); its `stiffness` parameter carries the committed (t_n, w_n, z_n) (its `offset`
    would be subtracted from the displacement before the function sees it)."""
    k4, c1 = float(k4), float(c1)

    def maxwell_force(mbs, t, itemNumber, displacement, velocity, stiffness, damping, offset):
        z = z_pre - displacement[2]
        return [0.0, 0.0, -maxwell_branch(ops, z, t, stiffness[0], stiffness[1], stiffness[2], k4, c1)]
    return maxwell_force


# ---------------------------------------------------------------- spin kinematics

def spin_angle(ops, t, knots, omega):
    """(phi, phi') of the piecewise-linear speed through (knots, omega), held after the last
    knot (`washlab.machine.solve.scenarios.Scenario.spin`), as a sum of ramps: exact, no search."""
    knots = np.asarray(knots, float)
    omega = np.asarray(omega, float)
    slopes = np.diff(omega) / np.diff(knots)
    jumps = np.diff(np.concatenate([[0.0], slopes, [0.0]]))
    phi = float(omega[0]) * t
    dphi = float(omega[0]) + 0.0 * t
    for tk, da in zip(knots, jumps):
        if da == 0.0:
            continue
        r = ops.max(t - float(tk), 0.0)
        phi = phi + 0.5 * float(da) * r * r
        dphi = dphi + float(da) * r
    return phi, dphi


def rodrigues(ops, axis, r0, phi):
    """R(phi) r0 - r0 about the unit `axis` (floats), as three expressions."""
    e = [float(x) for x in axis]
    r = [float(x) for x in r0]
    exr = [e[1] * r[2] - e[2] * r[1], e[2] * r[0] - e[0] * r[2], e[0] * r[1] - e[1] * r[0]]
    er = e[0] * r[0] + e[1] * r[1] + e[2] * r[2]
    c, s = ops.cos(phi), ops.sin(phi)
    return [r[k] * (c - 1.0) + exr[k] * s + e[k] * er * (1.0 - c) for k in range(3)]


def rodrigues_rate(ops, axis, r0, phi, dphi):
    """d/dt of `rodrigues`: phi' e x R(phi) r0."""
    e = [float(x) for x in axis]
    d = rodrigues(ops, axis, r0, phi)
    r = [float(r0[k]) + d[k] for k in range(3)]
    return [dphi * (e[1] * r[2] - e[2] * r[1]), dphi * (e[2] * r[0] - e[0] * r[2]),
            dphi * (e[0] * r[1] - e[1] * r[0])]


def drive_offset_functions(ops, knots, omega):
    """offsetUserFunction and offsetUserFunction_t of the generic joint that turns the drum
    on the tub: the rotation phi(t) about the joint's z axis (the spin axis).
    offsetUserFunctionParameters[0] scales the angle (0: static, the drum at angle 0)."""
    def drum_drive(mbs, t, itemNumber, offsetUserFunctionParameters):
        phi, _ = spin_angle(ops, t, knots, omega)
        return [0.0, 0.0, 0.0, 0.0, 0.0, offsetUserFunctionParameters[0] * phi]

    def drum_drive_t(mbs, t, itemNumber, offsetUserFunctionParameters):
        _, dphi = spin_angle(ops, t, knots, omega)
        return [0.0, 0.0, 0.0, 0.0, 0.0, offsetUserFunctionParameters[0] * dphi]
    return drum_drive, drum_drive_t


def unbalance_offset_functions(ops, knots, omega, axis, r0):
    """offsetUserFunction and offsetUserFunction_t of the generic joint that carries the
    unbalance on the tub: its displacement from the drum-angle-0 position, R(phi) r0 - r0,
    in the tub frame. offsetUserFunctionParameters[0] scales the angle (0: static)."""
    def unbalance_offset(mbs, t, itemNumber, offsetUserFunctionParameters):
        phi, _ = spin_angle(ops, t, knots, omega)
        d = rodrigues(ops, axis, r0, offsetUserFunctionParameters[0] * phi)
        return d + [0.0, 0.0, 0.0]

    def unbalance_offset_t(mbs, t, itemNumber, offsetUserFunctionParameters):
        phi, dphi = spin_angle(ops, t, knots, omega)
        s = offsetUserFunctionParameters[0]
        d = rodrigues_rate(ops, axis, r0, s * phi, s * dphi)
        return d + [0.0, 0.0, 0.0]
    return unbalance_offset, unbalance_offset_t


# ---------------------------------------------------------------- compiling

_KEEP: list = []   # symbolic user functions must outlive the items that use them


def keep_alive(sym) -> None:
    """Hold a symbolic user function for the life of the process: Exudyn's items keep only
    a pointer to it."""
    _KEEP.append(sym)


def compile_into(mbs, item, function, name: str) -> None:
    """Record `function` (written over `symbolic_ops()`) and set it as the item's user
    function `name`, evaluated in C++."""
    # exudyn.utilities (0.4 s to import) is loaded only where a native machine is built
    from exudyn.utilities import CreateSymbolicUserFunction

    sym = CreateSymbolicUserFunction(mbs, function, name, item)
    mbs.SetObjectParameter(item, name, sym)
    keep_alive(sym)
