"""Speed of the machine simulation: simulated seconds per CPU second for Section 5.1's
20 s ramp to 1000 rpm, and the accuracy that buys.

    python benchmarks/machine_speed.py [--quick]

Runs, on one core:
- reference: fast formulation, implicit force loads, 0.5 ms step, Newton tolerances 1e-8
  (the "much smaller step");
- candidates, fast formulation with the default Newton tolerances:
  - forces="native" (the default, `SolverOptions.forces="auto"` for the paper variant):
    struts and feet as compiled Exudyn connectors (washlab.machine.native_laws), the
    unbalance a body on its compiled path; only the drum's and motor rotor's exact loads
    stay in Python. At 1 and 2 ms;
  - forces="implicit" (the previous default: struts, feet and spin loads as Python loads
    in every Newton residual, washlab.machine.batch) at 1 ms;
  - forces="linearly_implicit" (per-step affine models, washlab.machine.linearly_implicit)
    at 1 ms;
- baseline: the straightforward ("full") formulation, drum and motor rotor as spinning
  bodies, implicit loads, 1 ms step, over the first 4 s (its speed only).
For each candidate: CPU time (process_time), the real-time factors on CPU and wall time,
Newton iterations per step, and the largest difference between its upper/lower contours
(Fig. 20) of the four foot forces and the three P_TC displacements and the reference's,
relative to the reference's dynamic range (its largest contour excursion from the static
value). The target is >= 2x real time with every envelope within 1 %.
The last line printed is one JSON object. --quick runs the first 6 s only.
"""
from __future__ import annotations

import json
import os
import sys
import time
import warnings
from pathlib import Path

import numpy as np

os.environ.setdefault("OMP_NUM_THREADS", "1")
ROOT = Path(__file__).resolve().parents[1]
SIGNALS = ("force_LF", "force_LB", "force_RF", "force_RB", "disp_x", "disp_y", "disp_z")


def envelope_error(test, ref, scenario, t_from=1.0):
    from washlab.machine.contour import contour

    t = np.arange(ref["force_LF"].values.size) / scenario.rate
    w = scenario.speed(t)
    grid = np.arange(t_from, t[-1] - 0.5, 0.02)
    out = {}
    for name in SIGNALS:
        a, b = test[name].values, ref[name].values
        errs = []
        for lower in (False, True):
            ca = contour(t, a, w, lower=lower).at(grid)
            cb = contour(t, b, w, lower=lower).at(grid)
            span = np.nanmax(np.abs(cb - b[0]))
            errs.append(float(np.nanmax(np.abs(ca - cb)) / span))
        out[name] = max(errs)
    return out


def main(argv):
    warnings.simplefilter("ignore")
    from washlab.machine.geometry import PAPER_MACHINE, load_machine_toml
    from washlab.machine.scenarios import load_scenario
    from washlab.machine.simulate import SolverOptions, run

    quick = "--quick" in argv
    spec = load_machine_toml(PAPER_MACHINE)
    scenario = load_scenario(ROOT / "data" / "scenarios" / "ramp_1000rpm.toml")
    end = 6.0 if quick else scenario.duration

    def timed(options, end_time):
        c0 = time.process_time()
        rec, info = run(spec, scenario, options, end_time=end_time)
        cpu = time.process_time() - c0
        st = info["stats"]
        return rec, {"cpu_s": st["cpu_s"], "cpu_total_s": cpu, "wall_s": st["wall_s"],
                     "real_time_factor": end_time / st["cpu_s"],
                     "real_time_factor_wall": end_time / st["wall_s"],
                     **{k: st[k] for k in ("newton_iterations_per_step", "jacobian_updates") if k in st}}

    ref, ref_stats = timed(SolverOptions(step=5e-4, forces="implicit", newton_contractivity=0.5,
                                         newton_relative_tolerance=1e-8,
                                         newton_absolute_tolerance=1e-8), end)
    print(f"reference 0.5 ms: {ref_stats}", file=sys.stderr, flush=True)
    candidates = []
    for forces, spin, h in (("native", "implicit", 1e-3), ("native", "implicit", 2e-3),
                            ("implicit", "implicit", 1e-3),
                            ("linearly_implicit", "implicit", 1e-3)):
        # the implicit loads with the Newton settings they were tuned with
        newton = {"newton_contractivity": 0.5} if forces == "implicit" else {}
        rec, st = timed(SolverOptions(step=h, forces=forces, spin_loads=spin, **newton), end)
        err = envelope_error(rec, ref, scenario)
        c = {"forces": forces, "spin_loads": spin, "step_s": h, **st, "envelope_error": err,
             "max_envelope_error": max(err.values())}
        candidates.append(c)
        print(f"candidate {forces}/{spin} {h * 1e3:g} ms: {c}", file=sys.stderr, flush=True)
    _, base = timed(SolverOptions(step=1e-3, formulation="full", forces="implicit",
                                  newton_contractivity=0.5), min(4.0, end))
    print(f"baseline full 1 ms: {base}", file=sys.stderr, flush=True)
    ok = [c for c in candidates if c["max_envelope_error"] <= 0.01]
    best = max(ok, key=lambda c: c["real_time_factor"]) if ok else None
    summary = {"benchmark": "machine_speed", "scenario": scenario.name, "simulated_s": end,
               "reference": {"step_s": 5e-4, "forces": "implicit", **ref_stats},
               "candidates": candidates,
               "baseline_full_formulation_1ms": {"simulated_s": min(4.0, end), **base},
               "best_within_1pct": best and {k: best[k] for k in ("forces", "spin_loads", "step_s",
                                                                  "real_time_factor")},
               "target_met": bool(best and best["real_time_factor"] >= 2.0)}
    print(json.dumps(summary))


if __name__ == "__main__":
    main(sys.argv[1:])
