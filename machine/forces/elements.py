"""Force elements of the machine from the variant's component choices.

Every force law comes from `washlab.components` (the registry's `ModelSpec.law`); this
module only maps the machine's kinematics onto the laws' arguments (the struts and feet
are then evaluated together, as loads, by `washlab.machine.forces.batch`):

- strut (spring Eq. 2 + damper, any of the six models): acting along the line from the
  housing point P to the tub point Q; spring length = |Q - P| - offset, the damper sees the
  strut's compression velocity;
- foot (Eq. 11 + Eq. 11/14 vertical) at the housing point R, the ground plane at the
  preload compression; compression = preload compression - vertical displacement;
- top spring (Eq. 3) and bushing (Eq. 15): these laws are linear, so they run as Exudyn's
  native linear connectors, with stiffness and reference taken from evaluations of the
  law itself (checked to be linear at assembly; a non-linear law is refused).

Stateful laws (Bouc-Wen, Iwan, Maxwell foot) keep their internal state in a `History`:
the state committed at the start of a step is advanced to the trial kinematics inside
every force evaluation (so the Newton iteration sees a consistent, implicit force), and
committed once per accepted step by the post-Newton hook.
"""
from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np

from washlab.machine.errors import MachineInputError
from washlab.components import registry
from washlab.components.laws.feet import foot_lateral


def _registry():
    return registry


def make_law(choice):
    """(law, is_stateful) for a ComponentChoice; stateful laws are instantiated.

    A choice that carries a `law` of its own (an object with the step interface of the
    registry's stateful laws: initial_state, update or exact_update or state_derivative,
    force) uses that law instead of the registry's: the hook through which the virtual
    lab's truth machine (washlab.rigs.virtual.machine.truth) plugs in its truth laws."""
    own = getattr(choice, "law", None)
    if own is not None:
        return own, True
    spec = _registry().get_model(choice.family, choice.model)
    law = spec.law
    if spec.stateful:
        if isinstance(law, type):
            n_f = sum(1 for p in choice.params if p.startswith("F_f"))
            law = law(n=n_f) if n_f else law()
        return law, True
    return law, False


class History:
    """The internal state of one stateful law over the time steps of a simulation."""

    def __init__(self, law, params: Mapping[str, float], z: float):
        self.law = law
        self.params = dict(params)
        self.reset(0.0, z)

    def reset(self, t: float, z: float, v: float = 0.0) -> None:
        self.state = np.asarray(self.law.initial_state(self.params, z), float)
        self.t, self.z, self.v = float(t), float(z), float(v)

    def trial(self, t: float, z: float, v: float) -> np.ndarray:
        """The state at time t for kinematics (z, v) reached linearly from the committed ones."""
        dt = t - self.t
        if dt <= 1e-12:
            return self.state
        law = self.law
        if hasattr(law, "update"):                       # rate independent (play operator)
            return law.update(self.state, z, self.params)
        if hasattr(law, "exact_update"):
            return law.exact_update(self.state, self.z, z, dt, self.params)
        # Runge-Kutta along the linear path from (z_n, v_n) to (z, v)
        n_sub = 4
        h = dt / n_sub
        x = self.state
        for i in range(n_sub):
            def f(s, x_):
                return law.state_derivative(x_, self.z + (z - self.z) * s, self.v + (v - self.v) * s,
                                            self.params)
            s0, s1 = i / n_sub, (i + 1) / n_sub
            k1 = f(s0, x)
            k2 = f(0.5 * (s0 + s1), x + 0.5 * h * k1)
            k3 = f(0.5 * (s0 + s1), x + 0.5 * h * k2)
            k4 = f(s1, x + h * k3)
            x = x + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        return x

    def force(self, t: float, z: float, v: float) -> float:
        return float(self.law.force(self.trial(t, z, v), z, v, self.params))

    def static_force(self, z: float) -> float:
        """The force in static equilibrium at z: internal state relaxed (initial state at z)."""
        return float(self.law.force(self.law.initial_state(self.params, z), z, 0.0, self.params))

    def commit(self, t: float, z: float, v: float) -> None:
        if t - self.t <= 1e-12:
            return
        self.state = np.asarray(self.trial(t, z, v), float)
        self.t, self.z, self.v = float(t), float(z), float(v)


