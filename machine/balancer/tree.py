"""The balancer carrier in minimal coordinates: one Exudyn KinematicTree, all laws in C++.

The same mechanics as the "bodies" formulation (`washlab.machine.balancer.bodies`: rigid-
body balls on revolute joints), written in the joint coordinates of an open tree instead
of redundant bodies with constraints:

- the tub (6 coordinates: x, y, z, then Cardan angles about x, y, z, of the carrier's
  suspension point `carrier.origin`: its centre of mass for the hand-placed carrier, the
  machine's tub node for a condensed one),
- the drum + unbalance (one revolute coordinate about the drum axis, relative to the tub,
  held to the prescribed drum angle by one coordinate constraint),
- the carrier's further rotors (the motor rotor of a condensed carrier: one revolute
  coordinate each, held to ratio x the drum angle),
- each ball (one revolute coordinate about the drum axis, relative to the tub: its angle on
  the track from the lowest point; its inertia about its centre is I_BB, so the tree gives
  the revolute-joint ball of the paper, inertia I_BB + m_BB R_BB^2 about the axis, and all
  its inertial coupling with the tub exactly).

Eq. 28-29 act between neighbouring balls of one ring as a coordinate spring on the angle
difference u: the ball centres are 2 R_BB sin(u/2) apart, so the Hertz force F_H along the
line of centres gives the generalised torques -/+ F_H R_BB cos(u/2). The pair is internal to
the tub, so nothing else acts on it (the radial part is carried by the track). Eq. 30 is a
coordinate damper C_B (thetadot_i - omega(t)) between the ball and the ground, i.e. a torque
on the ball relative to the tub with its reaction on the tub. Gravity is the tree's own.
The drive, the contacts and the drum angle are Exudyn symbolic functions (C++ in the
Newton loop). Only the impact step control (`washlab.machine.balancer.impacts`) stays in
Python, once per step.

Why this is faster (benchmarks/balancer_sweep.py): 17 coordinates and one constraint
instead of 84 coordinates and 68 constraints, and no Python in the Newton iterations.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import exudyn as exu
import exudyn.itemInterface as ei
import numpy as np
from exudyn.utilities import CreateSymbolicUserFunction

from washlab.machine.balancer.carrier import RotatingDrum, held_masses, rotating_drum, suspension_laws
from washlab.machine.balancer.case import BalancerScenario, Case, carrier_run, solve_carrier, solver_settings
from washlab.machine.balancer.impacts import REDO, impact_step
from washlab.machine.balancer.spec import BalancerSpec, check_spec, contact_stiffness, neighbour_pairs

_KEEP: list = []  # symbolic user functions must outlive the items that use them
esym = exu.symbolic
TUB_LINK = 5
DRUM_LINK = 6  # then the carrier's rotors (the motor rotor), then the balls


@dataclass
class TreeModel:
    mbs: object
    tree: int
    node: int
    n_planes: int
    n_balls: int
    ball_links: list[list[int]]
    initial_angles: list[list[float]]
    centres: list[np.ndarray]  # tub frame, each plane's track centre
    frames: list[np.ndarray]
    drum: RotatingDrum  # drum + unbalance, in the drum link's frame
    contacts: list[int]  # Hertz connectors, in the order of the pairs (plane by plane)


@dataclass
class Links:
    """The tree's links, in the order of their joint coordinates."""

    types: list = field(default_factory=list)
    parents: list = field(default_factory=list)
    transforms: list = field(default_factory=list)
    offsets: list = field(default_factory=list)
    masses: list = field(default_factory=list)
    coms: list = field(default_factory=list)
    inertias: list = field(default_factory=list)
    q0: list = field(default_factory=list)

    def add(self, joint, parent: int, transform, offset, mass: float, com, inertia, q0: float = 0.0) -> int:
        self.types.append(joint)
        self.parents.append(parent)
        self.transforms.append(transform)
        self.offsets.append(offset)
        self.masses.append(mass)
        self.coms.append(com)
        self.inertias.append(inertia)
        self.q0.append(q0)
        return len(self.types) - 1


