"""Linearly implicit treatment of the non-linear force elements (`SolverOptions.forces`).

`washlab.machine.forces.batch` evaluates the struts and feet as Python loads inside every Newton
residual (Newton's matrix sees only native tangent connectors). Here each strut and foot
law is evaluated ONCE per step, after the previous step has converged, and the native
connectors carry an affine model of it over the next step:

    F(z, v) ~ F_p + K (z - z_p) + C (v - v_p),

linearised at the kinematics (z_p, v_p) predicted for the end of the step: v_p by
quadratic extrapolation of the last three converged rates (error O(h^3)), z_p by the
Adams-Moulton rule with it (O(h^4)). The slopes K, C are the law's own at the predicted
point (finite differences; a connector's slope is reset when the law's has moved by more
than 5 %, the stateful laws' slopes are re-evaluated every 10 steps), and the model is
exact at the predicted point whatever the slope. The Newton iterations are then pure C++
for these elements.

- strut i (ObjectConnectorSpringDamper along P-Q, its force f = k (L - L0) + d L' + force
  pulls the markers together): the compression law F(zc, vc), zc = L_ref - L, vc = -L',
  as k = dF/dzc, d = dF/dvc, L0 = L_ref, force = -F_p - k (L_p - L_ref) - d L'_p;
- foot i (ObjectConnectorCartesianSpringDamper, ground to housing at R; it pushes the
  housing by -(k (dR - offset) + d vR)): the vertical law F(z, z'), z = z_pre - dR_z, as
  k_z = dF/dz, d_z = dF/dz', offset_z = dR_z,p + (F_p + d_z vR_z,p) / k_z; the lateral
  part of Eq. (11) is linear and stays the connector's own;
- the spinning parts (`washlab.machine.parts.spinning.SpinLoads`): spin="implicit" (default)
  keeps them as loads evaluated at every residual (exact at convergence; they depend on
  the tub's accelerations); spin="per_step" evaluates them once per step for the tub state
  predicted at the step's end (rotation, angular velocity and accelerations extrapolated)
  and applies them as constant loads: cheaper (no Python inside the iterations at all);
  its accuracy against the implicit spin loads is measured by benchmarks/machine_speed.py.

Laws whose force jumps at zero velocity (Coulomb, Bingham) are taken at the last converged
velocity with no slope, as in `washlab.machine.forces.batch`. The stateful laws are advanced from
their committed state inside each evaluation and committed at the converged state; the
logged foot forces are the laws' at the converged state. The laws themselves are those of
`washlab.components`, reached through `washlab.machine.forces.elements`.

Newton still needs ~2-3 iterations per step at speed: the unbalance's inertia (a load, not
in Newton's matrix) and the haversine dampers' slopes, which change by a factor ~40 at each
velocity reversal while modified Newton keeps its matrix. What this treatment saves is the
Python evaluation of the strut and foot laws inside every iteration.
"""
from __future__ import annotations

import math

import exudyn as exu
import numpy as np

from washlab.machine.parts.spinning import rotation_about
from washlab.machine.parts.vec3 import cross, mv

DZ, DV = 1e-7, 1e-4          # finite-difference steps of the slopes (m, m/s)
_DZ3 = np.array([[0.0], [DZ], [0.0]])     # rows: the point, +dz, +dv
_DV3 = np.array([[0.0], [0.0], [DV]])


