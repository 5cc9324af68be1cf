"""All non-linear force elements of the machine evaluated together, as loads.

Exudyn calls a Python user function per connector, and each call into a numpy force law
costs tens of microseconds whatever the array size. The struts and the feet are therefore
evaluated here in one pass per residual evaluation, each law called once for all four
elements that share it, from the states of the tub and the housing; the results (and the
spinning parts' loads of the fast formulation) are applied as one force and one torque on
each of the two bodies.

Loads are not part of Exudyn's Newton matrix. Each strut and each foot therefore also has
a native linear connector with its tangent stiffness (strut spring; foot at its preload),
which gives Newton a good matrix (the static solve needs the struts' stiffness, the
dynamic one the feet's), and the native connector's force is subtracted in the load: the
force on the bodies is the law's, exactly. The friction dampers' slopes, left out of the
matrix, are tiny beside the tub's inertia term M / (beta h^2).
"""
from __future__ import annotations

import math

import exudyn as exu
import numpy as np

from washlab.machine.parts.vec3 import cross, mv


class LawGroup:
    """Elements that share one stateless law, evaluated in one vectorised call.

    A law with a jump at zero velocity (Coulomb, Bingham: sgn(v)) has no Newton solution
    while the damper sticks, so such a group is evaluated at the velocity of the last
    accepted step (`explicit`): first order in the step, but it always converges."""

    def __init__(self, law, index, params: list[dict], takes_z: bool):
        self.law = law
        self.index = np.asarray(index)
        self.params = {k: np.array([p[k] for p in params]) for k in params[0]}
        self.takes_z = takes_z
        self.explicit = (not takes_z) and _jumps_at_zero(law, self.params)

    def __call__(self, z, v, v_committed=None):
        zi, vi = z[self.index], v[self.index]
        if self.explicit and v_committed is not None:
            vi = v_committed[self.index]
        return self.law(zi, vi, **self.params) if self.takes_z else self.law(vi, **self.params)


def _jumps_at_zero(law, params) -> bool:
    eps = 1e-9
    n = len(next(iter(params.values())))
    up = np.asarray(law(np.full(n, eps), **params), float)
    down = np.asarray(law(np.full(n, -eps), **params), float)
    scale = np.abs(np.asarray(law(np.full(n, 0.1), **params), float)) + 1e-12
    return bool(np.any(np.abs(up - down) > 1e-3 * scale))


def group_elements(elements) -> tuple[list[LawGroup], list[tuple[int, object]]]:
    """Split `forces.Element`s into vectorised stateless groups and stateful ones."""
    groups: dict[str, list[int]] = {}
    stateful = []
    for i, e in enumerate(elements):
        if e.stateful:
            stateful.append((i, e))
        else:
            groups.setdefault(e.choice.model, []).append(i)
    out = []
    for model, idx in groups.items():
        e0 = elements[idx[0]]
        out.append(LawGroup(e0.law, idx, [elements[i].params for i in idx], e0.choice.family == "foot"))
    return out, stateful


