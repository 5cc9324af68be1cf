"""The Section 5.2 balancer scenario on the full machine model (the paper's setting).

The paper ran the balancer on its full machine ("The presented Adams model has been
extended..."): here the balls of `attach_balancer` ride on the tub of the assembled machine
(machine/assembly/build.py, fast formulation: struts, top springs, bushings and feet with their
nonlinear laws, the housing free on its feet), started from the machine's static
equilibrium (`attach_to_machine`). The drum speed is the Section 5.2 profile (80 rpm/s to
800 rpm, then the hold), the 0.5 kg unbalance starts at its lowest point R_u below the drum
axis, d_u along y from the drum centre, and the balls at the lowest points of their tracks.

`run_machine_case` returns the same `BalancerRun` as the carriers (machine/balancer/carrier.py):
the centre of mass of the rotating system (drum + unbalance + balls; Fig. 32a-c), the balls'
and the unbalance's angles on their tracks, solver statistics, and the strut stroke speeds
(their RMS is what the condensed carrier's friction equivalent is measured against).
"""
from __future__ import annotations

import math
import time as _time

import numpy as np

from washlab.machine.balancer.balls import BalancerSpec, attach_to_machine, ball_moments_and_angles
from washlab.machine.balancer.carrier import BalancerRun, BalancerScenario
from washlab.machine.errors import MachineInputError
from washlab.machine.solve.scenarios import Scenario
from washlab.machine.assembly.build import Spin, assemble
from washlab.machine.assembly.equilibrium import solve_equilibrium
from washlab.machine.solve.simulate import SolverOptions, dynamic_settings, force_treatment, progress_hook, solver_statistics
from washlab.machine.database.variants import resolve_variant
from washlab.machine.model.spec import load_machine_toml

STRUTS = ("LF", "LB", "RF", "RB")
AXIS = (0.0, -1.0, 0.0)  # anticlockwise seen from the front (Section 5.2: "counterclockwise")


def spin_scenario(spec, scenario: BalancerScenario, *, unbalance_offset: float, unbalance_mass: float,
                  end_time: float):
    """The machine's spin scenario (machine/scenarios.Scenario) of the balancer scenario: the
    speed profile, and the unbalance at its lowest point at drum angle 0."""

    t_ramp = scenario.top_speed / scenario.ramp_rate
    if end_time > t_ramp:
        knots, omega = [0.0, t_ramp, end_time], [0.0, scenario.top_speed, scenario.top_speed]
    else:
        knots, omega = [0.0, end_time], [0.0, scenario.ramp_rate * end_time]
    drum = np.asarray(spec.bodies["drum"].com, float)
    position = drum + np.array([0.0, unbalance_offset, -scenario.unbalance_radius])
    return Scenario("balancer_section_5_2", np.array(knots), np.array(omega), float(unbalance_mass),
                    position, "anticlockwise_from_front", rate=scenario.output_rate)


def _rotation(axis, angle: float) -> np.ndarray:
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + math.sin(angle) * k + (1 - math.cos(angle)) * k @ k


