"""The Section 5.2 balancer scenario on the suspended-tub test carrier.

The carrier (data/carriers/suspended_tub.toml) is one rigid tub system on a linear 6-DOF
spring-damper, with the drum + unbalance as a second rigid body whose rotation relative to
the tub is prescribed by the spin profile (a generic joint with a rotation offset). It is
a stand-in for the full machine, small enough to sweep C_B 300 times. It is built in one
of two formulations of the same mechanics: "tree" (minimal coordinates, one Exudyn
KinematicTree, machine/balancer/tree.py: the default) or "bodies" (rigid-body balls on
revolute joints through `attach_balancer`, which works the same on any carrier body, the
full machine included).

`run_balancer_case` returns the motion of the centre of mass of the rotating system (drum +
unbalance + balls, Fig. 32a-c), the ball and unbalance angles on the tracks, and
`peak_to_peak` the Fig. 32d measure.
"""
from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from washlab.machine.balancer.balls import BalancerSpec, attach_balancer, ball_moments_and_angles, plane_frame
from washlab.machine.parts.bodies import inertia6
from washlab.machine.errors import MachineInputError

GRAVITY = np.array([0.0, 0.0, -9.81])


@dataclass(frozen=True)
class Rotor:
    """A part turning relative to the tub about the drum axis at `ratio` x the drum speed
    (the motor rotor: belt ratio), carried by the tree formulation as a link of its own."""

    name: str
    mass: float
    centre: np.ndarray  # global, m (its centre of mass, on its own axis)
    inertia: np.ndarray  # (3, 3) about its centre, global axes, kg m^2
    ratio: float


@dataclass(frozen=True)
class CarrierSpec:
    """The tub system the balancer rides on. Its suspension is either six uncoupled
    frequencies with one damping ratio (the hand-placed carrier) or a full 6 x 6 stiffness
    and damping acting at `suspension_point` on (displacement of that point, small rotation
    vector), global axes (the carrier condensed from a machine, machine/balancer/condense.py)."""

    tub_mass: float
    tub_com: np.ndarray  # global, m
    tub_inertia: np.ndarray  # (3,) moments in global axes or (3, 3) tensor, about the CoM, kg m^2
    drum_mass: float
    drum_centre: np.ndarray  # global, m
    drum_inertia: np.ndarray  # (3,) or (3, 3), global axes
    drum_axis: np.ndarray  # unit, global
    frequencies: np.ndarray | None = None  # Hz: x, y, z, rx, ry, rz (uncoupled form)
    damping_ratio: float | None = None
    stiffness: np.ndarray | None = None  # (6, 6): N/m, N/rad, N m/m, N m/rad
    damping: np.ndarray | None = None  # (6, 6): N s/m, N s/rad, N m s/m, N m s/rad
    suspension_point: np.ndarray | None = None  # global, m; default tub_com
    rotors: tuple = ()  # Rotor, each a link of the tree formulation
    source: str = ""

    @property
    def origin(self) -> np.ndarray:
        """The point whose displacement the tub coordinates and the suspension measure."""
        return self.tub_com if self.suspension_point is None else self.suspension_point

    @property
    def coupled(self) -> bool:
        return self.stiffness is not None


def tensor(inertia) -> np.ndarray:
    """An inertia given as three moments (global axes) or as a 3 x 3 tensor, as the tensor."""
    a = np.asarray(inertia, dtype=float)
    return np.diag(a) if a.shape == (3,) else 0.5 * (a + a.T)


@dataclass(frozen=True)
class BalancerScenario:
    ramp_rate: float  # rad/s^2
    top_speed: float  # rad/s
    hold: float  # s
    unbalance_mass: float  # kg
    unbalance_radius: float  # m
    unbalance_offset: float  # m along global y from the drum centre
    step_size: float
    spectral_radius: float
    output_rate: float
    newton_tolerance: float = 1e-5
    recovery_steps: int = 10  # Exudyn's adaptiveStepRecoverySteps
    machine_absolute_tolerance: float = 0.1  # N: Newton's absolute tolerance on the full machine

    @property
    def end_time(self) -> float:
        return self.top_speed / self.ramp_rate + self.hold

    def speed(self, t: float) -> float:
        """Drum speed omega(t) relative to the tub [rad/s]."""
        return min(self.ramp_rate * max(t, 0.0), self.top_speed)

    def angle(self, t: float) -> float:
        """Drum angle relative to the tub [rad], from the integral of `speed`."""
        t = max(t, 0.0)
        t_ramp = self.top_speed / self.ramp_rate
        if t <= t_ramp:
            return 0.5 * self.ramp_rate * t * t
        return 0.5 * self.top_speed * t_ramp + self.top_speed * (t - t_ramp)


