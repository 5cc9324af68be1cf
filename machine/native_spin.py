"""The spinning parts' loads on the tub in C++ (forces="native", SPIN_PARTS="compiled").

`washlab.machine.spinning.SpinLoads` applies the drum's, the motor rotor's and the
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

from washlab.machine import native_laws as nl


def skew(a) -> np.ndarray:
    """[a]x: skew(a) @ b = a x b."""
    return np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])


def rotation(axis, angle: float) -> np.ndarray:
    """Rodrigues' rotation matrix about the unit `axis` by `angle`."""
    K = skew(np.asarray(axis, float))
    return np.eye(3) + math.sin(angle) * K + (1.0 - math.cos(angle)) * (K @ K)


class SpinModel:
    """The spinning parts of the fast formulation, in the tub's body axes (the global axes
    at the reference), as the per-step terms of the tub body and the spin connector."""

    def __init__(self, spin_loads, tub_part):
        self.rotors = []
        for rotor, Ip, dJ0 in zip(spin_loads.rotors, spin_loads._Ip, spin_loads._dJ0):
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

    @property
    def mass(self) -> float:
        return self.tub_mass + (self.unbalance[0] if self.unbalance is not None else 0.0)

    def terms(self, phi: float, dphi: float, ddphi: float):
        """(com, inertia6, c, K) at drum angle phi and its rates: the body's centre of mass
        and inertia about the node, and the connector's c (6,) and K (6, 3)."""
        J = self.tub_inertia.copy()
        c = np.zeros(6)
        K = np.zeros((6, 3))
        for e0, n, Ip, dJ0 in self.rotors:
            psi, dpsi, ddpsi = n * phi, n * dphi, n * ddphi
            E = skew(e0)
            # the axisymmetric part: spin-acceleration reaction and gyroscopic torque
            c[3:] -= Ip * ddpsi * e0
            K[3:] += Ip * dpsi * E                      # -Ip psi' W x e0 = Ip psi' [e0]x W
            if dJ0 is None:
                continue
            R = rotation(e0, psi)
            D = R @ dJ0 @ R.T
            J += D
            De0 = D @ e0
            c[3:] -= ddpsi * De0 + dpsi * dpsi * np.cross(e0, De0)
            K[3:] += dpsi * (D @ E + skew(De0) - E @ D)
        com = np.zeros(3)
        if self.unbalance is not None:
            m, c0, r0, e0 = self.unbalance
            r = rotation(e0, phi) @ r0
            s = c0 + r
            er = np.cross(e0, r)
            sd = dphi * er
            sdd = ddphi * er + dphi * dphi * np.cross(e0, er)
            cF = -m * sdd
            KF = 2.0 * m * skew(sd)                      # -2 m W x s' = 2 m [s']x W
            c[:3] += cF
            K[:3] += KF
            S = skew(s)
            c[3:] += S @ cF
            K[3:] += S @ KF
            J += m * (float(s @ s) * np.eye(3) - np.outer(s, s))
            com = m * s / self.mass
        inertia6 = [J[0, 0], J[1, 1], J[2, 2], J[1, 2], J[0, 2], J[0, 1]]
        return com, inertia6, c, K


