"""The spinning parts' loads on the tub in C++ (forces="native", spin_parts="compiled").

`washlab.machine.parts.spinning.SpinLoads` applies the drum's, the motor rotor's and the
unbalance's exact loads to the tub as Python loads, evaluated in every Newton residual and
absent from Newton's matrix. Here the same loads are split in two parts, both exact:

- the part proportional to the tub's accelerations (a, W') is inertia: the tub body carries
  it. Its mass includes the unbalance; its centre of mass and its inertia about the tub
  node are those of tub + axisymmetrised rotors + the rotors' spin-periodic rest
  D_b = R(n phi) dJ0 R(n phi)^T + the unbalance at its current drum angle, all in the tub's
  body axes and functions of time only;
- the rest, in the tub's body axes, is affine in the tub's angular velocity W_b with
  coefficients that depend on time only: [f_b; m_b] = c(t) + K(t) W_b. An
  ObjectConnectorRigidBodySpringDamper from the tub node (marker 0, so that its joint
  frame is the tub's body frame) to ground carries it: its springForceTorqueUserFunction,
  compiled to C++ (exudyn.symbolic), returns offset + damping[:, :3] W_b with
  W_b = -angularVelocity (the relative angular velocity of ground seen from the tub), and
  Exudyn differentiates it for Newton's matrix (through W_b and the frame's rotation).

Exudyn evaluates every residual of a step at the step's end time t_{n+1}, so
`SpinParameters.update(t)` sets c, K (the connector's `offset` and `damping`) and the
body's centre of mass and inertia once per step for t_{n+1}; `NativeForces.commit` checks
that the step ended where they were set and has the step solved again if not.

Terms, per rotor (ratio n, spin axis e0, polar moment Ip, rest dJ0 of its inertia at drum
angle 0; psi = n phi; the body's own Euler terms supply D_b W_b' + W_b x D_b W_b):
  m_b = -Ip (psi'' e0 + psi' W_b x e0) - D_b (psi'' e0 + psi' W_b x e0)
        - psi' (W_b x D_b e0 + e0 x D_b W_b) - psi'^2 e0 x D_b e0
and for the unbalance (mass m at s(t) = c0 + R(phi) r0 from the tub node; the body supplies
m (a + W' x rho + W x (W x rho)) and its weight): f_b = -m (2 W_b x s' + s''), with its
moment s x f_b. `SpinLoads` writes the same loads in global axes with the accelerations;
the tests check connector + body against it on random states.
"""
from __future__ import annotations

import math

import numpy as np
from exudyn.itemInterface import ObjectConnectorRigidBodySpringDamper

from washlab.machine.native import laws as nl
from washlab.machine.parts.spinning import rotation_about as rotation
# plain floats: the terms run once per step, where numpy's small-array overhead would
# dominate, and stay deterministic (no BLAS)
from washlab.machine.parts.vec3 import cross, mm, mv, skew, transpose