def _read(path: Path) -> dict:
    try:
        return tomllib.loads(Path(path).read_text())
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise MachineInputError(f"{path}: cannot read: {exc}") from exc


def load_carrier_toml(path: str | Path) -> CarrierSpec:
    """Read a carrier file (data/carriers/*.toml); MachineInputError naming it when bad."""
    doc = _read(Path(path))

    def matrix(value, shape, what):
        a = np.asarray(value, dtype=float)
        if a.shape != shape or not np.all(np.isfinite(a)):
            raise ValueError(f"{what} must be {shape[0]} x {shape[1]} finite numbers")
        return a

    try:
        t, d, s = doc["tub"], doc["drum"], doc["suspension"]
        axis = np.asarray(d["axis"], dtype=float)
        common = dict(
            tub_mass=float(t["mass"]), tub_com=matrix(t["centre_of_mass"], (3,), "tub centre_of_mass"),
            tub_inertia=tensor(t["inertia"]), drum_mass=float(d["mass"]),
            drum_centre=matrix(d["centre"], (3,), "drum centre"), drum_inertia=tensor(d["inertia"]),
            drum_axis=axis / np.linalg.norm(axis), source=str(path),
            rotors=tuple(Rotor(str(r["name"]), float(r["mass"]), matrix(r["centre"], (3,), "rotor centre"),
                               tensor(r["inertia"]), float(r["ratio"])) for r in doc.get("rotor", [])))
        if "stiffness" in s:
            k = matrix(s["stiffness"], (6, 6), "[suspension] stiffness")
            c = matrix(s["damping"], (6, 6), "[suspension] damping")
            if np.any(np.linalg.eigvalsh(0.5 * (k + k.T)) <= 0):
                raise ValueError("[suspension] stiffness is not positive definite")
            if np.any(np.linalg.eigvalsh(0.5 * (c + c.T)) < -1e-9 * np.abs(c).max()):
                raise ValueError("[suspension] damping is not positive semi-definite")
            return CarrierSpec(**common, stiffness=k, damping=c,
                               suspension_point=matrix(s["point"], (3,), "[suspension] point"))
        return CarrierSpec(
            **common,
            frequencies=np.array([float(s[f"frequency_{k}"]) for k in ("x", "y", "z", "rx", "ry", "rz")]),
            damping_ratio=float(s["damping_ratio"]))
    except (KeyError, TypeError, ValueError) as exc:
        raise MachineInputError(f"{path}: missing or bad carrier entry: {exc!r}") from exc


def load_scenario_toml(path: str | Path) -> BalancerScenario:
    doc = _read(Path(path))
    try:
        sp, ub, so = doc["spin"], doc["unbalance"], doc["solver"]
        if ub.get("start", "lowest") != "lowest" or doc.get("balls", {}).get("start", "lowest") != "lowest":
            raise ValueError("only start = 'lowest' is supported")
        sc = BalancerScenario(
            ramp_rate=float(sp["ramp_rate"]), top_speed=float(sp["top_speed"]), hold=float(sp["hold"]),
            unbalance_mass=float(ub["mass"]), unbalance_radius=float(ub["radius"]),
            unbalance_offset=float(ub["axial_offset"]), step_size=float(so["step_size"]),
            spectral_radius=float(so["spectral_radius"]), output_rate=float(so["output_rate"]),
            newton_tolerance=float(so.get("newton_relative_tolerance", 1e-5)),
            recovery_steps=int(so.get("adaptive_recovery_steps", 10)),
            machine_absolute_tolerance=float(so.get("machine_newton_absolute_tolerance", 0.1)))
    except (KeyError, TypeError, ValueError) as exc:
        raise MachineInputError(f"{path}: missing or bad scenario entry: {exc!r}") from exc
    if sc.ramp_rate <= 0 or sc.top_speed <= 0 or sc.step_size <= 0 or sc.hold < 0:
        raise MachineInputError(f"{path}: ramp_rate, top_speed, step_size must be > 0, hold >= 0")
    return sc