class FastTerms:
    """`SpinModel.terms` as one matrix product per step: every term is a trigonometric
    polynomial in the drum angle (frequencies 1, 2 of the unbalance, n and 2 n of each
    rotor's rest) times 1, phi', phi'' or phi'^2, so a least-squares fit on samples
    reproduces it exactly; the fit is checked at construction."""

    def __init__(self, model: SpinModel, samples: int = 256, seed: int = 0):
        freqs = {1.0, 2.0}
        for _, n, _, dJ0 in model.rotors:
            if dJ0 is not None:
                freqs |= {abs(n), 2.0 * abs(n)}
        self.freqs = sorted(freqs)
        rng = np.random.default_rng(seed)
        phi = rng.uniform(-np.pi, np.pi, samples)
        dphi = rng.uniform(-150.0, 150.0, samples)
        ddphi = rng.uniform(-50.0, 50.0, samples)
        X = np.array([self.features(*x) for x in zip(phi, dphi, ddphi)])
        Y = np.array([self._flat(model.terms(*x)) for x in zip(phi, dphi, ddphi)])
        self.C, *_ = np.linalg.lstsq(X, Y, rcond=None)
        err = np.abs(X @ self.C - Y).max()
        if not err <= 1e-9 * max(np.abs(Y).max(), 1.0):
            raise AssertionError(f"spin terms: the trigonometric fit is off by {err:g}")
        self.C = np.ascontiguousarray(self.C.T)

    def features(self, phi, dphi, ddphi) -> list[float]:
        h = [1.0]
        for k in self.freqs:
            h += [math.cos(k * phi), math.sin(k * phi)]
        d2 = dphi * dphi
        return h + [dphi * x for x in h] + [ddphi * x for x in h] + [d2 * x for x in h]

    @staticmethod
    def _flat(terms) -> np.ndarray:
        com, inertia6, c, K = terms
        return np.concatenate([com, inertia6, c, np.ravel(K)])

    def __call__(self, phi: float, dphi: float, ddphi: float):
        y = self.C @ self.features(phi, dphi, ddphi)
        return y[:3], y[3:9], y[9:15], y[15:].reshape(6, 3)


def spin_function(mbs, t, itemNumber, displacement, rotation, velocity, angularVelocity,
                  stiffness, damping, rotJ0, rotJ1, offset):
    """springForceTorqueUserFunction of the spin connector (marker 0 the tub node, marker 1
    ground): offset + damping[:, :3] W_b, W_b = -angularVelocity, in the tub's axes."""
    w = [-angularVelocity[0], -angularVelocity[1], -angularVelocity[2]]
    return [offset[i] + damping[i, 0] * w[0] + damping[i, 1] * w[1] + damping[i, 2] * w[2]
            for i in range(6)]


def add_spin_connector(mbs, m_tub, m_ground, name="spin_loads") -> int:
    """The compiled connector of the spin loads (its c and K set by `SpinParameters`)."""
    from exudyn.itemInterface import ObjectConnectorRigidBodySpringDamper

    zero6 = np.zeros((6, 6)).tolist()
    item = mbs.AddObject(ObjectConnectorRigidBodySpringDamper(
        name=name, markerNumbers=[m_tub, m_ground], stiffness=zero6, damping=zero6,
        offset=[0.0] * 6, springForceTorqueUserFunction=spin_function))
    nl.compile_into(mbs, item, spin_function, "springForceTorqueUserFunction")
    return item


class SpinParameters:
    """Sets the tub body's centre of mass and inertia and the spin connector's c and K to
    those of time t (`update(t)`; static: drum angle 0 at rest)."""

    def __init__(self, mbs, body, connector, model: SpinModel, spin):
        self.mbs, self.body, self.connector, self.model, self.spin = mbs, body, connector, model, spin
        self.t = math.nan
        self.static = False
        self.terms = FastTerms(model)
        self._D = np.zeros((6, 6))

    def set_static(self, flag: bool) -> None:
        self.static = flag
        self.t = math.nan
        self.update(0.0)

    def update(self, t: float) -> None:
        if t == self.t:
            return
        phi, dphi, ddphi = (0.0, 0.0, 0.0) if self.static else self.spin(t)
        com, inertia6, c, K = self.terms(phi, dphi, ddphi)
        D = self._D
        D[:, :3] = K
        mbs = self.mbs
        mbs.SetObjectParameter(self.body, "physicsCenterOfMass", com.tolist())
        mbs.SetObjectParameter(self.body, "physicsInertia", inertia6.tolist())
        mbs.SetObjectParameter(self.connector, "offset", c.tolist())
        mbs.SetObjectParameter(self.connector, "damping", D.tolist())
        self.t = t
