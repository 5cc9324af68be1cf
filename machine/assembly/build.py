"""A MachineSpec as an Exudyn multibody system (Sections 2-3, Fig. 3).

Two formulations of the same machine:

- "full": 13 bodies as in Table 4. The drum and the motor rotor are Euler-parameter
  bodies on fully locked generic joints to the tub whose rotation about the spin axis is
  prescribed (drum phi(t), rotor 11 phi(t), belt 1:11); the unbalance is a point mass on
  a spherical joint to the drum.
- "fast": the drum and the motor rotor are merged into the tub with their spin-averaged
  inertia and the rest of their dynamics, and the unbalance, enter as exact loads
  (`washlab.machine.parts.spinning`). The fast rotations are then not integrated at all.

Both have the housing and the tub as free bodies, and per strut a piston (Hooke joint to
the tub at Q) and a cylinder (Hooke joint to the housing at P) on a cylindrical joint:
12 mechanical degrees of freedom. Force elements: `washlab.machine.forces.elements` (laws),
`washlab.machine.forces.batch` (struts and feet as loads with native tangent connectors); the
top springs and bushings are native linear connectors built from their laws.

forces="native" (`washlab.machine.native.forces`) builds the struts and feet as connectors whose
laws are compiled expressions (`washlab.machine.native.laws`, tested equal to the
components/ laws) and, in the fast formulation, the unbalance as a body on its compiled
path relative to the tub (6 more coordinates, 6 more constraints: still 12 DOF); the
drum's and motor rotor's loads stay exact Python loads.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from washlab.machine.forces import elements as fe
from washlab.machine.native import forces as native
from washlab.machine.forces.batch import ForceBatch
from washlab.machine.parts.bodies import RigidPart, add_point_mass, add_rigid_body, combine
from washlab.machine.errors import MachineInputError
from washlab.machine.parts.joints import (CYLINDRICAL, HOOKE, LOCKED, axis_frame, generic_joint,
                                    position_marker, rigid_marker, spherical_joint, strut_frame)
from washlab.machine.parts.spinning import Rotor, SpinLoads, Unbalance

STRUTS = ("LF", "LB", "RF", "RB")
FORMULATIONS = ("fast", "full")


@dataclass
class Spin:
    """The prescribed drum rotation: `spin(t) -> (phi, phi', phi'')` about `axis` (unit,
    global; anticlockwise seen from the front is -y) and the unbalance it carries."""

    spin: object = None
    axis: tuple = (0.0, -1.0, 0.0)
    unbalance_mass: float | None = None         # None: Table 4's unbalance
    unbalance_position: tuple | None = None
    # (knots s, omega rad/s) of a piecewise-linear speed profile that `spin` integrates:
    # lets the native formulation compile the unbalance's path (washlab.machine.native.forces)
    profile: tuple | None = None

    def __call__(self, t: float):
        return (0.0, 0.0, 0.0) if self.spin is None else self.spin(t)


@dataclass
class Machine:
    """The assembled system and what the stages need to drive and read it."""

    SC: object
    mbs: object
    spec: object
    formulation: str
    nodes: dict
    bodies: dict
    com: dict                     # body name -> reference centre of mass (global)
    struts: dict
    feet: dict
    foot_connectors: dict
    spin_loads: SpinLoads | None
    spin: Spin
    batch: object = None                           # washlab.machine.forces.batch.ForceBatch
    strut_connectors: dict = field(default_factory=dict)
    hooks: list = field(default_factory=list)      # called as hook(t) after each accepted step
    batch_loads: list = field(default_factory=list)  # the batch's loads: tub F, T, housing F, T
    static: bool = False
    forces: str = "batch"
    # bodies held on a prescribed path relative to the tub (the native path's unbalance):
    # (node, velocity(t) in the tub's axes), so that a run starting at speed starts on it
    path_velocities: list = field(default_factory=list)

    def set_static(self, flag: bool) -> None:
        """Static mode: standstill spin and relaxed internal states (SolveStatic runs at t=1)."""
        self.static = flag
        for elem in self.stateful_elements():
            elem.static = flag
        if self.forces == "native":
            self.batch.set_static(flag)

    def spin_now(self, t: float):
        return (0.0, 0.0, 0.0) if self.static else self.spin(t)

    def stateful_elements(self) -> list:
        return [s.damper for s in self.struts.values()] + [f.vertical for f in self.feet.values()]

    def reset_states(self, t: float = 0.0) -> None:
        self.batch.reset(t)

    @property
    def n_internal_states(self) -> int:
        return sum(len(e.history.state) for e in self.stateful_elements()
                   if e.history is not None and e.stateful_branch)


def assemble(spec, spin: Spin | None = None, *, formulation: str = "fast", damping: bool = True,
             unbalance: str = "turning", forces: str = "batch") -> Machine:
    """Build the Exudyn system of machine `spec` (a MachineSpec).

    damping=False removes every damping term (Section 5.1's undamped linearisation: the
    dashpots, the friction dampers and the Maxwell branch of the feet).
    unbalance: "turning" (with the drum), "rigid" (fixed to the tub at its drum-angle-0
    position, for the linearisation at standstill) or "none".
    forces: "batch" (struts and feet as Python loads with native tangent connectors,
    `washlab.machine.forces.batch`) or "native" (compiled connectors, the unbalance as a body on
    its path: `washlab.machine.native.forces`; every law must have a native expression).
    """
    import exudyn as exu
    from exudyn.itemInterface import (LoadForceVector, LoadTorqueVector, MarkerBodyRigid,
                                      ObjectConnectorCartesianSpringDamper,
                                      ObjectConnectorRigidBodySpringDamper,
                                      ObjectConnectorSpringDamper, ObjectGround)

    if formulation not in FORMULATIONS:
        raise MachineInputError(f"unknown formulation '{formulation}'; valid: {', '.join(FORMULATIONS)}")
    missing = spec.missing()
    if missing:
        raise MachineInputError(f"machine '{spec.name}' lacks {', '.join(missing)}")
    if forces not in ("batch", "native"):
        raise MachineInputError(f"unknown force path '{forces}'; valid: batch, native")
    if forces == "native" and native.unsupported(spec):
        raise MachineInputError(f"machine '{spec.name}': no native law for "
                                f"{', '.join(native.unsupported(spec))}; use forces='batch'")
    spin = spin or Spin()
    g = np.asarray(spec.assumption("gravity"), float)
    belt = float(spec.assumption("belt_ratio"))
    e = np.asarray(spin.axis, float) / np.linalg.norm(spin.axis)
    axis_line = np.asarray(spec.assumption("drum_spin_axis"), float)
    if abs(abs(axis_line @ e) - np.linalg.norm(axis_line)) > 1e-9:
        raise MachineInputError("the spin direction must lie along the drum axis "
                                f"{axis_line.tolist()} of machine '{spec.name}'")

    SC = exu.SystemContainer()
    mbs = SC.AddSystem()
    ground = mbs.AddObject(ObjectGround())
    parts = {name: RigidPart.from_body(b) for name, b in spec.bodies.items()}
    if spin.unbalance_mass is not None:
        parts["unbalance"] = RigidPart("unbalance", float(spin.unbalance_mass),
                                       np.asarray(spin.unbalance_position, float), np.zeros((3, 3)))
    if unbalance not in ("turning", "rigid", "none"):
        raise MachineInputError(f"unbalance mode '{unbalance}'; valid: turning, rigid, none")
    has_unbalance = unbalance != "none" and parts["unbalance"].mass > 0.0
    rigid_unbalance = has_unbalance and unbalance == "rigid"
    drum_axis_point = parts["drum"].com
    nodes, bodies, com = {}, {}, {}

    def add(name, part, spinning=False):
        nodes[name], bodies[name] = add_rigid_body(mbs, part, g, spinning=spinning)
        com[name] = part.com

    machine = Machine(SC, mbs, spec, formulation, nodes, bodies, com, {}, {}, {}, None, spin,
                      forces=forces)
    drives = []
    spin_tub = None
    spin_parts = native.SPIN_PARTS if forces == "native" and formulation == "fast" else None
    turning = has_unbalance and not rigid_unbalance

    # -- tub with the spinning parts
    if spin_parts == "drum_body":
        # the drum (with the unbalance) a body turning on the tub, the motor rotor merged
        motor = Rotor(parts["motor_rotor"], e, belt)
        tub = combine("tub", [parts["tub"], motor.merged] + ([parts["unbalance"]] if rigid_unbalance else []))
        add("tub", tub)
        add("drum", combine("drum", [parts["drum"]] + ([parts["unbalance"]] if turning else [])),
            spinning=True)
        machine.spin_loads = SpinLoads([motor], None, tub.com, g, machine.spin_now)
        drives.append(native.add_drum_drive(
            mbs, rigid_marker(mbs, bodies["tub"], com["tub"], drum_axis_point),
            rigid_marker(mbs, bodies["drum"], com["drum"], drum_axis_point), axis_frame(e),
            spin.profile, machine.spin_now))
    elif spin_parts == "compiled":
        # drum, motor rotor and unbalance: their inertia carried by the tub body (updated
        # once per step), the rest a compiled connector (washlab.machine.native.spin)
        rotors = [Rotor(parts["drum"], e, 1.0), Rotor(parts["motor_rotor"], e, belt)]
        tub = combine("tub", [parts["tub"]] + [r.merged for r in rotors]
                      + ([parts["unbalance"]] if rigid_unbalance else []))
        ub = Unbalance(parts["unbalance"].mass, parts["unbalance"].com, drum_axis_point, e) \
            if turning else None
        machine.spin_loads = SpinLoads(rotors, ub, tub.com, g, machine.spin_now)
        add("tub", native.spinning_tub(tub, machine.spin_loads))
        spin_tub = native.add_compiled_spin(mbs, ground, bodies["tub"], tub, machine.spin_loads,
                                            machine.spin_now)
    elif spin_parts == "unbalance_body" and turning:
        # drum and motor rotor merged with their exact loads; the unbalance a body on its path
        rotors = [Rotor(parts["drum"], e, 1.0), Rotor(parts["motor_rotor"], e, belt)]
        tub = combine("tub", [parts["tub"]] + [r.merged for r in rotors])
        add("tub", tub)
        machine.spin_loads = SpinLoads(rotors, None, tub.com, g, machine.spin_now)
        u = parts["unbalance"]
        add("unbalance", RigidPart("unbalance", u.mass, u.com, np.zeros((3, 3))))
        drives += native.add_unbalance_joints(
            mbs, rigid_marker(mbs, bodies["tub"], com["tub"], u.com),
            rigid_marker(mbs, bodies["unbalance"], com["unbalance"], u.com), spin.profile,
            machine.spin_now, e, u.com - drum_axis_point)
        machine.path_velocities.append(
            (nodes["unbalance"], native.unbalance_path_velocity(machine.spin_now, e,
                                                                u.com - drum_axis_point)))
    elif formulation == "fast":
        rotors = [Rotor(parts["drum"], e, 1.0), Rotor(parts["motor_rotor"], e, belt)]
        tub = combine("tub", [parts["tub"]] + [r.merged for r in rotors]
                      + ([parts["unbalance"]] if rigid_unbalance else []))
        add("tub", tub)
        ub = Unbalance(parts["unbalance"].mass, parts["unbalance"].com, drum_axis_point, e) \
            if has_unbalance and not rigid_unbalance else None
        loads = SpinLoads(rotors, ub, tub.com, g, machine.spin_now)
        machine.spin_loads = loads
    else:
        if rigid_unbalance:
            raise MachineInputError("the full formulation carries the unbalance on the drum")
        add("tub", parts["tub"])
        add("drum", parts["drum"], spinning=True)
        add("motor_rotor", parts["motor_rotor"], spinning=True)
        for name, ratio in (("drum", 1.0), ("motor_rotor", belt)):
            frame = axis_frame(e)
            m_tub = rigid_marker(mbs, bodies["tub"], com["tub"], com[name])
            m_rot = rigid_marker(mbs, bodies[name], com[name], com[name])
            generic_joint(mbs, m_tub, m_rot, frame, LOCKED, name=f"drive_{name}",
                          offset=lambda t, r=ratio: r * machine.spin_now(t)[0])
        if has_unbalance:
            nodes["unbalance"], bodies["unbalance"] = add_point_mass(mbs, parts["unbalance"], g)
            com["unbalance"] = parts["unbalance"].com
            spherical_joint(mbs, position_marker(mbs, bodies["drum"], com["drum"], com["unbalance"]),
                            position_marker(mbs, bodies["unbalance"], com["unbalance"], com["unbalance"]))
    add("housing", parts["housing"])

    # -- struts: piston (Hooke to tub at Q), cylinder (Hooke to housing at P), cylindrical
    offset = float(spec.assumption("strut_spring_length_offset"))
    for s in STRUTS:
        P, Q = spec.point(f"P_{s}"), spec.point(f"Q_{s}")
        frame = strut_frame(P, Q)
        add(f"piston_{s}", parts[f"piston_{s}"])
        add(f"cylinder_{s}", parts[f"cylinder_{s}"])
        pis, cyl = f"piston_{s}", f"cylinder_{s}"
        mQ_tub = rigid_marker(mbs, bodies["tub"], com["tub"], Q)
        mQ_pis = rigid_marker(mbs, bodies[pis], com[pis], Q)
        mP_hou = rigid_marker(mbs, bodies["housing"], com["housing"], P)
        mP_cyl = rigid_marker(mbs, bodies[cyl], com[cyl], P)
        generic_joint(mbs, mQ_tub, mQ_pis, frame, HOOKE, name=f"hooke_upper_{s}")
        generic_joint(mbs, mP_hou, mP_cyl, frame, HOOKE, name=f"hooke_lower_{s}")
        mid = com[pis]
        generic_joint(mbs, rigid_marker(mbs, bodies[cyl], com[cyl], mid),
                      rigid_marker(mbs, bodies[pis], com[pis], mid), frame, CYLINDRICAL,
                      name=f"cylindrical_{s}")
        for slot, m0, m1 in ((f"strut_{s}.bushing_upper", mQ_tub, mQ_pis),
                             (f"strut_{s}.bushing_lower", mP_hou, mP_cyl)):
            K, C = fe.bushing_constants(spec.components[slot])
            if not damping:
                C = [0.0, 0.0]
            stiff = np.diag([0.0, 0.0, 0.0, K[0], K[1], 0.0]).tolist()
            damp = np.diag([0.0, 0.0, 0.0, C[0], C[1], 0.0]).tolist()
            R = frame.tolist()
            mbs.AddObject(ObjectConnectorRigidBodySpringDamper(
                name=slot, markerNumbers=[m0, m1], stiffness=stiff, damping=damp,
                rotationMarker0=R, rotationMarker1=R))
        length_ref = float(np.linalg.norm(Q - P))
        strut = fe.Strut(spec.components[f"strut_{s}.spring"], spec.components[f"strut_{s}.damper"],
                         length_ref, offset, damping)
        machine.struts[s] = strut
        m_P = position_marker(mbs, bodies["housing"], com["housing"], P)
        m_Q = position_marker(mbs, bodies["tub"], com["tub"], Q)
        if forces == "native":
            machine.strut_connectors[s] = native.add_strut(mbs, strut, m_P, m_Q, f"strut_{s}")
            continue
        machine.strut_connectors[s] = mbs.AddObject(ObjectConnectorSpringDamper(
            name=f"strut_{s}_tangent", markerNumbers=[m_P, m_Q],
            stiffness=strut.tangent(), referenceLength=length_ref, damping=0.0))

    # -- feet: ground plane at the preload compression under the mean foot load
    total_mass = sum(p.mass for p in parts.values()) if has_unbalance else \
        sum(p.mass for n, p in parts.items() if n != "unbalance")
    foot_load = total_mass * float(np.linalg.norm(g)) / 4.0
    natives, maxwell = [], {}
    for s in STRUTS:
        R = spec.point(f"R_{s}")
        choice = spec.components[f"foot_{s}"]
        foot = fe.Foot(choice, fe.preload_compression(choice, foot_load), damping)
        K, C = foot.tangent()
        natives.append((K, C))
        m_g = mbs.AddMarker(MarkerBodyRigid(bodyNumber=ground, localPosition=R.tolist()))
        m_h = position_marker(mbs, bodies["housing"], com["housing"], R)
        machine.feet[s] = foot
        if forces == "native":
            machine.foot_connectors[s], maxwell[s] = native.add_foot(mbs, foot, m_g, m_h, f"foot_{s}")
            continue
        machine.foot_connectors[s] = mbs.AddObject(ObjectConnectorCartesianSpringDamper(
            name=f"foot_{s}_tangent", markerNumbers=[m_g, m_h], stiffness=K, damping=C))

    # -- struts and feet evaluated together as loads (washlab.machine.forces.batch)
    if forces == "native":
        batch = native.NativeForces(machine, machine.struts, machine.feet, natives, maxwell,
                                    drives, spin_tub)
        batch.add_force_sensors()
        machine.batch = batch
        if machine.spin_loads is not None and spin_tub is None:
            # the spinning parts' loads on the tub (a force only with the unbalance among them)
            marker = mbs.AddMarker(MarkerBodyRigid(bodyNumber=bodies["tub"], localPosition=[0.0, 0.0, 0.0]))
            machine.batch_loads.append(mbs.AddLoad(LoadTorqueVector(
                markerNumber=marker, bodyFixed=False,
                loadVectorUserFunction=lambda m, t, v: batch.spin_load(t)[1])))
            if machine.spin_loads.unbalance is not None:
                machine.batch_loads.insert(0, mbs.AddLoad(LoadForceVector(
                    markerNumber=marker, bodyFixed=False,
                    loadVectorUserFunction=lambda m, t, v: batch.spin_load(t)[0])))
    else:
        batch = ForceBatch(machine, machine.struts, machine.feet, natives)
        machine.batch = batch
    for body in ("tub", "housing") if forces == "batch" else ():
        marker = mbs.AddMarker(MarkerBodyRigid(bodyNumber=bodies[body], localPosition=[0.0, 0.0, 0.0]))
        k = 0 if body == "tub" else 2
        machine.batch_loads.append(mbs.AddLoad(LoadForceVector(
            markerNumber=marker, bodyFixed=False,
            loadVectorUserFunction=lambda m, t, v, k=k: batch.evaluate(t)[k])))
        machine.batch_loads.append(mbs.AddLoad(LoadTorqueVector(
            markerNumber=marker, bodyFixed=False,
            loadVectorUserFunction=lambda m, t, v, k=k: batch.evaluate(t)[k + 1])))

    # -- top springs (Eq. 3) between the housing (S) and the tub (T)
    for s, slot in (("F", "top_spring_front"), ("B", "top_spring_back")):
        S, T = spec.point(f"S_{s}"), spec.point(f"T_{s}")
        k, x0 = fe.top_spring_constants(spec.components[slot], float(np.linalg.norm(T - S)))
        mbs.AddObject(ObjectConnectorSpringDamper(
            name=slot, markerNumbers=[position_marker(mbs, bodies["housing"], com["housing"], S),
                                      position_marker(mbs, bodies["tub"], com["tub"], T)],
            stiffness=k, referenceLength=x0, damping=0.0))

    def post_newton(mbs_, t):
        # called once Newton has converged on a step, with t its end time: the state is
        # the accepted one, so this is where the stateful laws commit
        if not machine.static:
            redo = batch.commit(t)
            if redo:                  # Newton again at t (see NativeForces.commit)
                return [redo, -1.0]
            for hook in machine.hooks:
                hook(t)
        return [0.0, -1.0]
    mbs.SetPostNewtonUserFunction(post_newton)
    mbs.Assemble()
    batch.reset(0.0)
    return machine


def degrees_of_freedom(machine: Machine) -> dict:
    """Mechanical DOF (Exudyn's rank count) and the internal states of stateful laws."""
    info = machine.mbs.ComputeSystemDegreeOfFreedom()
    return {"mechanical": int(info["degreeOfFreedom"]),
            "redundant_constraints": int(info["redundantConstraints"]),
            "internal_states": machine.n_internal_states,
            "ode2_coordinates": int(info["nODE2"]), "constraints": int(info["nAE"])}
