"""Speed of the machine simulation: CPU time per simulated second on Section 5.1's 20 s
ramp to 1000 rpm, and the accuracy that buys (issue 23, goal 1).

    python benchmarks/machine_speed.py [--quick] [--no-validation] [--convergence]

Everything runs over the whole ramp in this one run (--quick: its first 6 s, below 300 rpm,
where even 1 ms is within 1 %: a check that the benchmark runs, not a result; no
validation check; 40 s at load 4):

- reference: forces="native" with the spin loads compiled, 0.25 ms steps, Newton
  tolerances 1e-8. Shown converged in the same run: the largest difference of its
  envelopes from those of a run at half its step (0.125 ms), by both measures below;
- baseline: the straightforward ("full") formulation, the drum and the motor rotor as
  spinning bodies, the laws as Python loads, 1 ms;
- candidates, each with its CPU time (process_time) per step and per simulated second,
  wall time, Newton iterations per step, Jacobian updates and both accuracy measures:
  the default before issue 23 (1 ms), 0.75 ms (the default since) and 0.5 ms
  (generalised-alpha, native forces, compiled spin loads); at 0.75 ms the Jacobian renewal (`SolverOptions.jacobian_interval`:
  only when Newton asks, every 100 steps (the default), every 25) and full Newton (a fresh
  matrix every step), and Newton's relative tolerance 1e-3 instead of 1e-4;
- Exudyn's explicit integrators (RK44, and the adaptive DOPRI5 and ODE23): tried on the
  same machine for 0.1 s; Exudyn's answer is recorded (the fast formulation keeps the
  struts' pistons and cylinders as bodies on joints, which its explicit solvers reject);
- a profile of the fastest candidate within 1 %: Exudyn's CPU timers per step
  (`SolverOptions.timers`), where the step's time goes.

Accuracy: the largest difference of the candidate's upper/lower envelopes of the four
foot forces and the three P_TC displacements from the reference's, relative to the
reference's dynamic range (`washlab.machine.validation.accuracy`): "contour", the paper's
contour of Fig. 20 as the validation uses it, judges the 1 % target; "envelope" (running
extremum over one revolution) is reported beside it. Unless --no-validation, the fastest
candidate within 1 % is also checked on the validation scenario (Section 4.3) against a
0.25 ms reference there, and so are SolverOptions' defaults if they differ from it;
the short scenarios of `SHORT` (other speed profiles, starts at speed) say how far the
1 % carries. --convergence runs the step-size study of the three force treatments
instead (first 12.5 s, against 0.125 ms; several minutes). Measured history and the reasons: docs/notes/machine-speed.md.
The last line printed is one JSON object.
"""
from __future__ import annotations

import dataclasses
import json
import os
import re
import sys
import time
import warnings
from pathlib import Path


os.environ.setdefault("OMP_NUM_THREADS", "1")
# washlab (and with it Exudyn) loaded after the thread setting above
import exudyn as exu  # noqa: E402
import numpy as np  # noqa: E402

from washlab.machine.assembly.build import assemble  # noqa: E402
from washlab.machine.model.machine_file import load_machine_toml  # noqa: E402
from washlab.machine.model.spec import PAPER_MACHINE  # noqa: E402
from washlab.machine.validation.accuracy import MEASURES, envelope_deviations  # noqa: E402
from washlab.machine.solve.scenarios import RPM, load_scenario  # noqa: E402
from washlab.machine.solve.simulate import (SolverOptions, assembly_options, dynamic_settings,  # noqa: E402
                                            force_treatment, run, scenario_spin)

