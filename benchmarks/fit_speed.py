"""Fit time of every component model (issue 4): run as `python benchmarks/fit_speed.py`.

Target: all six damper models on a 10-experiment strut campaign and both foot models on a
12-experiment foot campaign in under 60 s in total, on one core.

Campaigns:
- synthetic (always): cycles generated from the paper's own parameters plus noise
  (`washlab.components.fitting.synthetic`): the strut from the Section 4.2 Iwan damper with the
  Table 5 spring (10 experiments), the foot from the Table 7 Maxwell foot (12);
- shipped (when data/raw/strut and data/raw/foot hold the virtual lab's default
  campaign): the raw files go through ingest and average (not timed), then every model is
  fitted to all of their cycles.

For each model: the fit alone (global start + polish + re-weighting, `loo=False`) and
the fit with the leave-one-experiment-out error, wall time on one pinned core with
single-threaded BLAS. Baseline, measured in the same run: one evaluation of the Iwan and
Bouc-Wen laws over the strut campaign through their per-sample step interfaces (what a
naive fitter would loop over), against the vectorised periodic evaluation the fitter uses.

The last line printed is one JSON object with all figures.
"""
from __future__ import annotations

import os

# one core: single-threaded BLAS before numpy loads, and the process pinned to one CPU
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"
if hasattr(os, "sched_setaffinity"):
    os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})

import json  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

from washlab.components.fitting.forward import CycleData, make_groups  # noqa: E402
from washlab.components.fitting.fit import FitOptions, fit_model  # noqa: E402
from washlab.components.published import published  # noqa: E402
from washlab.components.registry import DAMPERS, FEET, get_model  # noqa: E402
from washlab.components.fitting.synthetic import (FOOT_CAMPAIGN, STRUT_CAMPAIGN,  # noqa: E402
                                          synthetic_cycles)
from washlab.rigs.ingest.stage import run_ingest  # noqa: E402
from washlab.rigs.average import run_average  # noqa: E402
from washlab.rigs.signals.cycles import load_cycle  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
TARGET_S = 60.0


def synthetic_campaigns():
    strut_truth = dict(published("section_4_2", "iwan").params,
                       k_s=published("table_5", "strut_spring").params["k_s"], force_offset=1.0)
    strut = synthetic_cycles("strut", "iwan", strut_truth, STRUT_CAMPAIGN, seed=1)
    foot = synthetic_cycles("foot", "foot_maxwell", published("table_7", "foot").params,
                            FOOT_CAMPAIGN, seed=2)
    return strut, foot


def shipped_campaigns(work: Path):
    if not all((ROOT / "data" / "raw" / r).is_dir() for r in ("strut", "foot")):
        return None
    out = {}
    for rig in ("strut", "foot"):
        run_ingest([ROOT / "data" / "raw" / rig], rig, ROOT / "data" / "maps" / f"{rig}.toml",
                   work / rig / "rec")
        run_average([work / rig / "rec"], work / rig / "cyc")
        out[rig] = [CycleData.from_cycle(load_cycle(p))
                    for p in sorted((work / rig / "cyc").glob("*.cycle.json"))]
    return out["strut"], out["foot"]


def time_models(component, models, cycles):
    rows = {}
    for name in models:
        start = {"A": 10.6} if name == "bouc_wen" else None
        t0 = time.perf_counter()
        fit = fit_model(component, name, cycles, start=start, options=FitOptions(loo=False))
        t1 = time.perf_counter()
        loo = fit_model(component, name, cycles, start=start, options=FitOptions(loo=True))
        t2 = time.perf_counter()
        rows[name] = {"fit_s": round(t1 - t0, 3), "fit_with_loo_s": round(t2 - t1, 3),
                      "E_M": round(fit.E_M, 5), "E_E": round(fit.E_E, 5),
                      "loo_E_M": None if loo.loo_E_M is None else round(loo.loo_E_M, 5),
                      "nfev": fit.nfev, "success": fit.success}
        print(f"  {component:6s} {name:13s} fit {t1 - t0:6.2f} s   with LOO {t2 - t1:6.2f} s   "
              f"E_M {100 * fit.E_M:5.1f} %", file=sys.stderr)
    return rows


def baseline(cycles):
    """Per-sample step interface vs vectorised periodic evaluation, one campaign pass."""
    g = make_groups(cycles)[0]
    out = {}
    for name in ("iwan", "bouc_wen"):
        spec = get_model("strut_damper", name)
        p = published("section_4_2", name).params
        law = spec.law
        t0 = time.perf_counter()
        for z, v, dt in zip(g.z, g.v, g.dt):
            if name == "iwan":
                state = law.initial_state(p, z.mean())
                for _ in range(2):                       # exact after two periods
                    for zi, vi in zip(z, v):
                        state = law.update(state, zi, p)
                        law.force(state, zi, vi, p)
            else:                                        # explicit Euler in time, 20 substeps
                state = law.initial_state(p)
                for _ in range(3):
                    for i in range(z.size):
                        for _s in range(20):
                            state = state + dt / 20 * law.state_derivative(state, z[i], v[i], p)
                        law.force(state, z[i], v[i], p)
        t1 = time.perf_counter()
        law.periodic_force(g.z, g.v, g.dt, **p)
        t2 = time.perf_counter()
        out[name] = {"step_interface_s": round(t1 - t0, 4), "vectorised_s": round(t2 - t1, 4),
                     "speedup": round((t1 - t0) / max(t2 - t1, 1e-9), 1)}
    return out


def main():
    result = {"target_s": TARGET_S, "cpu": "1 core (pinned), single-threaded BLAS",
              "load_average_at_start": os.getloadavg()[0] if hasattr(os, "getloadavg") else None}
    strut, foot = synthetic_campaigns()
    result["baseline"] = baseline(strut)
    campaigns = {"synthetic": (strut, foot)}
    with tempfile.TemporaryDirectory() as tmp:
        shipped = shipped_campaigns(Path(tmp))
    if shipped is not None:
        campaigns["shipped"] = shipped
    for label, (s_cycles, f_cycles) in campaigns.items():
        print(f"{label}: {len(s_cycles)} strut cycles, {len(f_cycles)} foot cycles", file=sys.stderr)
        strut_rows = time_models("strut", list(DAMPERS), s_cycles)
        foot_rows = time_models("foot", list(FEET), f_cycles)
        total = sum(r["fit_s"] for r in {**strut_rows, **foot_rows}.values())
        total_loo = sum(r["fit_with_loo_s"] for r in {**strut_rows, **foot_rows}.values())
        result[label] = {"n_strut_cycles": len(s_cycles), "n_foot_cycles": len(f_cycles),
                         "n_phase": s_cycles[0].n, "strut": strut_rows, "foot": foot_rows,
                         "total_fit_s": round(total, 2), "total_fit_with_loo_s": round(total_loo, 2),
                         "target_met": total < TARGET_S}
    result["shipped_data"] = shipped is not None
    print(json.dumps(result))


if __name__ == "__main__":
    main()
