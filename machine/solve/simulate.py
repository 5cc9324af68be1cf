"""Simulate a spin scenario and produce the machine-rig signals as a Recording.

The machine starts from its static equilibrium (`washlab.machine.assembly.equilibrium`) and is
integrated with Exudyn's generalised-alpha solver at a fixed step. The outputs are what
the machine rig records (washlab.rigs.canonical "machine"): the four vertical foot forces,
the accelerometers at their positions (data/scenarios/machine_rig_sensors.toml), the
P_TC displacement as the hall sensor sees it, the tachometer pulse train and the motor
controller's drum speed (`washlab.machine.solve.rig_signals`). The recording goes through
`washlab.rigs.archive.write.write_recording` so that it reads exactly like an ingested
machine-rig recording.
"""
from __future__ import annotations

import contextlib
import time
from dataclasses import dataclass
from pathlib import Path

import exudyn as exu
import exudyn.solver as exu_solver
import numpy as np

from washlab.machine.assembly.build import AssemblyOptions, Spin, assemble, degrees_of_freedom
from washlab.machine.assembly.equilibrium import solve_equilibrium
from washlab.machine.errors import MachineInputError
from washlab.machine.native import forces as native
from washlab.machine.forces.linearly_implicit import LinearlyImplicitForces
from washlab.machine.solve.rig_signals import (SENSORS_FILE, add_rig_sensors, drive_signals,
                                               foot_force_signals, load_sensors, sensor_signals)
from washlab.rigs.recording import Recording
from washlab.rigs.archive.write import write_recording
from washlab.rigs.names import safe_name


# s: the solver step of `SolverOptions` and of the stages that simulate (simulate, validate,
# identifiability, the studies; not the machine loop's). On the 1000 rpm ramp 0.75 ms is
# within 1 % of the converged solution by the Fig. 20 contour (0.76 %; envelope 0.74 %) and
# so is it on the validation scenario (0.58 %); 1 ms, the default before issue 23, is 2.2 %
# (envelope 1.4 %) off, the step's integration error (second order). 0.75 ms costs 1.1-1.5x
# the CPU time of 1 ms per simulated second; a run that starts at speed needs 0.5 ms for
# 1 %: benchmarks/machine_speed.py, docs/notes/machine-speed.md
DEFAULT_STEP = 7.5e-4


@dataclass(frozen=True)
class SolverOptions:
    """How `run` integrates a scenario and treats the force laws."""

    step: float = DEFAULT_STEP          # s (DEFAULT_STEP: why)
    spectral_radius: float = 0.8       # numerical damping of the highest frequencies (0.95: 1.35 %
    #                                    instead of 1.40 % at 1 ms, 0.6: 1.51 %)
    # Newton tolerances: 1e-4 relative / 0.1 N absolute move the ramp's P_TC envelopes by
    # 0.2 % against 1e-8 (0.75 ms, as much as 1e-5 / 1e-3 does); 1e-3 relative by 0.6 %
    newton_relative_tolerance: float = 1e-4
    newton_absolute_tolerance: float = 1e-1
    formulation: str = "fast"
    # "implicit": the laws as Python loads inside every Newton iteration (washlab.machine.forces.batch);
    # "linearly_implicit": every strut and foot law evaluated once per step, the native
    # connectors carrying its affine model over the step (washlab.machine.forces.linearly_implicit).
    # The latter ran the 1000 rpm ramp ~20-30 % faster at 1 ms but further off the 0.5 ms
    # reference (P_TC z envelope 2.1 % against 1.5 %; benchmarks/machine_speed.py), so it
    # is not the default
    # "native": every strut and foot law compiled into its Exudyn connector, the spinning
    # parts' inertia in the tub body and the rest of their loads a compiled connector
    # (washlab.machine.native.forces, .spin): no Python inside Newton. The same discrete
    # equations as "implicit", ~3-4x faster. "auto" (the default): "native" where every law
    # of the variant has a native expression (washlab.machine.native.laws), else "implicit"
    forces: str = "auto"
    # a fresh Newton matrix at every step: the linearly implicit models' slopes change from
    # step to step, and with the matrix they define Newton converges in one iteration
    jacobian_every_step: bool = False
    # modified Newton keeps its matrix while each iteration reduces the residual by this
    # factor (Exudyn's default 0.5). 0.1 renews it when the struts' damper slopes have moved
    # far from it (2.5 instead of 3.4 iterations per step on the 1000 rpm ramp at 1 ms, with
    # the linearly implicit forces), but its renewals left spikes in the P_TC z envelope
    # (4.8 % against 2.1 % off the 0.5 ms reference; benchmarks/machine_speed.py)
    newton_contractivity: float = 0.5
    # modified Newton keeps its matrix from step to step while it contracts; the spin
    # loads' share of it (gyroscopic and Coriolis terms, proportional to the drum speed)
    # grows along a ramp, so a fresh matrix every `jacobian_interval` steps (None: only
    # when Newton asks for one) saves iterations: 2.2 instead of 3.4 per step at speed
    # (1 ms, native); a matrix costs ~0.5 ms, ~1-2 Newton iterations
    jacobian_interval: int | None = 100
    # spinning parts' loads with the linearly implicit forces: "implicit" (evaluated at
    # every Newton residual, exact at convergence) or "per_step" (once per step, for the
    # predicted tub state: cheaper, but ~2 % off in the P_TC envelopes at 1 ms)
    spin_loads: str = "implicit"
    # how the native path carries the spinning parts (AssemblyOptions.spin_parts; their
    # speed and accuracy: washlab.machine.native.forces, benchmarks/machine_speed.py)
    spin_parts: str = "compiled"
    # Exudyn's timers (ODE2RHS, AERHS, reactionForces, massMatrix, factorization, python,
    # ...): `run` reports each as microseconds per step in its stats ("timers_us"). They
    # measure wall time: on a loaded machine compare their shares, not their sum
    timers: bool = False