ROOT = Path(__file__).resolve().parents[1]
TIGHT = {"newton_relative_tolerance": 1e-8, "newton_absolute_tolerance": 1e-8}
REFERENCE_STEP = 2.5e-4
TARGET_PCT = 1.0
TARGET_REAL_TIME = 10.0
# (label, SolverOptions arguments); the others are SolverOptions' defaults at the time of the run
CANDIDATES = (
    ("generalised-alpha 1 ms (the default before issue 23)", {"step": 1e-3}),
    ("generalised-alpha 0.75 ms", {"step": 7.5e-4}),
    ("generalised-alpha 0.5 ms", {"step": 5e-4}),
    ("0.75 ms, Jacobian only when Newton asks", {"step": 7.5e-4, "jacobian_interval": None}),
    ("0.75 ms, fresh Jacobian every 25 steps", {"step": 7.5e-4, "jacobian_interval": 25}),
    ("0.75 ms, full Newton (fresh Jacobian every step)", {"step": 7.5e-4, "jacobian_every_step": True}),
    ("0.75 ms, Newton relative tolerance 1e-3", {"step": 7.5e-4, "newton_relative_tolerance": 1e-3}),
)
QUICK = (0, 1, 2)
# short scenarios (the ramp's unbalance, other speed profiles: s, rpm) at these steps against
# the reference step: how far the 1 % of the ramp carries
SHORT = (("0-1000 rpm in 4 s", (0.0, 4.0), (0.0, 1000.0)),
         ("0-1000 rpm in 2 s, 1 s at speed", (0.0, 2.0, 3.0), (0.0, 1000.0, 1000.0)),
         ("start at 600 rpm, to 1000 rpm in 3.5 s", (0.0, 3.5), (600.0, 1000.0)),
         ("start at 800 rpm, 3 s", (0.0, 3.0), (800.0, 800.0)))
SHORT_STEPS = (1e-3, 7.5e-4, 5e-4)
EXPLICIT = ("RK44", "DOPRI5", "ODE23")


def simulate(spec, scenario, options, end):
    rec, info = run(spec, scenario, options, end_time=end)
    st = info["stats"]
    stats = {"cpu_s": round(st["cpu_s"], 3), "wall_s": round(st["wall_s"], 3),
             "cpu_us_per_step": round(1e6 * st["cpu_s"] / st["steps"], 1),
             "cpu_s_per_simulated_s": round(st["cpu_s"] / end, 4),
             "real_time_factor_cpu": round(end / st["cpu_s"], 3),
             "real_time_factor_wall": round(end / st["wall_s"], 3),
             **{k: st[k] for k in ("steps", "newton_iterations_per_step", "jacobian_updates") if k in st}}
    if "timers_us" in st:
        # Exudyn's timers measure wall time: their shares, as CPU microseconds per step
        timers = st["timers_us"]
        stats["timers_cpu_us_per_step"] = {k: round(v / timers["total"] * stats["cpu_us_per_step"], 1)
                                           for k, v in timers.items() if k != "total"}
    return {name: rec[name].values for name in rec.signals}, stats


def accuracy(test, ref, scenario) -> dict:
    out = {}
    for measure in MEASURES:
        err = envelope_deviations(test, ref, scenario.rate, scenario.speed, measure=measure)
        out[measure] = {k: round(100.0 * e, 3) for k, (e, _) in err.items()}
        worst = max(err, key=lambda k: err[k][0])
        out[f"max_{measure}_pct"] = round(100.0 * err[worst][0], 3)
        out[f"max_{measure}_at"] = f"{worst} t={err[worst][1]:.2f} s"
    return out


def explicit_attempt(spec, scenario, solver_type: str, step: float = 1e-3, end: float = 0.1) -> dict:
    """Exudyn's explicit `solver_type` on the machine as `run` builds it (at rest, no
    equilibrium: the point is whether Exudyn integrates this system at all)."""
    options = SolverOptions(step=step)
    machine = assemble(spec, scenario_spin(scenario), assembly_options(options, force_treatment(spec, options)))
    machine.mbs.Assemble()
    settings = dynamic_settings(end, options, 1.0 / scenario.rate)
    c0 = time.process_time()
    try:
        exu.SetWriteToConsole(False)     # its failure report; the exception carries the cause
        machine.mbs.SolveDynamic(settings, solverType=getattr(exu.DynamicSolverType, solver_type))
        outcome = {"ran": True}
    except Exception as exc:             # Exudyn raises its own error types
        outcome = {"ran": False, "error": str(exc).split("[Python file")[0].strip()}
        found = re.search(r"object (\d+)", outcome["error"])
        if found:
            item = machine.mbs.GetObject(int(found.group(1)))
            outcome["object"] = f"{item['name']} ({item['objectType']})"
    finally:
        exu.SetWriteToConsole(True)
    return {"solver": solver_type, "step_s": step, "simulated_s": end,
            "cpu_s": round(time.process_time() - c0, 3), **outcome}