def _symbolic(mbs, fn, name, item):
    sym = CreateSymbolicUserFunction(mbs, fn, name, item)
    mbs.SetObjectParameter(item, name, sym)
    _KEEP.append(sym)


def tub_and_drum_links(carrier, drum: RotatingDrum) -> Links:
    """The tub's six coordinates of `carrier.origin` (its mass on the last) and the drum's
    revolute coordinate about the drum axis."""
    jt, eye, zero, origin = exu.JointType, np.eye(3), np.zeros(3), carrier.origin
    links = Links()
    for k, joint in enumerate((jt.PrismaticX, jt.PrismaticY, jt.PrismaticZ, jt.RevoluteX, jt.RevoluteY)):
        links.add(joint, k - 1, eye, zero, 0.0, zero, np.zeros((3, 3)))
    links.add(jt.RevoluteZ, 4, eye, zero, carrier.tub_mass, carrier.tub_com - origin, carrier.tub_inertia)
    links.add(jt.RevoluteZ, TUB_LINK, drum.frame, carrier.drum_centre - origin, drum.mass, drum.com,
              drum.inertia)
    return links


def add_rotor_links(links: Links, carrier, frame) -> list[int]:
    """The carrier's further turning parts (the motor rotor), a link each."""
    return [links.add(exu.JointType.RevoluteZ, TUB_LINK, frame, rotor.centre - carrier.origin, rotor.mass,
                      np.zeros(3), frame.T @ rotor.inertia @ frame)
            for rotor in carrier.rotors]


def add_ball_links(links: Links, carrier, balancer: BalancerSpec, frame) -> tuple[list, list, list]:
    """A link per ball, on the tracks of the balancer's planes. Returns the links per plane,
    the tracks' centres (from `carrier.origin`) and the ball angles per plane."""
    check_spec(balancer)
    ball_links, centres = [], []
    angles = balancer.initial_angles()
    for offset, plane in zip(balancer.plane_offsets, angles):
        c_local = carrier.drum_centre - carrier.origin + offset * carrier.drum_axis
        ball_links.append([links.add(exu.JointType.RevoluteZ, TUB_LINK, frame, c_local, balancer.ball_mass,
                                     np.array([balancer.track_radius, 0.0, 0.0]),
                                     balancer.ball_inertia * np.eye(3), theta)
                           for theta in plane])
        centres.append(c_local)
    return ball_links, centres, angles


def add_kinematic_tree(mbs, links: Links, carrier, g) -> tuple[int, int]:
    """The node of the tree's coordinates and the ObjectKinematicTree. Returns (node, tree)."""
    q0 = links.q0
    node = mbs.AddNode(ei.NodeGenericODE2(referenceCoordinates=[0.0] * len(q0), initialCoordinates=q0,
                                          initialCoordinates_t=[0.0] * len(q0), numberOfODE2Coordinates=len(q0)))
    tree = mbs.AddObject(ei.ObjectKinematicTree(
        nodeNumber=node, gravity=g.tolist(), baseOffset=list(carrier.origin), jointTypes=links.types,
        linkParents=links.parents,
        jointTransformations=exu.Matrix3DList([np.asarray(t) for t in links.transforms]),
        jointOffsets=exu.Vector3DList([list(o) for o in links.offsets]),
        linkInertiasCOM=exu.Matrix3DList([np.asarray(i) for i in links.inertias]),
        linkCOMs=exu.Vector3DList([list(c) for c in links.coms]), linkMasses=links.masses))
    return node, tree


def spin_expressions(scenario: BalancerScenario):
    """The prescribed drum angle and speed relative to the tub (the ramp, then the hold) as
    symbolic offset functions."""
    alpha, w_top = scenario.ramp_rate, scenario.top_speed
    t_ramp = w_top / alpha

    def drum_angle(mbs, t, itemNumber, lOffset):
        return esym.IfThenElse(t < t_ramp, 0.5 * alpha * t * t, 0.5 * w_top * t_ramp + w_top * (t - t_ramp))

    def drum_speed(mbs, t, itemNumber, lOffset):
        return esym.min(alpha * t, w_top)

    return drum_angle, drum_speed