class Element:
    """A scalar force law F(z, v) (compression positive), stateless or stateful."""

    def __init__(self, choice, z_ref: float = 0.0, damping: bool = True):
        self.choice = choice
        self.params = dict(choice.params)
        if not damping:
            self.params.update(_undamped(choice))
        self.law, self.stateful = make_law(choice)
        if self.stateful and not damping and choice.family == "foot":
            self.stateful_branch = False                  # Maxwell branch removed: elastic only
        else:
            self.stateful_branch = self.stateful
        self.history = History(self.law, self.params, z_ref) if self.stateful else None
        self.static = False

    def __call__(self, t: float, z: float, v: float) -> float:
        if self.stateful:
            if self.static or not self.stateful_branch:
                return self.history.static_force(z) + (0.0 if self.static else self._c0(v))
            return self.history.force(t, z, v)
        if self.static:
            v = 0.0
        return float(self.law(z, v, **self.params)) if self.choice.family == "foot" \
            else float(self.law(v, **self.params))

    def tangent(self, t: float, z: float, v: float, h: float) -> tuple[float, float]:
        """(dF/dz, dF/dv) of the force a step h after the committed state, at (z, v): the
        consistent tangent a Newton matrix for the next step needs (central differences;
        the slopes of a sign law are those over +-1 mm/s)."""
        dz, dv = 1e-6, 1e-3
        t1 = t + h
        k = (self(t1, z + dz, v) - self(t1, z - dz, v)) / (2 * dz) if self.stateful else 0.0
        c = (self(t1, z, v + dv) - self(t1, z, v - dv)) / (2 * dv)
        return max(k, 0.0), max(c, 0.0)

    def _c0(self, v: float) -> float:
        return self.params.get("c0", 0.0) * v

    def commit(self, t: float, z: float, v: float) -> None:
        if self.history is not None and self.stateful_branch:
            self.history.commit(t, z, v)

    def reset(self, t: float, z: float) -> None:
        if self.history is not None:
            self.history.reset(t, z)


# damping parameters set to zero for the undamped linearisation (Section 5.1)
_DAMPING_PARAMS = {"C", "c", "c0", "c_z", "c_x", "c_y", "C_x", "C_y"}


def _undamped(choice) -> dict[str, float]:
    out = {p: 0.0 for p in choice.params if p in _DAMPING_PARAMS}
    if choice.family == "strut_damper":             # friction carries no stiffness either
        out.update({p: 0.0 for p in choice.params if p in ("F0", "A", "alpha")
                    or p.startswith("F_f")})
    return out


class Strut:
    """Spring (Eq. 2) + damper of one strut, acting along the line from the housing point P
    to the tub point Q (evaluated for all struts at once by washlab.machine.forces.batch)."""

    def __init__(self, spring_choice, damper_choice, length_ref: float, offset: float,
                 damping: bool = True):
        self.spring_law, stateful = make_law(spring_choice)
        if stateful:
            raise MachineInputError(f"strut spring model '{spring_choice.model}' is stateful; "
                                    "the assembly expects Eq. (2)")
        self.spring_params = dict(spring_choice.params)
        self.damper = Element(damper_choice, 0.0, damping)
        self.length_ref = float(length_ref)
        self.offset = float(offset)

    def tangent(self) -> float:
        """Stiffness of the spring at the reference length (N/m), for the native tangent
        connector of washlab.machine.forces.batch."""
        h = 1e-6
        z = self.length_ref - self.offset
        return -float(self.spring_law(z + h, **self.spring_params)
                      - self.spring_law(z - h, **self.spring_params)) / (2 * h)

    def force(self, t: float, delta_l: float, delta_l_t: float) -> float:
        """Compression force (N) for length change delta_l (m) and its rate."""
        length = self.length_ref + delta_l - self.offset
        f_spring = float(self.spring_law(length, **self.spring_params))
        return f_spring + self.damper(t, -delta_l, -delta_l_t)


