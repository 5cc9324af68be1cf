"""Two-plane ball balancer (Section 5.2): Hertz law (Eq. 28-29), drive torque (Eq. 30) and
the balancing itself on a rigid rotor carrier on soft springs."""
import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from washlab.machine.balancer.balls import attach_balancer
from washlab.machine.balancer.carrier import load_carrier_toml
from washlab.machine.balancer.carrier_case import run_balancer_case
from washlab.machine.balancer.case import load_scenario_toml, peak_to_peak
from washlab.machine.balancer.impacts import contact_time
from washlab.machine.balancer.spec import hertz_force, load_balancer_toml
from washlab.machine.errors import MachineInputError

DATA = Path(__file__).resolve().parents[2] / "data"


@pytest.fixture(scope="module")
def spec():
    return load_balancer_toml(DATA / "balancer.toml")



def _solve(mbs, *, end: float, steps: int) -> None:
    """Exudyn's dynamic solver, quiet and writing no solution file (in the test's cwd)."""
    import exudyn as exu
    s = exu.SimulationSettings()
    s.timeIntegration.endTime = end
    s.timeIntegration.numberOfSteps = steps
    s.timeIntegration.verboseMode = 0
    s.solution.file.write = False
    mbs.SolveDynamic(s)

def test_paper_values_and_ball_radius_assumption(spec):
    # Section 5.2: m_BB = 0.1 kg, I_BB = 9 kg mm^2, R_BB = 300 mm, d_RB = 150 mm, 5 balls
    assert spec.ball_mass == 0.1 and spec.ball_inertia == pytest.approx(9e-6)
    assert spec.track_radius == 0.3 and spec.balls_per_plane == 5
    assert sorted(spec.plane_offsets) == [-0.15, 0.15]
    # r_BB is not given: I_BB = 2/5 m r^2 fixes it
    assert 0.4 * spec.ball_mass * spec.ball_radius**2 == pytest.approx(spec.ball_inertia, rel=1e-9)


def test_hertz_law_by_hand():
    # Eq. 28-29 for E = 210 GPa, nu = 0.3, r_BB = 15 mm:
    # E* = 210e9 / (2 * 0.91) = 1.153846e11 Pa, R* = 7.5e-3 m
    # d = 10 um: sqrt(R* d^3) = sqrt(7.5e-3 * 1e-15) = 2.738613e-9
    # F = 4/3 * 1.153846e11 * 2.738613e-9 = 421.325 N
    f = hertz_force([1e-5, 0.0, -1e-5], youngs_modulus=210e9, poisson_ratio=0.3, ball_radius=0.015)
    assert f[0] == pytest.approx(421.325, rel=1e-5)
    assert f[1] == 0.0 and f[2] == 0.0  # no force without overlap
    # the 3/2 power: 4x the indentation gives 8x the force
    f4 = hertz_force(4e-5, youngs_modulus=210e9, poisson_ratio=0.3, ball_radius=0.015)
    assert f4 == pytest.approx(8 * f[0], rel=1e-12)


def test_contact_time_is_hertz_impact_duration(spec):
    # t_c ~ v^(-1/5): 32x the speed halves the contact time
    assert contact_time(0.1, spec) / contact_time(3.2, spec) == pytest.approx(2.0, rel=1e-9)
    assert 30e-6 < contact_time(10.0, spec) < 100e-6  # steel balls: tens of microseconds


def test_bad_balancer_file_names_the_file(tmp_path):
    bad = tmp_path / "balancer.toml"
    bad.write_text((DATA / "balancer.toml").read_text().replace("ball_mass = 0.1", "ball_mass = -0.1"))
    with pytest.raises(MachineInputError, match="balancer.toml"):
        load_balancer_toml(bad)


def test_drive_torque_eq30_spins_a_ball_up_with_its_time_constant(spec):
    """One ball on a fixed carrier, no gravity, drum at constant omega: Eq. 30 gives
    thetadot = omega (1 - exp(-C_B t / J)) with J = I_BB + m_BB R_BB^2."""
    import exudyn as exu
    import exudyn.itemInterface as ei

    one = dataclasses.replace(spec, plane_offsets=(0.0,), balls_per_plane=1, drive_damping=0.02)
    omega = 30.0
    sc = exu.SystemContainer()
    mbs = sc.AddSystem()
    ground = mbs.AddObject(ei.ObjectGround())
    att = attach_balancer(mbs, one, carrier_body=ground, carrier_position=[0, 0, 0],
                          carrier_rotation=np.eye(3), drum_centre=[0, 0, 0], drum_axis=[0, -1, 0],
                          drum_speed=lambda t: omega, step_size=1e-4, gravity=(0, 0, 0))
    sensor = mbs.AddSensor(ei.SensorBody(bodyNumber=att.ball_bodies[0][0], storeInternal=True,
                                         outputVariableType=exu.OutputVariableType.AngularVelocity))
    mbs.Assemble()
    _solve(mbs, end=0.6, steps=6000)
    data = mbs.GetSensorStoredData(sensor)
    t, w = data[:, 0], data[:, 1:4] @ np.array([0, -1.0, 0])  # spin about the drum axis
    j = one.ball_inertia + one.ball_mass * one.track_radius**2
    expected = omega * (1 - np.exp(-one.drive_damping * t / j))
    assert np.max(np.abs(w - expected)) < 0.01 * omega
    assert w[-1] == pytest.approx(expected[-1], rel=2e-3)


