"""Progress on stderr (washlab.pipeline.stages.progress) and the library's messages (issue 20).

- simulated time as "0.5/0.5 s simulated" on stderr, nothing there with --json;
- the machine-level loop's simulations each from 0 to their own end, named;
- the component loop's candidates counted, the fit stage's figures announced;
- Exudyn's per-step allocation warning silenced, no deprecated solver setting used.
"""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import exudyn.solver as exu_solver
import numpy as np
import pytest
from click.testing import CliRunner

from washlab.components.fitting.fit import FitOptions, fit_model
from washlab.components.fitting.synthetic import STRUT_CAMPAIGN, synthetic_cycles
from washlab.components.loop.candidate import LoopOptions
from washlab.components.loop.search import run_loop
from washlab.machine.loop.context import LoopMachineOptions
from washlab.machine.loop.search import Simulations
from washlab.machine.solve.scenarios import load_scenario
from washlab.machine.solve.simulate import SolverOptions, run
from washlab.pipeline.cli import main
from washlab.pipeline.machines import load_machine
from washlab.pipeline.stages.fit import run_fit
from washlab.pipeline.stages.progress import SimulatedTime
from washlab.rigs.signals.cycles import Cycle, save_cycle

DATA = Path(__file__).resolve().parents[2] / "data"
MACHINE, SCENARIO = DATA / "machines" / "paper.toml", DATA / "scenarios" / "validation.toml"


def test_simulate_shows_simulated_time_on_stderr_and_nothing_with_json(tmp_path):
    args = ["simulate", "--machine", str(MACHINE), "--scenario", str(SCENARIO), "--end", "0.5"]
    shown = CliRunner().invoke(main, [*args, "--out", str(tmp_path / "a")])
    assert shown.exit_code == 0, shown.output
    assert "simulate validation: " in shown.stderr and "/0.5 s simulated" in shown.stderr
    quiet = CliRunner().invoke(main, [*args, "--out", str(tmp_path / "b"), "--json"])
    assert quiet.exit_code == 0, quiet.output
    assert json.loads(quiet.stdout)["simulated_s"] == pytest.approx(0.5)
    assert "simulated" not in quiet.stderr and "%|" not in quiet.stderr


class Seen:
    """A progress that keeps what it is told."""

    def __init__(self):
        self.calls = []

    def expect(self, end_s):
        self.calls.append(("expect", end_s))

    def describe(self, text):
        self.calls.append(("describe", text))

    def __call__(self, dt):
        self.calls.append(("dt", dt))


def test_the_machine_loop_names_each_simulation_and_says_how_far_it_goes():
    spec, scenario = load_machine(str(MACHINE)), load_scenario(SCENARIO)
    seen = Seen()
    simulate = Simulations(LoopMachineOptions(step=1e-3, end=0.37), progress=seen)
    simulate(spec, scenario)
    simulate.task = "fitting candidate housing_mode"
    simulate(spec, scenario, end=0.23)
    told = [c for c in seen.calls if c[0] != "dt"]
    assert told == [("describe", "simulation 1, the base model"), ("expect", 0.37),
                    ("describe", "simulation 2, fitting candidate housing_mode"), ("expect", 0.23)]
    simulate.side_by_side(3, workers=2)          # worker processes show no progress themselves
    assert seen.calls[-1] == ("describe", "simulations 3-5 side by side in 2 worker processes, "
                                          "fitting candidate housing_mode")
    second = seen.calls.index(("expect", 0.23))
    assert sum(c[1] for c in seen.calls[:second] if c[0] == "dt") == pytest.approx(0.37)
    assert sum(c[1] for c in seen.calls[second:] if c[0] == "dt") == pytest.approx(0.23)


def test_a_simulated_time_bar_starts_again_for_every_simulation(capsys):
    with SimulatedTime("loop (machine)") as bar:
        for end in (2.0, 0.5):
            bar.describe(f"simulation of {end} s")
            bar.expect(end)
            for _ in range(30):
                bar(0.1)                     # more than the run: never past its end
            assert (bar.bar.n, bar.bar.total) == (pytest.approx(end), end)
    err = capsys.readouterr().err
    assert "loop (machine) simulation of 2.0 s: " in err and "/2.0 s simulated" in err
    assert "/0.5 s simulated" in err and "2.1/" not in err


