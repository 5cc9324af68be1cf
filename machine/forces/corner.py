"""A foot behind a flexible housing corner: the corner (k_c, c_c in parallel) in series with the foot law.

Section 4.3 of the paper sees a strong foot-force resonance near 800 rpm with little tub
motion and blames "motion of the housing, possibly due to flexion of the housing
structure"; the rigid-body model's housing sits on its stiff rubber feet (about 2300 N/mm
each), so its bounce and rocking modes lie far above the spin speeds. The lumped form
here: each foot carries the housing through a flexible bottom-plate corner, a spring k_c
(N/m) with a dashpot c_c (N s/m) in parallel, in series with the foot law. The corner is
massless (the plate's own mass stays in the housing body), so the force the load cell
under the foot measures is the force the corner puts into the housing, which is what the
assembly reports for a foot. Soft corners bring the housing's bounce and rocking on its
feet down into the spin range; the resonance then shows in the foot forces and barely in
the tub's motion.

`CornerFoot` is the series law with the step interface of the registry's stateful laws,
plugged into the assembly through the `law` hook of `washlab.machine.forces.elements.make_law`
(the same hook as the virtual lab's truth laws); `with_housing_corners(spec, k_c, c_c)`
fits all four feet with it. The machine-level loop's housing_mode effect
(washlab.machine.loop) applies it; the eigen diagnosis uses it to say what corner
flexibility would do.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import brentq

from washlab.components.laws.feet import MaxwellFoot, foot_elastic, foot_elastic_tangent
from washlab.components.laws.ops import FLOAT
from washlab.machine.errors import MachineInputError
from washlab.machine.forces.chord import chord_root
from washlab.machine.forces.elements import make_law

FEET = ("LF", "LB", "RF", "RB")


@dataclass
class CornerChoice:
    """A foot slot filled by `CornerFoot` (the `law` hook of washlab.machine.forces.elements)."""

    family: str
    model: str
    params: dict
    law: object
    source: str = "washlab loop: flexible housing corner"


class CornerFoot:
    """A foot law in series with a flexible housing corner (k_c, c_c in parallel).

    z, v: compression (m) and its rate at the housing point R (as the assembly gives a
    foot); state = (z_m, v_m, base foot state...), z_m the foot's own compression. Each
    step solves the series balance k_c (z - z_m) + c_c (v - v_m) = F_foot(z_m, v_m) with
    backward-Euler rates over the step (`exact_update`); the force is the foot's, which
    equals the corner's.

    >>> from washlab.machine.model.spec import ComponentChoice
    >>> foot = ComponentChoice("foot", "foot_linear", dict(k_z=1e6, c_z=0.0, k_x=0.0,
    ...                        k_y=0.0, c_x=0.0, c_y=0.0), "")
    >>> law = CornerFoot(foot, k_c=1e6, c_c=0.0)
    >>> s = law.initial_state(None, 2e-4)       # two equal springs in series share z
    >>> round(float(s[0]) * 1e6, 6), round(law.force(s, 2e-4, 0.0), 6)
    (100.0, 100.0)
    """

    def __init__(self, base_choice, *, k_c: float, c_c: float):

        if not (k_c > 0 and c_c >= 0):
            raise MachineInputError(f"housing corner: k_c must be > 0 and c_c >= 0 (got {k_c}, {c_c})")
        self.base, self.stateful = make_law(base_choice)
        self.params = dict(base_choice.params)
        self.k_c, self.c_c = float(k_c), float(c_c)
        # the paper's Maxwell foot (Eq. 12-14) gets a closed-form Newton step in plain floats
        # (its z K(z) and tangent from components/ over FLOAT ops): this law runs inside
        # every residual evaluation of the solver
        self.maxwell = isinstance(self.base, MaxwellFoot)
        if self.maxwell:
            q = self.params
            self._K = {n: float(q[n]) for n in ("k0", "k1", "k2", "k3")}
            self._k = tuple(float(q[n]) for n in ("k4", "c1", "c0"))

    # -- the base foot
    def _base_state(self, z):
        if not self.stateful:
            return np.zeros(0)
        return np.atleast_1d(np.asarray(self.base.initial_state(self.params, z), float))

    def _foot(self, s_old, zm_old, zm, dt):
        vm = (zm - zm_old) / dt
        if not self.stateful:
            return float(self.base(zm, vm, **self.params)), s_old
        b = self.base
        if hasattr(b, "exact_update"):
            s = b.exact_update(s_old, zm_old, zm, dt, self.params)
        elif hasattr(b, "update"):
            s = b.update(s_old, zm, self.params)
        else:       # implicit Euler would need the law's Jacobian; one explicit step is enough
            s = s_old + dt * b.state_derivative(s_old, zm, vm, self.params)
        return float(b.force(s, zm, vm, self.params)), np.atleast_1d(np.asarray(s, float))

    def _static(self, zm):
        if not self.stateful:
            return float(self.base(zm, 0.0, **self.params))
        return float(self.base.force(self._base_state(zm), zm, 0.0, self.params))

    # -- step interface
    def initial_state(self, params=None, z: float = 0.0):
        """Static series balance at housing compression z: k_c (z - z_m) = F_static(z_m)."""
        z = float(z)
        f_z = self._static(z)
        lo = z - abs(f_z) / self.k_c - 1e-6

        def g(zm):
            return self.k_c * (z - zm) - self._static(zm)

        zm = z if g(z) >= 0 else float(brentq(g, lo, z, xtol=1e-15))
        return np.concatenate(([zm, 0.0], self._base_state(zm)))

    def _maxwell_update(self, state, z_old, z_new, dt):
        k4, c1, c0 = self._k
        zm_old, u_old = float(state[0]), float(state[2])
        kc, cc = self.k_c, self.c_c
        tau = c1 / k4
        a = math.exp(-dt / tau)
        b = tau * (1.0 - a) / dt               # w = a (zm_old - u_old) + b (zm - zm_old)
        w0 = a * (zm_old - u_old)
        rhs = kc * z_new + cc * (z_new - z_old) / dt
        zm = zm_old + 0.5 * (z_new - z_old)
        for _ in range(20):
            d = zm - zm_old
            el = foot_elastic(zm, **self._K, ops=FLOAT)
            g = rhs - kc * zm - cc * d / dt - el - c0 * d / dt - k4 * (w0 + b * d)
            dg = -kc - (cc + c0) / dt - foot_elastic_tangent(zm, **self._K, ops=FLOAT) - k4 * b
            step = -g / dg
            zm += step
            if abs(step) < 1e-15:
                break
        w = w0 + b * (zm - zm_old)
        return np.array([zm, (zm - zm_old) / dt, zm - w])

    def exact_update(self, state, z_old, z_new, dt, params=None):
        if self.maxwell:
            return self._maxwell_update(state, z_old, z_new, dt)
        zm_old, s_old = float(state[0]), np.asarray(state[2:], float)
        v_h = (z_new - z_old) / dt
        kc, cc = self.k_c, self.c_c

        def g(zm):
            f, s = self._foot(s_old, zm_old, zm, dt)
            return kc * (z_new - zm) + cc * (v_h - (zm - zm_old) / dt) - f, s

        zm, s = chord_root(g, zm_old + (z_new - z_old) * 0.5)
        return np.concatenate(([zm, (zm - zm_old) / dt], s))

    def force(self, state, z, v, params=None):
        zm, vm = float(state[0]), float(state[1])
        if self.maxwell:
            k4, _, c0 = self._k
            return foot_elastic(zm, **self._K, ops=FLOAT) + c0 * vm + k4 * (zm - float(state[2]))
        if not self.stateful:
            return float(self.base(zm, vm, **self.params))
        return float(self.base.force(np.asarray(state[2:], float), zm, vm, self.params))


def with_housing_corners(spec, k_c: float, c_c: float, name: str | None = None):
    """A copy of MachineSpec `spec` whose four feet carry the housing through flexible
    corners (k_c N/m, c_c N s/m each)."""
    comps = dict(spec.components)
    for s in FEET:
        base = comps[f"foot_{s}"]
        law = CornerFoot(base, k_c=k_c, c_c=c_c)
        comps[f"foot_{s}"] = CornerChoice("foot", f"{base.model}+housing_corner",
                                          {**dict(base.params), "k_c": float(k_c), "c_c": float(c_c)},
                                          law)
    return dataclasses.replace(spec, components=comps, name=name or f"{spec.name}+housing_corner")