def short_scenarios(spec, scenario) -> list:
    """`SHORT` at `SHORT_STEPS` (default Newton settings) against the reference step."""
    rows = []
    for label, times, rpm in SHORT:
        sc = dataclasses.replace(scenario, name="short", time=np.array(times), omega=np.array(rpm) * RPM)
        ref, _ = simulate(spec, sc, SolverOptions(step=REFERENCE_STEP, **TIGHT), sc.duration)
        for h in SHORT_STEPS:
            sig, st = simulate(spec, sc, SolverOptions(step=h), sc.duration)
            acc = accuracy(sig, ref, sc)
            rows.append({"scenario": label, "step_s": h, "real_time_factor_cpu": st["real_time_factor_cpu"],
                         **{k: acc[k] for k in ("max_contour_pct", "max_contour_at", "max_envelope_pct",
                                                "max_envelope_at")}})
            log("short scenario", rows[-1])
    return rows


def validation_checks(spec, best) -> list:
    """The fastest candidate within the target, and SolverOptions' defaults if they differ
    from it, on the validation scenario against the reference step there."""
    checks = [(best["candidate"], SolverOptions(**best["options"]))]
    if SolverOptions() != checks[0][1]:
        checks.append(("SolverOptions() defaults", SolverOptions()))
    val = load_scenario(ROOT / "data" / "scenarios" / "validation.toml")
    vref, vref_stats = simulate(spec, val, SolverOptions(step=REFERENCE_STEP, **TIGHT), val.duration)
    out = []
    for label, options in checks:
        vsig, vst = simulate(spec, val, options, val.duration)
        out.append({"scenario": val.name, "simulated_s": val.duration, "candidate": label,
                    "reference": vref_stats, **vst, **accuracy(vsig, vref, val)})
        log("validation scenario", out[-1])
    return out


def log(label, value) -> None:
    print(f"{label}: {json.dumps(value)}", file=sys.stderr, flush=True)


def convergence(spec, scenario) -> dict:
    """The step-size study of the three force treatments (first 12.5 s, tight Newton
    tolerances; docs/notes/machine-speed.md)."""
    end = 12.5
    runs = {}
    for label, forces, spin, h in (("native_compiled", "native", "compiled", 1.25e-4),
                                   ("native_compiled", "native", "compiled", 2.5e-4),
                                   ("native_compiled", "native", "compiled", 5e-4),
                                   ("native_compiled", "native", "compiled", 7.5e-4),
                                   ("native_compiled", "native", "compiled", 1e-3),
                                   ("native_unbalance_body", "native", "unbalance_body", 5e-4),
                                   ("native_unbalance_body", "native", "unbalance_body", 1e-3),
                                   ("implicit", "implicit", "compiled", 5e-4)):
        sig, st = simulate(spec, scenario, SolverOptions(step=h, forces=forces, spin_parts=spin, **TIGHT), end)
        runs[(label, h)] = (sig, st)
        log(f"convergence {label} {h * 1e3:g} ms", st)
    finest = runs[("native_compiled", 1.25e-4)][0]
    rows = [{"treatment": label, "step_s": h, **st, **accuracy(sig, finest, scenario)}
            for (label, h), (sig, st) in runs.items() if h > 1.25e-4]
    return {"benchmark": "machine_speed_convergence", "simulated_s": end,
            "against": "native_compiled 0.125 ms", "runs": rows}