def add_drives(mbs, coordinate, m_fixed: int, scenario: BalancerScenario, carrier, rotor_links) -> None:
    """The drum's angle held to the drum angle, each rotor's to its ratio x the drum angle."""
    drum_angle, drum_speed = spin_expressions(scenario)
    drum = mbs.AddObject(ei.ObjectConnectorCoordinate(
        markerNumbers=[m_fixed, coordinate(DRUM_LINK)],
        offsetUserFunction=lambda mbs, t, i, o: scenario.angle(t),
        offsetUserFunction_t=lambda mbs, t, i, o: scenario.speed(t)))
    _symbolic(mbs, drum_angle, "offsetUserFunction", drum)
    _symbolic(mbs, drum_speed, "offsetUserFunction_t", drum)
    for rotor, link in zip(carrier.rotors, rotor_links):
        item = mbs.AddObject(ei.ObjectConnectorCoordinate(
            markerNumbers=[m_fixed, coordinate(link)],
            offsetUserFunction=lambda mbs, t, i, o, r=rotor.ratio: r * scenario.angle(t),
            offsetUserFunction_t=lambda mbs, t, i, o, r=rotor.ratio: r * scenario.speed(t)))
        angle, speed = _scaled(drum_angle, rotor.ratio), _scaled(drum_speed, rotor.ratio)
        _symbolic(mbs, angle, "offsetUserFunction", item)
        _symbolic(mbs, speed, "offsetUserFunction_t", item)


def add_ball_laws(mbs, coordinate, m_fixed: int, scenario: BalancerScenario, balancer: BalancerSpec,
                  ball_links) -> list[int]:
    """Per plane, each ball's drive (Eq. 30) and the Hertz contacts of neighbouring balls
    (Eq. 28-29). Returns the contacts."""
    c_b = balancer.drive_damping
    alpha, w_top = scenario.ramp_rate, scenario.top_speed

    def drive(mbs, t, itemNumber, u, v, k, d, offset):
        # Eq. 30 on the ball: -f = C_B (omega(t) - thetadot)
        return c_b * (v - esym.min(alpha * t, w_top))

    k_h = contact_stiffness(balancer)
    a_hc, r_track, r_ball = balancer.contact_damping, balancer.track_radius, balancer.ball_radius
    contacts = []
    for links in ball_links:
        for link in links:
            item = mbs.AddObject(ei.ObjectConnectorCoordinateSpringDamper(
                markerNumbers=[m_fixed, coordinate(link)], damping=c_b,
                springForceUserFunction=lambda mbs, t, i, u, v, k, d, o: d * (v - scenario.speed(t))))
            _symbolic(mbs, drive, "springForceUserFunction", item)
        for i, j in neighbour_pairs(balancer.balls_per_plane):
            wrap = 2.0 * math.pi if j < i else 0.0  # the pair closing the ring
            contact = symbolic_contact(esym, k_h, a_hc, r_track, r_ball, wrap)
            item = mbs.AddObject(ei.ObjectConnectorCoordinateSpringDamper(
                markerNumbers=[coordinate(links[i]), coordinate(links[j])],
                springForceUserFunction=python_contact(k_h, a_hc, r_track, r_ball, wrap)))
            _symbolic(mbs, contact, "springForceUserFunction", item)
            contacts.append(item)
    return contacts


def build_tree(mbs, carrier, scenario, balancer: BalancerSpec | None, *, unbalance_offset: float,
               unbalance_mass: float, gravity) -> TreeModel:
    """Add the carrier (+ balancer) to `mbs`; the suspension is left to the caller."""
    g = np.asarray(gravity, dtype=float)
    drum = rotating_drum(carrier, unbalance_radius=scenario.unbalance_radius, unbalance_offset=unbalance_offset,
                         unbalance_mass=unbalance_mass, gravity=g)
    links = tub_and_drum_links(carrier, drum)
    rotor_links = add_rotor_links(links, carrier, drum.frame)
    ball_links, centres, initial = add_ball_links(links, carrier, balancer, drum.frame) \
        if balancer is not None else ([], [], [])
    node, tree = add_kinematic_tree(mbs, links, carrier, g)
    ground_node = mbs.AddNode(ei.NodePointGround())
    m_fixed = mbs.AddMarker(ei.MarkerNodeCoordinate(nodeNumber=ground_node, coordinate=0))

    def coordinate(k):
        return mbs.AddMarker(ei.MarkerNodeCoordinate(nodeNumber=node, coordinate=k))

    add_drives(mbs, coordinate, m_fixed, scenario, carrier, rotor_links)
    contacts = add_ball_laws(mbs, coordinate, m_fixed, scenario, balancer, ball_links) \
        if balancer is not None else []
    return TreeModel(mbs=mbs, tree=tree, node=node, n_planes=len(ball_links),
                     n_balls=balancer.balls_per_plane if balancer is not None else 0, drum=drum,
                     contacts=contacts, ball_links=ball_links, initial_angles=initial, centres=centres,
                     frames=[drum.frame] * len(ball_links))


