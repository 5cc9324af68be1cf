"""The spinning parts (drum, motor rotor, unbalance) as exact loads on the tub.

The drum angle is prescribed by the scenario, so the drum and the motor rotor (11 turns
per drum turn) need not be integrated as freely spinning bodies. Their mass and their
spin-averaged (axisymmetrised) inertia are merged into the tub body; what the merged body
does not capture is applied as a force and a torque at the tub body's origin, computed
from the current tub state and the prescribed spin phi(t):

- each rotor b (ratio n_b, spin axis e through its centre of mass): its Euler equation
  T_b = J_b w_b' + w_b x J_b w_b with w_b = W + n_b phi' e, minus what the merged inertia
  J_bar already supplies, J_bar W' + W x J_bar W. For an axisymmetric rotor this is the
  spin acceleration reaction I_p n phi'' e and the gyroscopic torque I_p n phi' W x e;
  for the drum, whose transverse moments differ, it also holds the spin-periodic part.
  The reaction on the tub is -(T_b - T_bar_b). The drive torque and the belt forces are
  internal to tub + rotors and cancel.
- the unbalance (a point mass turning with the drum): F = m_u (g - a_u) at its current
  position, with a_u its full acceleration (tub motion, centripetal, tangential and
  Coriolis terms); the tub carries none of its mass.

W and W' are the tub's angular velocity and acceleration (global). The loads use the
current iterate's accelerations, which makes them exact at convergence of each step.

These are Python loads, outside Newton's matrix (the batch path and the native path's
"unbalance_body"/"loads" options). The native default carries the same loads in C++:
their acceleration terms as the tub body's per-step centre of mass and inertia, the rest
as a compiled connector (`washlab.machine.native.spin`, tested equal to `loads` to
~1e-13 on random states).
"""
from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from washlab.machine.parts.bodies import RigidPart, axisymmetrised
from washlab.machine.parts.vec3 import add, cross, mm, mtv, mv


def rotation_about(axis, angle: float) -> list[list[float]]:
    """Rotation matrix (Rodrigues) about the unit `axis` by `angle`, as nested lists."""
    x, y, z = (float(v) for v in axis)
    c, s = math.cos(angle), math.sin(angle)
    C = 1.0 - c
    return [[c + x * x * C, x * y * C - z * s, x * z * C + y * s],
            [y * x * C + z * s, c + y * y * C, y * z * C - x * s],
            [z * x * C - y * s, z * y * C + x * s, c + z * z * C]]


@dataclass
class Rotor:
    """A body turning at `ratio` times the drum angle about `axis` (unit, global at
    reference) through its centre of mass."""

    part: RigidPart
    axis: np.ndarray
    ratio: float

    @property
    def merged(self) -> RigidPart:
        return axisymmetrised(self.part, self.axis)

    @property
    def polar_moment(self) -> float:
        return float(self.axis @ self.part.inertia @ self.axis)


@dataclass
class Unbalance:
    mass: float
    position: np.ndarray       # global, at reference (drum angle 0)
    axis_point: np.ndarray     # a point on the drum axis, global at reference
    axis: np.ndarray           # drum spin axis (unit)

    @property
    def radius(self) -> float:
        d = self.position - self.axis_point
        return float(np.linalg.norm(d - (d @ self.axis) * self.axis))