class LinearlyImplicitForces:
    """Installs the per-step affine force models on an assembled `Machine` (fast or full)."""

    def __init__(self, machine, step: float, spin: str = "implicit"):
        if spin not in ("implicit", "per_step"):
            raise ValueError(f"spin loads '{spin}': implicit or per_step")
        self.spin_mode = spin
        self._spin_key, self._spin_value = None, None
        self.machine = machine
        self.mbs = machine.mbs
        self.b = machine.batch
        self.h = float(step)
        self.log = None
        self.last = {}
        self.steps = 0
        b = self.b
        self.n_s, self.n_f = len(b.struts), len(b.feet)
        self.explicit = np.zeros(self.n_s, bool)
        for g in b.damper_groups:
            if g.explicit:
                self.explicit[g.index] = True
        self.k_lat = b.K_native[:2].copy()
        self.c_lat = b.C_native[:2].copy()
        self.prev = self.prev2 = None          # the last two converged kinematics
        # the connectors' slopes: reset when the law's has moved by more than
        # slope_tolerance (the model stays exact at the predicted point whatever the slope;
        # the slope only shapes its O(h^3) neighbourhood and Newton's matrix); the stateful
        # laws' slopes are re-evaluated every slope_interval steps
        self.slope_tolerance = 0.05
        self.slope_interval = 10
        self.strut_k_tol = self.strut_c_tol = None
        self.K_s = np.full(self.n_s, np.nan)
        self.C_s = np.full(self.n_s, np.nan)
        self.K_f = np.full(self.n_f, np.nan)
        self.C_f = np.full(self.n_f, np.nan)
        self.stateful_strut = np.zeros(self.n_s, bool)
        self.stateful_strut[[i for i, _ in b.damper_stateful]] = True
        self.stateful_foot = np.zeros(self.n_f, bool)
        self.stateful_foot[[i for i, _ in b.foot_stateful]] = True

    # -- installation
    def install(self, t0: float = 0.0) -> None:
        """Take the loads' user functions off (static solves are done), set the connectors
        to the affine models of the first step and hook the per-step update."""
        mbs = self.mbs
        for load in self.machine.batch_loads:
            mbs.SetLoadParameter(load, "loadVectorUserFunction", 0)
            mbs.SetLoadParameter(load, "loadVector", [0.0, 0.0, 0.0])
        if self.machine.spin_loads is not None and self.spin_mode == "implicit":
            tubF, tubT = self.machine.batch_loads[:2]
            mbs.SetLoadParameter(tubF, "loadVectorUserFunction", lambda m_, t, v: self.spin_now(t)[0])
            mbs.SetLoadParameter(tubT, "loadVectorUserFunction", lambda m_, t, v: self.spin_now(t)[1])
        for conn, L0 in zip(self.b.strut_connectors, self.b.L_ref):
            mbs.SetObjectParameter(conn, "referenceLength", float(L0))
        kin = self.kinematics()
        self.last = self.exact(t0, kin)
        self.prev = kin
        self.prepare(t0, kin, kin)
        mbs.SetPostNewtonUserFunction(self._post_newton)

    def spin_now(self, t: float):
        """The spinning parts' loads at the current iterate (implicit mode), one
        evaluation per residual shared by the force and the torque load."""
        mbs = self.mbs
        key = (t, mbs.systemData.GetODE2Coordinates().tobytes(),
               mbs.systemData.GetODE2Coordinates_tt().tobytes())
        if key != self._spin_key:
            get, out, node = mbs.GetNodeOutput, exu.OutputVariableType, self.b.tub
            self._spin_value = self.machine.spin_loads.loads(
                t, get(node, out.RotationMatrix), None, get(node, out.Acceleration),
                get(node, out.AngularVelocity), get(node, out.AngularAcceleration))
            self._spin_key = key
        return self._spin_value

    def _post_newton(self, mbs_, t):
        m = self.machine
        if not m.static:
            self.step_done(t)
            for hook in m.hooks:
                hook(t)
        return [0.0, -1.0]

    def step_done(self, t: float) -> None:
        """The step to t has converged: commit the stateful laws, log, set up the next step."""
        b = self.b
        kin = self.kinematics()
        for i, e in b.damper_stateful:
            e.commit(t, kin["zc"][i], kin["vc"][i])
        for i, e in b.foot_stateful:
            e.commit(t, kin["zf"][i], kin["vf"][i])
        self.last = self.exact(t, kin, struts=False)
        if self.log is not None:
            self.log.append((t, self.last["foot_force"].copy()))
        b.v_committed = np.array(kin["vc"], float)
        self.prepare(t, kin, self.prev)
        self.prev2, self.prev = self.prev, kin
        self.steps += 1

    # -- kinematics of the converged state
    def kinematics(self) -> dict:
        b, get, out = self.b, self.mbs.GetNodeOutput, exu.OutputVariableType
        tub, hou = b.tub, b.hou
        xt, vt, wt = get(tub, out.Position).tolist(), get(tub, out.Velocity).tolist(), \
            get(tub, out.AngularVelocity).tolist()
        At = get(tub, out.RotationMatrix).reshape(3, 3)
        at, alt = get(tub, out.Acceleration), get(tub, out.AngularAcceleration)
        xh, vh, wh = get(hou, out.Position).tolist(), get(hou, out.Velocity).tolist(), \
            get(hou, out.AngularVelocity).tolist()
        Ah = get(hou, out.RotationMatrix).reshape(3, 3).tolist()
        At_ = At.tolist()
        L, Ld = [], []
        for q, p in zip(b.Q_, b.P_):
            rq, rp = mv(At_, q), mv(Ah, p)
            d = [xt[k] + rq[k] - xh[k] - rp[k] for k in range(3)]
            vq, vp = cross(wt, rq), cross(wh, rp)
            dv = [vt[k] + vq[k] - vh[k] - vp[k] for k in range(3)]
            ell = math.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
            L.append(ell)
            Ld.append((d[0] * dv[0] + d[1] * dv[1] + d[2] * dv[2]) / ell)
        dz, vz = [], []
        for r, r0 in zip(b.R_, b.R_ref_):
            rr = mv(Ah, r)
            dz.append(xh[2] + rr[2] - r0[2])
            vz.append(vh[2] + wh[0] * rr[1] - wh[1] * rr[0])
        L, Ld, dz, vz = np.array(L), np.array(Ld), np.array(dz), np.array(vz)
        return {"L": L, "Ld": Ld, "zc": b.L_ref - L, "vc": -Ld, "dz": dz, "vz": vz,
                "zf": b.z_pre - dz, "vf": -vz, "A": At, "w": np.asarray(wt), "a": at, "wdot": alt}

    # -- the laws
    def strut_forces(self, t, zc, vc, v_committed):
        """Compression forces of the struts at (zc, vc) (arrays of shape (n,) or (m, n))."""
        b = self.b
        L = b.L_ref - zc
        F = np.asarray(b.spring_law(L - b.offset, **b.spring_params), float).copy()
        for g in b.damper_groups:
            idx = g.index
            v = np.broadcast_to(v_committed, vc.shape)[..., idx] if g.explicit else vc[..., idx]
            # the group's parameter arrays (one per element) broadcast over the rows
            F[..., idx] += g.law(zc[..., idx], v, **g.params) if g.takes_z else g.law(v, **g.params)
        return F

    def foot_forces(self, t, z, v):
        b = self.b
        F = np.zeros(np.shape(z))
        for g in b.foot_groups:
            idx = g.index
            F[..., idx] = g.law(z[..., idx], v[..., idx], **g.params)
        return F

    def exact(self, t: float, kin: dict, struts: bool = True) -> dict:
        """The laws at a converged state (stateful ones from their committed state); the
        strut forces only if `struts` (the recording needs the feet's)."""
        b = self.b
        zc, vc = kin["zc"], kin["vc"]
        F = None
        if struts:
            F = self.strut_forces(t, zc, vc, b.v_committed)
            for i, e in b.damper_stateful:
                F[i] += e(t, zc[i], vc[i])
        Ff = self.foot_forces(t, kin["zf"], kin["vf"])
        for i, e in b.foot_stateful:
            Ff[i] = e(t, kin["zf"][i], kin["vf"][i])
        return {"strut_z": zc, "strut_v": vc, "strut_force": F, "foot_z": kin["zf"],
                "foot_v": kin["vf"], "foot_force": Ff}

    def _affine(self, t1, z_p, v_p, stateless, stateful, slopes=True):
        """(F, dF/dz, dF/dv) at the predicted (z_p, v_p): `stateless(t, Z, V)` takes (3, n)
        arrays, `stateful` is the list of (index, Element), whose slopes are evaluated
        only if `slopes` (they move slowly; see `slope_interval`)."""
        F3 = stateless(t1, z_p + _DZ3, v_p + _DV3)
        for i, e in stateful:
            f0 = e(t1, z_p[i], v_p[i])
            F3[0, i] += f0
            if slopes:
                F3[1, i] += e(t1, z_p[i] + DZ, v_p[i])
                F3[2, i] += e(t1, z_p[i], v_p[i] + DV)
            else:
                F3[1, i] += f0
                F3[2, i] += f0
        return F3[0], (F3[1] - F3[0]) / DZ, (F3[2] - F3[0]) / DV

    # -- the affine models of the next step
    def prepare(self, t: float, kin: dict, prev: dict) -> None:
        """Set the connectors and loads to the affine models of the step from t."""
        b, mbs, h = self.b, self.mbs, self.h
        t1 = t + h
        slopes = self.steps % self.slope_interval == 0

        prev2 = self.prev2 if self.prev2 is not None else prev

        def predict(name_x, name_v):
            # rate: quadratic extrapolation of the last three (O(h^3)); position: the
            # Adams-Moulton rule with it (O(h^4))
            v, v1, v2 = kin[name_v], prev[name_v], prev2[name_v]
            v_p = 3.0 * v - 3.0 * v1 + v2
            return kin[name_x] + h / 12.0 * (5.0 * v_p + 8.0 * v - v1), v_p

        # struts: reference length fixed at L_ref, the model's constant in `force`
        zc_p, vc_p = predict("zc", "vc")
        vcom = kin["vc"]
        F, K, C = self._affine(t1, zc_p, vc_p,
                               lambda t_, Z, V: self.strut_forces(t_, Z, V, vcom),
                               b.damper_stateful, slopes)
        C = np.where(self.explicit, 0.0, C)
        allowed = True if slopes else ~self.stateful_strut
        for i in np.flatnonzero(self._changed(self.K_s, K, self.strut_k_tol) & allowed):
            self.K_s[i] = K[i]
            mbs.SetObjectParameter(b.strut_connectors[i], "stiffness", float(K[i]))
        for i in np.flatnonzero(self._changed(self.C_s, C, self.strut_c_tol) & allowed):
            self.C_s[i] = C[i]
            mbs.SetObjectParameter(b.strut_connectors[i], "damping", float(C[i]))
        L_p, Ld_p = b.L_ref - zc_p, -vc_p
        force = -F - self.K_s * (L_p - b.L_ref) - self.C_s * Ld_p
        for i, conn in enumerate(b.strut_connectors):
            mbs.SetObjectParameter(conn, "force", float(force[i]))
        # feet (vertical); the lateral part is linear and the connector's own
        zf_p, vf_p = predict("zf", "vf")
        F, K, C = self._affine(t1, zf_p, vf_p, self.foot_forces, b.foot_stateful, slopes)
        K = np.maximum(K, 1e-3 * np.abs(b.K_native[2]))
        allowed = True if slopes else ~self.stateful_foot
        for i in np.flatnonzero((self._changed(self.K_f, K) | self._changed(self.C_f, C)) & allowed):
            self.K_f[i], self.C_f[i] = K[i], C[i]
            conn = b.foot_connectors[i]
            mbs.SetObjectParameter(conn, "stiffness", [float(self.k_lat[0, i]),
                                                       float(self.k_lat[1, i]), float(K[i])])
            mbs.SetObjectParameter(conn, "damping", [float(self.c_lat[0, i]),
                                                     float(self.c_lat[1, i]), float(C[i])])
        dz_p, vz_p = b.z_pre - zf_p, -vf_p
        off = dz_p + (F + self.C_f * vz_p) / self.K_f
        for i, conn in enumerate(b.foot_connectors):
            mbs.SetObjectParameter(conn, "offset", [0.0, 0.0, float(off[i])])
        # spinning parts on the tub
        spin = self.machine.spin_loads
        if spin is not None and self.spin_mode == "per_step":
            w, wdot = kin["w"], kin["wdot"]
            w_p = w + h * wdot
            a_p = 2.0 * kin["a"] - prev["a"]
            wdot_p = 2.0 * wdot - prev["wdot"]
            theta = h * w + 0.5 * h * h * wdot          # the tub's rotation over the step
            angle = float(np.linalg.norm(theta))
            A_p = kin["A"] if angle == 0.0 else \
                np.asarray(rotation_about(theta / angle, angle)) @ kin["A"]
            fF, fT = spin.loads(t1, A_p, None, a_p, w_p, wdot_p)
            tubF, tubT = self.machine.batch_loads[:2]
            mbs.SetLoadParameter(tubF, "loadVector", fF)
            mbs.SetLoadParameter(tubT, "loadVector", fT)

    def _changed(self, old: np.ndarray, new: np.ndarray, tol: float | None = None) -> np.ndarray:
        """Where a connector's slope `old` is unset or differs from the law's `new` by more
        than `tol` (relative; default slope_tolerance)."""
        tol = self.slope_tolerance if tol is None else tol
        with np.errstate(invalid="ignore"):
            return ~np.isfinite(old) | (np.abs(new - old) > tol
                                        * np.maximum(np.maximum(np.abs(old), np.abs(new)), 1e-300))