class SpinModel:
    """The spinning parts of the fast formulation, in the tub's body axes (the global axes
    at the reference), as the per-step terms of the tub body and the spin connector."""

    def __init__(self, spin_loads, tub_part):
        self.rotors = []
        for rotor, Ip, dJ0 in zip(spin_loads.rotors, spin_loads.polar_moments,
                                  spin_loads.inertia_rests):
            self.rotors.append((np.asarray(rotor.axis, float), float(rotor.ratio), float(Ip),
                                None if dJ0 is None else np.asarray(dJ0, float)))
        self.origin = np.asarray(spin_loads.origin, float)
        u = spin_loads.unbalance
        self.unbalance = None if u is None else (
            float(u.mass), np.asarray(u.axis_point, float) - self.origin,
            np.asarray(u.position, float) - np.asarray(u.axis_point, float),
            np.asarray(u.axis, float))
        self.tub_mass = float(tub_part.mass)
        self.tub_inertia = np.asarray(tub_part.inertia, float)
        self._J = self.tub_inertia.tolist()
        self._rotors = [(e0.tolist(), n, Ip, None if dJ0 is None else dJ0.tolist())
                        for e0, n, Ip, dJ0 in self.rotors]
        self._unbalance = None if self.unbalance is None else (
            self.unbalance[0], *(x.tolist() for x in self.unbalance[1:]))

    @property
    def mass(self) -> float:
        return self.tub_mass + (self.unbalance[0] if self.unbalance is not None else 0.0)

    def terms(self, phi: float, dphi: float, ddphi: float):
        """(com, inertia6, c, K) at drum angle phi and its rates: the body's centre of mass
        and inertia about the node (lists of 3 and 6) and the connector's c (6) and K
        (6 rows of 3), body axes."""
        J = [row[:] for row in self._J]
        c = [0.0] * 6
        K = [[0.0] * 3 for _ in range(6)]
        for e0, n, Ip, dJ0 in self._rotors:
            dpsi, ddpsi = n * dphi, n * ddphi
            E = skew(e0)
            # the axisymmetric part: spin-acceleration reaction and gyroscopic torque
            # (-Ip psi' W x e0 = Ip psi' [e0]x W)
            for i in range(3):
                c[3 + i] -= Ip * ddpsi * e0[i]
                for j in range(3):
                    K[3 + i][j] += Ip * dpsi * E[i][j]
            if dJ0 is None:
                continue
            R = rotation(e0, n * phi)
            D = mm(mm(R, dJ0), transpose(R))
            De0 = mv(D, e0)
            eDe0 = cross(e0, De0)
            DE, ED, S = mm(D, E), mm(E, D), skew(De0)
            for i in range(3):
                c[3 + i] -= ddpsi * De0[i] + dpsi * dpsi * eDe0[i]
                for j in range(3):
                    J[i][j] += D[i][j]
                    K[3 + i][j] += dpsi * (DE[i][j] + S[i][j] - ED[i][j])
        com = [0.0, 0.0, 0.0]
        if self.unbalance is not None:
            m, c0, r0, e0 = self._unbalance
            r = mv(rotation(e0, phi), r0)
            s = [c0[i] + r[i] for i in range(3)]
            er = cross(e0, r)
            eer = cross(e0, er)
            cF = [-m * (ddphi * er[i] + dphi * dphi * eer[i]) for i in range(3)]
            KF = skew([2.0 * m * dphi * x for x in er])          # -2 m W x s' = 2 m [s']x W
            S = skew(s)
            cT, KT = mv(S, cF), mm(S, KF)
            ss = s[0] * s[0] + s[1] * s[1] + s[2] * s[2]
            for i in range(3):
                c[i] += cF[i]
                c[3 + i] += cT[i]
                for j in range(3):
                    K[i][j] += KF[i][j]
                    K[3 + i][j] += KT[i][j]
                    J[i][j] += m * ((ss if i == j else 0.0) - s[i] * s[j])
            com = [m * x / self.mass for x in s]
        inertia6 = [J[0][0], J[1][1], J[2][2], J[1][2], J[0][2], J[0][1]]
        return com, inertia6, c, K


class FourierTerms:
    """`SpinModel.terms` by one small matrix product per step. In phi'' and phi' the terms
    are J(phi), c = phi'' C1(phi) + phi'^2 C2(phi), K = phi' K1(phi), each a trigonometric
    polynomial in phi (degree 2 for the unbalance, 2 n for a rotor's rest with integer
    ratio n). Its coefficients come from a discrete Fourier transform of `terms` on
    equispaced angles (plain floats: deterministic), checked against `terms` at
    construction; None if the check fails (a non-integer ratio: use `terms`)."""

    def __init__(self, model: SpinModel):
        degree = 2
        for _, n, _, dJ0 in model.rotors:
            if dJ0 is not None:
                degree = max(degree, int(round(2 * abs(n))))
        self.degree = degree
        N = 2 * degree + 2
        angles = [2.0 * math.pi * i / N for i in range(N)]
        rows = [self._parts(model, a) for a in angles]
        size = len(rows[0])
        coef = [[sum(r[j] for r in rows) / N for j in range(size)]]
        for k in range(1, degree + 1):
            cos_k = [sum(r[j] * math.cos(k * a) for r, a in zip(rows, angles)) * 2.0 / N for j in range(size)]
            sin_k = [sum(r[j] * math.sin(k * a) for r, a in zip(rows, angles)) * 2.0 / N for j in range(size)]
            coef += [cos_k, sin_k]
        self.C = np.array(coef).T                   # (size, 2 degree + 1)
        self.ok = True
        for phi in (0.3, 1.7, -2.9, 11.3):
            want = np.array(self._parts(model, phi))
            if not np.allclose(self.C @ self._basis(phi), want, rtol=1e-12,
                               atol=1e-12 * max(1.0, np.abs(want).max())):
                self.ok = False

    @staticmethod
    def _parts(model, phi):
        com, J, c2, K1 = model.terms(phi, 1.0, 0.0)
        _, _, c1, _ = model.terms(phi, 0.0, 1.0)
        return com + J + c1 + c2 + [x for row in K1 for x in row]

    def _basis(self, phi):
        out = [1.0]
        for k in range(1, self.degree + 1):
            out += [math.cos(k * phi), math.sin(k * phi)]
        return out

    def __call__(self, phi: float, dphi: float, ddphi: float):
        # numpy on the (39, 2 degree + 1) product only; the rest in plain floats (a
        # step-end cost)
        y = (self.C @ np.array(self._basis(phi))).tolist()
        d2 = dphi * dphi
        c = [ddphi * y[9 + i] + d2 * y[15 + i] for i in range(6)]
        K = [[dphi * y[21 + 3 * i], dphi * y[22 + 3 * i], dphi * y[23 + 3 * i]] for i in range(6)]
        return y[:3], y[3:9], c, K

    def table(self, spins) -> np.ndarray:
        """The terms for many (phi, phi', phi'') at once: rows of com (3), inertia6 (6),
        c (6) and the connector's damping matrix (6 x 6, K in its first three columns),
        flattened: 51 columns."""
        phi, dphi, ddphi = (np.array(x, float) for x in zip(*spins))
        basis = [np.ones_like(phi)]
        for k in range(1, self.degree + 1):
            basis += [np.cos(k * phi), np.sin(k * phi)]
        y = (self.C @ np.array(basis)).T                      # (n, 39)
        out = np.zeros((len(phi), 51))
        out[:, :9] = y[:, :9]
        out[:, 9:15] = ddphi[:, None] * y[:, 9:15] + (dphi * dphi)[:, None] * y[:, 15:21]
        damping = out[:, 15:].reshape(-1, 6, 6)
        damping[:, :, :3] = dphi[:, None, None] * y[:, 21:39].reshape(-1, 6, 3)
        return out


