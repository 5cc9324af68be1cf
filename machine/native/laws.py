"""The machine's force laws as expressions Exudyn compiles to C++ (exudyn.symbolic).

The laws themselves live in `washlab.components` (the single source): this module writes
the same formulas once more as expressions over an `ops` namespace, so that one definition
runs both as plain floats (`FLOAT`, for the equality tests) and as an Exudyn symbolic
expression tree (`SYMBOLIC`), which `exudyn.utilities.CreateSymbolicUserFunction` turns
into a user function evaluated in C++ (no Python call inside Newton). The tests check each
expression against the components/ function on a grid of inputs (to ~1e-12 relative).

Covered (the default variants): strut spring with lift-off (Eq. 2); the stateless dampers
coulomb (Eq. 4), bingham (Eq. 5), arctan (Eq. 6), haversine (Eq. 7); the linear foot
(Eq. 11) and the Maxwell foot (Eq. 12-14, its branch advanced exactly over the step as in
`MaxwellFoot.exact_update`); the lateral foot law (Eq. 11). The top springs (Eq. 3) and
bushings (Eq. 15) are linear and run as Exudyn's built-in linear connectors already
(`washlab.machine.forces.elements.top_spring_constants`, `bushing_constants`).

Not covered: Bouc-Wen (Eq. 8) and Iwan (Eq. 9-10), whose internal states evolve with the
trial kinematics inside Newton (an ODE with |v| and a play operator); a machine with
either keeps the Python batch path (`washlab.machine.forces.batch`). Coulomb and Bingham jump at
zero velocity and have no Newton solution while sticking; as in the batch path they are
evaluated at the last accepted step's velocity, i.e. the whole law enters as a per-step
force (`explicit_damper`), computed by the components/ function itself.
"""
from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np

NATIVE_DAMPERS = ("coulomb", "bingham", "arctan", "haversine")
EXPLICIT_DAMPERS = ("coulomb", "bingham")          # a jump at v = 0: per-step force
NATIVE_FEET = ("foot_linear", "foot_maxwell")


def _float_ite(cond, a, b):
    return a if cond else b


FLOAT = SimpleNamespace(max=max, min=min, cos=math.cos, sin=math.sin, exp=math.exp, atan=math.atan,
                        abs=abs, sqrt=math.sqrt, ite=_float_ite, pi=math.pi)


def _symbolic():
    import exudyn as exu

    s = exu.symbolic

    def real(x):
        return x if isinstance(x, s.Real) else s.Real(float(x))

    def ite(cond, a, b):
        return s.IfThenElse(real(cond), real(a), real(b))
    return SimpleNamespace(max=s.max, min=s.min, cos=s.cos, sin=s.sin, exp=s.exp, atan=s.atan, abs=s.abs,
                           sqrt=s.sqrt, ite=ite, pi=math.pi)


# ---------------------------------------------------------------- laws (components/ formulas)

def strut_spring(ops, length, k_s, z0):
    """Eq. (2), `components.springs.strut_spring`: k_s max(0, z0 - length)."""
    return k_s * ops.max(0.0, z0 - length)


def haversine_sign(ops, v, v_sat):
    """`components.dampers.haversine_sign`, with its exact zero at v = 0."""
    arg = ops.min(ops.max((v - v_sat) / (2.0 * v_sat), -1.0), 0.0)
    return ops.ite(ops.abs(arg + 0.5) < 1e-15, 0.0, ops.cos(ops.pi * arg))


def damper(ops, model, v, p):
    """A stateless strut damper (compression velocity v) by model name."""
    if model == "haversine":
        return p["F0"] * haversine_sign(ops, v, p["v_sat"]) + p["C"] * v
    if model == "arctan":
        return p["A"] * ops.atan(p["B"] * v) + p["C"] * v
    raise ValueError(f"damper '{model}' has no native expression")


