"""Two-plane automatic ball balancer (Section 5.2, Eq. 28-30) as an Exudyn add-on.

`attach_balancer` adds the balls of `BalancerSpec` to any Exudyn system, given the body
that carries the drum axis (the tub), the drum centre and spin axis in that body's frame,
and the drum speed omega(t) relative to that body (prescribed by the spin scenario).

Each ball is a rigid body held on its circular track (radius R_BB about the drum axis) by
a revolute joint to the carrier, as in the paper. Neighbouring balls of a ring touch
through a Hertz contact (Eq. 28-29) along the line between their centres, evaluated in
C++ through an Exudyn symbolic user function. The viscous drive torque of Eq. 30,
T_i = C_B (omega(t) - thetadot_i), is a torsional damper between carrier and ball whose
velocity offset is set to omega(t) before each step; its reaction acts on the carrier.
"""
from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Callable

import numpy as np

from washlab.machine.errors import MachineInputError


@dataclass(frozen=True)
class BalancerSpec:
    """Parameters of the two-plane ball balancer, SI units."""

    plane_offsets: tuple[float, ...]  # m, along the drum spin axis from the drum centre
    balls_per_plane: int
    ball_mass: float  # kg
    ball_inertia: float  # kg m^2, about the ball centre
    track_radius: float  # m
    drive_damping: float  # N m s/rad, C_B of Eq. 30
    ball_radius: float  # m
    youngs_modulus: float  # Pa
    poisson_ratio: float
    contact_damping: float = 0.0  # s/m, Hunt-Crossley factor (0: Eq. 28 as printed)
    impact_steps: float = 10.0  # integrator steps per Hertz contact time at an impact
    impact_speed: float = 0.02  # m/s: slower approaches are left to the integrator
    assumptions: dict = field(default_factory=dict, compare=False)

    def with_drive_damping(self, c_b: float) -> "BalancerSpec":
        return replace(self, drive_damping=float(c_b))

    @property
    def pitch(self) -> float:
        """Angle between the centres of two touching balls on the track (rad)."""
        return 2.0 * math.asin(self.ball_radius / self.track_radius)

    @property
    def total_mass(self) -> float:
        return self.ball_mass * self.balls_per_plane * len(self.plane_offsets)


def load_balancer_toml(path: str | Path) -> BalancerSpec:
    """Read data/balancer.toml; MachineInputError naming the file on bad content."""
    path = Path(path)
    try:
        doc = tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise MachineInputError(f"{path}: cannot read balancer file: {exc}") from exc
    try:
        b, a = doc["balancer"], doc["assumptions"]
        spec = BalancerSpec(
            plane_offsets=tuple(float(x) for x in b["plane_offsets"]),
            balls_per_plane=int(b["balls_per_plane"]),
            ball_mass=float(b["ball_mass"]),
            ball_inertia=float(b["ball_inertia"]),
            track_radius=float(b["track_radius"]),
            drive_damping=float(b["drive_damping"]),
            ball_radius=float(a["ball_radius"]["value"]),
            youngs_modulus=float(a["youngs_modulus"]["value"]),
            poisson_ratio=float(a["poisson_ratio"]["value"]),
            contact_damping=float(a.get("contact_damping", {}).get("value", 0.0)),
            impact_steps=float(doc.get("step_control", {}).get("impact_steps", 10.0)),
            impact_speed=float(doc.get("step_control", {}).get("impact_speed", 0.02)),
            assumptions={k: dict(v) for k, v in a.items()},
        )
    except (KeyError, TypeError, ValueError) as exc:
        raise MachineInputError(f"{path}: missing or bad balancer entry: {exc!r}") from exc
    check_spec(spec, source=str(path))
    return spec


def check_spec(spec: BalancerSpec, *, source: str = "balancer") -> None:
    positive = ("ball_mass", "ball_inertia", "track_radius", "ball_radius", "youngs_modulus")
    for name in positive:
        if not getattr(spec, name) > 0:
            raise MachineInputError(f"{source}: {name} must be positive, got {getattr(spec, name)}")
    if not 0 <= spec.poisson_ratio < 0.5:
        raise MachineInputError(f"{source}: poisson_ratio must be in [0, 0.5)")
    if spec.drive_damping < 0 or spec.contact_damping < 0:
        raise MachineInputError(f"{source}: drive_damping and contact_damping must be >= 0")
    if spec.balls_per_plane < 1 or not spec.plane_offsets:
        raise MachineInputError(f"{source}: need at least one plane with one ball")
    if spec.balls_per_plane * spec.pitch > 2 * math.pi:
        raise MachineInputError(f"{source}: {spec.balls_per_plane} balls do not fit on the track")


