"""Speed of the machine simulation: simulated seconds per CPU second for Section 5.1's
20 s ramp to 1000 rpm, and the accuracy that buys.

    python benchmarks/machine_speed.py [--quick] [--no-validation] [--convergence]

Reference: forces="native" with the spin loads compiled (washlab.machine.native.spin),
0.25 ms steps, Newton tolerances 1e-8. Why (the step-size study, `--convergence`, first
12.5 s of the ramp, which hold the largest errors; envelope measure, largest over the four
foot forces / the three P_TC displacements, against native at 0.125 ms; measured
2026-12-14):

    step     native (compiled spin)   native (unbalance body)   implicit (Python loads)
    1 ms     1.40 % / 0.40 %          1.49 % / 0.40 %           -
    0.75 ms  0.83 % / 0.19 %          -                         -
    0.5 ms   0.37 % / 0.08 %          0.39 % / 0.09 %           0.37 % / 0.08 %
    0.25 ms  0.07 % / 0.02 %          0.08 % / 0.02 %           0.07 % / 0.02 %

All three force treatments converge to one solution (at 0.25 ms within 0.01 % of each
other; the compiled spin loads and the Python loads give the same discrete equations and
agree to 0.00 %). The 1-2 % that earlier runs showed between the native path at 1 ms and
the implicit path at 0.5 ms is the 1 ms step's integration error (second order: 1.40,
0.37, 0.07 % at 1, 0.5, 0.25 ms), plus, in P_TC z, a jump of the Fig. 20 contour
(`washlab.machine.validation.accuracy`): 2.2 % by the contour, 0.4 % by the envelope. The
0.25 ms run is within about 0.1 % of the converged solution, well inside the 1 % target.

Candidates (full ramp, each with its CPU time (process_time) and wall time, Newton
iterations per step and Jacobian updates):
- native, compiled spin loads, 0.75 ms and 0.5 ms, Newton tolerances 1e-4 relative /
  0.1 absolute, a fresh Newton matrix every 100 steps (`SolverOptions.jacobian_interval`)
  (the SolverOptions defaults). The relative tolerance matters: at 1e-3 the P_TC envelopes
  move by 0.6 % (0.75 ms, first 12.5 s), at 1e-4 by 0.2 %, as much as at 1e-5;
- native, compiled spin loads, 1 ms, the older settings (1e-3 / 0.1, no scheduled matrix);
- native with the unbalance as a body and the drum's and rotor's loads in Python (the
  previous default), 1 ms, the older settings;
- implicit Python loads (the default before that), 1 ms, the older settings;
- baseline: the straightforward ("full") formulation, drum and motor rotor as spinning
  bodies, implicit loads, 1 ms step, over the first 4 s (its speed only).
Accuracy: the largest difference of the candidate's upper/lower envelopes of the four
foot forces and the three P_TC displacements from the reference's, relative to the
reference's dynamic range, by both measures of `washlab.machine.validation.accuracy`
("envelope": running extremum over one revolution; "contour": Fig. 20). The target is
>= 2x real time (CPU) with every envelope within 1 % (by the envelope measure; the contour
measure is reported beside it). Unless --no-validation, the fastest candidate within 1 % is
also checked on the validation scenario (Section 4.3) against a 0.25 ms reference there.
The last line printed is one JSON object. --quick runs the first 6 s only (and no
validation check); --convergence runs the step-size study above instead (several minutes).
"""
from __future__ import annotations

import json
import os
import sys
import warnings
from pathlib import Path


os.environ.setdefault("OMP_NUM_THREADS", "1")
# washlab (and with it Exudyn) loaded after the thread setting above
from washlab.machine.model.machine_file import load_machine_toml  # noqa: E402
from washlab.machine.model.spec import PAPER_MACHINE  # noqa: E402
from washlab.machine.validation.accuracy import MEASURES, envelope_deviations  # noqa: E402
from washlab.machine.solve.scenarios import load_scenario  # noqa: E402
from washlab.machine.solve.simulate import SolverOptions, run  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
TOL = {"newton_relative_tolerance": 1e-4, "newton_absolute_tolerance": 1e-1, "jacobian_interval": 100}
OLD_TOL = {"newton_relative_tolerance": 1e-3, "newton_absolute_tolerance": 1e-1, "jacobian_interval": None}
TIGHT = {"newton_relative_tolerance": 1e-8, "newton_absolute_tolerance": 1e-8}
REFERENCE_STEP = 2.5e-4


