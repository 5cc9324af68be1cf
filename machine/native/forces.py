"""The struts, the feet and the unbalance as native Exudyn items (forces="native").

The batch path (`washlab.machine.forces.batch`) evaluates the struts and feet in Python inside
every Newton residual and applies them as loads, which Newton's matrix does not see. Here
each law is a connector whose force is a compiled expression of `washlab.machine.native.laws`
(made from the components/ laws themselves), so Exudyn evaluates it in C++ and
differentiates it for its Newton matrix:

- strut: ObjectConnectorSpringDamper P (housing) - Q (tub), spring Eq. (2) + damper;
- foot: ObjectConnectorCartesianSpringDamper ground - housing at R with the lateral Eq. (11)
  and the elastic vertical law; the Maxwell branch of Eq. (12-14) a second one whose
  `stiffness` parameter carries the committed branch state (t_n, w_n, z_n);
- the spinning parts of the fast formulation, by `AssemblyOptions.spin_parts`
  (`washlab.machine.assembly.spin_parts`):
  - "compiled" (the default): no Python inside Newton at all. The tub body carries the
    inertia of the drum, the motor rotor and the unbalance (their acceleration terms,
    centre of mass and inertia set once per step for the step's end time), and a compiled
    ground-tub connector the rest of their exact loads, affine in the tub's angular
    velocity (`washlab.machine.native.spin`; equal to `SpinLoads` to ~1e-13 on random
    states, the same discrete equations as the implicit path). On the 1000 rpm ramp
    (first 12.5 s, 1 ms, Newton tolerances 1e-8) it runs the same solution as
    "unbalance_body" within 0.13 % of range, at ~1.5x its speed; its Newton matrix holds
    the gyroscopic terms, so a fresh matrix pays (`SolverOptions.jacobian_interval`);
  - "unbalance_body" (the previous default): the unbalance a body of its mass, without rotational
    inertia (Table 4 gives none), locked to the tub by two generic joints whose offset is
    its compiled path R(phi(t)) r0 - r0 in the tub's axes: its inertia is in Newton's
    matrix (the batch path applies m (g - a) as a load). The drum and the motor rotor
    stay merged into the tub with their exact loads (`washlab.machine.parts.spinning`), a
    Python torque on the tub;
  - "drum_body": the drum with the unbalance one Euler-parameter body on a locked generic
    joint whose rotation about the spin axis is the compiled phi(t). Exact too, but its
    constraint Jacobian turns with the drum, so modified Newton's matrix goes stale: on
    the 1000 rpm ramp at 1 ms it took 5.0 iterations and 2827 matrix updates against 3.8
    and 89 (0.66x against 1.0x real time, CPU, loaded machine);
  - "loads": all three as the batch path's exact Python loads (3.4 iterations per step,
    0.95x).
  The three converge to one solution with the step (benchmarks/machine_speed.py
  --convergence): what separates them at 1 ms (0.1 %) is the unbalance body's path
  integration, far below the 1 ms step's own integration error (1.4 % of the foot
  forces' range against 0.125 ms).

Python runs once per accepted step only: the Maxwell states advance with the components/
law's `exact_update` (all Maxwell feet at once), the explicit dampers (Coulomb, Bingham)
are evaluated at the step's velocity, the spin parameters are set for the next step
("compiled"); the foot forces are logged by C++ sensors. With "compiled" nothing runs in
Python inside Newton; with the other two the spinning parts' loads do.
"""
from __future__ import annotations

import exudyn as exu
import numpy as np
from exudyn.itemInterface import (MarkerBodyRigid, ObjectConnectorCartesianSpringDamper,
                                  ObjectConnectorSpringDamper, ObjectJointGeneric, SensorObject)

from washlab.machine.native import laws as nl
from washlab.machine.forces.batch import ForceBatch
from washlab.machine.errors import MachineInputError
from washlab.machine.parts.bodies import RigidPart
from washlab.machine.native import spin as ns


def unsupported(spec) -> list[str]:
    """Slots of `spec` whose law has no native expression (empty: forces="native" works)."""
    out = []
    for slot, choice in spec.components.items():
        if getattr(choice, "law", None) is not None:
            out.append(slot)                   # a law object of its own (virtual lab truth)
        elif choice.family == "strut_damper" and choice.model not in nl.NATIVE_DAMPERS:
            out.append(slot)
        elif choice.family == "foot" and choice.model not in nl.NATIVE_FEET:
            out.append(slot)
        elif choice.family == "strut_spring" and choice.model not in nl.NATIVE_STRUT_SPRINGS:
            out.append(slot)
    return out