def hertz_stiffness(*, youngs_modulus: float, poisson_ratio: float, ball_radius: float) -> float:
    """(4/3) E* sqrt(R*) of Eq. 28-29 for two equal spheres [N/m^1.5].

    E* = E / (2 (1 - nu^2)), R* = r_BB / 2.
    """
    e_star = youngs_modulus / (2.0 * (1.0 - poisson_ratio**2))
    return 4.0 / 3.0 * e_star * math.sqrt(ball_radius / 2.0)


def hertz_force(indentation, *, youngs_modulus: float, poisson_ratio: float, ball_radius: float):
    """Hertz contact force between two equal spheres, Eq. (28-29) [N].

    indentation: d [m] (overlap of the spheres; no force for d <= 0).
    F_H = 4/3 E* sqrt(R* d^3), E* = E / (2 (1 - nu^2)), R* = r_BB / 2.

    >>> round(float(hertz_force(1e-6, youngs_modulus=2.1e11, poisson_ratio=0.3,
    ...                         ball_radius=0.015)), 3)
    13.323
    """
    d = np.maximum(np.asarray(indentation, dtype=float), 0.0)
    k = hertz_stiffness(youngs_modulus=youngs_modulus, poisson_ratio=poisson_ratio,
                        ball_radius=ball_radius)
    return k * d * np.sqrt(d)


def plane_frame(axis, down) -> np.ndarray:
    """Rotation matrix whose columns are (x', y', z') of a balancer plane: z' along the spin
    axis, x' towards `down` (the lowest point of the track) projected into the plane."""
    z = np.asarray(axis, dtype=float)
    z = z / np.linalg.norm(z)
    x = np.asarray(down, dtype=float)
    x = x - z * (x @ z)
    if np.linalg.norm(x) < 1e-9:
        raise MachineInputError("balancer: gravity is parallel to the drum axis; no lowest point")
    x = x / np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])


