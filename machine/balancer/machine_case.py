"""The Section 5.2 balancer scenario on the full machine model (the paper's setting).

The paper ran the balancer on its full machine ("The presented Adams model has been
extended..."): here the balls of `attach_balancer` ride on the tub of the assembled machine
(`washlab.machine.assembly.build`, fast formulation: struts, top springs, bushings and feet
with their nonlinear laws, the housing free on its feet), started from the machine's static
equilibrium (`attach_to_machine`). The drum speed is the Section 5.2 profile (80 rpm/s to
800 rpm, then the hold), the 0.5 kg unbalance starts at its lowest point R_u below the drum
axis, d_u along y from the drum centre, and the balls at the lowest points of their tracks.

`run_machine_case` returns the same `BalancerRun` as the carriers
(`washlab.machine.balancer.case`): the centre of mass of the rotating system (drum +
unbalance + balls; Fig. 32a-c), the balls' and the unbalance's angles on their tracks,
solver statistics, and the strut stroke speeds (their RMS is what the condensed carrier's
friction equivalent is measured against).
"""
from __future__ import annotations

import math
import time as _time

import exudyn as exu
import numpy as np
from exudyn.itemInterface import SensorBody

from washlab.machine.assembly.build import assemble
from washlab.machine.assembly.equilibrium import solve_equilibrium
from washlab.machine.balancer.balls import AttachedBalancer, attach_balancer, ball_moments_and_angles
from washlab.machine.balancer.case import BalancerRun, BalancerScenario, resolve_case
from washlab.machine.balancer.spec import BalancerSpec
from washlab.machine.errors import MachineInputError
from washlab.machine.solve.scenarios import Scenario
from washlab.machine.solve.simulate import (SolverOptions, assembly_options, dynamic_settings, force_treatment,
                                           progress_hook, scenario_spin, solver_statistics)

STRUTS = ("LF", "LB", "RF", "RB")
AXIS = (0.0, -1.0, 0.0)  # anticlockwise seen from the front (Section 5.2: "counterclockwise")


def spin_scenario(spec, scenario: BalancerScenario, *, unbalance_offset: float, unbalance_mass: float,
                  end_time: float):
    """The machine's spin scenario (`washlab.machine.solve.scenarios.Scenario`) of the
    balancer scenario: the speed profile, and the unbalance at its lowest point at drum
    angle 0."""

    t_ramp = scenario.top_speed / scenario.ramp_rate
    if end_time > t_ramp:
        knots, omega = [0.0, t_ramp, end_time], [0.0, scenario.top_speed, scenario.top_speed]
    else:
        knots, omega = [0.0, end_time], [0.0, scenario.ramp_rate * end_time]
    drum = np.asarray(spec.bodies["drum"].com, float)
    position = drum + np.array([0.0, unbalance_offset, -scenario.unbalance_radius])
    return Scenario("balancer_section_5_2", np.array(knots), np.array(omega), float(unbalance_mass),
                    position, "anticlockwise_from_front", rate=scenario.output_rate)


def solver_options(scenario: BalancerScenario) -> SolverOptions:
    """The machine's solver options for the balancer scenario's step and tolerances."""
    return SolverOptions(step=scenario.step_size, spectral_radius=scenario.spectral_radius,
                         newton_relative_tolerance=scenario.newton_tolerance,
                         newton_absolute_tolerance=scenario.machine_absolute_tolerance)


def _rotation(axis, angle: float) -> np.ndarray:
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + math.sin(angle) * k + (1 - math.cos(angle)) * k @ k


def attach_to_machine(machine, spec: BalancerSpec, *, step_size: float) -> AttachedBalancer:
    """Attach the balancer to an assembled washlab machine (`washlab.machine.assembly.build.Machine`).

    Uses only the machine's public handles: the tub body and its reference centre of mass
    (its frame is the global frame at reference), the drum's centre of mass (Table 4) as
    the drum centre, the spin axis and the prescribed drum speed `machine.spin_now(t)[1]`.
    Call it after the static equilibrium (`washlab.machine.assembly.equilibrium`): the balls
    are placed on the tub in its equilibrium pose, the system is re-assembled and the
    equilibrium coordinates are put back (their weight, 1 kg, then settles in a small
    transient).
    """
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


def _assemble_keeping_state(mbs) -> None:
    """Assemble after adding sensors, keeping the initial state (the equilibrium)."""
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


def add_machine_sensors(machine) -> dict:
    """Sensors of the tub's centre of mass (position, rotation) and of each strut's end
    points P (housing) and Q (tub)."""
    mbs, out, spec = machine.mbs, exu.OutputVariableType, machine.spec

    def sensor(body, point, kind=out.Position):
        local = (np.asarray(point, float) - machine.com[body]).tolist()
        return mbs.AddSensor(SensorBody(bodyNumber=machine.bodies[body], localPosition=local,
                                        outputVariableType=kind, storeInternal=True))

    tub_com = np.asarray(machine.com["tub"], float)
    return {"tub": sensor("tub", tub_com), "rotation": sensor("tub", tub_com, out.RotationMatrix),
            "struts": [(sensor("housing", spec.point(f"P_{s}")), sensor("tub", spec.point(f"Q_{s}")))
                       for s in STRUTS]}