def add_strut(mbs, strut, m_P, m_Q, name: str) -> int:
    """The strut's native connector (markers: housing P, tub Q)."""
    d = strut.damper
    args = (strut.spring_params, d.choice.model, d.params, strut.length_ref, strut.offset)
    item = mbs.AddObject(ObjectConnectorSpringDamper(
        name=name, markerNumbers=[m_P, m_Q], referenceLength=strut.length_ref, stiffness=0.0,
        damping=0.0, force=0.0, springForceUserFunction=nl.strut_function(nl.FLOAT, *args)))
    nl.compile_into(mbs, item, nl.strut_function(nl.symbolic_ops(), *args), "springForceUserFunction")
    return item


def add_foot(mbs, foot, m_ground, m_housing, name: str) -> tuple[int, int | None]:
    """The foot's native connector and, for a Maxwell foot, its branch connector."""
    e = foot.vertical
    args = (e.choice.model, e.params, foot.z_pre, foot.lateral_params)
    zero = [0.0, 0.0, 0.0]
    item = mbs.AddObject(ObjectConnectorCartesianSpringDamper(
        name=name, markerNumbers=[m_ground, m_housing], stiffness=zero, damping=zero, offset=zero,
        springForceUserFunction=nl.foot_function(nl.FLOAT, *args)))
    nl.compile_into(mbs, item, nl.foot_function(nl.symbolic_ops(), *args), "springForceUserFunction")
    branch = None
    if e.stateful and e.stateful_branch:
        k4, c1 = e.params["k4"], e.params["c1"]
        if not (k4 > 0.0 and c1 > 0.0):
            raise MachineInputError(f"foot '{name}': the Maxwell branch needs k4 > 0 and c1 > 0 "
                                    "for the native formulation")
        branch = mbs.AddObject(ObjectConnectorCartesianSpringDamper(
            name=f"{name}_maxwell", markerNumbers=[m_ground, m_housing],
            stiffness=[0.0, 0.0, foot.z_pre], damping=zero, offset=zero,
            springForceUserFunction=nl.maxwell_function(nl.FLOAT, k4, c1, foot.z_pre)))
        nl.compile_into(mbs, branch, nl.maxwell_function(nl.symbolic_ops(), k4, c1, foot.z_pre),
                        "springForceUserFunction")
    return item, branch