def test_the_component_loop_counts_its_candidates():
    campaign = [STRUT_CAMPAIGN[i] for i in (1, 3, 6, 8)]
    cycles = synthetic_cycles("strut", "bingham", {"F0": 20.0, "C": 300.0, "k_s": 2900.0,
                                                   "force_offset": 5.0},
                              campaign, n_phase=128, force_noise=0.005, seed=1)
    fit = fit_model("strut", "coulomb", cycles, options=FitOptions(loo=False))
    said: list[str] = []
    run_loop("strut", fit.spec, fit.values, fit.vary, cycles, list(range(len(cycles))),
             noise_E_j={c.name: 0.005 for c in cycles}, progress=said.append,
             options=LoopOptions(effects=("missing_viscous", "inertia"), max_effects=1))
    assert said[0] == "coulomb: held-out errors, one experiment left out at a time"
    assert "round 1: scoring candidate 2 of 2, inertia" in said
    assert any(s.startswith("round 1: fitting candidate 1 of 1, coulomb+missing_viscous")
               for s in said)


def _strut_cycles(folder: Path) -> list[Path]:
    cycles = synthetic_cycles("strut", "bingham", {"F0": 20.0, "C": 300.0, "k_s": 2900.0,
                                                   "force_offset": 5.0},
                              [STRUT_CAMPAIGN[i] for i in (1, 6)], n_phase=128, seed=2)
    folder.mkdir()
    paths = []
    for c in cycles:
        f = 1.0 / (c.n * c.dt)
        phase = np.arange(c.n) / c.n
        paths.append(save_cycle(Cycle(c.name, "strut", f, 0.5 * np.ptp(c.z), phase, phase / f, c.z,
                                      c.force, np.zeros(c.n), np.zeros(c.n), 20,
                                      dict(c.conditions), {"source": "test"}), folder))
    return paths


def test_the_fit_stage_says_what_runs_after_the_models_and_is_quiet_when_asked(tmp_path, capsys):
    paths = _strut_cycles(tmp_path / "cycles")
    run_fit(paths, "strut", "coulomb", tmp_path / "a", loo=False, progress=True)
    err = capsys.readouterr().err
    assert "fit strut: coulomb (1 of 1)" in err
    assert "fit strut: drawing the loops of 1 model(s)" in err
    run_fit(paths, "strut", "coulomb", tmp_path / "b", loo=False, plots=False, progress=False)
    assert capsys.readouterr().err == ""


def test_exudyn_allocation_warning_is_silenced_and_its_threshold_restored(monkeypatch, capsys):
    # any allocation at all would make Exudyn warn; the simulation must not, and leave
    # Exudyn's own setting as it found it
    monkeypatch.setattr(exu_solver, "solverCheckMemoryAllocationsThreshold", 0)
    run(load_machine(str(MACHINE)), load_scenario(SCENARIO), SolverOptions(), end_time=0.2)
    assert "memory allocations" not in capsys.readouterr().out
    assert exu_solver.solverCheckMemoryAllocationsThreshold == 0


def test_the_solver_settings_use_no_deprecated_exudyn_name():
    # in a fresh Python: Exudyn says each deprecated name once per process
    code = ("import warnings; warnings.simplefilter('always'); "
            "from washlab.machine.solve.simulate import SolverOptions, dynamic_settings; "
            "s = dynamic_settings(1.0, SolverOptions(), 1e-3); "
            "print(s.solution.sensors.writePeriod, s.solution.file.write)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and r.stdout.split() == ["0.001", "False"], r.stderr
    assert "simulate.py" not in r.stderr, r.stderr    # no warning raised from our settings


def test_the_static_solver_settings_use_no_deprecated_exudyn_name():
    code = ("import warnings; warnings.simplefilter('always'); "
            "from washlab.machine.assembly.equilibrium import static_settings; "
            "s = static_settings(); print(s.solution.file.write, s.linearSolver.solverType)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and r.stdout.split() == ["False", "LinearSolverType.EigenSparse"], r.stderr
    assert "equilibrium.py" not in r.stderr, r.stderr    # no warning raised from our settings