def _scaled(fn, ratio: float):
    """The symbolic offset function `fn` times `ratio` (a rotor turning at ratio x the drum)."""
    def scaled(mbs, t, itemNumber, lOffset):
        return ratio * fn(mbs, t, itemNumber, lOffset)

    return scaled


def symbolic_contact(esym, k_h, a_hc, r_track, r_ball, wrap):
    """The contact law of a ball pair on the angle difference, as a symbolic function."""
    def contact(mbs, t, itemNumber, u, v, k, d, offset):
        # u = theta_j - theta_i (+ 2 pi for the pair closing the ring): the centres are
        # 2 R sin(u/2) apart; the force is positive in tension, so the repulsion enters
        # negative, times the lever dD/du = R cos(u/2)
        half = 0.5 * (u + wrap)
        depth = esym.max(2.0 * r_ball - 2.0 * r_track * esym.sin(half), 0.0)
        closing = esym.max(-r_track * esym.cos(half) * v, 0.0)
        return -k_h * depth * esym.sqrt(depth) * (1.0 + 1.5 * a_hc * closing) * r_track * esym.cos(half)

    return contact


def python_contact(k_h, a_hc, r_track, r_ball, wrap):
    """The same law in Python: only the placeholder the symbolic function replaces."""
    def contact(mbs, t, itemNumber, u, v, k, d, offset):
        half = 0.5 * (u + wrap)
        depth = max(2.0 * r_ball - 2.0 * r_track * math.sin(half), 0.0)
        closing = max(-r_track * math.cos(half) * v, 0.0)
        return -k_h * depth**1.5 * (1.0 + 1.5 * a_hc * closing) * r_track * math.cos(half)

    return contact


class ImpactStepControl:
    """Post-Newton step control (`washlab.machine.balancer.impacts.impact_step`) on the
    tree's ball angles: the pairs' gaps and approach speeds along their chords."""

    def __init__(self, mbs, model: TreeModel, spec: BalancerSpec):
        pairs = neighbour_pairs(model.n_balls)
        first = np.array([links[i] for links in model.ball_links for i, _ in pairs], dtype=int)
        second = np.array([links[j] for links in model.ball_links for _, j in pairs], dtype=int)
        self.index = mbs.GetNodeODE2Index(model.node)
        self.first, self.second = self.index + first, self.index + second
        self.wrap = np.array([2.0 * math.pi if j < i else 0.0 for _ in model.ball_links for i, j in pairs])
        self.spec = spec
        self.steps_redone = 0

    def __call__(self, mbs, t: float) -> list[float]:
        spec = self.spec
        cfg = exu.ConfigurationType.Current
        if not len(self.first):
            return [0.0, -1.0]
        q = np.asarray(mbs.systemData.GetODE2Coordinates(cfg))
        v = np.asarray(mbs.systemData.GetODE2Coordinates_t(cfg))
        half = 0.5 * (q[self.second] - q[self.first] + self.wrap)
        gap = 2.0 * spec.track_radius * np.sin(half) - 2.0 * spec.ball_radius
        approach = -spec.track_radius * np.cos(half) * (v[self.second] - v[self.first])
        h_now = t - mbs.systemData.GetTime(exu.ConfigurationType.StartOfStep)
        h_rec = impact_step(gap, approach, h_now, spec)
        if h_rec > 0:
            self.steps_redone += 1
            return [REDO, h_rec]  # above the discontinuous iteration tolerance: redo the step
        return [0.0, -1.0]


