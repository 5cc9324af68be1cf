"""Steps of `assemble`: the tub with the spinning parts (drum, motor rotor, unbalance).

Each step adds the tub body (and whatever of the spinning parts is a body of its own) to a
`washlab.machine.assembly.build.Build` and sets the machine's `spin_loads` for what is not:

- `full_rotors` ("full" formulation): the drum and the motor rotor as Euler-parameter
  bodies on locked generic joints to the tub whose rotation about the spin axis is
  prescribed (drum phi(t), rotor belt ratio x phi(t)); the unbalance a point mass on a
  spherical joint to the drum;
- `merged_loads` ("fast" formulation, and the native path's "loads"): the drum and the
  motor rotor merged into the tub with their spin-averaged inertia, the rest of their
  dynamics and the unbalance exact Python loads (`washlab.machine.parts.spinning`);
- the native fast formulation's other treatments (`AssemblyOptions.spin_parts`, their
  measured speed and accuracy in `washlab.machine.native.forces`): `compiled_spin` (their
  inertia carried by the tub body, the rest a compiled connector), `unbalance_body` (the
  unbalance a body on its compiled path) and `drum_body` (the drum with the unbalance a
  body turning on a compiled drive joint).

The unbalance: "turning" with the drum, "rigid" (fixed to the tub at its drum-angle-0
position: the linearisation at standstill) or "none" (`Build.unbalance`).
"""
from __future__ import annotations

import numpy as np

from washlab.machine.errors import MachineInputError
from washlab.machine.native import forces as native
from washlab.machine.parts.bodies import RigidPart, add_point_mass, combine
from washlab.machine.parts.joints import (LOCKED, axis_frame, generic_joint, position_marker,
                                          spherical_joint)
from washlab.machine.parts.spinning import Rotor, SpinLoads, Unbalance


def rotors(b) -> list[Rotor]:
    """The drum (turning at phi) and the motor rotor (at the belt ratio x phi)."""
    return [Rotor(b.parts["drum"], b.axis, 1.0), Rotor(b.parts["motor_rotor"], b.axis, b.belt)]


def rigid_unbalance(b) -> list[RigidPart]:
    """The unbalance as a part of the tub where it is held rigid, else nothing."""
    return [b.parts["unbalance"]] if b.unbalance == "rigid" else []


def turning_unbalance(b) -> Unbalance | None:
    """The unbalance turning with the drum, as a load (None where it does not turn)."""
    if b.unbalance != "turning":
        return None
    u = b.parts["unbalance"]
    return Unbalance(u.mass, u.com, b.parts["drum"].com, b.axis)


def merged_loads(b) -> None:
    """Drum and motor rotor merged into the tub; their rest and the unbalance as loads."""
    spinning = rotors(b)
    tub = combine("tub", [b.parts["tub"]] + [r.merged for r in spinning] + rigid_unbalance(b))
    b.add_body("tub", tub)
    b.machine.spin_loads = SpinLoads(spinning, turning_unbalance(b), tub.com, b.gravity,
                                     b.machine.spin_now)


def compiled_spin(b) -> None:
    """Drum, motor rotor and unbalance: their inertia carried by the tub body (updated once
    per step), the rest a compiled connector (`washlab.machine.native.spin`)."""
    spinning = rotors(b)
    tub = combine("tub", [b.parts["tub"]] + [r.merged for r in spinning] + rigid_unbalance(b))
    machine = b.machine
    machine.spin_loads = SpinLoads(spinning, turning_unbalance(b), tub.com, b.gravity,
                                   machine.spin_now)
    b.add_body("tub", native.spinning_tub(tub, machine.spin_loads))
    b.spin_tub = native.add_compiled_spin(b.mbs, b.ground, machine.bodies["tub"], tub,
                                          machine.spin_loads, machine.spin_now)


def unbalance_body(b) -> None:
    """Drum and motor rotor merged with their exact loads; the unbalance a body on its
    compiled path relative to the tub (without a turning unbalance: `merged_loads`)."""
    if b.unbalance != "turning":
        merged_loads(b)
        return
    spinning = rotors(b)
    tub = combine("tub", [b.parts["tub"]] + [r.merged for r in spinning])
    b.add_body("tub", tub)
    machine = b.machine
    machine.spin_loads = SpinLoads(spinning, None, tub.com, b.gravity, machine.spin_now)
    u = b.parts["unbalance"]
    b.add_body("unbalance", RigidPart("unbalance", u.mass, u.com, np.zeros((3, 3))))
    arm = u.com - b.parts["drum"].com
    b.drives += native.add_unbalance_joints(
        b.mbs, b.rigid_marker("tub", u.com), b.rigid_marker("unbalance", u.com),
        machine.spin.profile, machine.spin_now, b.axis, arm)
    machine.path_velocities.append(
        (machine.nodes["unbalance"], native.unbalance_path_velocity(machine.spin_now, b.axis, arm)))


def drum_body(b) -> None:
    """The drum (with a turning unbalance) a body on a compiled drive joint to the tub; the
    motor rotor merged into the tub with its exact loads."""
    motor = Rotor(b.parts["motor_rotor"], b.axis, b.belt)
    tub = combine("tub", [b.parts["tub"], motor.merged] + rigid_unbalance(b))
    b.add_body("tub", tub)
    turning = [b.parts["unbalance"]] if b.unbalance == "turning" else []
    b.add_body("drum", combine("drum", [b.parts["drum"]] + turning), spinning=True)
    machine = b.machine
    machine.spin_loads = SpinLoads([motor], None, tub.com, b.gravity, machine.spin_now)
    axis_point = b.parts["drum"].com
    b.drives.append(native.add_drum_drive(
        b.mbs, b.rigid_marker("tub", axis_point), b.rigid_marker("drum", axis_point),
        axis_frame(b.axis), machine.spin.profile, machine.spin_now))


def full_rotors(b) -> None:
    """The "full" formulation: drum and motor rotor as bodies on prescribed locked joints,
    the unbalance a point mass on a spherical joint to the drum."""
    if b.unbalance == "rigid":
        raise MachineInputError("the full formulation carries the unbalance on the drum")
    machine, mbs = b.machine, b.mbs
    b.add_body("tub", b.parts["tub"])
    b.add_body("drum", b.parts["drum"], spinning=True)
    b.add_body("motor_rotor", b.parts["motor_rotor"], spinning=True)
    com = machine.com
    for name, ratio in (("drum", 1.0), ("motor_rotor", b.belt)):
        frame = axis_frame(b.axis)
        m_tub = b.rigid_marker("tub", com[name])
        m_rot = b.rigid_marker(name, com[name])
        generic_joint(mbs, m_tub, m_rot, frame, LOCKED, name=f"drive_{name}",
                      offset=lambda t, r=ratio: r * machine.spin_now(t)[0])
    if b.unbalance != "none":
        u = b.parts["unbalance"]
        machine.nodes["unbalance"], machine.bodies["unbalance"] = add_point_mass(mbs, u, b.gravity)
        com["unbalance"] = u.com
        bodies = machine.bodies
        spherical_joint(mbs, position_marker(mbs, bodies["drum"], com["drum"], com["unbalance"]),
                        position_marker(mbs, bodies["unbalance"], com["unbalance"], com["unbalance"]))


# how the native fast formulation carries the spinning parts (AssemblyOptions.spin_parts)
SPIN_PARTS = {"compiled": compiled_spin, "unbalance_body": unbalance_body,
              "drum_body": drum_body, "loads": merged_loads}