FORCE_TREATMENTS = ("auto", "native", "implicit", "linearly_implicit")


def force_treatment(spec, options: SolverOptions) -> str:
    """The force treatment `options.forces` resolves to for machine `spec`."""
    if options.forces not in FORCE_TREATMENTS:
        raise MachineInputError(f"unknown force treatment '{options.forces}'; "
                                f"valid: {', '.join(FORCE_TREATMENTS)}")
    if options.forces == "auto":
        return "implicit" if native.unsupported(spec) else "native"
    return options.forces


def assembly_options(options: SolverOptions, treatment: str) -> AssemblyOptions:
    """The assembly a run with `options` simulates, `treatment` its resolved force treatment
    (`force_treatment`): the native one builds the native force path, the others the batch."""
    return AssemblyOptions(formulation=options.formulation,
                           forces="native" if treatment == "native" else "batch",
                           spin_parts=options.spin_parts)


def scenario_spin(scenario) -> Spin:
    """The drum rotation and the unbalance of `scenario`, its speed profile for the native
    path to compile."""
    return Spin(scenario.spin, scenario.axis, scenario.unbalance_mass, scenario.unbalance_position,
                profile=(scenario.time, scenario.omega))


def number_of_steps(end_time: float, step: float) -> int:
    """The solver's number of steps: its step is end_time / this, `step` rounded to fit."""
    return max(1, int(round(end_time / step)))


def dynamic_settings(end_time: float, options: SolverOptions, output_period: float):
    s = exu.SimulationSettings()
    ti = s.timeIntegration
    ti.endTime = end_time
    ti.numberOfSteps = number_of_steps(end_time, options.step)
    ti.generalizedAlpha.spectralRadius = options.spectral_radius
    ti.generalizedAlpha.computeInitialAccelerations = True
    ti.newton.relativeTolerance = options.newton_relative_tolerance
    ti.newton.absoluteTolerance = options.newton_absolute_tolerance
    ti.newton.useModifiedNewton = True
    ti.newton.modifiedNewtonJacUpdatePerStep = bool(options.jacobian_every_step)
    ti.newton.modifiedNewtonContractivity = float(options.newton_contractivity)
    ti.adaptiveStep = True
    ti.verboseMode = 0
    s.linearSolver.solverType = exu.LinearSolverType.EigenSparse   # was linearSolverType
    s.solution.file.write = False           # was solutionSettings.writeSolutionToFile
    s.solution.sensors.writePeriod = output_period   # was solutionSettings.sensorsWritePeriod
    s.show.computationTime = bool(options.timers)
    return s


TIMERS = ("ODE2RHS", "AERHS", "reactionForces", "massMatrix", "totalJacobian", "factorization",
          "newtonIncrement", "integrationFormula", "python", "writeSolution", "overhead")


def solver_timers(solver, steps: int) -> dict:
    """Exudyn's timers of the last solve as microseconds per step (SolverOptions.timers)."""
    timer = solver.timer
    out = {name: round(1e6 * float(getattr(timer, name)) / steps, 2) for name in TIMERS}
    out["total"] = round(1e6 * float(timer.total) / steps, 2)
    return out


def solver_statistics(mbs, timers: bool = False) -> dict:
    """Steps, Newton iterations and Jacobian updates of the last dynamic solve (and, with
    `timers`, Exudyn's timers: SolverOptions.timers)."""
    solver = mbs.sys.get("dynamicSolver") if hasattr(mbs, "sys") else None
    if solver is None:
        return {}
    it = solver.it
    steps = max(1, int(it.currentStepIndex))
    out = {"steps": steps, "newton_iterations": int(it.newtonStepsCount),
           "newton_iterations_per_step": int(it.newtonStepsCount) / steps,
           "jacobian_updates": int(it.newtonJacobiCount)}
    if timers:
        out["timers_us"] = solver_timers(solver, steps)
    return out