def add_suspension(mbs, model: TreeModel, carrier, balancer: BalancerSpec | None, *, gravity) -> int:
    """The carrier's suspension between the ground and the tub link (at `carrier.origin`),
    preloaded so that the reference pose of `model` is static. Returns the connector."""
    g = np.asarray(gravity, dtype=float)
    masses = held_masses(carrier, model.drum, zip(model.centres, model.frames, model.initial_angles), balancer)
    k, c, preload = suspension_laws(carrier, masses, g)
    ground = mbs.AddObject(ei.ObjectGround())
    m_ground = mbs.AddMarker(ei.MarkerBodyRigid(bodyNumber=ground, localPosition=list(carrier.origin)))
    m_tub = mbs.AddMarker(ei.MarkerKinematicTreeRigid(objectNumber=model.tree, linkNumber=TUB_LINK,
                                                      localPosition=[0.0, 0.0, 0.0]))
    return mbs.AddObject(ei.ObjectConnectorRigidBodySpringDamper(
        markerNumbers=[m_ground, m_tub], stiffness=k.tolist(), damping=c.tolist(), offset=preload.tolist()))


def add_tree_sensors(mbs, model: TreeModel, balancer: BalancerSpec | None):
    """Sensors of the drum + unbalance's centre of mass, the ball centres and the tree's
    coordinates: (drum, [balls], coordinates)."""
    out = exu.OutputVariableType
    s_drum = mbs.AddSensor(ei.SensorKinematicTree(objectNumber=model.tree, linkNumber=DRUM_LINK,
                                                  localPosition=list(model.drum.com), outputVariableType=out.Position,
                                                  storeInternal=True))
    s_balls = [mbs.AddSensor(ei.SensorKinematicTree(objectNumber=model.tree, linkNumber=link,
                                                    localPosition=[balancer.track_radius, 0.0, 0.0],
                                                    outputVariableType=out.Position, storeInternal=True))
               for links in model.ball_links for link in links]
    s_q = mbs.AddSensor(ei.SensorNode(nodeNumber=model.node, outputVariableType=out.Coordinates,
                                      storeInternal=True))
    return s_drum, s_balls, s_q


def run_tree_case(carrier, scenario, balancer: BalancerSpec | None, case: Case, gravity):
    """The case in minimal coordinates; returns a BalancerRun."""
    g = np.asarray(gravity, dtype=float)
    sc = exu.SystemContainer()
    mbs = sc.AddSystem()
    model = build_tree(mbs, carrier, scenario, balancer, unbalance_offset=case.unbalance_offset,
                       unbalance_mass=case.unbalance_mass, gravity=g)
    add_suspension(mbs, model, carrier, balancer, gravity=g)
    s_drum, s_balls, s_q = add_tree_sensors(mbs, model, balancer)
    mbs.Assemble()
    control = None
    if balancer is not None:  # after Assemble: it needs the node's ODE2 index
        control = ImpactStepControl(mbs, model, balancer)
        mbs.SetPostNewtonUserFunction(control)
    wall = solve_carrier(mbs, solver_settings(scenario, case.end_time, exu.LinearSolverType.EigenDense))

    drum_xyz = mbs.GetSensorStoredData(s_drum)
    time = drum_xyz[:, 0]
    m_total = model.drum.mass
    com = m_total * drum_xyz[:, 1:4]
    ball_angles = None
    if balancer is not None:
        for s in s_balls:
            com += balancer.ball_mass * mbs.GetSensorStoredData(s)[:, 1:4]
        m_total += balancer.total_mass
        ball_angles = mbs.GetSensorStoredData(s_q)[:, 1:][:, np.array(model.ball_links)]
    com /= m_total
    it = mbs.sys["dynamicSolver"].it
    stats = {"steps": int(it.currentStepIndex), "newton_iterations": int(it.newtonStepsCount),
             "jacobian_updates": int(it.newtonJacobiCount),
             "steps_redone_at_impacts": 0 if control is None else control.steps_redone}
    return carrier_run(time, com, scenario, balancer, wall, ball_angles, stats)
