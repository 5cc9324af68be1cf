"""The balancer carrier in minimal coordinates: one Exudyn KinematicTree, all laws in C++.

The same mechanics as `balancer_rig.run_balancer_case` with `attach_balancer` (rigid-body
balls on revolute joints), written in the joint coordinates of an open tree instead of
redundant bodies with constraints:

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
Newton loop). Only the impact step control (`balancer.contact_time`) stays in Python, once
per step.

Why this is faster (benchmarks/balancer_sweep.py): 17 coordinates and one constraint
instead of 84 coordinates and 68 constraints, and no Python in the Newton iterations.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from washlab.machine.balancer.balls import BalancerSpec, check_spec, contact_time, hertz_stiffness, plane_frame

_KEEP: list = []  # symbolic user functions must outlive the items that use them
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
    drum_com: np.ndarray  # drum + unbalance centre of mass in the drum link's frame
    contacts: list[int]  # Hertz connectors, in the order of the pairs (plane by plane)


def _symbolic(mbs, fn, name, item):
    from exudyn.utilities import CreateSymbolicUserFunction

    sym = CreateSymbolicUserFunction(mbs, fn, name, item)
    mbs.SetObjectParameter(item, name, sym)
    _KEEP.append(sym)


def build_tree(mbs, carrier, scenario, balancer: BalancerSpec | None, *, unbalance_offset: float,
               unbalance_mass: float, gravity) -> TreeModel:
    """Add the carrier (+ balancer) to `mbs`; the suspension is left to the caller."""
    import exudyn as exu
    import exudyn.itemInterface as ei

    g = np.asarray(gravity, dtype=float)
    axis = carrier.drum_axis
    frame = plane_frame(axis, g if np.linalg.norm(g) > 0 else [0, 0, -1.0])
    eye = np.eye(3)

    # drum + unbalance in the drum joint's frame (columns of `frame`), as in balancer_rig
    u_local = np.array([scenario.unbalance_radius, 0.0, 0.0]) + frame.T @ np.array([0.0, unbalance_offset, 0.0])
    m_rot = carrier.drum_mass + unbalance_mass
    com_local = unbalance_mass * u_local / m_rot
    inertia = frame.T @ carrier.drum_inertia @ frame
    inertia += unbalance_mass * ((u_local @ u_local) * eye - np.outer(u_local, u_local))
    inertia -= m_rot * ((com_local @ com_local) * eye - np.outer(com_local, com_local))

    jt = exu.JointType
    types = [jt.PrismaticX, jt.PrismaticY, jt.PrismaticZ, jt.RevoluteX, jt.RevoluteY, jt.RevoluteZ, jt.RevoluteZ]
    parents = [-1, 0, 1, 2, 3, 4, TUB_LINK]
    transforms = [eye] * 6 + [frame]
    origin = carrier.origin  # the tub coordinates measure this point (the suspension's)
    offsets = [np.zeros(3)] * 6 + [carrier.drum_centre - origin]
    masses = [0.0] * 5 + [carrier.tub_mass, m_rot]
    coms = [np.zeros(3)] * 5 + [carrier.tub_com - origin, com_local]
    inertias = [np.zeros((3, 3))] * 5 + [carrier.tub_inertia, inertia]
    q0 = [0.0] * 7
    # further turning parts (the motor rotor), each a link of its own, its angle held to
    # ratio x the drum angle
    rotor_links = []
    for rotor in carrier.rotors:
        rotor_links.append(len(types))
        types.append(jt.RevoluteZ)
        parents.append(TUB_LINK)
        transforms.append(frame)
        offsets.append(rotor.centre - origin)
        masses.append(rotor.mass)
        coms.append(np.zeros(3))
        inertias.append(frame.T @ rotor.inertia @ frame)
        q0.append(0.0)

    n_planes = len(balancer.plane_offsets) if balancer is not None else 0
    n_balls = balancer.balls_per_plane if balancer is not None else 0
    ball_links, initial, centres, frames, contacts = [], [], [], [], []
    if balancer is not None:
        check_spec(balancer)
        pitch = balancer.pitch
        for offset in balancer.plane_offsets:
            c_local = carrier.drum_centre - origin + offset * axis
            angles = [(k - (n_balls - 1) / 2.0) * pitch for k in range(n_balls)]
            links = []
            for theta in angles:
                links.append(len(types))
                types.append(jt.RevoluteZ)
                parents.append(TUB_LINK)
                transforms.append(frame)
                offsets.append(c_local)
                masses.append(balancer.ball_mass)
                coms.append(np.array([balancer.track_radius, 0.0, 0.0]))
                inertias.append(balancer.ball_inertia * eye)
                q0.append(theta)
            ball_links.append(links)
            initial.append(angles)
            centres.append(c_local)
            frames.append(frame)

    node = mbs.AddNode(ei.NodeGenericODE2(referenceCoordinates=[0.0] * len(q0), initialCoordinates=q0,
                                          initialCoordinates_t=[0.0] * len(q0), numberOfODE2Coordinates=len(q0)))
    tree = mbs.AddObject(ei.ObjectKinematicTree(
        nodeNumber=node, gravity=g.tolist(), baseOffset=list(origin), jointTypes=types,
        linkParents=parents, jointTransformations=exu.Matrix3DList([np.asarray(t) for t in transforms]),
        jointOffsets=exu.Vector3DList([list(o) for o in offsets]),
        linkInertiasCOM=exu.Matrix3DList([np.asarray(i) for i in inertias]),
        linkCOMs=exu.Vector3DList([list(c) for c in coms]), linkMasses=masses))

    ground_node = mbs.AddNode(ei.NodePointGround())
    m_fixed = mbs.AddMarker(ei.MarkerNodeCoordinate(nodeNumber=ground_node, coordinate=0))

    def coordinate(k):
        return mbs.AddMarker(ei.MarkerNodeCoordinate(nodeNumber=node, coordinate=k))

    # prescribed drum angle relative to the tub (80 rpm/s ramp, then the hold)
    alpha, w_top = scenario.ramp_rate, scenario.top_speed
    t_ramp = w_top / alpha
    esym = exu.symbolic

    def drum_angle(mbs, t, itemNumber, lOffset):
        return esym.IfThenElse(t < t_ramp, 0.5 * alpha * t * t, 0.5 * w_top * t_ramp + w_top * (t - t_ramp))

    def drum_speed(mbs, t, itemNumber, lOffset):
        return esym.min(alpha * t, w_top)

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

    if balancer is not None:
        c_b = balancer.drive_damping

        def drive(mbs, t, itemNumber, u, v, k, d, offset):
            # Eq. 30 on the ball: -f = C_B (omega(t) - thetadot)
            return c_b * (v - esym.min(alpha * t, w_top))

        k_h = hertz_stiffness(youngs_modulus=balancer.youngs_modulus, poisson_ratio=balancer.poisson_ratio,
                              ball_radius=balancer.ball_radius)
        a_hc, r_track, r_ball = balancer.contact_damping, balancer.track_radius, balancer.ball_radius
        for links in ball_links:
            for link in links:
                item = mbs.AddObject(ei.ObjectConnectorCoordinateSpringDamper(
                    markerNumbers=[m_fixed, coordinate(link)], damping=c_b,
                    springForceUserFunction=lambda mbs, t, i, u, v, k, d, o: d * (v - scenario.speed(t))))
                _symbolic(mbs, drive, "springForceUserFunction", item)
            pairs = [(k, (k + 1) % n_balls) for k in range(n_balls)] if n_balls > 2 else \
                [(0, 1)] if n_balls == 2 else []
            for i, j in pairs:
                wrap = 2.0 * math.pi if j < i else 0.0  # the pair closing the ring

                contact = _symbolic_contact(esym, k_h, a_hc, r_track, r_ball, wrap)
                item = mbs.AddObject(ei.ObjectConnectorCoordinateSpringDamper(
                    markerNumbers=[coordinate(links[i]), coordinate(links[j])],
                    springForceUserFunction=_python_contact(k_h, a_hc, r_track, r_ball, wrap)))
                _symbolic(mbs, contact, "springForceUserFunction", item)
                contacts.append(item)
    return TreeModel(mbs=mbs, tree=tree, node=node, n_planes=n_planes, n_balls=n_balls, drum_com=com_local,
                     contacts=contacts,
                     ball_links=ball_links, initial_angles=initial, centres=centres, frames=frames)


def _scaled(fn, ratio: float):
    """The symbolic offset function `fn` times `ratio` (a rotor turning at ratio x the drum)."""
    def scaled(mbs, t, itemNumber, lOffset):
        return ratio * fn(mbs, t, itemNumber, lOffset)

    return scaled


def _symbolic_contact(esym, k_h, a_hc, r_track, r_ball, wrap):
    def contact(mbs, t, itemNumber, u, v, k, d, offset):
        # u = theta_j - theta_i (+ 2 pi for the pair closing the ring): the centres are
        # 2 R sin(u/2) apart; the force is positive in tension, so the repulsion enters
        # negative, times the lever dD/du = R cos(u/2)
        half = 0.5 * (u + wrap)
        depth = esym.max(2.0 * r_ball - 2.0 * r_track * esym.sin(half), 0.0)
        closing = esym.max(-r_track * esym.cos(half) * v, 0.0)
        return -k_h * depth * esym.sqrt(depth) * (1.0 + 1.5 * a_hc * closing) * r_track * esym.cos(half)

    return contact


def _python_contact(k_h, a_hc, r_track, r_ball, wrap):
    """The same law in Python: only the placeholder the symbolic function replaces."""
    def contact(mbs, t, itemNumber, u, v, k, d, offset):
        half = 0.5 * (u + wrap)
        depth = max(2.0 * r_ball - 2.0 * r_track * math.sin(half), 0.0)
        closing = max(-r_track * math.cos(half) * v, 0.0)
        return -k_h * depth**1.5 * (1.0 + 1.5 * a_hc * closing) * r_track * math.cos(half)

    return contact


class ImpactStepControl:
    """Post-Newton step control of `balancer.AttachedBalancer.recommend_step`, on the tree's
    ball angles: a pair that overlaps while closing or opening faster than
    spec.impact_speed, or that closes so fast that this step would reach contact, has the
    step redone with contact_time / impact_steps (or half the time to contact)."""

    def __init__(self, mbs, model: TreeModel, spec: BalancerSpec):
        n = model.n_balls
        pairs = [(k, (k + 1) % n) for k in range(n)] if n > 2 else [(0, 1)] if n == 2 else []
        first = np.array([links[i] for links in model.ball_links for i, _ in pairs], dtype=int)
        second = np.array([links[j] for links in model.ball_links for _, j in pairs], dtype=int)
        self.index = mbs.GetNodeODE2Index(model.node)
        self.first, self.second = self.index + first, self.index + second
        self.wrap = np.array([2.0 * math.pi if j < i else 0.0 for _ in model.ball_links for i, j in pairs])
        self.spec = spec
        self.steps_redone = 0

    def __call__(self, mbs, t: float) -> list[float]:
        import exudyn as exu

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
        speed = np.abs(approach)
        risky = ((gap < 0) & (speed > spec.impact_speed)) | (
            (approach > spec.impact_speed) & (gap < approach * h_now))
        if not risky.any():
            return [0.0, -1.0]
        wanted = np.array([contact_time(s, spec) for s in speed[risky]]) / spec.impact_steps
        ahead = gap[risky] > 0
        wanted[ahead] = np.maximum(wanted[ahead], 0.5 * gap[risky][ahead] / speed[risky][ahead])
        h_rec = float(wanted.min())
        if h_now > 1.5 * h_rec:
            self.steps_redone += 1
            return [1e3, h_rec]  # above the discontinuous iteration tolerance: redo the step
        return [0.0, -1.0]


def add_suspension(mbs, model: TreeModel, carrier, balancer: BalancerSpec | None, *,
                   unbalance_mass: float, gravity) -> int:
    """The carrier's suspension between the ground and the tub link (at `carrier.origin`),
    preloaded so that the reference pose of `model` is static. Returns the connector."""
    import exudyn.itemInterface as ei

    from washlab.machine.balancer.carrier import suspension_laws

    g = np.asarray(gravity, dtype=float)
    m_rot = carrier.drum_mass + unbalance_mass
    com_local = model.drum_com
    frame = plane_frame(carrier.drum_axis, g if np.linalg.norm(g) > 0 else [0, 0, -1.0])
    origin = carrier.origin
    masses = [(carrier.tub_mass, carrier.tub_com), (m_rot, carrier.drum_centre + frame @ com_local)]
    masses += [(r.mass, r.centre) for r in carrier.rotors]
    for c, frm, angles in zip(model.centres, model.frames, model.initial_angles):
        for th in angles:
            p = origin + c + frm @ np.array([math.cos(th), math.sin(th), 0.0]) * balancer.track_radius
            masses.append((balancer.ball_mass, p))
    k, c, preload = suspension_laws(carrier, masses, g)
    ground = mbs.AddObject(ei.ObjectGround())
    m_ground = mbs.AddMarker(ei.MarkerBodyRigid(bodyNumber=ground, localPosition=list(origin)))
    m_tub = mbs.AddMarker(ei.MarkerKinematicTreeRigid(objectNumber=model.tree, linkNumber=TUB_LINK,
                                                      localPosition=[0.0, 0.0, 0.0]))
    return mbs.AddObject(ei.ObjectConnectorRigidBodySpringDamper(
        markerNumbers=[m_ground, m_tub], stiffness=k.tolist(), damping=c.tolist(), offset=preload.tolist()))


def run_tree_case(carrier, scenario, balancer: BalancerSpec | None, *, end_time: float,
                  unbalance_offset: float, unbalance_mass: float, gravity):
    """`balancer_rig.run_balancer_case` in minimal coordinates; returns a BalancerRun."""
    import time as _time

    import exudyn as exu
    import exudyn.itemInterface as ei

    from washlab.machine.balancer.carrier import BalancerRun, solver_settings

    g = np.asarray(gravity, dtype=float)
    sc = exu.SystemContainer()
    mbs = sc.AddSystem()
    model = build_tree(mbs, carrier, scenario, balancer, unbalance_offset=unbalance_offset,
                       unbalance_mass=unbalance_mass, gravity=g)
    add_suspension(mbs, model, carrier, balancer, unbalance_mass=unbalance_mass, gravity=g)
    m_rot = carrier.drum_mass + unbalance_mass
    com_local = model.drum_com

    out = exu.OutputVariableType
    s_drum = mbs.AddSensor(ei.SensorKinematicTree(objectNumber=model.tree, linkNumber=DRUM_LINK,
                                                  localPosition=list(com_local), outputVariableType=out.Position,
                                                  storeInternal=True))
    s_balls = [mbs.AddSensor(ei.SensorKinematicTree(objectNumber=model.tree, linkNumber=link,
                                                    localPosition=[balancer.track_radius, 0.0, 0.0],
                                                    outputVariableType=out.Position, storeInternal=True))
               for links in model.ball_links for link in links]
    s_q = mbs.AddSensor(ei.SensorNode(nodeNumber=model.node, outputVariableType=out.Coordinates,
                                      storeInternal=True))
    mbs.Assemble()
    control = None
    if balancer is not None:  # after Assemble: it needs the node's ODE2 index
        control = ImpactStepControl(mbs, model, balancer)
        mbs.SetPostNewtonUserFunction(control)

    settings = solver_settings(scenario, end_time, exu.LinearSolverType.EigenDense)
    start = _time.perf_counter()
    ok = mbs.SolveDynamic(settings, exu.DynamicSolverType.GeneralizedAlpha)
    wall = _time.perf_counter() - start
    if not ok:
        raise RuntimeError("balancer simulation did not converge")

    drum_xyz = mbs.GetSensorStoredData(s_drum)
    time = drum_xyz[:, 0]
    com = m_rot * drum_xyz[:, 1:4]
    ball_angles = None
    m_total = m_rot
    if balancer is not None:
        for s in s_balls:
            com += balancer.ball_mass * mbs.GetSensorStoredData(s)[:, 1:4]
        m_total += balancer.total_mass
        q = mbs.GetSensorStoredData(s_q)[:, 1:]
        links = np.array(model.ball_links)
        ball_angles = q[:, links]
    com /= m_total
    stats = {"steps": int(mbs.sys["dynamicSolver"].it.currentStepIndex),
             "newton_iterations": int(mbs.sys["dynamicSolver"].it.newtonStepsCount),
             "jacobian_updates": int(mbs.sys["dynamicSolver"].it.newtonJacobiCount),
             "steps_redone_at_impacts": 0 if control is None else control.steps_redone}
    return BalancerRun(time=time, com=com, com_reference=com[0].copy(), ball_angles=ball_angles,
                       unbalance_angle=np.array([scenario.angle(t) for t in time]),
                       speed=np.array([scenario.speed(t) for t in time]),
                       c_b=None if balancer is None else balancer.drive_damping, wall_time=wall,
                       stats=stats)