def progress_hook(progress, end: float, every: float = 0.1):
    """A step hook that reports simulated time to `progress(dt)` every `every` s and at `end`.

    A `progress` that also has `expect(end_s)` (washlab.pipeline.stages.progress.SimulatedTime)
    is told first how far this run goes: a stage that simulates several runs shows each
    from 0 to its own end."""
    expect = getattr(progress, "expect", None)
    if expect is not None:
        expect(end)
    last = [0.0]

    def tick(t: float) -> None:
        if t - last[0] >= every or t >= end - 1e-9:
            progress(t - last[0])
            last[0] = t
    return tick


def jacobian_renewal(mbs, interval: int):
    """A step hook that asks the running solver for a fresh Newton matrix every
    `interval` accepted steps."""
    count = [0]

    def renew(t: float) -> None:
        count[0] += 1
        if count[0] % interval == 0:
            solver = mbs.sys.get("dynamicSolver")
            if solver is not None:
                solver.conv.jacobianUpdateRequested = True
    return renew


def start_on_paths(machine) -> None:
    """A spin profile that starts at speed: the bodies held on prescribed paths (the native
    path's unbalance) start with their path's velocity, not at rest, which the constraints
    would otherwise correct by an impulse at t = 0. The drum as a spinning body (the full
    formulation) is only built to start from standstill."""
    if machine.spin(0.0)[1] == 0.0:
        return
    if "drum" in machine.bodies:
        raise MachineInputError("the spin profile starts at speed: the formulation with the drum "
                                "as a spinning body starts only from standstill; use the fast one")
    mbs, cfg = machine.mbs, exu.ConfigurationType.Initial
    A = np.asarray(mbs.GetNodeOutput(machine.nodes["tub"], exu.OutputVariableType.RotationMatrix,
                                     configuration=cfg)).reshape(3, 3)
    qt = np.array(mbs.systemData.GetODE2Coordinates_t(configuration=cfg))
    for node, velocity in machine.path_velocities:
        i = mbs.GetNodeODE2Index(node)
        qt[i:i + 3] = A @ velocity(0.0)
    mbs.systemData.SetODE2Coordinates_t(qt, configuration=cfg)


def check_degrees_of_freedom(machine) -> dict:
    """The machine's degrees of freedom; MachineInputError unless 12 and no redundant
    constraint."""
    dof = degrees_of_freedom(machine)
    if dof["mechanical"] != 12 or dof["redundant_constraints"]:
        raise MachineInputError(f"machine '{machine.spec.name}' assembles with {dof['mechanical']} degrees of "
                                f"freedom and {dof['redundant_constraints']} redundant constraints, not 12 and 0")
    return dof


def prepare_forces(machine, options: SolverOptions, treatment: str, end: float, progress):
    """The step hooks, the force laws' states at t = 0 and, for the linearly implicit
    treatment, its per-step models. Returns what logs the foot forces."""
    if progress is not None:
        machine.hooks.append(progress_hook(progress, end))
    if options.jacobian_interval:
        machine.hooks.append(jacobian_renewal(machine.mbs, int(options.jacobian_interval)))
    machine.batch.reset(0.0)
    machine.batch.step = options.step
    spin_tub = getattr(machine.batch, "spin_tub", None)
    if spin_tub is not None:
        spin_tub.tabulate(end / number_of_steps(end, options.step), end)
    if treatment == "linearly_implicit":
        forces = LinearlyImplicitForces(machine, options.step, options.spin_loads)
        forces.install(0.0)
    else:
        forces = machine.batch
    forces.log = [(0.0, forces.last["foot_force"].copy())]
    return forces


@contextlib.contextmanager
def allocation_warning_off():
    """Exudyn's check for memory allocations in every step switched off while we solve.

    After a dynamic solve Exudyn prints "WARNING: ... detected large amount (N) of memory
    allocations, which seem to occur in every time step; this may be due to user functions;
    solver may be slow" when more than 100 000 arrays were allocated, at least one per Newton
    step. Ours are 4 small vectors per step, each freed again (exudyn.special.InfoStat on
    the paper machine, 3 s of the validation scenario: 12 019 allocated, 12 005 freed in
    3001 steps, the same with 100 or 1000 Hz output and without a progress hook), which
    cost well under 1 % of a step's 0.2 ms; the 32 s validation run reaches 128 019 and
    the warning. It says nothing a user can act on, and the real-time factor every
    simulation summary prints is the measure of speed, so it is silenced, not translated.
    """
    old = exu_solver.solverCheckMemoryAllocationsThreshold
    exu_solver.solverCheckMemoryAllocationsThreshold = float("inf")
    try:
        yield
    finally:
        exu_solver.solverCheckMemoryAllocationsThreshold = old