class ForceBatch:
    """Struts, feet and spinning parts as loads on the tub and the housing.

    `evaluate(t)` returns (tub force, tub torque, housing force, housing torque), global,
    the torques about each body's node; it caches on the system state, so the four load
    user functions of one residual evaluation share one pass.
    """

    def __init__(self, machine, struts, feet, foot_native):
        self.machine = machine
        self.mbs = machine.mbs
        self.tub, self.hou = machine.nodes["tub"], machine.nodes["housing"]
        c_t, c_h = machine.com["tub"], machine.com["housing"]
        spec = machine.spec
        names = list(struts)
        self.struts = [struts[s] for s in names]
        self.Q = np.array([spec.point(f"Q_{s}") - c_t for s in names]).T
        self.P = np.array([spec.point(f"P_{s}") - c_h for s in names]).T
        self.L_ref = np.array([s.length_ref for s in self.struts])
        self.offset = np.array([s.offset for s in self.struts])
        spring = self.struts[0]
        if any(s.spring_law is not spring.spring_law for s in self.struts):
            raise ValueError("all struts must share one spring law")
        self.spring_law = spring.spring_law
        self.spring_params = {k: np.array([s.spring_params[k] for s in self.struts])
                              for k in spring.spring_params}
        self.damper_groups, self.damper_stateful = group_elements([s.damper for s in self.struts])
        fnames = list(feet)
        self.feet = [feet[s] for s in fnames]
        self.R_ref = np.array([spec.point(f"R_{s}") for s in fnames]).T
        self.R = self.R_ref - c_h[:, None]
        self.Q_, self.P_ = self.Q.T.tolist(), self.P.T.tolist()
        self.R_, self.R_ref_ = self.R.T.tolist(), self.R_ref.T.tolist()
        self.z_pre = np.array([f.z_pre for f in self.feet])
        self.foot_groups, self.foot_stateful = group_elements([f.vertical for f in self.feet])
        self.lateral = self.feet[0].lateral
        self.lateral_params = {k: np.array([f.lateral_params[k] for f in self.feet])
                               for k in self.feet[0].lateral_params}
        self.K_native = np.array([k for k, _ in foot_native]).T     # 3 x 4
        self.C_native = np.array([c for _, c in foot_native]).T
        self.K_strut = np.array([s.tangent() for s in self.struts])
        self.k_spring = self.K_strut.copy()
        self.D_strut = np.zeros(len(self.struts))
        self.strut_connectors = [machine.strut_connectors[s] for s in names]
        self.foot_connectors = [machine.foot_connectors[s] for s in fnames]
        self.step = 1e-3       # the solver's step, for the consistent tangents
        self._key = None
        self._value = None
        self.last = {}
        self.log = None        # a list: commit() appends (t, foot forces) for the outputs
        self.v_committed = np.zeros(len(self.struts))

    # -- kinematics
    def _node(self, node, accelerations=False):
        out, get = exu.OutputVariableType, self.mbs.GetNodeOutput
        x = get(node, out.Position)
        A = get(node, out.RotationMatrix).reshape(3, 3)
        v = get(node, out.Velocity)
        w = get(node, out.AngularVelocity)
        if accelerations:
            return x, A, v, w, get(node, out.Acceleration), get(node, out.AngularAcceleration)
        return x, A, v, w

    def state_key(self, t):
        sd = self.mbs.systemData
        return (t, sd.GetODE2Coordinates().tobytes(), sd.GetODE2Coordinates_t().tobytes(),
                sd.GetODE2Coordinates_tt().tobytes())

    def evaluate(self, t: float):
        key = self.state_key(t)
        if key == self._key:
            return self._value
        self._value = self._evaluate(t)
        self._key = key
        return self._value

    def _evaluate(self, t: float):
        # plain floats for the 3-vectors: numpy's per-call overhead on 3 x 4 arrays would
        # cost more than the force laws themselves
        m = self.machine
        xt, At, vt, wt, at, alt = self._node(self.tub, accelerations=True)
        xh, Ah, vh, wh = self._node(self.hou)
        static = m.static
        xt_, vt_, wt_ = xt.tolist(), vt.tolist(), wt.tolist()
        xh_, vh_, wh_ = xh.tolist(), vh.tolist(), wh.tolist()
        At_, Ah_ = At.tolist(), Ah.tolist()
        # struts: Q on the tub, P on the housing
        rQ = [mv(At_, q) for q in self.Q_]
        rP = [mv(Ah_, p) for p in self.P_]
        n_, L, Ldot = [], [], []
        for q, p in zip(rQ, rP):
            d = [xt_[k] + q[k] - xh_[k] - p[k] for k in range(3)]
            vq, vp = cross(wt_, q), cross(wh_, p)
            dv = [vt_[k] + vq[k] - vh_[k] - vp[k] for k in range(3)]
            ell = math.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
            nn = [d[0] / ell, d[1] / ell, d[2] / ell]
            n_.append(nn)
            L.append(ell)
            Ldot.append(nn[0] * dv[0] + nn[1] * dv[1] + nn[2] * dv[2])
        L, Ldot = np.array(L), np.array(Ldot)
        zc, vc = self.L_ref - L, -Ldot                      # compression and its rate
        if static:
            vc = np.zeros_like(vc)
        F = np.asarray(self.spring_law(L - self.offset, **self.spring_params), float) \
            + self.damper_forces(t, zc, vc)
        # plus the native tangent spring's tension, which this load cancels
        native_tension = self.K_strut * (L - self.L_ref) + (0.0 if static else self.D_strut * Ldot)
        Fn = (F + native_tension).tolist()                   # pushes the tub away from P
        tub_F, tub_T, hou_F, hou_T = [0.0] * 3, [0.0] * 3, [0.0] * 3, [0.0] * 3
        for nn, f, q, p in zip(n_, Fn, rQ, rP):
            fv = [nn[0] * f, nn[1] * f, nn[2] * f]
            tq, tp = cross(q, fv), cross(p, fv)
            for k in range(3):
                tub_F[k] += fv[k]
                hou_F[k] -= fv[k]
                tub_T[k] += tq[k]
                hou_T[k] -= tp[k]
        # feet: the law's force minus the native tangent connector's
        rR = [mv(Ah_, r) for r in self.R_]
        dR, vR = [], []
        for r, r0 in zip(rR, self.R_ref_):
            vr = cross(wh_, r)
            dR.append([xh_[k] + r[k] - r0[k] for k in range(3)])
            vR.append([vh_[k] + vr[k] for k in range(3)])
        dR, vR = np.array(dR).T, np.array(vR).T
        z = self.z_pre - dR[2]
        zd = np.zeros(len(z)) if static else -vR[2]
        vx, vy = (0.0 * vR[0], 0.0 * vR[1]) if static else (vR[0], vR[1])
        Fz = self.foot_vertical(t, z, zd)
        Fx, Fy = self.lateral(dR[0], dR[1], vx, vy, **self.lateral_params)
        native = self.K_native * dR + (0.0 if static else self.C_native * vR)
        f_h = (np.array([-Fx, -Fy, Fz]) + native).T.tolist()
        for r, fv in zip(rR, f_h):
            tr = cross(r, fv)
            for k in range(3):
                hou_F[k] += fv[k]
                hou_T[k] += tr[k]
        if m.spin_loads is not None:
            sF, sT = m.spin_loads.loads(t, At, vt, at, wt, alt)
            tub_F = [tub_F[k] + sF[k] for k in range(3)]
            tub_T = [tub_T[k] + sT[k] for k in range(3)]
        self.last = {"strut_z": zc, "strut_v": vc, "strut_force": F, "foot_z": z, "foot_v": zd,
                     "foot_force": Fz}
        return tub_F, tub_T, hou_F, hou_T

    def damper_forces(self, t, z, v):
        F = np.zeros(len(z))
        v_c = None if self.machine.static else self.v_committed
        for g in self.damper_groups:
            F[g.index] = g(z, v, v_c)
        for i, e in self.damper_stateful:
            F[i] = e(t, z[i], v[i])
        return F

    def foot_vertical(self, t, z, v):
        F = np.zeros(len(z))
        for g in self.foot_groups:
            F[g.index] = g(z, v)
        for i, e in self.foot_stateful:
            F[i] = e(t, z[i], v[i])
        return F

    def commit(self, t: float) -> None:
        """Commit the stateful laws' states at the converged state of time t."""
        self.evaluate(t)
        last = self.last
        if self.log is not None:
            self.log.append((t, last["foot_force"].copy()))
        for i, e in self.damper_stateful:
            e.commit(t, last["strut_z"][i], last["strut_v"][i])
        for i, e in self.foot_stateful:
            e.commit(t, last["foot_z"][i], last["foot_v"][i])
        self.v_committed = np.array(last["strut_v"], float)
        self.update_tangents(t)
        self._key = None

    def update_tangents(self, t: float, threshold: float = 0.1) -> None:
        """Set the native connectors to the laws' current tangents (their forces are
        cancelled in the loads, so only Newton's matrix changes); a tangent is reset when
        it has moved by more than `threshold` (relative)."""
        mbs, last, h = self.mbs, self.last, self.step
        if not last:
            self.evaluate(t)
            last = self.last
        explicit = {int(i) for g in self.damper_groups if g.explicit for i in g.index}
        for i, s in enumerate(self.struts):
            k, c = s.damper.tangent(t, last["strut_z"][i], last["strut_v"][i], h)
            if i in explicit:
                c = 0.0              # evaluated at the last step's velocity: no slope in the step
            k += self.k_spring[i]
            if abs(k - self.K_strut[i]) > threshold * self.K_strut[i] \
                    or abs(c - self.D_strut[i]) > threshold * self.D_strut[i]:
                self.K_strut[i], self.D_strut[i] = k, c
                mbs.SetObjectParameter(self.strut_connectors[i], "stiffness", float(k))
                mbs.SetObjectParameter(self.strut_connectors[i], "damping", float(c))
        for i, f in enumerate(self.feet):
            k, c = f.vertical.tangent(t, last["foot_z"][i], last["foot_v"][i], h)
            if not f.vertical.stateful:
                h_z = 1e-7
                k = (f.vertical(t, last["foot_z"][i] + h_z, last["foot_v"][i])
                     - f.vertical(t, last["foot_z"][i] - h_z, last["foot_v"][i])) / (2 * h_z)
            if abs(k - self.K_native[2, i]) > threshold * self.K_native[2, i] \
                    or abs(c - self.C_native[2, i]) > threshold * self.C_native[2, i]:
                self.K_native[2, i], self.C_native[2, i] = k, c
                mbs.SetObjectParameter(self.foot_connectors[i], "stiffness", self.K_native[:, i].tolist())
                mbs.SetObjectParameter(self.foot_connectors[i], "damping", self.C_native[:, i].tolist())

    def reset(self, t: float = 0.0) -> None:
        self._key = None
        self.evaluate(t)
        for i, e in self.damper_stateful:
            e.reset(t, self.last["strut_z"][i])
        for i, e in self.foot_stateful:
            e.reset(t, self.last["foot_z"][i])
        self.v_committed = np.array(self.last["strut_v"], float)
        self._key = None
