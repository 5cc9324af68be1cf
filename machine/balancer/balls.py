"""The two-plane ball balancer (Section 5.2, Eq. 28-30) as rigid-body balls on any Exudyn system.

`attach_balancer` adds the balls of a `washlab.machine.balancer.spec.BalancerSpec` to any
Exudyn system, given the body that carries the drum axis (the tub), the drum centre and
spin axis in that body's frame, and the drum speed omega(t) relative to that body
(prescribed by the spin scenario).

Each ball is a rigid body held on its circular track (radius R_BB about the drum axis) by
a revolute joint to the carrier, as in the paper. Neighbouring balls of a ring touch
through a Hertz contact (Eq. 28-29) along the line between their centres, evaluated in
C++ through an Exudyn symbolic user function. The viscous drive torque of Eq. 30,
T_i = C_B (omega(t) - thetadot_i), is a torsional damper between carrier and ball whose
velocity offset is set to omega(t) before each step; its reaction acts on the carrier.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

import exudyn as exu
import exudyn.itemInterface as ei
import numpy as np
from exudyn.rigidBodyUtilities import RotationMatrix2EulerParameters
from exudyn.utilities import CreateSymbolicUserFunction

from washlab.machine.balancer.impacts import REDO, impact_step
from washlab.machine.balancer.spec import (BalancerSpec, check_spec, contact_stiffness, neighbour_pairs,
                                           plane_frame)
from washlab.machine.errors import MachineInputError


def rotation_z(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@dataclass
class AttachedBalancer:
    """Handles of a balancer added to a system, with what outputs need."""

    spec: BalancerSpec
    frames: list[np.ndarray]  # carrier-frame rotation of each plane (columns x', y', z')
    centres: list[np.ndarray]  # carrier-frame centre of each plane's track
    ball_bodies: list[list[int]]  # [plane][ball] object numbers
    ball_markers: list[list[int]]
    drives: list[int]  # torsional dampers (Eq. 30), one per ball
    contacts: list[int]  # Hertz contacts (Eq. 28), one per neighbour pair
    initial_angles: list[list[float]]  # rad, on the track from its lowest point
    drum_speed: Callable[[float], float]
    step_size: float
    contact_pairs: list[tuple[int, int]] = field(default_factory=list)  # ball node numbers
    _index: np.ndarray | None = None
    _reference: np.ndarray | None = None

    def recommend_step(self, mbs, t: float) -> float:
        """Step size for a Hertz impact under way, or -1 (no recommendation): the balls'
        gaps and approach speeds from their centres (`washlab.machine.balancer.impacts`)."""
        if not self.contact_pairs:
            return -1.0
        if self._index is None:
            nodes = sorted({n for pair in self.contact_pairs for n in pair})
            where = {n: k for k, n in enumerate(nodes)}
            self._index = np.array([mbs.GetNodeODE2Index(n) for n in nodes])[:, None] + np.arange(3)
            self._reference = np.array([mbs.GetNodeParameter(n, "referenceCoordinates")[:3] for n in nodes])
            self._pairs = np.array([[where[a], where[b]] for a, b in self.contact_pairs])
        cfg = exu.ConfigurationType.Current
        q = np.asarray(mbs.systemData.GetODE2Coordinates(cfg))[self._index] + self._reference
        v = np.asarray(mbs.systemData.GetODE2Coordinates_t(cfg))[self._index]
        d = q[self._pairs[:, 1]] - q[self._pairs[:, 0]]
        dist = np.linalg.norm(d, axis=1)
        approach = -np.einsum("ij,ij->i", v[self._pairs[:, 1]] - v[self._pairs[:, 0]], d) / dist
        gap = dist - 2.0 * self.spec.ball_radius
        h_now = t - mbs.systemData.GetTime(exu.ConfigurationType.StartOfStep)
        return impact_step(gap, approach, h_now, self.spec)

    def set_drive_speed(self, mbs, t: float) -> None:
        """Velocity offset of every drive = drum speed at the end of the coming step."""
        omega = float(self.drum_speed(t + self.step_size))
        for item in self.drives:
            mbs.SetObjectParameter(item, "velocityOffset", omega)

    def ball_positions_sensors(self, mbs) -> list[list[int]]:
        """Add position sensors at every ball centre; returns their numbers [plane][ball]."""
        return [[mbs.AddSensor(ei.SensorBody(
                    bodyNumber=b, outputVariableType=exu.OutputVariableType.Position,
                    storeInternal=True)) for b in plane] for plane in self.ball_bodies]


def attach_balancer(mbs, spec: BalancerSpec, *, carrier_body: int, carrier_position,
                    carrier_rotation, drum_centre, drum_axis, drum_speed: Callable[[float], float],
                    step_size: float, gravity=(0.0, 0.0, -9.81),
                    initial_angles=None, install_prestep: bool = True,
                    install_step_control: bool = True) -> AttachedBalancer:
    """Add the balancer of `spec` to `mbs` on `carrier_body`.

    carrier_position, carrier_rotation: reference pose of the carrier body (global, m and
    rotation matrix) at which the balls are placed. drum_centre, drum_axis: in the carrier
    frame (m; the axis points so that the drum turns positively about it). drum_speed:
    omega(t) [rad/s] of the drum relative to the carrier. step_size: the integrator's step
    (the drive speed is set for the end of each step). gravity: global [m/s^2], applied to
    the balls and defining their lowest point. initial_angles: per plane, angles [rad] on the
    track from the lowest point; default: touching, centred on the lowest point.
    install_prestep: chain the drive-speed update into the system's pre-step function
    (pass False and call `set_drive_speed` yourself if you own the pre-step function).
    install_step_control: chain `recommend_step` into the post-Newton function (impacts
    between balls redo the step with a step size that resolves the contact; the solver's
    adaptiveStep must be on).
    """
    check_spec(spec)
    pose = (np.asarray(carrier_position, dtype=float), np.asarray(carrier_rotation, dtype=float))
    g = np.asarray(gravity, dtype=float)
    centre = np.asarray(drum_centre, dtype=float)
    axis = np.asarray(drum_axis, dtype=float)
    axis = axis / np.linalg.norm(axis)
    down = pose[1].T @ g if np.linalg.norm(g) > 0 else any_normal(axis)
    frame = plane_frame(axis, down)
    n = spec.balls_per_plane
    if initial_angles is None:
        initial_angles = spec.initial_angles()
    if len(initial_angles) != len(spec.plane_offsets) or any(len(p) != n for p in initial_angles):
        raise MachineInputError("balancer: initial_angles must give one angle per ball and plane")

    attached = AttachedBalancer(spec=spec, frames=[], centres=[], ball_bodies=[],
                                ball_markers=[], drives=[], contacts=[],
                                initial_angles=[list(map(float, p)) for p in initial_angles],
                                drum_speed=drum_speed, step_size=float(step_size))
    for offset, angles in zip(spec.plane_offsets, attached.initial_angles):
        add_plane(mbs, attached, carrier_body, pose, centre + offset * axis, frame, angles, g)
    if install_prestep:
        _chain_prestep(mbs, attached.set_drive_speed)
    if install_step_control:
        _chain_postnewton(mbs, attached.recommend_step)
    return attached


def add_plane(mbs, attached: AttachedBalancer, carrier_body: int, pose, c_local, frame, angles, g) -> None:
    """One balancer plane: its balls on the track centred at `c_local` (carrier frame) and
    the Hertz contacts of neighbouring balls."""
    spec = attached.spec
    m_carrier = mbs.AddMarker(ei.MarkerBodyRigid(bodyNumber=carrier_body, localPosition=c_local.tolist()))
    bodies, markers, nodes = [], [], []
    for theta in angles:
        node, body, m_centre = add_ball(mbs, attached, m_carrier, pose, c_local, frame, theta, g)
        bodies.append(body)
        markers.append(m_centre)
        nodes.append(node)
    attached.frames.append(frame)
    attached.centres.append(c_local)
    attached.ball_bodies.append(bodies)
    attached.ball_markers.append(markers)
    for i, j in neighbour_pairs(spec.balls_per_plane):
        attached.contacts.append(add_hertz_contact(mbs, spec, markers[i], markers[j]))
        attached.contact_pairs.append((int(nodes[i]), int(nodes[j])))


def add_ball(mbs, attached: AttachedBalancer, m_carrier: int, pose, c_local, frame, theta: float, g):
    """A ball at angle `theta` on its track: its body, the revolute joint to the carrier,
    the drive (Eq. 30) and its weight. Returns (node, body, marker at its centre)."""
    spec = attached.spec
    r0, a0 = pose
    a_ball = a0 @ frame @ rotation_z(theta)  # ball frame: x' radially outwards
    pos = r0 + a0 @ c_local + a_ball @ np.array([spec.track_radius, 0.0, 0.0])
    node = mbs.AddNode(ei.NodeRigidBodyEP(
        referenceCoordinates=list(pos) + list(RotationMatrix2EulerParameters(a_ball))))
    body = mbs.AddObject(ei.ObjectRigidBody(
        physicsMass=spec.ball_mass, physicsInertia=[spec.ball_inertia] * 3 + [0.0] * 3,
        nodeNumber=node))
    m_centre = mbs.AddMarker(ei.MarkerBodyRigid(bodyNumber=body, localPosition=[0.0, 0.0, 0.0]))
    m_axis = mbs.AddMarker(ei.MarkerBodyRigid(bodyNumber=body,
                                              localPosition=[-spec.track_radius, 0.0, 0.0]))
    # the ball's z axis is the plane's z' (the drum axis): a revolute joint about it
    mbs.AddObject(ei.ObjectJointRevoluteZ(
        markerNumbers=[m_carrier, m_axis], rotationMarker0=frame.tolist(),
        rotationMarker1=np.eye(3).tolist()))
    attached.drives.append(mbs.AddObject(ei.ObjectConnectorTorsionalSpringDamper(
        markerNumbers=[m_carrier, m_axis], rotationMarker0=frame.tolist(),
        rotationMarker1=np.eye(3).tolist(), stiffness=0.0,
        damping=spec.drive_damping, velocityOffset=float(attached.drum_speed(0.0)))))
    if np.linalg.norm(g) > 0:
        mbs.AddLoad(ei.LoadMassProportional(markerNumber=mbs.AddMarker(
            ei.MarkerBodyMass(bodyNumber=body)), loadVector=g.tolist()))
    return node, body, m_centre


def any_normal(axis: np.ndarray) -> np.ndarray:
    """A direction normal to `axis` (the balls' "lowest point" without gravity)."""
    trial = np.array([0.0, 0.0, -1.0]) if abs(axis[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    return trial - axis * (trial @ axis)


_SYMBOLIC_KEEP: list = []  # symbolic user functions must outlive the items that use them


def add_hertz_contact(mbs, spec: BalancerSpec, marker_a: int, marker_b: int) -> int:
    """ConnectorSpringDamper between two ball centres with the Hertz law as its force."""
    k_h = contact_stiffness(spec)
    a_hc = spec.contact_damping
    esym = exu.symbolic

    def contact_force(mbs, t, itemNumber, u, v, k, d, f0):
        # u = distance - 2 r_BB (negative: overlap); the connector force is positive in
        # tension, so the repulsive Hertz force enters negative
        depth = esym.max(-u, 0.0)
        return -k_h * depth * esym.sqrt(depth) * (1.0 + 1.5 * a_hc * esym.max(-v, 0.0))

    item = mbs.AddObject(ei.ObjectConnectorSpringDamper(
        markerNumbers=[marker_a, marker_b], referenceLength=2.0 * spec.ball_radius,
        stiffness=0.0, damping=0.0, springForceUserFunction=python_hertz(k_h, a_hc)))
    try:
        sym = CreateSymbolicUserFunction(mbs, contact_force, "springForceUserFunction", item)
        mbs.SetObjectParameter(item, "springForceUserFunction", sym)
        _SYMBOLIC_KEEP.append(sym)
    except Exception:  # symbolic functions unavailable: the Python law stays in place
        pass
    return item


def python_hertz(k_h: float, a_hc: float):
    """The contact law in Python: the placeholder the symbolic function replaces."""
    def contact_force(mbs, t, itemNumber, u, v, k, d, f0):
        if u >= 0.0:
            return 0.0
        depth = -u
        return -k_h * depth * math.sqrt(depth) * (1.0 + 1.5 * a_hc * max(-v, 0.0))

    return contact_force


def _chain_postnewton(mbs, recommend: Callable) -> None:
    """Put the step control in front of an existing post-Newton function: a step it rejects
    is redone, so the earlier function (which may commit internal states of stateful laws)
    only sees accepted steps."""
    previous = _user_function(mbs.GetPostNewtonUserFunction())

    def postnewton(mbs, t):
        step = recommend(mbs, t)
        if step > 0:
            return [REDO, step]
        return list(previous(mbs, t)) if callable(previous) else [0.0, -1.0]

    mbs.SetPostNewtonUserFunction(postnewton)


def _user_function(got):
    """The Python function Exudyn hands back for a system user function: Exudyn 1.13 returns
    {'function': f, 'type': 'Python'} (a plain function, or 0 when none is set, in others)."""
    if isinstance(got, dict):
        got = got.get("function")
    return got if callable(got) else None


def _chain_prestep(mbs, update: Callable) -> None:
    previous = _user_function(mbs.GetPreStepUserFunction())

    if callable(previous):
        def prestep(mbs, t):
            ok = previous(mbs, t)
            update(mbs, t)
            return ok
    else:
        def prestep(mbs, t):
            update(mbs, t)
            return True

    mbs.SetPreStepUserFunction(prestep)


def ball_moments_and_angles(mbs, sensors, attached, ball_mass: float, carrier_rot, carrier_pos):
    """(sum of m_BB x ball position, (N, planes, balls) ball angles on their tracks) from the
    balls' position sensors (`ball_positions_sensors`) and the carrier's rotation matrices
    (N, 3, 3) and positions (N, 3) at the same times."""
    moments = 0.0
    angles = np.empty((len(carrier_pos), len(sensors), len(sensors[0])))
    for i, (plane, centre, frm) in enumerate(zip(sensors, attached.centres, attached.frames)):
        for j, sensor in enumerate(plane):
            p = mbs.GetSensorStoredData(sensor)[:, 1:4]
            moments = moments + ball_mass * p
            local = np.einsum("nji,nj->ni", carrier_rot, p - carrier_pos) - centre
            in_plane = local @ frm[:, :2]
            angles[:, i, j] = np.arctan2(in_plane[:, 1], in_plane[:, 0])
    return moments, angles