def simulate(spec, scenario, options, end):
    rec, info = run(spec, scenario, options, end_time=end)
    st = info["stats"]
    stats = {"cpu_s": st["cpu_s"], "wall_s": st["wall_s"],
             "real_time_factor_cpu": end / st["cpu_s"], "real_time_factor_wall": end / st["wall_s"],
             **{k: st[k] for k in ("steps", "newton_iterations_per_step", "jacobian_updates") if k in st}}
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


def convergence(spec, scenario) -> dict:
    """The step-size study of the docstring (first 12.5 s, tight Newton tolerances)."""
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
        print(f"convergence {label} {h * 1e3:g} ms: {st}", file=sys.stderr, flush=True)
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
    print(f"reference {REFERENCE_STEP * 1e3:g} ms: {ref_stats}", file=sys.stderr, flush=True)
    candidates = []
    for label, forces, spin, h, newton in (
            ("native, compiled spin", "native", "compiled", 7.5e-4, TOL),
            ("native, compiled spin", "native", "compiled", 5e-4, TOL),
            ("native, compiled spin", "native", "compiled", 1e-3, OLD_TOL),
            ("native, unbalance body (previous default)", "native", "unbalance_body", 1e-3, OLD_TOL),
            ("implicit Python loads", "implicit", "compiled", 1e-3, OLD_TOL)):
        sig, st = simulate(spec, scenario, SolverOptions(step=h, forces=forces, spin_parts=spin, **newton), end)
        c = {"treatment": label, "forces": forces, "spin_parts": spin, "step_s": h, **newton, **st,
             **accuracy(sig, ref, scenario)}
        candidates.append(c)
        print(f"candidate {label} {h * 1e3:g} ms: {c}", file=sys.stderr, flush=True)
    _, base = simulate(spec, scenario, SolverOptions(step=1e-3, formulation="full", forces="implicit",
                                                     **OLD_TOL), min(4.0, end))
    print(f"baseline full 1 ms: {base}", file=sys.stderr, flush=True)
    ok = [c for c in candidates if c["max_envelope_pct"] <= 1.0]
    best = max(ok, key=lambda c: c["real_time_factor_cpu"]) if ok else None
    validation = None
    if best is not None and not quick and "--no-validation" not in argv:
        val = load_scenario(ROOT / "data" / "scenarios" / "validation.toml")
        vref, vref_stats = simulate(spec, val, SolverOptions(step=REFERENCE_STEP, **TIGHT), val.duration)
        newton = {k: best[k] for k in TOL}
        vsig, vst = simulate(spec, val, SolverOptions(step=best["step_s"], forces=best["forces"],
                                                      spin_parts=best["spin_parts"], **newton), val.duration)
        validation = {"scenario": val.name, "simulated_s": val.duration, "reference": vref_stats,
                      "step_s": best["step_s"], **vst, **accuracy(vsig, vref, val)}
        print(f"validation scenario: {validation}", file=sys.stderr, flush=True)
    summary = {
        "benchmark": "machine_speed", "scenario": scenario.name, "simulated_s": end,
        "load_average_at_start": [round(x, 2) for x in load],
        "load_average_at_end": [round(x, 2) for x in os.getloadavg()],
        "reference": {"step_s": REFERENCE_STEP, "forces": "native", "spin_parts": "compiled", **TIGHT,
                      **ref_stats,
                      "justification": "step-size study (docstring, --convergence): every force "
                                       "treatment converges to one solution; 0.25 ms is within "
                                       "~0.1 % of 0.125 ms, the 1 ms step 1.4 % off"},
        "candidates": candidates,
        "baseline_full_formulation_1ms": {"simulated_s": min(4.0, end), **base},
        "best_within_1pct": best and {k: best[k] for k in ("treatment", "step_s", "real_time_factor_cpu",
                                                           "real_time_factor_wall", "max_envelope_pct",
                                                           "max_contour_pct")},
        "validation_check": validation,
        "target_met": bool(best and best["real_time_factor_cpu"] >= 2.0
                           and (validation is None or validation["max_envelope_pct"] <= 1.0)),
    }
    print(json.dumps(summary))


if __name__ == "__main__":
    main(sys.argv[1:])