@dataclass
class BalancerRun:
    time: np.ndarray  # s
    com: np.ndarray  # (N, 3) global centre of mass of drum + unbalance + balls, m
    com_reference: np.ndarray  # (3,) its position at t = 0
    ball_angles: np.ndarray | None  # (N, planes, balls) rad on the track from its lowest point
    unbalance_angle: np.ndarray  # (N,) rad, same measure, of the unbalance
    speed: np.ndarray  # (N,) drum speed rad/s
    c_b: float | None
    wall_time: float = 0.0
    stats: dict = field(default_factory=dict)  # solver statistics


def _rot_about(axis: np.ndarray, angle: float) -> np.ndarray:
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + math.sin(angle) * k + (1 - math.cos(angle)) * k @ k


def suspension_laws(carrier: CarrierSpec, masses, g) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Stiffness and damping (6 x 6) of the carrier's suspension at `carrier.origin`, and the
    preload offset that makes the reference pose static. masses: (mass, global position) of
    everything it holds at reference."""
    total = sum(m for m, _ in masses)
    weight = total * g
    moment = sum(np.cross(p - carrier.origin, m * g) for m, p in masses)
    if carrier.coupled:
        k, c = 0.5 * (carrier.stiffness + carrier.stiffness.T), carrier.damping
    else:
        # stiffness tuned on the total mass and the tub + drum inertias (frequencies nominal)
        modal = np.concatenate([[total] * 3, np.diag(carrier.tub_inertia) + np.diag(carrier.drum_inertia)])
        omega_n = 2 * np.pi * carrier.frequencies
        k = np.diag(modal * omega_n**2)
        c = np.diag(2 * carrier.damping_ratio * modal * omega_n)
    # the spring holds the weight at u = 0
    return k, c, -np.linalg.solve(k, np.concatenate([weight, moment]))


def solver_settings(scenario: BalancerScenario, end_time: float, linear_solver):
    """Exudyn settings of a balancer run: generalised-alpha with modified Newton and the
    adaptive step that impacts need, as the scenario sets them; no solution file."""
    import exudyn as exu

    settings = exu.SimulationSettings()
    settings.solution.file.write = False             # no solution/ folder in the cwd
    ti = settings.timeIntegration
    ti.endTime = end_time
    ti.numberOfSteps = int(round(end_time / scenario.step_size))
    ti.verboseMode = 0
    ti.generalizedAlpha.spectralRadius = scenario.spectral_radius
    ti.newton.useModifiedNewton = True
    ti.newton.relativeTolerance = scenario.newton_tolerance
    ti.adaptiveStep = True
    ti.adaptiveStepRecoverySteps = scenario.recovery_steps
    settings.linearSolver.solverType = linear_solver
    settings.solution.sensors.writePeriod = 1.0 / scenario.output_rate
    return settings


def run_balancer_case(carrier: CarrierSpec, scenario: BalancerScenario,
                      balancer: BalancerSpec | None, *, c_b: float | None = None,
                      end_time: float | None = None, unbalance_offset: float | None = None,
                      unbalance_mass: float | None = None, gravity=GRAVITY,
                      formulation: str = "tree") -> BalancerRun:
    """Simulate the scenario; `balancer=None` runs without balancers.

    c_b overrides the balancer's C_B [N m s/rad]; end_time, unbalance_offset (m along global
    y from the drum centre) and unbalance_mass override the scenario's. formulation:
    "tree" (minimal coordinates, machine/balancer/tree.py; the default, for the sweeps) or
    "bodies" (rigid-body balls on revolute joints, `attach_balancer`, as on the machine);
    the two are the same mechanics (tests/machine/test_balancer_tree.py compares them).
    """
    import time as _time

    import exudyn as exu
    import exudyn.itemInterface as ei

    if balancer is not None and c_b is not None:
        balancer = balancer.with_drive_damping(c_b)
    t_end = scenario.end_time if end_time is None else float(end_time)
    d_u = scenario.unbalance_offset if unbalance_offset is None else float(unbalance_offset)
    m_u = scenario.unbalance_mass if unbalance_mass is None else float(unbalance_mass)
    g = np.asarray(gravity, dtype=float)
    if formulation == "tree":
        from washlab.machine.balancer.tree import run_tree_case

        return run_tree_case(carrier, scenario, balancer, end_time=t_end, unbalance_offset=d_u,
                             unbalance_mass=m_u, gravity=g)
    if formulation != "bodies":
        raise MachineInputError(f"balancer formulation must be 'tree' or 'bodies', got {formulation!r}")
    if carrier.rotors or carrier.suspension_point is not None:
        raise MachineInputError(f"{carrier.source or 'carrier'}: the 'bodies' formulation takes only the "
                                "uncoupled carrier (no rotors, suspension at the tub's CoM); use 'tree'")

    sc = exu.SystemContainer()
    mbs = sc.AddSystem()
    ground = mbs.AddObject(ei.ObjectGround())
    axis = carrier.drum_axis
    frame = plane_frame(axis, g if np.linalg.norm(g) > 0 else [0, 0, -1.0])

    tub_node = mbs.AddNode(ei.NodeRigidBodyEP(referenceCoordinates=list(carrier.tub_com) + [1, 0, 0, 0]))
    tub = mbs.AddObject(ei.ObjectRigidBody(physicsMass=carrier.tub_mass,
                                           physicsInertia=inertia6(carrier.tub_inertia),
                                           nodeNumber=tub_node))

    # drum + unbalance: one rigid body, reference point at the drum centre, axes of `frame`
    u_local = np.array([scenario.unbalance_radius, 0.0, 0.0]) + frame.T @ np.array([0.0, d_u, 0.0])
    m_rot = carrier.drum_mass + m_u
    com_local = m_u * u_local / m_rot
    drum_inertia_local = frame.T @ carrier.drum_inertia @ frame
    inertia = drum_inertia_local + m_u * ((u_local @ u_local) * np.eye(3) - np.outer(u_local, u_local))
    inertia -= m_rot * ((com_local @ com_local) * np.eye(3) - np.outer(com_local, com_local))
    from exudyn.rigidBodyUtilities import RotationMatrix2EulerParameters

    drum_node = mbs.AddNode(ei.NodeRigidBodyEP(
        referenceCoordinates=list(carrier.drum_centre) + list(RotationMatrix2EulerParameters(frame))))
    drum = mbs.AddObject(ei.ObjectRigidBody(
        physicsMass=m_rot, physicsCenterOfMass=com_local.tolist(), nodeNumber=drum_node,
        physicsInertia=[inertia[0, 0], inertia[1, 1], inertia[2, 2], inertia[1, 2], inertia[0, 2], inertia[0, 1]]))
    m_tub_drum = mbs.AddMarker(ei.MarkerBodyRigid(bodyNumber=tub, localPosition=list(carrier.drum_centre - carrier.tub_com)))
    m_drum = mbs.AddMarker(ei.MarkerBodyRigid(bodyNumber=drum, localPosition=[0.0, 0.0, 0.0]))

    def drum_offset(mbs, t, itemNumber, p):
        return [0.0, 0.0, 0.0, 0.0, 0.0, scenario.angle(t)]

    def drum_offset_t(mbs, t, itemNumber, p):
        return [0.0, 0.0, 0.0, 0.0, 0.0, scenario.speed(t)]

    mbs.AddObject(ei.ObjectJointGeneric(markerNumbers=[m_tub_drum, m_drum], constrainedAxes=[1] * 6,
                                        rotationMarker0=frame.tolist(), rotationMarker1=np.eye(3).tolist(),
                                        offsetUserFunction=drum_offset, offsetUserFunction_t=drum_offset_t))

    attached = None
    if balancer is not None:
        attached = attach_balancer(mbs, balancer, carrier_body=tub, carrier_position=carrier.tub_com,
                                   carrier_rotation=np.eye(3), drum_centre=carrier.drum_centre - carrier.tub_com,
                                   drum_axis=axis, drum_speed=scenario.speed, step_size=scenario.step_size,
                                   gravity=g)

    # suspension at the carrier's CoM, preloaded so that the reference pose is static
    masses = [(carrier.tub_mass, carrier.tub_com), (m_rot, carrier.drum_centre + frame @ com_local)]
    if attached is not None:
        for c, frm, angles in zip(attached.centres, attached.frames, attached.initial_angles):
            for th in angles:
                p = carrier.tub_com + c + frm @ np.array([math.cos(th), math.sin(th), 0.0]) * balancer.track_radius
                masses.append((balancer.ball_mass, p))
    k, c, preload = suspension_laws(carrier, masses, g)
    m_ground = mbs.AddMarker(ei.MarkerBodyRigid(bodyNumber=ground, localPosition=list(carrier.tub_com)))
    m_tub = mbs.AddMarker(ei.MarkerBodyRigid(bodyNumber=tub, localPosition=[0.0, 0.0, 0.0]))
    mbs.AddObject(ei.ObjectConnectorRigidBodySpringDamper(
        markerNumbers=[m_ground, m_tub], stiffness=k.tolist(), damping=c.tolist(), offset=preload.tolist()))
    for body in (tub, drum):
        mbs.AddLoad(ei.LoadMassProportional(markerNumber=mbs.AddMarker(ei.MarkerBodyMass(bodyNumber=body)),
                                            loadVector=g.tolist()))

    stored = exu.OutputVariableType
    s_drum = mbs.AddSensor(ei.SensorBody(bodyNumber=drum, localPosition=com_local.tolist(),
                                         outputVariableType=stored.Position, storeInternal=True))
    s_tub_pos = mbs.AddSensor(ei.SensorBody(bodyNumber=tub, outputVariableType=stored.Position, storeInternal=True))
    s_tub_rot = mbs.AddSensor(ei.SensorBody(bodyNumber=tub, outputVariableType=stored.RotationMatrix,
                                            storeInternal=True))
    s_balls = attached.ball_positions_sensors(mbs, exu) if attached is not None else []

    mbs.Assemble()
    settings = solver_settings(scenario, t_end, exu.LinearSolverType.EigenSparse)
    settings.show.computationTime = False
    settings.show.statistics = False
    start = _time.perf_counter()
    ok = mbs.SolveDynamic(settings, exu.DynamicSolverType.GeneralizedAlpha)
    wall = _time.perf_counter() - start
    if not ok:
        raise RuntimeError("balancer simulation did not converge")

    drum_xyz = mbs.GetSensorStoredData(s_drum)
    time = drum_xyz[:, 0]
    com = m_rot * drum_xyz[:, 1:4]
    ball_angles = None
    if attached is not None:
        tub_xyz = mbs.GetSensorStoredData(s_tub_pos)[:, 1:4]
        tub_rot = mbs.GetSensorStoredData(s_tub_rot)[:, 1:10].reshape(-1, 3, 3)
        moments, ball_angles = ball_moments_and_angles(mbs, s_balls, attached, balancer.ball_mass,
                                                       tub_rot, tub_xyz)
        com = com + moments
        m_rot_total = m_rot + balancer.total_mass
    else:
        m_rot_total = m_rot
    com /= m_rot_total
    unbalance_angle = np.array([scenario.angle(t) for t in time])
    speed = np.array([scenario.speed(t) for t in time])
    return BalancerRun(time=time, com=com, com_reference=com[0].copy(), ball_angles=ball_angles,
                       unbalance_angle=unbalance_angle, speed=speed,
                       c_b=None if balancer is None else balancer.drive_damping, wall_time=wall)


def peak_to_peak(run: BalancerRun, *, start: float = 0.0) -> np.ndarray:
    """Peak-to-peak of the rotating system's CoM in x, y, z [m] from `start` (Fig. 32d)."""
    sel = run.time >= start
    return np.ptp(run.com[sel], axis=0)