def run_machine_case(spec, scenario: BalancerScenario, balancer: BalancerSpec | None, *,
                     c_b: float | None = None, end_time: float | None = None,
                     unbalance_offset: float | None = None, unbalance_mass: float | None = None,
                     progress=None) -> BalancerRun:
    """Simulate the balancer scenario on machine `spec` (a MachineSpec); `balancer=None` runs
    without balancers. Overrides as in `balancer_rig.run_balancer_case`. progress: called with
    the simulated seconds advanced (about every 0.1 s)."""
    import exudyn as exu
    from exudyn.itemInterface import SensorBody


    if balancer is not None and c_b is not None:
        balancer = balancer.with_drive_damping(c_b)
    t_end = scenario.end_time if end_time is None else float(end_time)
    d_u = scenario.unbalance_offset if unbalance_offset is None else float(unbalance_offset)
    m_u = scenario.unbalance_mass if unbalance_mass is None else float(unbalance_mass)
    sc = spin_scenario(spec, scenario, unbalance_offset=d_u, unbalance_mass=m_u, end_time=t_end)
    options = SolverOptions(step=scenario.step_size, spectral_radius=scenario.spectral_radius,
                            newton_relative_tolerance=scenario.newton_tolerance,
                            newton_absolute_tolerance=scenario.machine_absolute_tolerance)
    treatment = force_treatment(spec, options)
    machine = assemble(spec, Spin(sc.spin, sc.axis, sc.unbalance_mass, sc.unbalance_position,
                                  profile=(sc.time, sc.omega)),
                       formulation="fast", forces="native" if treatment == "native" else "batch")
    mbs, out = machine.mbs, exu.OutputVariableType

    def sensor(body, point, kind=out.Position):
        local = (np.asarray(point, float) - machine.com[body]).tolist()
        return mbs.AddSensor(SensorBody(bodyNumber=machine.bodies[body], localPosition=local,
                                        outputVariableType=kind, storeInternal=True))

    tub_com = np.asarray(machine.com["tub"], float)
    s_tub = sensor("tub", tub_com)
    s_rot = sensor("tub", tub_com, out.RotationMatrix)
    s_struts = [(sensor("housing", spec.point(f"P_{s}")), sensor("tub", spec.point(f"Q_{s}"))) for s in STRUTS]
    mbs.Assemble()
    solve_equilibrium(machine)
    attached, s_balls = None, []
    if balancer is not None:
        attached = attach_to_machine(machine, balancer, step_size=options.step)
        s_balls = attached.ball_positions_sensors(mbs, exu)
        _assemble_keeping_state(mbs)
    if progress is not None:
        machine.hooks.append(progress_hook(progress, t_end))
    settings = dynamic_settings(t_end, options, 1.0 / scenario.output_rate)
    settings.timeIntegration.adaptiveStepRecoverySteps = scenario.recovery_steps
    machine.batch.reset(0.0)
    machine.batch.step = options.step
    start = _time.perf_counter()
    try:
        ok = mbs.SolveDynamic(settings)
    except Exception as exc:  # Exudyn raises a bare SolverError
        t_fail = mbs.systemData.GetTime(exu.ConfigurationType.Current)
        raise RuntimeError(f"balancer on machine '{spec.name}' (C_B = {c_b} N m s/rad): the dynamic solver "
                           f"failed at t = {t_fail:.4f} s ({exc})") from exc
    wall = _time.perf_counter() - start
    if ok is False:
        raise RuntimeError(f"balancer on machine '{spec.name}': the dynamic solver did not converge")

    data = mbs.GetSensorStoredData(s_tub)
    time, r_tub = data[:, 0], data[:, 1:4]
    A = mbs.GetSensorStoredData(s_rot)[:, 1:10].reshape(-1, 3, 3)
    e = np.asarray(sc.axis, float)
    drum_c = np.asarray(spec.bodies["drum"].com, float)
    m_d = float(spec.bodies["drum"].mass)
    arm = sc.unbalance_position - drum_c
    phi = sc.angle(time)
    u_local = drum_c - tub_com + np.array([_rotation(e, p) @ arm for p in phi])
    r_drum = r_tub + np.einsum("nij,j->ni", A, drum_c - tub_com)
    r_u = r_tub + np.einsum("nij,nj->ni", A, u_local)
    com, m_total = m_d * r_drum + m_u * r_u, m_d + m_u
    ball_angles = None
    if attached is not None:
        moments, ball_angles = ball_moments_and_angles(mbs, s_balls, attached, balancer.ball_mass, A, r_tub)
        com = com + moments
        m_total += balancer.total_mass
    com /= m_total
    lengths = np.column_stack([np.linalg.norm(mbs.GetSensorStoredData(q)[:, 1:4] - mbs.GetSensorStoredData(p)[:, 1:4],
                                              axis=1) for p, q in s_struts])
    speed = np.gradient(lengths, time, axis=0)
    hold = time >= min(t_end, scenario.top_speed / scenario.ramp_rate)
    stats = {**solver_statistics(mbs), "forces": treatment,
             "strut_speed_rms": [float(v) for v in np.sqrt(np.mean(speed**2, axis=0))],
             "strut_speed_rms_hold": [float(v) for v in np.sqrt(np.mean(speed[hold]**2, axis=0))]
             if hold.any() else None}
    return BalancerRun(time=time, com=com, com_reference=com[0].copy(), ball_angles=ball_angles,
                       unbalance_angle=phi, speed=np.array([sc.spin(float(t))[1] for t in time]),
                       c_b=None if balancer is None else balancer.drive_damping, wall_time=wall, stats=stats)


def _assemble_keeping_state(mbs) -> None:
    """Assemble after adding sensors, keeping the initial state (the equilibrium)."""
    import exudyn as exu

    sd, initial = mbs.systemData, exu.ConfigurationType.Initial
    q, qt = np.asarray(sd.GetODE2Coordinates(initial)), np.asarray(sd.GetODE2Coordinates_t(initial))
    ae = np.asarray(sd.GetAECoordinates(initial))
    mbs.Assemble()
    if len(np.asarray(sd.GetODE2Coordinates(initial))) != len(q):
        raise MachineInputError("balancer on the machine: coordinates changed while adding sensors")
    sd.SetODE2Coordinates(q, configuration=initial)
    sd.SetODE2Coordinates_t(qt, configuration=initial)
    if len(ae):
        sd.SetAECoordinates(ae, configuration=initial)


def load_machine(source: dict):
    """The MachineSpec of a carrier source {"machine": path} or {"db": path, "variant": name}."""
    from pathlib import Path

    if "machine" in source:

        path = Path(source["machine"])
        if not path.is_file():
            raise MachineInputError(f"machine file {path} does not exist")
        return load_machine_toml(path)

    db = Path(source["db"])
    if not db.is_file():
        raise MachineInputError(f"parameter database {db} does not exist")
    return resolve_variant(db, source["variant"])
