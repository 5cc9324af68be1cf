"""Benchmark of the validation identification (washlab validate --identify): wall time,
CPU time per simulation, and the speed-up from 1 to 2 Dask workers.

    python benchmarks/validation_identify.py [--end 3.0] [--max-sims 17]

Runs the same small identification (paper variant against the shipped machine-rig run,
the first END seconds, MAX_SIMS simulations) twice: on a LocalCluster of 1 worker (the
baseline) and of 2 workers, each from an empty result folder. The default budget is one
iteration of the optimiser (the start, the 12 poll points, the 4 model points), whose
schedule allows at most 17 / 9 = 1.9x on 2 workers (the start and the model points wait
for the poll).

The machine is shared, so wall time alone says little: for each run it also prints the
CPU time each simulation took in its worker (process time; what the simulation costs
whatever the load), the CPU seconds obtained per wall second (at most 1 with one worker,
2 with two on 2 free cores) and the load average before and after. Prints the figures as
one JSON object on its last line.
"""
from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

from washlab.machine.database.connection import init_db
from washlab.machine.database.variants import import_machine
from washlab.pipeline.machines import load_machine
from washlab.pipeline.stages.identify_xi import run_identify_xi
from washlab.pipeline.stages.validate import validation_archive

ROOT = Path(__file__).resolve().parents[1]
RAW = ROOT / "data" / "raw" / "machine" / "machine_01_validation_short.tdms"


def one(workers: int, end: float, max_sims: int, folder: Path) -> dict:
    db = folder / "params.db"
    init_db(db)
    import_machine(db, ROOT / "data" / "machines" / "paper.toml")
    archive = validation_archive(RAW, folder)
    spec = load_machine(db=str(db), variant="paper")
    load0 = os.getloadavg()
    t0 = time.perf_counter()
    r = run_identify_xi(spec, archive, db_path=db, variant="paper", machine_file=None,
                        scenario_file=None, step=1e-3, end=end, max_sims=max_sims, workers=workers,
                        scheduler=None, out_dir=folder / "identify", progress=False)
    wall = time.perf_counter() - t0
    cpu = [h["cpu_s"] for h in r["history"]]
    return {"workers": workers, "wall_s": wall, "simulations": r["simulations"],
            "sim_wall_s_mean": r["sim_wall_s_mean"], "sim_cpu_s_mean": sum(cpu) / len(cpu),
            "cpu_s_per_wall_s": sum(cpu) / wall, "E_M_mm": r["E_M"] * 1e3,
            "loadavg_before": list(load0), "loadavg_after": list(os.getloadavg())}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--end", type=float, default=3.0)
    ap.add_argument("--max-sims", type=int, default=17)
    a = ap.parse_args()
    runs = []
    for workers in (1, 2):
        with tempfile.TemporaryDirectory() as tmp:
            runs.append(one(workers, a.end, a.max_sims, Path(tmp)))
        r = runs[-1]
        print(f"{workers} worker(s): {r['wall_s']:.1f} s wall for {r['simulations']} simulations of {a.end:g} s "
              f"({r['sim_wall_s_mean']:.1f} s wall, {r['sim_cpu_s_mean']:.1f} s CPU each; "
              f"{r['cpu_s_per_wall_s']:.2f} CPU s per wall s; load {r['loadavg_before'][0]:.1f} -> "
              f"{r['loadavg_after'][0]:.1f})", flush=True)
    print(json.dumps({"benchmark": "validation_identify", "end_s": a.end, "max_sims": a.max_sims,
                      "wall_1_worker_s": runs[0]["wall_s"], "wall_2_workers_s": runs[1]["wall_s"],
                      "speedup_1_to_2": runs[0]["wall_s"] / runs[1]["wall_s"],
                      "sim_cpu_s_mean": [r["sim_cpu_s_mean"] for r in runs],
                      "sim_wall_s_mean": [r["sim_wall_s_mean"] for r in runs],
                      "cpu_s_per_wall_s": [r["cpu_s_per_wall_s"] for r in runs],
                      "same_result": abs(runs[0]["E_M_mm"] - runs[1]["E_M_mm"]) < 1e-9,
                      "loadavg": [[r["loadavg_before"], r["loadavg_after"]] for r in runs],
                      "cpu_count": os.cpu_count()}))


if __name__ == "__main__":
    main()