class Foot:
    """One foot: vertical law (Eq. 11 or 14) and lateral Eq. (11) at the housing point R,
    the ground plane at the preload compression (evaluated by washlab.machine.forces.batch)."""

    def __init__(self, choice, preload_compression: float, damping: bool = True):

        self.vertical = Element(choice, preload_compression, damping)
        self.lateral = foot_lateral
        p = self.vertical.params
        self.lateral_params = {k: p[k] for k in ("k_x", "k_y", "c_x", "c_y")}
        self.z_pre = float(preload_compression)

    def tangent(self) -> tuple[list[float], list[float]]:
        """Stiffness and damping (x, y, z) of the foot linearised at its preload: what the
        native tangent connector gives Newton (see washlab.machine.forces.batch)."""
        elem, h = self.vertical, 1e-7
        was = elem.static
        elem.static = True
        k_z = (elem(0.0, self.z_pre + h, 0.0) - elem(0.0, self.z_pre - h, 0.0)) / (2 * h)
        elem.static = was
        p = elem.params
        c_z = p["c_z"] if "c_z" in p else p.get("c0", 0.0) + (p.get("c1", 0.0) if elem.stateful_branch else 0.0)
        lp = self.lateral_params
        return [lp["k_x"], lp["k_y"], k_z], [lp["c_x"], lp["c_y"], c_z]


def preload_compression(choice, load: float) -> float:
    """The foot compression (m) at which the foot's static force equals `load` (N)."""
    from scipy.optimize import brentq

    elem = Element(choice, 0.0)
    elem.static = True

    def residual(z):
        return elem(0.0, z, 0.0) - load

    hi = 1e-4
    while residual(hi) < 0.0:
        hi *= 2.0
        if hi > 0.05:
            raise MachineInputError(f"foot model '{choice.model}' does not carry {load:.1f} N "
                                    "within 50 mm of compression")
    return float(brentq(residual, 0.0, hi, xtol=1e-12))


def linear_law(fn, x_ref: float, scale: float) -> tuple[float, float]:
    """(slope, zero) of a law F(x) that must be linear: F(x) = slope (x - zero).
    Raises MachineInputError if three evaluations are not on one line."""
    xs = np.array([x_ref - scale, x_ref, x_ref + scale])
    fs = np.array([float(fn(x)) for x in xs])
    slope = (fs[2] - fs[0]) / (xs[2] - xs[0])
    if abs(fs[1] - 0.5 * (fs[0] + fs[2])) > 1e-9 * max(1.0, np.abs(fs).max()):
        raise MachineInputError("the law is not linear; the assembly runs Eq. (3) and Eq. (15) "
                                "as native linear connectors")
    zero = xs[1] - fs[1] / slope if slope != 0 else math.nan
    return float(slope), float(zero)


def top_spring_constants(choice, length_ref: float) -> tuple[float, float]:
    """(stiffness N/m, unloaded length m) of the top-spring law (Eq. 3, compression
    positive): F(x) = k (x0 - x)."""
    law, _ = make_law(choice)
    slope, zero = linear_law(lambda x: law(x, **choice.params), length_ref, 0.01)
    return -slope, zero


def bushing_constants(choice) -> tuple[list[float], list[float]]:
    """Rotational stiffness and damping (about x', y') of the bushing law (Eq. 15)."""
    law, _ = make_law(choice)
    p = choice.params
    kx, _ = linear_law(lambda a: law(a, 0.0, 0.0, 0.0, **p)[0], 0.0, 0.01)
    ky, _ = linear_law(lambda a: law(0.0, a, 0.0, 0.0, **p)[1], 0.0, 0.01)
    cx, _ = linear_law(lambda w: law(0.0, 0.0, w, 0.0, **p)[0], 0.0, 0.01)
    cy, _ = linear_law(lambda w: law(0.0, 0.0, 0.0, w, **p)[1], 0.0, 0.01)
    return [kx, ky], [cx, cy]