def test_balls_settle_opposite_an_in_plane_unbalance_and_cut_the_motion(spec):
    """Unbalance 0.3 kg at R_u = 252 mm in the front balancer's own plane (0.076 kg m, half
    the ring's 0.15 kg m capacity); supercritical hold at 573 rpm on the suspended-tub
    carrier (suspension modes 2.2-6.4 Hz). The balls' mass centre ends opposite the unbalance
    with its moment, and the peak-to-peak motion of the rotating system's centre of mass over
    the last second drops by at least a factor 10."""
    carrier = load_carrier_toml(DATA / "carriers" / "suspended_tub.toml")
    scenario = dataclasses.replace(load_scenario_toml(DATA / "scenarios" / "balancer.toml"),
                                   ramp_rate=40.0, top_speed=60.0, hold=2.5)
    front = dataclasses.replace(spec, plane_offsets=(0.15,))
    plane_y = -0.15  # the front plane: 150 mm along the spin axis (-y) from the drum centre
    common = dict(unbalance_offset=plane_y, unbalance_mass=0.3)
    bare = run_balancer_case(carrier, scenario, None, **common)
    balanced = run_balancer_case(carrier, scenario, front, c_b=0.05, **common)
    start = scenario.end_time - 1.0
    ratio = peak_to_peak(bare, start=start) / peak_to_peak(balanced, start=start)
    assert ratio[0] > 10 and ratio[2] > 10
    balls = np.exp(1j * balanced.ball_angles[-1, 0]).sum() * spec.ball_mass * spec.track_radius
    relative = math.degrees(np.angle(balls * np.exp(-1j * balanced.unbalance_angle[-1]))) % 360
    assert relative == pytest.approx(180.0, abs=10.0)
    assert abs(balls) == pytest.approx(0.3 * 0.252, rel=0.15)


def test_attach_to_the_assembled_machine_keeps_its_equilibrium(spec):
    """The hook onto machine/assembly/build.py: after the machine's static equilibrium, the balls
    sit on the tub at their lowest points and the tub starts from its equilibrium (not from
    the reference pose); at standstill the extra 1 kg settles by 2 mm at most."""
    import exudyn as exu

    from washlab.machine.assembly.build import AssemblyOptions, assemble
    from washlab.machine.balancer.machine_case import attach_to_machine
    from washlab.machine.assembly.equilibrium import solve_equilibrium
    from washlab.machine.model.machine_file import load_machine_toml
    from washlab.machine.solve.simulate import SolverOptions, dynamic_settings

    machine = assemble(load_machine_toml(DATA / "machines" / "paper.toml"), options=AssemblyOptions(formulation="fast"))
    solve_equilibrium(machine)
    initial = exu.ConfigurationType.Initial
    tub = machine.nodes["tub"]
    before = np.asarray(machine.mbs.GetNodeOutput(tub, exu.OutputVariableType.Position, initial))
    assert np.linalg.norm(before - machine.com["tub"]) > 1e-4  # equilibrium is not the reference
    attached = attach_to_machine(machine, spec, step_size=1e-3)
    after = np.asarray(machine.mbs.GetNodeOutput(tub, exu.OutputVariableType.Position, initial))
    assert after == pytest.approx(before, abs=1e-12)
    sensors = attached.ball_positions_sensors(machine.mbs)
    machine.mbs.Assemble()
    options = SolverOptions(step=1e-3, newton_relative_tolerance=1e-5)
    machine.batch.reset(0.0)
    machine.batch.step = options.step
    machine.mbs.SolveDynamic(dynamic_settings(0.3, options, 1e-3))
    moved = np.asarray(machine.mbs.GetNodeOutput(tub, exu.OutputVariableType.Position)) - before
    assert np.linalg.norm(moved) < 2e-3
    lowest = min(machine.mbs.GetSensorStoredData(s)[-1, 3] for plane in sensors for s in plane)
    drum_z = machine.spec.bodies["drum"].com[2]
    assert lowest == pytest.approx(drum_z - spec.track_radius + before[2] - machine.com["tub"][2], abs=3e-3)


def test_attach_keeps_the_systems_own_step_functions(spec):
    """The machine commits its stateful laws (Maxwell feet, explicit dampers) in its post-Newton
    function and may have a pre-step function: attaching the balancer chains its own in front
    and keeps calling them (Exudyn 1.13 hands them back as {'function': f, ...}; taking that
    for 'none' had left the machine's commits out)."""
    import exudyn as exu
    import exudyn.itemInterface as ei

    calls = {"post": 0, "pre": 0}

    def post(mbs, t):
        calls["post"] += 1
        return [0.0, -1.0]

    def pre(mbs, t):
        calls["pre"] += 1
        return True

    sc = exu.SystemContainer()
    mbs = sc.AddSystem()
    ground = mbs.AddObject(ei.ObjectGround())
    mbs.SetPostNewtonUserFunction(post)
    mbs.SetPreStepUserFunction(pre)
    one = dataclasses.replace(spec, plane_offsets=(0.0,), balls_per_plane=2)
    attach_balancer(mbs, one, carrier_body=ground, carrier_position=[0, 0, 0], carrier_rotation=np.eye(3),
                    drum_centre=[0, 0, 0], drum_axis=[0, -1, 0], drum_speed=lambda t: 1.0, step_size=1e-3)
    mbs.Assemble()
    _solve(mbs, end=0.02, steps=20)
    assert calls["post"] >= 20 and calls["pre"] >= 20