def main(argv):
    warnings.simplefilter("ignore")
    load = os.getloadavg()
    spec = load_machine_toml(PAPER_MACHINE)
    scenario = load_scenario(ROOT / "data" / "scenarios" / "ramp_1000rpm.toml")
    if "--convergence" in argv:
        print(json.dumps(convergence(spec, scenario)))
        return
    quick = "--quick" in argv
    end = 6.0 if quick else scenario.duration

    ref, ref_stats = simulate(spec, scenario, SolverOptions(step=REFERENCE_STEP, **TIGHT), end)
    log("reference", ref_stats)
    half, half_stats = simulate(spec, scenario, SolverOptions(step=REFERENCE_STEP / 2, **TIGHT), end)
    converged = accuracy(ref, half, scenario)
    log("reference against half its step", converged)

    _, base = simulate(spec, scenario, SolverOptions(step=1e-3, formulation="full", forces="implicit"), end)
    log("baseline", base)

    candidates = []
    for i, (label, kw) in enumerate(CANDIDATES):
        if quick and i not in QUICK:
            continue
        options = SolverOptions(**kw)
        sig, st = simulate(spec, scenario, options, end)
        c = {"candidate": label, "step_s": options.step, "jacobian_interval": options.jacobian_interval,
             "jacobian_every_step": options.jacobian_every_step,
             "newton_relative_tolerance": options.newton_relative_tolerance, "options": kw, **st,
             "speedup_over_baseline_cpu": round(base["cpu_s"] / st["cpu_s"], 2),
             **accuracy(sig, ref, scenario)}
        candidates.append(c)
        log(f"candidate {label}", c)

    explicit = [explicit_attempt(spec, scenario, name) for name in EXPLICIT]
    log("explicit", explicit)

    ok = [c for c in candidates if c["max_contour_pct"] <= TARGET_PCT]
    best = max(ok, key=lambda c: c["real_time_factor_cpu"]) if ok else None
    profile = None
    if best is not None:
        _, profile = simulate(spec, scenario, SolverOptions(**best["options"], timers=True), end)
        log("profile", profile)
    validation = []
    if best is not None and not quick and "--no-validation" not in argv:
        validation = validation_checks(spec, best)
    short = [] if quick else short_scenarios(spec, scenario)
    summary = {
        "benchmark": "machine_speed", "scenario": scenario.name, "simulated_s": end, "quick": quick,
        "load_average_at_start": [round(x, 2) for x in load],
        "load_average_at_end": [round(x, 2) for x in os.getloadavg()],
        "reference": {"step_s": REFERENCE_STEP, "forces": "native", "spin_parts": "compiled", **TIGHT,
                      **ref_stats, "against_half_step": {"step_s": REFERENCE_STEP / 2, **half_stats,
                                                         **converged}},
        "baseline_full_formulation_1ms": {"simulated_s": end, **base},
        "candidates": candidates,
        "explicit_integrators": explicit,
        "accuracy_target_pct": TARGET_PCT, "accuracy_judged_by": "contour",
        "best_within_target": best and {k: best[k] for k in (
            "candidate", "options", "cpu_us_per_step", "real_time_factor_cpu", "real_time_factor_wall",
            "newton_iterations_per_step", "speedup_over_baseline_cpu", "max_contour_pct",
            "max_envelope_pct")},
        "profile_of_best": profile,
        "validation_check": validation,
        "defaults": {"step_s": SolverOptions().step, "jacobian_interval": SolverOptions().jacobian_interval,
                     "newton_relative_tolerance": SolverOptions().newton_relative_tolerance},
        "short_scenarios": short,
        "target_real_time_factor": TARGET_REAL_TIME,
        "target_met": bool(best and best["real_time_factor_cpu"] >= TARGET_REAL_TIME and validation
                           and validation[0]["max_contour_pct"] <= TARGET_PCT),
    }
    print(json.dumps(summary))


if __name__ == "__main__":
    main(sys.argv[1:])