class SpinLoads:
    """Force and torque (global, at the tub body's origin) of the spinning parts.

    `spin(t) -> (phi, phi', phi'')` is the drum angle and its rates (rad, rad/s, rad/s^2)
    about the spin axis. `origin` is the tub body's origin (global at reference).
    """

    def __init__(self, rotors: list[Rotor], unbalance: Unbalance | None, origin, gravity,
                 spin: Callable[[float], tuple[float, float, float]]):
        self.rotors = rotors
        self.unbalance = unbalance
        self.origin = np.asarray(origin, float)
        self.gravity = np.asarray(gravity, float)
        self.spin = spin
        self.polar_moments = [r.polar_moment for r in rotors]
        # per rotor, its inertia less the axisymmetrised one merged into the tub, at drum
        # angle 0 (nested lists), or None for an axisymmetric rotor
        self.inertia_rests = []
        for r in rotors:
            dJ = r.part.inertia - r.merged.inertia
            self.inertia_rests.append(dJ.tolist() if np.abs(dJ).max() > 1e-12 * np.abs(r.part.inertia).max() else None)
        self._g = [float(x) for x in self.gravity]
        self._axes = [[float(x) for x in r.axis] for r in rotors]
        if unbalance is not None:
            self._u_c0 = (unbalance.axis_point - self.origin).tolist()
            self._u_r0 = (unbalance.position - unbalance.axis_point).tolist()
            self._u_axis = [float(x) for x in unbalance.axis]

    def loads(self, t: float, A, v, a, w, wdot) -> tuple[list, list]:
        """(force, torque) on the tub for tub rotation A (3x3), origin acceleration a,
        angular velocity w and acceleration wdot (all global); v is unused.

        Written with plain floats: it runs inside every residual evaluation, where
        numpy's small-array overhead would dominate."""
        phi, dphi, ddphi = self.spin(t)
        A = np.asarray(A, float).reshape(3, 3).tolist()
        a, w, wdot = [float(x) for x in a], [float(x) for x in w], [float(x) for x in wdot]
        force = [0.0, 0.0, 0.0]
        torque = [0.0, 0.0, 0.0]
        for rotor, axis, Ip, dJ0 in zip(self.rotors, self._axes, self.polar_moments, self.inertia_rests):
            n = rotor.ratio
            e = mv(A, axis)
            wxe = cross(w, e)
            # axisymmetric part: spin acceleration reaction and gyroscopic torque
            torque = [torque[k] - Ip * n * (ddphi * e[k] + dphi * wxe[k]) for k in range(3)]
            if dJ0 is not None:
                # the spin-periodic rest of the inertia, dJ = Q dJ0 Q^T with Q = A R(n phi),
                # turning with the rotor; applied as products, never formed
                R = rotation_about(axis, n * phi)
                Q = mm(A, R)

                def dJ(x):
                    return mv(Q, mv(dJ0, mtv(Q, x)))
                wb = [w[k] + n * dphi * e[k] for k in range(3)]
                wbdot = [wdot[k] + n * ddphi * e[k] + n * dphi * wxe[k] for k in range(3)]
                T = add(dJ(wbdot), cross(wb, dJ(wb)))
                torque = [torque[k] - T[k] for k in range(3)]
        u = self.unbalance
        if u is not None:
            c0 = self._u_c0
            r = mv(rotation_about(self._u_axis, phi), self._u_r0)   # from the axis point, tub frame
            s = add(c0, r)
            ur = cross(self._u_axis, r)
            uur = cross(self._u_axis, ur)
            sdot = [dphi * x for x in ur]
            sddot = [ddphi * ur[k] + dphi * dphi * uur[k] for k in range(3)]
            rho = mv(A, s)
            cw = cross(w, mv(A, sdot))
            acc = [a[k] + x + y + 2.0 * z + q for k, (x, y, z, q) in enumerate(zip(
                cross(wdot, rho), cross(w, cross(w, rho)), cw, mv(A, sddot)))]
            f = [u.mass * (self._g[k] - acc[k]) for k in range(3)]
            force = add(force, f)
            torque = add(torque, cross(rho, f))
        return force, torque

    def angular_momentum_rate(self, dphi: float) -> float:
        """H = sum of polar moment x spin rate of all spinning parts (N m s), the unbalance
        counted as a ring of its mass at its radius (its spin average)."""
        H = sum(r.polar_moment * r.ratio * dphi for r in self.rotors)
        if self.unbalance is not None:
            H += self.unbalance.mass * self.unbalance.radius ** 2 * dphi
        return H


def gyroscopic_matrix(H: float, axis, G: np.ndarray) -> np.ndarray:
    """3x3 gyroscopic matrix in the rotation coordinates of the tub: the torque
    tau = -H W x e with W = G theta' enters M q'' + Gm q' + K q = 0 as
    Gm = -G^T H [e]x G (skew-symmetric)."""
    e = np.asarray(axis, float)
    ex = np.array([[0.0, -e[2], e[1]], [e[2], 0.0, -e[0]], [-e[1], e[0], 0.0]])
    return -G.T @ (H * ex) @ G
