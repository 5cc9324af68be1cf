"""Benchmark: the Section 5.2 C_B sweep (data/studies/balancer_cb.toml, 300 points, Fig. 32d)
through Dask on this machine. Target: the full sweep in under 30 minutes.

Measures, in one run:
1. the speed-up from 1 to 2 Dask workers on `--subset` points of the sweep (each timing in
   a fresh folder, so nothing is resumed);
2. the full study on `--workers` workers in `--out`/full (resumable: points stored there by
   an earlier, interrupted run are reused, and the figures say how many were computed now);
   with `--every K` only every K-th C_B value of the 300 (an estimate, marked as such);
   with `--budget-s T` in chunks of `--chunk` points, stopping after the chunk that ends
   past T seconds (a shared machine may not give the whole sweep its 30 minutes): the
   figures then say how many points were done and extrapolate from their measured rate.
Records `uptime` at start and end: the machine is shared, so every time is under the load
printed beside it. Prints the figures as ONE JSON object on its last line.

    python benchmarks/balancer_sweep.py [--out DIR] [--subset 4] [--workers 2] [--every 1]
                                        [--spec STUDY.toml] [--compare]

--spec times another balancer study (e.g. one on another carrier) the same way. --compare
times only the three carriers over the same 7 C_B values + the run without balancers
(data/studies/balancer_compare_{machine,condensed,hand}.toml, docs/balancer/README.md):
wall time, CPU per point (mean, max) per carrier, and the comparison table and figure
(washlab.pipeline.study.balancer.compare_studies) in --out/compare.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import numpy as np

from washlab.pipeline.study.balancer import compare_studies, describe_carrier, parse_spec, run_balancer_study

STUDIES = Path(__file__).resolve().parents[1] / "data" / "studies"
SPEC = STUDIES / "balancer_cb.toml"
COMPARE = {"full machine": "balancer_compare_machine.toml", "condensed carrier": "balancer_compare_condensed.toml",
           "hand-placed carrier": "balancer_compare_hand.toml"}


def uptime() -> str:
    return subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()


def subset_spec(spec: dict, values, *, figure: bool) -> dict:
    out = {k: dict(v) for k, v in spec.items()}
    out["sweep"] = {k: v for k, v in out["sweep"].items() if k not in ("c_b_first", "c_b_last", "points")}
    out["sweep"]["c_b"] = [float(v) for v in values]
    if not figure:
        out["figure"] = {"c_b": []}
    return out


def timed(spec: dict, out: Path, workers: int, *, fresh: bool, spec_path: Path = SPEC) -> tuple[float, dict]:
    if fresh:
        shutil.rmtree(out, ignore_errors=True)
    start = time.perf_counter()
    summary = run_balancer_study(spec, spec_path, out, workers=workers, progress=True)
    return time.perf_counter() - start, summary


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default="benchmarks/out/balancer_sweep")
    ap.add_argument("--subset", type=int, default=4, help="points for the 1- vs 2-worker timing")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--every", type=int, default=1, help="full sweep: every K-th point only")
    ap.add_argument("--skip-full", action="store_true", help="only the 1- vs 2-worker timing")
    ap.add_argument("--budget-s", type=float, default=None, help="stop the full sweep after this")
    ap.add_argument("--chunk", type=int, default=20, help="points per chunk with --budget-s")
    ap.add_argument("--spec", type=Path, default=SPEC, help="the balancer study to time")
    ap.add_argument("--compare", action="store_true", help="only the three-carrier comparison")
    args = ap.parse_args()
    out = Path(args.out)
    if args.compare:
        print(json.dumps(compare(out / "compare", args.workers), sort_keys=True))
        return
    spec_path = args.spec.resolve()  # the study's paths are relative to its file
    spec = tomllib.loads(spec_path.read_text())
    parsed = parse_spec(spec, spec_path)
    values = parsed["values"]
    figures = {"benchmark": "balancer_sweep", "spec": str(spec_path), "cpus": os.cpu_count(),
               "carrier": describe_carrier(parsed["carrier"]), "uptime_start": uptime()}

    subset = values[np.linspace(0, len(values) - 1, args.subset).round().astype(int)]
    one = subset_spec(spec, subset, figure=False)
    t1, s1 = timed(one, out / "subset_1_worker", 1, fresh=True, spec_path=spec_path)
    t2, s2 = timed(one, out / "subset_2_workers", 2, fresh=True, spec_path=spec_path)
    figures.update({"subset_c_b": [float(v) for v in subset], "subset_wall_1_worker_s": round(t1, 1),
                    "subset_wall_2_workers_s": round(t2, 1), "speedup_1_to_2_workers": round(t1 / t2, 2),
                    "subset_cpu_s_per_point_mean": round(s1["cpu_s_per_point_mean"], 2),
                    "uptime_after_subset": uptime()})

    print(json.dumps(figures, sort_keys=True), file=sys.stderr, flush=True)  # kept if stopped later

    if not args.skip_full:
        chosen = values[::args.every]
        folder = out / "full"
        before = len(list((folder / "work" / "points").glob("*.json")))
        start = time.perf_counter()
        if args.budget_s is None:
            chunks = [chosen]
        else:
            chunks = [chosen[:k + args.chunk] for k in range(0, len(chosen), args.chunk)]
        for part in chunks:
            full = spec if len(part) == 300 else subset_spec(spec, part, figure=True)
            _, summary = timed(full, folder, args.workers, fresh=False, spec_path=spec_path)
            if args.budget_s is not None and time.perf_counter() - start > args.budget_s:
                break
        t_full = time.perf_counter() - start
        now = len(list((folder / "work" / "points").glob("*.json"))) - before
        done = summary["points"]
        figures.update({
            "full_sweep_points": len(chosen), "full_sweep_every": args.every,
            "full_sweep_points_done": done, "full_sweep_complete": done == len(chosen),
            "full_sweep_workers": args.workers, "full_sweep_wall_s": round(t_full, 1),
            "full_sweep_points_computed_now": now,
            "wall_s_per_point_now": round(t_full / now, 1) if now else None,
            "estimate_300_points_at_this_rate_s": round(300 * t_full / now, 0) if now else None,
            "full_sweep_cpu_s_per_point_mean": round(summary["cpu_s_per_point_mean"], 2),
            "full_sweep_cpu_s_per_point_max": round(summary["cpu_s_per_point_max"], 2),
            # what 300 points would take on `workers` otherwise idle cores, from the CPU time
            "estimate_300_points_idle_cores_s": round(300 * summary["cpu_s_per_point_mean"] / args.workers, 0),
            "full_sweep_target_s": 1800,
            "findings": summary})
    figures["uptime_end"] = uptime()
    print(json.dumps(figures, sort_keys=True))


def compare(out: Path, workers: int) -> dict:
    """The three carriers over the same C_B values: wall and CPU per point, and the table."""
    figures = {"benchmark": "balancer_sweep", "mode": "compare", "cpus": os.cpu_count(), "workers": workers,
               "uptime_start": uptime(), "carriers": {}}
    folders = {}
    for label, name in COMPARE.items():
        path = STUDIES / name
        folder = out / path.stem
        shutil.rmtree(folder, ignore_errors=True)  # timed from scratch
        cpu0, start = time.process_time(), time.perf_counter()
        summary = run_balancer_study(tomllib.loads(path.read_text()), path, folder, workers=workers, progress=True)
        folders[label] = folder
        figures["carriers"][label] = {
            "spec": str(path), "points": summary["points"] + 1, "wall_s": round(time.perf_counter() - start, 1),
            "cpu_s_per_point_mean": round(summary["cpu_s_per_point_mean"], 2),
            "cpu_s_per_point_max": round(summary["cpu_s_per_point_max"], 2),
            "no_balancer_cpu_s": round(summary["no_balancer_cpu_s"], 2),
            "main_process_cpu_s": round(time.process_time() - cpu0, 1),
            # 300 points at this CPU per point on `workers` otherwise idle cores
            "estimate_300_points_idle_cores_s": round(300 * summary["cpu_s_per_point_mean"] / max(workers, 1), 0),
            "uptime_end": uptime()}
    table = compare_studies(folders, out)
    figures["table"] = str(out / "carrier_comparison.csv")
    figures["figure"] = str(out / "carrier_comparison.png")
    figures["rows"] = table.round(4).to_dict(orient="records")
    figures["uptime_end"] = uptime()
    return figures


if __name__ == "__main__":
    main()