def solve(machine, settings) -> tuple[float, float, float]:
    """Exudyn's dynamic solve; returns its start (perf_counter), wall and CPU time."""
    t0 = time.perf_counter()
    c0 = time.process_time()
    try:
        with allocation_warning_off():
            machine.mbs.SolveDynamic(settings)
    except Exception as exc:
        raise RuntimeError(f"Exudyn's dynamic solver failed ({exc}); try a smaller --step") from exc
    return t0, time.perf_counter() - t0, time.process_time() - c0


def foot_force_log(forces, end: float) -> list:
    """The logged foot forces, with the final state if the log stops short of `end`."""
    log = forces.log
    if log[-1][0] < end - 1e-9:
        log.append((end, forces.last["foot_force"].copy()))   # the final state
    return log


def run(spec, scenario, options: SolverOptions | None = None, *, progress=None,
        sensors_file=SENSORS_FILE, end_time: float | None = None, equilibrium: bool = True,
        on_assembled=None):
    """Simulate `scenario` on machine `spec`. Returns (Recording, info).

    progress: called with the simulated seconds advanced since its last call (about every
    0.1 s of simulated time), e.g. a tqdm bar's update.
    on_assembled: called with the assembled `Machine` before its final Assemble(), so that
    a caller can add sensors of its own (the parameter studies' tub point and feet) and
    read them from `machine.mbs` after the run."""

    options = options or SolverOptions()
    sensors = load_sensors(sensors_file)
    t_build = time.perf_counter()
    treatment = force_treatment(spec, options)
    machine = assemble(spec, scenario_spin(scenario), assembly_options(options, treatment))
    found = add_rig_sensors(machine, sensors)
    if on_assembled is not None:
        on_assembled(machine)
    machine.mbs.Assemble()
    dof = check_degrees_of_freedom(machine)
    eq = solve_equilibrium(machine) if equilibrium else None
    start_on_paths(machine)
    end = scenario.duration if end_time is None else float(end_time)
    settings = dynamic_settings(end, options, 1.0 / scenario.rate)
    forces = prepare_forces(machine, options, treatment, end, progress)
    t0, wall, cpu = solve(machine, settings)
    stats = {"wall_s": wall, "cpu_s": cpu, "build_s": t0 - t_build, "simulated_s": end,
             "real_time_factor": end / cpu if cpu > 0 else float("inf"),
             "forces": treatment, **solver_statistics(machine.mbs, options.timers)}
    signals = {**sensor_signals(machine.mbs, found, scenario, end),
               **foot_force_signals(foot_force_log(forces, end), machine.feet, scenario, end),
               **drive_signals(scenario, sensors, end)}
    info = {"machine": spec.name, "scenario": scenario.name, "formulation": options.formulation,
            "step_s": options.step, "equilibrium": eq, "stats": stats,
            "internal_states": machine.n_internal_states, "dof": dof}
    rec = Recording("machine", signals, scenario.conditions(),
                    {"simulated": True, "machine": spec.name, "scenario_file": scenario.source,
                     "formulation": options.formulation, "solver_step_s": options.step,
                     "source_file": "", "source_size": 0, "source_sha256": ""},
                    name=f"{spec.name}__{scenario.name}")
    return rec, info


def simulate_to_archive(spec, scenario, out_dir, options: SolverOptions | None = None, *,
                        progress=None, end_time: float | None = None) -> dict:
    """Simulate and write `<out_dir>/<machine>__<scenario>.mcap`; returns a summary dict."""

    safe_name(spec.name, "machine", None)      # checked where read (file, database); a built spec too
    safe_name(scenario.name, "scenario", scenario.source or None)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    rec, info = run(spec, scenario, options, progress=progress, end_time=end_time)
    path = write_recording(rec, out_dir / f"{rec.name}.mcap")
    peaks = {n: float(np.max(np.abs(rec[n].values - rec[n].values[0])))
             for n in ("force_LF", "force_LB", "force_RF", "force_RB", "disp_x", "disp_y", "disp_z")}
    return {"path": str(path), "machine": info["machine"], "scenario": info["scenario"],
            "formulation": info["formulation"], "step_s": info["step_s"],
            "simulated_s": info["stats"]["simulated_s"], "wall_s": info["stats"]["wall_s"],
            "cpu_s": info["stats"]["cpu_s"],
            "real_time_factor": info["stats"]["real_time_factor"],
            "dof": info["dof"],
            "equilibrium_offset_mm": info["equilibrium"]["max_translation_mm"],
            "equilibrium_rotation_deg": info["equilibrium"]["max_rotation_deg"],
            "peak_dynamic": peaks, "signals": sorted(rec.signals)}