def spin_function(mbs, t, itemNumber, displacement, rotation, velocity, angularVelocity,
                  stiffness, damping, rotJ0, rotJ1, offset):
    """springForceTorqueUserFunction of the spin connector (marker 0 the tub node, marker 1
    ground): offset + damping[:, :3] W_b, W_b = -angularVelocity, in the tub's axes."""
    w = [-angularVelocity[0], -angularVelocity[1], -angularVelocity[2]]
    return [offset[i] + damping[i, 0] * w[0] + damping[i, 1] * w[1] + damping[i, 2] * w[2]
            for i in range(6)]


def add_spin_connector(mbs, m_tub, m_ground, name="spin_loads") -> int:
    """The compiled connector of the spin loads (its c and K set by `SpinParameters`)."""
    zero6 = np.zeros((6, 6)).tolist()
    item = mbs.AddObject(ObjectConnectorRigidBodySpringDamper(
        name=name, markerNumbers=[m_tub, m_ground], stiffness=zero6, damping=zero6,
        offset=[0.0] * 6, springForceTorqueUserFunction=spin_function))
    nl.compile_into(mbs, item, spin_function, "springForceTorqueUserFunction")
    return item


BLOCK = 4096      # step ends per block of `SpinParameters`' table


class SpinParameters:
    """Sets the tub body's centre of mass and inertia and the spin connector's c and K to
    those of time t (`update(t)`; static: drum angle 0 at rest)."""

    def __init__(self, mbs, body, connector, model: SpinModel, spin):
        self.mbs, self.body, self.connector, self.model, self.spin = mbs, body, connector, model, spin
        self.t = math.nan
        self.static = False
        fourier = FourierTerms(model)
        self.terms = fourier if fourier.ok else model.terms
        self._table = None

    def tabulate(self, step: float, end: float) -> None:
        """Prepare `update` for a solve at the fixed `step` up to `end`: the terms at the
        step ends k step are then computed a block of `BLOCK` steps at a time
        (`FourierTerms.table`) and looked up, at the times that lie on that grid (within
        1e-10 s); other times are computed one by one. The drum's path is known in
        advance, and the terms one at a time were ~20 us of a step's Python
        (docs/notes/machine-speed.md). Nothing to prepare without `FourierTerms` (a
        non-integer belt ratio)."""
        self._table = None
        if isinstance(self.terms, FourierTerms) and step > 0.0:
            self._table = (float(step), int(math.ceil(end / step)) + 1, -1, None)

    def set_static(self, flag: bool) -> None:
        self.static = flag
        self.t = math.nan
        self.update(0.0)

    def update(self, t: float) -> None:
        if t == self.t:
            return
        mbs = self.mbs
        row = self._row(t)
        if row is None:        # off the table's grid: the terms at t, one by one
            phi, dphi, ddphi = (0.0, 0.0, 0.0) if self.static else self.spin(t)
            com, inertia6, c, K = self.terms(phi, dphi, ddphi)
            row = [*com, *inertia6, *c, *(x for k in K for x in (*k, 0.0, 0.0, 0.0))]
        mbs.SetObjectParameter(self.body, "physicsCenterOfMass", row[:3])
        mbs.SetObjectParameter(self.body, "physicsInertia", row[3:9])
        mbs.SetObjectParameter(self.connector, "offset", row[9:15])
        mbs.SetObjectParameter(self.connector, "damping", [row[15 + 6 * i:21 + 6 * i] for i in range(6)])
        self.t = t

    def _row(self, t: float):
        """The tabulated terms at t (a list of 51), or None off the table's grid."""
        if self._table is None or self.static:
            return None
        step, last, block, rows = self._table
        k = int(round(t / step))
        if not (0 <= k <= last and abs(t - k * step) <= 1e-10):
            return None
        if k // BLOCK != block:
            block = k // BLOCK
            first = block * BLOCK
            rows = self.terms.table([self.spin(j * step) for j in range(first, min(first + BLOCK, last + 1))])
            self._table = (step, last, block, rows)
        return rows[k - block * BLOCK].tolist()