def _rot_z(angle: float) -> np.ndarray:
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
        """Step size for a Hertz impact under way, or -1 (no recommendation).

        Implicit steps of ~1 ms pass through a steel-on-steel impact (contact time
        ~50-150 us) in one step and can inject energy. When a neighbour pair overlaps while
        moving faster than spec.impact_speed, or closes so fast that a step of this size would
        reach contact, the step is redone with the contact time / spec.impact_steps (or half the time to
        contact, if longer).
        """
        import exudyn as exu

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
        speed = np.abs(approach)
        # overlapping at speed (an impact under way or just passed through in one step), or
        # closing so fast that the next step of this size would reach contact
        risky = ((gap < 0) & (speed > self.spec.impact_speed)) | (
            (approach > self.spec.impact_speed) & (gap < approach * h_now))
        if not risky.any():
            return -1.0
        wanted = np.array([contact_time(v, self.spec) for v in speed[risky]]) / self.spec.impact_steps
        ahead = gap[risky] > 0
        wanted[ahead] = np.maximum(wanted[ahead], 0.5 * gap[risky][ahead] / speed[risky][ahead])
        h_rec = float(wanted.min())
        return h_rec if h_now > 1.5 * h_rec else -1.0

    def set_drive_speed(self, mbs, t: float) -> None:
        """Velocity offset of every drive = drum speed at the end of the coming step."""
        omega = float(self.drum_speed(t + self.step_size))
        for item in self.drives:
            mbs.SetObjectParameter(item, "velocityOffset", omega)

    def ball_positions_sensors(self, mbs, exu) -> list[list[int]]:
        """Add position sensors at every ball centre; returns their numbers [plane][ball]."""
        return [[mbs.AddSensor(exu.itemInterface.SensorBody(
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
    import exudyn as exu
    import exudyn.itemInterface as ei
    from exudyn.rigidBodyUtilities import RotationMatrix2EulerParameters

    check_spec(spec)
    r0 = np.asarray(carrier_position, dtype=float)
    a0 = np.asarray(carrier_rotation, dtype=float)
    g = np.asarray(gravity, dtype=float)
    centre = np.asarray(drum_centre, dtype=float)
    axis = np.asarray(drum_axis, dtype=float)
    axis = axis / np.linalg.norm(axis)
    down = a0.T @ g if np.linalg.norm(g) > 0 else _any_normal(axis)
    frame = plane_frame(axis, down)
    n = spec.balls_per_plane
    if initial_angles is None:
        initial_angles = [[(k - (n - 1) / 2.0) * spec.pitch for k in range(n)]
                          for _ in spec.plane_offsets]
    if len(initial_angles) != len(spec.plane_offsets) or any(len(p) != n for p in initial_angles):
        raise MachineInputError("balancer: initial_angles must give one angle per ball and plane")

    attached = AttachedBalancer(spec=spec, frames=[], centres=[], ball_bodies=[],
                                ball_markers=[], drives=[], contacts=[],
                                initial_angles=[list(map(float, p)) for p in initial_angles],
                                drum_speed=drum_speed, step_size=float(step_size))
    for offset, angles in zip(spec.plane_offsets, attached.initial_angles):
        c_local = centre + offset * axis
        m_carrier = mbs.AddMarker(ei.MarkerBodyRigid(bodyNumber=carrier_body, localPosition=c_local.tolist()))
        bodies, markers, nodes = [], [], []
        for theta in angles:
            a_ball = a0 @ frame @ _rot_z(theta)  # ball frame: x' radially outwards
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
                damping=spec.drive_damping, velocityOffset=float(drum_speed(0.0)))))
            if np.linalg.norm(g) > 0:
                mbs.AddLoad(ei.LoadMassProportional(markerNumber=mbs.AddMarker(
                    ei.MarkerBodyMass(bodyNumber=body)), loadVector=g.tolist()))
            bodies.append(body)
            markers.append(m_centre)
            nodes.append(node)
        attached.frames.append(frame)
        attached.centres.append(c_local)
        attached.ball_bodies.append(bodies)
        attached.ball_markers.append(markers)
        pairs = [(k, (k + 1) % n) for k in range(n)] if n > 2 else [(0, 1)] if n == 2 else []
        for i, j in pairs:
            attached.contacts.append(_add_hertz_contact(mbs, ei, exu, spec, markers[i], markers[j]))
            attached.contact_pairs.append((int(nodes[i]), int(nodes[j])))
    if install_prestep:
        _chain_prestep(mbs, attached.set_drive_speed)
    if install_step_control:
        _chain_postnewton(mbs, attached.recommend_step)
    return attached


def contact_time(speed: float, spec: BalancerSpec) -> float:
    """Duration of a Hertz impact of two balls on their tracks at approach `speed` [s].

    t_c = 2.87 (m*^2 / (R* E*^2 v))^(1/5) (Hertz), with m* half the ball's effective mass
    along its track ((I_BB + m R_BB^2) / R_BB^2).
    """
    m_track = (spec.ball_inertia + spec.ball_mass * spec.track_radius**2) / spec.track_radius**2
    m_eff = 0.5 * m_track
    e_star = spec.youngs_modulus / (2.0 * (1.0 - spec.poisson_ratio**2))
    r_star = spec.ball_radius / 2.0
    return 2.87 * (m_eff**2 / (r_star * e_star**2 * max(speed, 1e-9))) ** 0.2


def _any_normal(axis: np.ndarray) -> np.ndarray:
    trial = np.array([0.0, 0.0, -1.0]) if abs(axis[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    return trial - axis * (trial @ axis)


_SYMBOLIC_KEEP: list = []  # symbolic user functions must outlive the items that use them


def _add_hertz_contact(mbs, ei, exu, spec: BalancerSpec, marker_a: int, marker_b: int) -> int:
    """ConnectorSpringDamper between two ball centres with the Hertz law as its force."""
    k_h = hertz_stiffness(youngs_modulus=spec.youngs_modulus, poisson_ratio=spec.poisson_ratio,
                          ball_radius=spec.ball_radius)
    a_hc = spec.contact_damping
    esym = exu.symbolic

    def contact_force(mbs, t, itemNumber, u, v, k, d, f0):
        # u = distance - 2 r_BB (negative: overlap); the connector force is positive in
        # tension, so the repulsive Hertz force enters negative
        depth = esym.max(-u, 0.0)
        return -k_h * depth * esym.sqrt(depth) * (1.0 + 1.5 * a_hc * esym.max(-v, 0.0))

    item = mbs.AddObject(ei.ObjectConnectorSpringDamper(
        markerNumbers=[marker_a, marker_b], referenceLength=2.0 * spec.ball_radius,
        stiffness=0.0, damping=0.0, springForceUserFunction=_python_hertz(k_h, a_hc)))
    try:
        from exudyn.utilities import CreateSymbolicUserFunction

        sym = CreateSymbolicUserFunction(mbs, contact_force, "springForceUserFunction", item)
        mbs.SetObjectParameter(item, "springForceUserFunction", sym)
        _SYMBOLIC_KEEP.append(sym)
    except Exception:  # symbolic functions unavailable: the Python law stays in place
        pass
    return item


def _python_hertz(k_h: float, a_hc: float):
    def contact_force(mbs, t, itemNumber, u, v, k, d, f0):
        if u >= 0.0:
            return 0.0
        depth = -u
        return -k_h * depth * math.sqrt(depth) * (1.0 + 1.5 * a_hc * max(-v, 0.0))

    return contact_force


# Exudyn redoes a step with the recommended size only if the post-Newton error exceeds
# timeIntegration.discontinuous.iterationTolerance (1 by default)
_REJECT = 1e3


def _chain_postnewton(mbs, recommend: Callable) -> None:
    """Put the step control in front of an existing post-Newton function: a step it rejects
    is redone, so the earlier function (which may commit internal states of stateful laws)
    only sees accepted steps."""
    previous = _user_function(mbs.GetPostNewtonUserFunction())

    def postnewton(mbs, t):
        step = recommend(mbs, t)
        if step > 0:
            return [_REJECT, step]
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


def attach_to_machine(machine, spec: BalancerSpec, *, step_size: float) -> AttachedBalancer:
    """Attach the balancer to an assembled washlab machine (machine/assembly/build.py `Machine`).

    Uses only the machine's public handles: the tub body and its reference centre of mass
    (its frame is the global frame at reference), the drum's centre of mass (Table 4) as
    the drum centre, the spin axis and the prescribed drum speed `machine.spin_now(t)[1]`.
    Call it after the static equilibrium (machine/assembly/equilibrium.py): the balls are placed on
    the tub in its equilibrium pose, the system is re-assembled and the equilibrium
    coordinates are put back (their weight, 1 kg, then settles in a small transient).
    """
    import exudyn as exu

    mbs = machine.mbs
    initial = exu.ConfigurationType.Initial
    sd = mbs.systemData
    q0, ae0 = np.asarray(sd.GetODE2Coordinates(initial)), np.asarray(sd.GetAECoordinates(initial))
    tub_node = machine.nodes["tub"]
    position = np.asarray(mbs.GetNodeOutput(tub_node, exu.OutputVariableType.Position, initial))
    rotation = np.asarray(mbs.GetNodeOutput(tub_node, exu.OutputVariableType.RotationMatrix,
                                            initial)).reshape(3, 3)
    tub_com = np.asarray(machine.com["tub"], dtype=float)
    drum = machine.com.get("drum")  # the full formulation has a drum body; the fast one not
    drum = np.asarray(drum if drum is not None else machine.spec.bodies["drum"].com, dtype=float)
    gravity = np.asarray(machine.spec.assumption("gravity"), dtype=float)
    attached = attach_balancer(
        mbs, spec, carrier_body=machine.bodies["tub"], carrier_position=position,
        carrier_rotation=rotation, drum_centre=drum - tub_com, drum_axis=machine.spin.axis,
        drum_speed=lambda t: float(machine.spin_now(t)[1]), step_size=step_size, gravity=gravity)
    mbs.Assemble()
    # the machine's coordinates come first (nodes and constraints are numbered in order)
    q = np.asarray(sd.GetODE2Coordinates(initial)).copy()
    q[:len(q0)] = q0
    sd.SetODE2Coordinates(q, configuration=initial)
    if len(ae0):
        ae = np.asarray(sd.GetAECoordinates(initial)).copy()
        ae[:len(ae0)] = ae0
        sd.SetAECoordinates(ae, configuration=initial)
    return attached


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