def solve_machine(machine, options: SolverOptions, scenario: BalancerScenario, end: float, c_b,
                  progress) -> float:
    """The dynamic solve from the equilibrium to `end`; returns its wall time (s)."""
    mbs, spec = machine.mbs, machine.spec
    if progress is not None:
        machine.hooks.append(progress_hook(progress, end))
    settings = dynamic_settings(end, options, 1.0 / scenario.output_rate)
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
    return wall


def rotating_com(machine, sensors: dict, sc: Scenario, unbalance_mass: float):
    """(time, centre of mass of drum + unbalance (global, N x 3), its mass, drum angle,
    tub rotations, tub positions) from the tub's sensors and the prescribed drum angle."""
    mbs, spec = machine.mbs, machine.spec
    data = mbs.GetSensorStoredData(sensors["tub"])
    time, r_tub = data[:, 0], data[:, 1:4]
    A = mbs.GetSensorStoredData(sensors["rotation"])[:, 1:10].reshape(-1, 3, 3)
    tub_com = np.asarray(machine.com["tub"], float)
    e = np.asarray(sc.axis, float)
    drum_c = np.asarray(spec.bodies["drum"].com, float)
    m_d = float(spec.bodies["drum"].mass)
    arm = sc.unbalance_position - drum_c
    phi = sc.angle(time)
    u_local = drum_c - tub_com + np.array([_rotation(e, p) @ arm for p in phi])
    r_drum = r_tub + np.einsum("nij,j->ni", A, drum_c - tub_com)
    r_u = r_tub + np.einsum("nij,nj->ni", A, u_local)
    return time, m_d * r_drum + unbalance_mass * r_u, m_d + unbalance_mass, phi, A, r_tub


def strut_speed_stats(mbs, struts, time, hold) -> dict:
    """RMS of each strut's stroke speed over the run and over the hold (None without one)."""
    lengths = np.column_stack([np.linalg.norm(mbs.GetSensorStoredData(q)[:, 1:4] - mbs.GetSensorStoredData(p)[:, 1:4],
                                              axis=1) for p, q in struts])
    speed = np.gradient(lengths, time, axis=0)
    return {"strut_speed_rms": [float(v) for v in np.sqrt(np.mean(speed**2, axis=0))],
            "strut_speed_rms_hold": [float(v) for v in np.sqrt(np.mean(speed[hold]**2, axis=0))]
            if hold.any() else None}


def run_machine_case(spec, scenario: BalancerScenario, balancer: BalancerSpec | None, *,
                     c_b: float | None = None, end_time: float | None = None,
                     unbalance_offset: float | None = None, unbalance_mass: float | None = None,
                     progress=None) -> BalancerRun:
    """Simulate the balancer scenario on machine `spec` (a MachineSpec); `balancer=None` runs
    without balancers. Overrides as in `washlab.machine.balancer.carrier_case.run_balancer_case`.
    progress: called with the simulated seconds advanced (about every 0.1 s)."""
    balancer, case = resolve_case(scenario, balancer, c_b=c_b, end_time=end_time,
                                  unbalance_offset=unbalance_offset, unbalance_mass=unbalance_mass)
    sc = spin_scenario(spec, scenario, unbalance_offset=case.unbalance_offset,
                       unbalance_mass=case.unbalance_mass, end_time=case.end_time)
    options = solver_options(scenario)
    treatment = force_treatment(spec, options)
    machine = assemble(spec, scenario_spin(sc), assembly_options(options, treatment))
    mbs = machine.mbs
    sensors = add_machine_sensors(machine)
    mbs.Assemble()
    solve_equilibrium(machine)
    attached, s_balls = None, []
    if balancer is not None:
        attached = attach_to_machine(machine, balancer, step_size=options.step)
        s_balls = attached.ball_positions_sensors(mbs)
        _assemble_keeping_state(mbs)
    wall = solve_machine(machine, options, scenario, case.end_time, c_b, progress)

    time, com, m_total, phi, A, r_tub = rotating_com(machine, sensors, sc, case.unbalance_mass)
    ball_angles = None
    if attached is not None:
        moments, ball_angles = ball_moments_and_angles(mbs, s_balls, attached, balancer.ball_mass, A, r_tub)
        com = com + moments
        m_total += balancer.total_mass
    com /= m_total
    hold = time >= min(case.end_time, scenario.top_speed / scenario.ramp_rate)
    stats = {**solver_statistics(mbs), "forces": treatment, **strut_speed_stats(mbs, sensors["struts"], time, hold)}
    return BalancerRun(time=time, com=com, com_reference=com[0].copy(), ball_angles=ball_angles,
                       unbalance_angle=phi, speed=np.array([sc.spin(float(t))[1] for t in time]),
                       c_b=None if balancer is None else balancer.drive_damping, wall_time=wall, stats=stats)