def foot_elastic(ops, model, z, zd, p):
    """The vertical foot force without a Maxwell branch: Eq. (11) or z K(z) + c0 v (Eq. 14)."""
    if model == "foot_linear":
        return p["k_z"] * z + p["c_z"] * zd
    if model == "foot_maxwell":
        K = p["k0"] + z * (p["k1"] + z * (p["k2"] + z * p["k3"]))   # components.feet.foot_stiffness
        return z * K + p["c0"] * zd
    raise ValueError(f"foot '{model}' has no native expression")


def maxwell_branch(ops, z, t, t_n, w_n, z_n, k4, c1):
    """Force k4 w of the Maxwell branch at (t, z), its deflection w = z - u advanced from the
    committed (t_n, w_n, z_n) with z linear over the step (`MaxwellFoot.exact_update`; for
    no elapsed time, the committed state, as `forces.History.trial`)."""
    tau = c1 / k4
    dt = t - t_n
    a = ops.exp(-dt / tau)
    w = a * w_n + (z - z_n) / ops.max(dt, 1e-12) * tau * (1.0 - a)
    return k4 * ops.ite(dt > 1e-12, w, w_n + (z - z_n))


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


def symbolic_ops():
    """The `ops` namespace of Exudyn's symbolic expressions."""
    return _symbolic()


# ---------------------------------------------------------------- user functions

def strut_function(ops, spring_params, damper_model, damper_params, length_ref, offset):
    """springForceUserFunction of the strut's ObjectConnectorSpringDamper (markers: housing
    P, tub Q; referenceLength = length_ref). Returns the connector tension, -(spring +
    damper) with both laws positive in compression. An explicit damper (Coulomb, Bingham)
    enters through the connector's `force` parameter, set once per step."""
    k_s, z0 = float(spring_params["k_s"]), float(spring_params["z0"])
    explicit = damper_model in EXPLICIT_DAMPERS
    p = {k: float(v) for k, v in damper_params.items()}

    def strut_force(mbs, t, itemNumber, deltaL, deltaL_t, stiffness, damping, force):
        spring = strut_spring(ops, length_ref + deltaL - offset, k_s, z0)
        f_damper = force if explicit else damper(ops, damper_model, -deltaL_t, p)
        return -(spring + f_damper)
    return strut_force


def foot_function(ops, model, params, z_pre, lateral):
    """springForceUserFunction of the foot's ObjectConnectorCartesianSpringDamper (markers:
    ground at R, housing at R): the lateral Eq. (11) and the vertical law without its
    Maxwell branch, compression z = z_pre - displacement_z."""
    p = {k: float(v) for k, v in params.items()}
    lp = {k: float(v) for k, v in lateral.items()}

    def foot_force(mbs, t, itemNumber, displacement, velocity, stiffness, damping, offset):
        z = z_pre - displacement[2]
        Fz = foot_elastic(ops, model, z, -velocity[2], p)
        return [lp["k_x"] * displacement[0] + lp["c_x"] * velocity[0],
                lp["k_y"] * displacement[1] + lp["c_y"] * velocity[1], -Fz]
    return foot_force


def maxwell_function(ops, k4, c1, z_pre):
    """springForceUserFunction of the Maxwell branch's Cartesian connector (same markers as
    the foot); its `stiffness` parameter carries the committed (t_n, w_n, z_n) (its `offset`
    would be subtracted from the displacement before the function sees it)."""
    k4, c1 = float(k4), float(c1)

    def maxwell_force(mbs, t, itemNumber, displacement, velocity, stiffness, damping, offset):
        z = z_pre - displacement[2]
        return [0.0, 0.0, -maxwell_branch(ops, z, t, stiffness[0], stiffness[1], stiffness[2], k4, c1)]
    return maxwell_force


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


_KEEP: list = []   # symbolic user functions must outlive the items that use them


def compile_into(mbs, item, function, name: str) -> None:
    """Record `function` (written over `symbolic_ops()`) and set it as the item's user
    function `name`, evaluated in C++."""
    from exudyn.utilities import CreateSymbolicUserFunction

    sym = CreateSymbolicUserFunction(mbs, function, name, item)
    mbs.SetObjectParameter(item, name, sym)
    _KEEP.append(sym)
