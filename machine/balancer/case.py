"""A balancer case: the Section 5.2 scenario, its overrides, the solve and its result.

What every balancer run shares, on a carrier (`washlab.machine.balancer.carrier_case`) or on
the full machine (`washlab.machine.balancer.machine_case`): the spin-up and unbalance of
data/scenarios/balancer.toml (`BalancerScenario`), a caller's overrides of C_B, end time
and unbalance (`resolve_case`), the Exudyn solver settings and the timed solve, and the
result (`BalancerRun`): the motion of the centre of mass of the rotating system (drum +
unbalance + balls, Fig. 32a-c), the ball and unbalance angles on the tracks, and
`peak_to_peak`, the Fig. 32d measure.
"""
from __future__ import annotations

import time as _time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import exudyn as exu
import numpy as np

from washlab.machine.balancer.spec import BalancerSpec
from washlab.machine.errors import MachineInputError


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


def read_toml(path: Path) -> dict:
    try:
        return tomllib.loads(Path(path).read_text())
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise MachineInputError(f"{path}: cannot read: {exc}") from exc


def load_scenario_toml(path: str | Path) -> BalancerScenario:
    doc = read_toml(Path(path))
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


@dataclass(frozen=True)
class Case:
    """The scenario's end time and unbalance as one run uses them."""

    end_time: float          # s
    unbalance_offset: float  # m along global y from the drum centre
    unbalance_mass: float    # kg


def resolve_case(scenario: BalancerScenario, balancer: BalancerSpec | None, *, c_b: float | None = None,
                 end_time: float | None = None, unbalance_offset: float | None = None,
                 unbalance_mass: float | None = None) -> tuple[BalancerSpec | None, Case]:
    """The balancer with C_B `c_b` [N m s/rad] (if given) and the case with the scenario's
    end time and unbalance where the overrides are None."""
    if balancer is not None and c_b is not None:
        balancer = balancer.with_drive_damping(c_b)
    return balancer, Case(
        end_time=scenario.end_time if end_time is None else float(end_time),
        unbalance_offset=scenario.unbalance_offset if unbalance_offset is None else float(unbalance_offset),
        unbalance_mass=scenario.unbalance_mass if unbalance_mass is None else float(unbalance_mass))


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


def carrier_run(time, com, scenario: BalancerScenario, balancer: BalancerSpec | None, wall: float,
                ball_angles=None, stats=None) -> BalancerRun:
    """The `BalancerRun` of a carrier case: the drum angle and speed from the scenario."""
    return BalancerRun(time=time, com=com, com_reference=com[0].copy(), ball_angles=ball_angles,
                       unbalance_angle=np.array([scenario.angle(t) for t in time]),
                       speed=np.array([scenario.speed(t) for t in time]),
                       c_b=None if balancer is None else balancer.drive_damping, wall_time=wall,
                       stats={} if stats is None else stats)


def peak_to_peak(run: BalancerRun, *, start: float = 0.0) -> np.ndarray:
    """Peak-to-peak of the rotating system's CoM in x, y, z [m] from `start` (Fig. 32d)."""
    sel = run.time >= start
    return np.ptp(run.com[sel], axis=0)


def solver_settings(scenario: BalancerScenario, end_time: float, linear_solver):
    """Exudyn settings of a balancer run: generalised-alpha with modified Newton and the
    adaptive step that impacts need, as the scenario sets them; no solution file."""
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


def solve_carrier(mbs, settings) -> float:
    """The generalised-alpha solve of a carrier case; returns its wall time (s)."""
    start = _time.perf_counter()
    ok = mbs.SolveDynamic(settings, exu.DynamicSolverType.GeneralizedAlpha)
    wall = _time.perf_counter() - start
    if not ok:
        raise RuntimeError("balancer simulation did not converge")
    return wall