def add_drum_drive(mbs, m_tub, m_drum, frame, profile, spin, name="drive_drum") -> int:
    """Locked generic joint (frame: z along the spin axis) between the tub and the drum at
    the drum's axis point, its rotation about z prescribed as phi(t). profile = (knots,
    omega) compiles it; None keeps `spin(t) -> (phi, phi', phi'')` in Python."""
    def python_offset(mbs_, t, item, params):
        return [0.0, 0.0, 0.0, 0.0, 0.0, params[0] * spin(t)[0]]

    def python_offset_t(mbs_, t, item, params):
        return [0.0, 0.0, 0.0, 0.0, 0.0, params[0] * spin(t)[1]]

    R = np.asarray(frame, float).tolist()
    joint = mbs.AddObject(ObjectJointGeneric(
        name=name, markerNumbers=[m_tub, m_drum], constrainedAxes=[1] * 6,
        rotationMarker0=R, rotationMarker1=R,
        offsetUserFunctionParameters=[1.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        offsetUserFunction=python_offset, offsetUserFunction_t=python_offset_t))
    if profile is not None and len(profile[0]) <= 64:
        f, f_t = nl.drive_offset_functions(nl.symbolic_ops(), profile[0], profile[1])
        nl.compile_into(mbs, joint, f, "offsetUserFunction")
        nl.compile_into(mbs, joint, f_t, "offsetUserFunction_t")
    return joint


def spinning_tub(tub, spin_loads):
    """The tub body of spin_parts="compiled": tub + axisymmetrised rotors, with the turning
    unbalance's mass (its centre of mass and inertia are set per step: `spin.SpinParameters`)."""

    m_u = spin_loads.unbalance.mass if spin_loads.unbalance is not None else 0.0
    return RigidPart(tub.name, tub.mass + m_u, tub.com.copy(), tub.inertia.copy())


def add_compiled_spin(mbs, ground, tub_body, tub, spin_loads, spin):
    """The compiled spin connector (tub node - ground) and the per-step parameters of it
    and of the tub body (`washlab.machine.native.spin`); returns the `SpinParameters`."""
    model = ns.SpinModel(spin_loads, tub)
    m_t = mbs.AddMarker(MarkerBodyRigid(bodyNumber=tub_body, localPosition=[0.0, 0.0, 0.0]))
    m_g = mbs.AddMarker(MarkerBodyRigid(bodyNumber=ground, localPosition=tub.com.tolist()))
    connector = ns.add_spin_connector(mbs, m_t, m_g)
    parameters = ns.SpinParameters(mbs, tub_body, connector, model, spin)
    parameters.update(0.0)
    return parameters


def unbalance_path_velocity(spin, axis, r0):
    """velocity(t) of the unbalance on its path, in the tub's axes (the rate of the joints'
    offset R(phi) r0 - r0)."""
    def velocity(t: float) -> np.ndarray:
        phi, dphi, _ = spin(t)
        return np.asarray(nl.rodrigues_rate(nl.FLOAT, axis, r0, phi, dphi), dtype=float)
    return velocity


def add_unbalance_joints(mbs, m_tub, m_unbalance, profile, spin, axis, r0, name="unbalance_path"):
    """Generic joints (identity frame: tub axes) locking the unbalance body to the tub marker
    at its drum-angle-0 position, offset by R(phi) r0 - r0 (tub axes).
    profile = (knots, omega) compiles it; None uses `spin(t) -> (phi, phi', phi'')` in Python."""
    I3 = np.eye(3).tolist()

    def python_offset(mbs_, t, item, params):
        phi, dphi, _ = spin(t)
        d = nl.rodrigues(nl.FLOAT, axis, r0, params[0] * phi)
        return d + [0.0, 0.0, 0.0]

    def python_offset_t(mbs_, t, item, params):
        phi, dphi, _ = spin(t)
        d = nl.rodrigues_rate(nl.FLOAT, axis, r0, params[0] * phi, params[0] * dphi)
        return d + [0.0, 0.0, 0.0]

    # Exudyn applies a translational offset in global axes when all three translations of
    # one joint are locked, and in the joint frame (here: the tub's axes) otherwise: so two
    # joints, x'y' and z' (with the rotations), lock the six relative coordinates together
    joints = []
    for k, axes in enumerate(([1, 1, 0, 1, 1, 1], [0, 0, 1, 0, 0, 0])):
        joint = mbs.AddObject(ObjectJointGeneric(
            name=f"{name}_{k}", markerNumbers=[m_tub, m_unbalance], constrainedAxes=axes,
            rotationMarker0=I3, rotationMarker1=I3,
            offsetUserFunctionParameters=[1.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            offsetUserFunction=python_offset, offsetUserFunction_t=python_offset_t))
        if profile is not None and len(profile[0]) <= 64:
            ops = nl.symbolic_ops()
            f, f_t = nl.unbalance_offset_functions(ops, profile[0], profile[1], axis, r0)
            nl.compile_into(mbs, joint, f, "offsetUserFunction")
            nl.compile_into(mbs, joint, f_t, "offsetUserFunction_t")
        joints.append(joint)
    return joints


# the post-Newton error that makes Exudyn repeat a step's Newton iteration (above
# timeIntegration.discontinuous.iterationTolerance, 1 by default)
REDO = 1e3


class NativeForces(ForceBatch):
    """The batch's Python evaluation for reports (reset, equilibrium), and the once-per-step
    work of the native items: commit the Maxwell states, set the explicit dampers' forces,
    log the foot forces. Nothing here runs inside Newton."""

    def __init__(self, machine, struts, feet, foot_native, maxwell: dict, drives=(), spin_tub=None):
        super().__init__(machine, struts, feet, foot_native)
        self.maxwell = [maxwell.get(s) for s in feet]
        self.drives = list(drives)
        self.spin_tub = spin_tub         # native.spin.SpinParameters (spin_parts="compiled")
        self._log_head = None
        self._maxwell_law = None
        self._spin_key = self._spin_value = None
        self._solver = None              # the running dynamic solver (_step_size)
        self.explicit = [i for i, s in enumerate(self.struts)
                         if s.damper.choice.model in nl.EXPLICIT_DAMPERS]

    def _outputs(self, item):
        out = exu.OutputVariableType
        return (self.mbs.GetObjectOutput(item, out.Displacement),
                self.mbs.GetObjectOutput(item, out.Velocity))

    def foot_forces(self) -> np.ndarray:
        get, F = self.mbs.GetObjectOutput, exu.OutputVariableType.Force
        out = []
        for item, branch in zip(self.foot_connectors, self.maxwell):
            f = -get(item, F)[2]
            if branch is not None:
                f -= get(branch, F)[2]
            out.append(f)
        return np.array(out)

    def add_force_sensors(self) -> None:
        """C++ sensors of the foot connectors' forces: the foot-force log costs no Python."""
        F = exu.OutputVariableType.Force
        self._sensors = [[self.mbs.AddSensor(SensorObject(objectNumber=item, outputVariableType=F,
                                                          storeInternal=True))
                          for item in (conn, branch) if item is not None]
                         for conn, branch in zip(self.foot_connectors, self.maxwell)]

    @property
    def log(self):
        """[(t, vertical foot forces)]: the entries set before the solve, then the sensors'."""
        head = self._log_head
        if head is None or not getattr(self, "_sensors", None):
            return head
        data = [sum(self.mbs.GetSensorStoredData(s) for s in group) for group in self._sensors]
        n = len(self._sensors[0])
        if data[0].ndim != 2 or data[0].shape[0] == 0:
            return head
        t = data[0][:, 0] / n
        F = -np.column_stack([d[:, 3] for d in data])
        return head + [(float(ti), Fi) for ti, Fi in zip(t, F) if ti > head[-1][0] + 1e-12]

    @log.setter
    def log(self, value):
        self._log_head = value

    def commit(self, t: float) -> float:
        """Once per converged step at t. Returns 0, or a post-Newton error that makes
        Exudyn solve the step again: when the tub's inertia was not set for t (a step of
        another size than the last one), it is set now and nothing is committed."""
        if self.spin_tub is not None:
            if not abs(self.spin_tub.t - t) <= 1e-10:
                self.spin_tub.update(t)
                return REDO
            self.spin_tub.update(t + self._step_size())
        if self._maxwell_law is not None:
            self._commit_maxwell(float(t))
        if self.explicit:
            self._set_explicit()
        return 0.0

    def _commit_maxwell(self, t: float) -> None:
        """The branch deflections w = z - u advanced exactly over the step to t (Eq. 13,
        z linear over the step: `laws.maxwell_branch`, the branch connectors' own
        expression, made from the components/ law that MaxwellFoot.exact_update uses), in
        plain floats, and set as the branch connectors' committed state (t, w, z).

        The feet's compressions come from the housing node's position and rotation (two
        outputs for all feet instead of one per foot: the step-end commit's share of a
        step, benchmarks/machine_speed.py); z = z_pre - (x_h + A R_h - R)_z, the foot
        connector's displacement (ground marker at R, housing marker at R)."""
        get, out = self.mbs.GetNodeOutput, exu.OutputVariableType
        x = get(self.hou, out.Position)
        A = get(self.hou, out.RotationMatrix)      # row-major 3 x 3, flattened
        a0, a1, a2, x2 = float(A[6]), float(A[7]), float(A[8]), float(x[2])
        dt = t - self._t
        if dt != self._maxwell_dt:
            # w_new = a w_n + b dz over a step dt (maxwell_branch_deflection's terms, per foot)
            self._maxwell_ab = [(nl.maxwell_branch(nl.FLOAT, 0.0, dt, 0.0, 1.0, 0.0, k4, c1) / k4,
                                 nl.maxwell_branch(nl.FLOAT, 1.0, dt, 0.0, 0.0, 0.0, k4, c1) / k4)
                                for k4, c1 in self._k4c1]
            self._maxwell_dt = dt
        set_parameter = self.mbs.SetObjectParameter
        u_new, z_new = [], []
        for k, i in enumerate(self._maxwell_index):
            r, rr = self._R_local[i], self._R_ref_z[i]
            z = self._z_pre[i] - (x2 + a0 * r[0] + a1 * r[1] + a2 * r[2] - rr)
            z_n = self._z[k]
            a, b = self._maxwell_ab[k]
            w = a * (z_n - self._u[k]) + b * (z - z_n)
            u_new.append(z - w)
            z_new.append(z)
            set_parameter(self._maxwell_items[k], "stiffness", [t, w, z])
        self._u, self._z, self._t = u_new, z_new, t

    def _step_size(self) -> float:
        """The solver's current step size (the next step's, unless it changes it)."""
        solver = self._solver
        if solver is None:
            solver = self._solver = self.mbs.sys.get("dynamicSolver")
        h = float(solver.it.currentStepSize) if solver is not None else 0.0
        return h if h > 0.0 else self.step

    def _sync_maxwell(self) -> None:
        """Take the Maxwell states from the feet's histories (after a reset) and set the
        branch connectors from them."""
        idx = [i for i, b in enumerate(self.maxwell) if b is not None]
        self._maxwell_index = idx
        self._maxwell_law = None
        if not idx:
            return
        hist = [self.feet[i].vertical.history for i in idx]
        self._maxwell_law = hist[0].law
        self._maxwell_params = {k: np.array([h.params[k] for h in hist]) for k in hist[0].params}
        self._u = [float(h.state[0]) for h in hist]
        self._z = [float(h.z) for h in hist]
        self._k4c1 = [(float(h.params["k4"]), float(h.params["c1"])) for h in hist]
        self._t = hist[0].t
        self._maxwell_dt = None
        self._maxwell_items = [self.maxwell[i] for i in idx]
        self._R_local = self.R.T.tolist()
        self._R_ref_z = [float(x) for x in self.R_ref[2]]
        self._z_pre = [float(f.z_pre) for f in self.feet]
        for k, i in enumerate(idx):
            self.mbs.SetObjectParameter(self.maxwell[i], "stiffness",
                                        [self._t, float(self._z[k] - self._u[k]), float(self._z[k])])

    def _set_explicit(self, static: bool = False) -> None:
        for i in self.explicit:
            item = self.strut_connectors[i]
            if static:
                f = 0.0
            else:
                d, v = self._outputs(item)
                vc = -float(np.dot(d, v) / np.linalg.norm(d))
                f = float(self.struts[i].damper.law(vc, **self.struts[i].damper.params))
            self.mbs.SetObjectParameter(item, "force", f)

    def spin_load(self, t: float):
        """(force, torque) of the spinning parts' loads on the tub (`SpinLoads.loads`): the
        motor rotor's, and the drum's and the unbalance's where they are not bodies."""
        loads = self.machine.spin_loads
        key = self.state_key(t) if loads.unbalance is not None else None
        if key is not None and key == self._spin_key:
            return self._spin_value
        out, get = exu.OutputVariableType, self.mbs.GetNodeOutput
        A = get(self.tub, out.RotationMatrix)
        w = get(self.tub, out.AngularVelocity)
        # an axisymmetric rotor's torque has no angular-acceleration term
        wdot = get(self.tub, out.AngularAcceleration) \
            if loads.unbalance is not None or any(d is not None for d in loads.inertia_rests) else (0.0, 0.0, 0.0)
        a = get(self.tub, out.Acceleration) if loads.unbalance is not None else (0.0, 0.0, 0.0)
        self._spin_value = loads.loads(t, A, None, a, w, wdot)
        self._spin_key = key
        return self._spin_value

    def update_tangents(self, t: float, threshold: float = 0.1) -> None:
        """Nothing to do: Exudyn differentiates the native laws itself."""

    def reset(self, t: float = 0.0) -> None:
        super().reset(t)
        self._solver = None
        if self.spin_tub is not None:
            self.spin_tub.update(t)
        self._sync_maxwell()
        self._set_explicit(static=self.machine.static)

    def set_static(self, flag: bool) -> None:
        """Static mode: the drum at angle 0, no Maxwell branch, no friction."""
        mbs = self.mbs
        for joint in self.drives:
            mbs.SetObjectParameter(joint, "offsetUserFunctionParameters",
                                   [0.0 if flag else 1.0, 0.0, 0.0, 0.0, 0.0, 0.0])
        for branch in self.maxwell:
            if branch is not None:
                mbs.SetObjectParameter(branch, "activeConnector", not flag)
        if self.spin_tub is not None:
            self.spin_tub.set_static(flag)
        if flag:
            self._set_explicit(static=True)
