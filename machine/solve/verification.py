"""The integrator convergence study of Fig. 19: one foot force at decreasing step size.

The paper lowers the Adams integrator tolerance until the front-left foot force stops
changing. Here the generalised-alpha step is halved instead (the step is what sets the
error of a fixed-step integrator); each run's force is compared with the finest one.
"""
from __future__ import annotations

import numpy as np

from washlab.machine.solve.simulate import SolverOptions, run


def convergence_study(spec, scenario, steps=(8e-3, 4e-3, 2e-3, 1e-3, 5e-4), *, end_time=None,
                      signal: str = "force_LF", formulation: str = "fast", progress=None) -> dict:
    """Simulate with each step (s) and compare `signal` with the finest step's run.

    Returns {"signal", "time", "runs": [{"step_s", "values", "max_abs_diff", "rms_diff",
    "rel_max_diff", "cpu_s"}], "converged_step_s"}: rel_max_diff is the largest difference
    over the range of the finest run; the converged step is the largest one within 1 %."""
    steps = sorted((float(s) for s in steps), reverse=True)
    runs = []
    for h in steps:
        rec, info = run(spec, scenario, SolverOptions(step=h, formulation=formulation),
                        end_time=end_time)
        runs.append({"step_s": h, "values": rec[signal].values, "cpu_s": info["stats"]["cpu_s"]})
        if progress is not None:
            progress(h)
    ref = runs[-1]["values"]
    span = float(np.ptp(ref)) or 1.0
    for r in runs:
        d = r["values"] - ref
        r["max_abs_diff"] = float(np.max(np.abs(d)))
        r["rms_diff"] = float(np.sqrt(np.mean(d * d)))
        r["rel_max_diff"] = r["max_abs_diff"] / span
    ok = [r["step_s"] for r in runs[:-1] if r["rel_max_diff"] <= 0.01]
    t = np.arange(ref.size) / scenario.rate
    return {"signal": signal, "scenario": scenario.name, "machine": spec.name, "time": t,
            "runs": runs, "converged_step_s": max(ok) if ok else None}
