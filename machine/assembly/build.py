"""A MachineSpec as an Exudyn multibody system (Sections 2-3, Fig. 3), in short steps.

Two formulations of the same machine (`AssemblyOptions.formulation`):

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
laws are compiled expressions (`washlab.machine.native.laws`, made from the
components/ laws themselves) and, in the fast formulation, the spinning parts as `AssemblyOptions.spin_parts`
says (by default their inertia in the tub body and the rest a compiled connector).

`assemble` runs the steps in the order Exudyn numbers the items: the tub with the spinning
parts (`washlab.machine.assembly.spin_parts`), the housing, the struts and the feet
(`washlab.machine.assembly.suspension`), the force path's evaluation and loads
(`washlab.machine.assembly.force_paths`), the top springs, then the per-step commit.
Each step takes the `Build` that `start` returns, so that it can be run and tested alone.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import exudyn as exu
import numpy as np
from exudyn.itemInterface import ObjectGround

from washlab.machine.assembly import force_paths, spin_parts, suspension
from washlab.machine.errors import MachineInputError
from washlab.machine.parts.bodies import RigidPart, add_rigid_body
from washlab.machine.parts.joints import position_marker, rigid_marker
from washlab.machine.parts.spinning import SpinLoads

FORMULATIONS = ("fast", "full")
UNBALANCE = ("turning", "rigid", "none")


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


@dataclass(frozen=True)
class AssemblyOptions:
    """How `assemble` builds the machine.

    formulation: "fast" or "full" (the module docstring).
    damping: False removes every damping term (Section 5.1's undamped linearisation: the
    dashpots, the friction dampers and the Maxwell branch of the feet).
    unbalance: "turning" (with the drum), "rigid" (fixed to the tub at its drum-angle-0
    position, for the linearisation at standstill) or "none".
    forces: "batch" (struts and feet as Python loads with native tangent connectors,
    `washlab.machine.forces.batch`) or "native" (compiled connectors:
    `washlab.machine.native.forces`; every law must have a native expression).
    spin_parts: how the native fast formulation carries the spinning parts (a key of
    `washlab.machine.assembly.spin_parts.SPIN_PARTS`: "compiled", "unbalance_body",
    "drum_body", "loads"; their speed and accuracy: `washlab.machine.native.forces`).
    """

    formulation: str = "fast"
    damping: bool = True
    unbalance: str = "turning"
    forces: str = "batch"
    spin_parts: str = "compiled"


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


@dataclass
class Build:
    """A machine under construction: what the steps of `assemble` share."""

    machine: Machine
    options: AssemblyOptions
    force_path: force_paths.ForcePath
    ground: int
    parts: dict                  # name -> RigidPart: Table 4, the spin's unbalance if it gives one
    gravity: np.ndarray
    axis: np.ndarray             # the unit spin direction
    belt: float                  # motor-rotor turns per drum turn
    unbalance: str               # "turning", "rigid" or "none" (also for a massless unbalance)
    drives: list = field(default_factory=list)   # joints whose offset is the drum angle
    spin_tub: object = None      # washlab.machine.native.spin.SpinParameters ("compiled")
    foot_tangents: list = field(default_factory=list)  # (K, C) of each foot at its preload
    maxwell: dict = field(default_factory=dict)  # foot -> its Maxwell branch connector (native)

    @property
    def mbs(self):
        return self.machine.mbs

    @property
    def spec(self):
        return self.machine.spec

    def add_body(self, name: str, part: RigidPart, spinning: bool = False) -> None:
        m = self.machine
        m.nodes[name], m.bodies[name] = add_rigid_body(self.mbs, part, self.gravity, spinning=spinning)
        m.com[name] = part.com

    def rigid_marker(self, body: str, point) -> int:
        """A rigid marker on `body` at the global reference `point`."""
        m = self.machine
        return rigid_marker(self.mbs, m.bodies[body], m.com[body], point)

    def position_marker(self, body: str, point) -> int:
        m = self.machine
        return position_marker(self.mbs, m.bodies[body], m.com[body], point)


def assemble(spec, spin: Spin | None = None, options: AssemblyOptions = AssemblyOptions()) -> Machine:
    """Build the Exudyn system of machine `spec` (a MachineSpec) turning as `spin` says."""
    b = start(spec, spin or Spin(), options)
    spinning_step(options)(b)
    b.add_body("housing", b.parts["housing"])
    suspension.add_struts(b)
    suspension.add_feet(b)
    b.force_path.evaluation(b)
    suspension.add_top_springs(b)
    finish(b)
    return b.machine


def lookup(registry: dict, name: str, what: str):
    """registry[name], or MachineInputError listing the valid names."""
    try:
        return registry[name]
    except KeyError:
        raise MachineInputError(f"unknown {what} '{name}'; valid: {', '.join(registry)}") from None


def spinning_step(options: AssemblyOptions):
    """The step that adds the tub with the spinning parts (`washlab.machine.assembly.spin_parts`)."""
    step = lookup(spin_parts.SPIN_PARTS, options.spin_parts, "spin-part treatment")
    if options.formulation == "full":
        return spin_parts.full_rotors
    return step if options.forces == "native" else spin_parts.merged_loads


def check(spec, spin: Spin, options: AssemblyOptions) -> force_paths.ForcePath:
    """Refuse options and machines that cannot be built; returns the force path."""
    if options.formulation not in FORMULATIONS:
        raise MachineInputError(f"unknown formulation '{options.formulation}'; valid: {', '.join(FORMULATIONS)}")
    missing = spec.missing()
    if missing:
        raise MachineInputError(f"machine '{spec.name}' lacks {', '.join(missing)}")
    spec.check_applied()             # loop effects as records only would silently be left out
    path = lookup(force_paths.FORCE_PATHS, options.forces, "force path")
    unsupported = path.unsupported(spec)
    if unsupported:
        raise MachineInputError(f"machine '{spec.name}': no native law for "
                                f"{', '.join(unsupported)}; use forces='batch'")
    if options.unbalance not in UNBALANCE:
        raise MachineInputError(f"unbalance mode '{options.unbalance}'; valid: {', '.join(UNBALANCE)}")
    spinning_step(options)           # an unknown spin-part treatment: refused before any item
    e = np.asarray(spin.axis, float) / np.linalg.norm(spin.axis)
    axis_line = np.asarray(spec.assumption("drum_spin_axis"), float)
    if abs(abs(axis_line @ e) - np.linalg.norm(axis_line)) > 1e-9:
        raise MachineInputError("the spin direction must lie along the drum axis "
                                f"{axis_line.tolist()} of machine '{spec.name}'")
    return path


def rigid_parts(spec, spin: Spin) -> dict:
    """The machine's rigid parts (Table 4), with the spin's unbalance where it gives one."""
    parts = {name: RigidPart.from_body(body) for name, body in spec.bodies.items()}
    if spin.unbalance_mass is not None:
        parts["unbalance"] = RigidPart("unbalance", float(spin.unbalance_mass),
                                       np.asarray(spin.unbalance_position, float), np.zeros((3, 3)))
    return parts


def start(spec, spin: Spin, options: AssemblyOptions) -> Build:
    """A new Exudyn system with its ground, and the `Build` the steps share."""
    path = check(spec, spin, options)
    SC = exu.SystemContainer()
    mbs = SC.AddSystem()
    ground = mbs.AddObject(ObjectGround())
    parts = rigid_parts(spec, spin)
    unbalance = options.unbalance if parts["unbalance"].mass > 0.0 else "none"
    machine = Machine(SC, mbs, spec, options.formulation, {}, {}, {}, {}, {}, {}, None, spin,
                      forces=options.forces)
    return Build(machine, options, path, ground, parts,
                 gravity=np.asarray(spec.assumption("gravity"), float),
                 axis=np.asarray(spin.axis, float) / np.linalg.norm(spin.axis),
                 belt=float(spec.assumption("belt_ratio")), unbalance=unbalance)


def finish(b: Build) -> None:
    """The per-step commit of the stateful laws and the step hooks; Assemble; the laws'
    states at t = 0."""
    machine, batch = b.machine, b.machine.batch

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
    b.mbs.SetPostNewtonUserFunction(post_newton)
    b.mbs.Assemble()
    batch.reset(0.0)


def degrees_of_freedom(machine: Machine) -> dict:
    """Mechanical DOF (Exudyn's rank count) and the internal states of stateful laws."""
    info = machine.mbs.ComputeSystemDegreeOfFreedom()
    return {"mechanical": int(info["degreeOfFreedom"]),
            "redundant_constraints": int(info["redundantConstraints"]),
            "internal_states": machine.n_internal_states,
            "ode2_coordinates": int(info["nODE2"]), "constraints": int(info["nAE"])}
