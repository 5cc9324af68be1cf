"""Benchmark: the Section 5.2 C_B sweep (300 points, Fig. 32d) through Dask on this machine.

Measures, in one run: the speed-up from 1 to 2 Dask workers on a subset of the sweep's
points (each timing in a fresh result folder, so nothing is resumed), then the wall time of
the full sweep on 2 workers. Target: the full sweep in under 30 minutes here.
Prints the figures as ONE JSON object on its last line.

    python benchmarks/balancer_sweep.py [--out DIR] [--subset N] [--workers 2]
"""
from __future__ import annotations

import argparse
import json
import shutil
import time
from pathlib import Path

import numpy as np

from washlab.pipeline.balancer_sweep import _specs, run_balancer_sweep, sweep_values


def timed_sweep(out: Path, values, workers: int) -> tuple[float, dict]:
    shutil.rmtree(out, ignore_errors=True)
    start = time.perf_counter()
    summary = run_balancer_sweep(out, c_b_values=values, workers=workers)
    return time.perf_counter() - start, summary


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default="benchmarks/out/balancer_sweep")
    ap.add_argument("--subset", type=int, default=4, help="points for the 1- vs 2-worker timing")
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    out = Path(args.out)
    _, _, scenario = _specs()
    values = sweep_values(scenario)
    subset = values[np.linspace(0, len(values) - 1, args.subset).round().astype(int)]

    t1, _ = timed_sweep(out / "subset_1_worker", subset, 1)
    t2, _ = timed_sweep(out / "subset_2_workers", subset, 2)
    t_full, summary = timed_sweep(out / "full", values, args.workers)
    figures = {
        "benchmark": "balancer_sweep",
        "carrier": "suspended-tub test carrier (machine/balancer_rig.py)",
        "full_sweep_points": len(values),
        "full_sweep_workers": args.workers,
        "full_sweep_wall_s": round(t_full, 1),
        "full_sweep_target_s": 1800,
        "full_sweep_within_target": t_full < 1800,
        "subset_points": len(subset),
        "subset_wall_1_worker_s": round(t1, 1),
        "subset_wall_2_workers_s": round(t2, 1),
        "speedup_1_to_2_workers": round(t1 / t2, 2),
        "findings": summary,
    }
    print(json.dumps(figures, sort_keys=True))


if __name__ == "__main__":
    main()
