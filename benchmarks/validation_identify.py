"""Benchmark of the validation identification (washlab validate --identify): wall time
and the speed-up from 1 to 2 Dask workers.

    python benchmarks/validation_identify.py [--end 3.0] [--max-sims 8]

Runs the same small identification (paper variant against the shipped machine-rig run,
the first END seconds, MAX_SIMS simulations) twice: on a LocalCluster of 1 worker (the
baseline) and of 2 workers, each from an empty result folder. Prints the figures as one
JSON object on its last line. The machine is shared: the load average at the start and
end is printed alongside, as a loaded machine cannot show the speed-up of its cores.
"""
from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RAW = ROOT / "data" / "raw" / "machine" / "machine_01_validation_short.tdms"


def one(workers: int, end: float, max_sims: int, folder: Path) -> dict:
    from washlab.machine.db import init_db
    from washlab.machine.db_variants import import_machine
    from washlab.pipeline.stage_validate import identify_xi, _archive, _spec

    db = folder / "params.db"
    init_db(db)
    import_machine(db, ROOT / "data" / "machines" / "paper.toml")
    archive = _archive(RAW, folder)
    spec = _spec(db, "paper", None)
    t0 = time.perf_counter()
    r = identify_xi(spec, archive, db_path=db, variant="paper", machine_file=None, scenario_file=None,
                    step=1e-3, end=end, max_sims=max_sims, workers=workers, scheduler=None,
                    out_dir=folder / "identify", progress=False)
    return {"workers": workers, "wall_s": time.perf_counter() - t0, "simulations": r["simulations"],
            "sim_wall_s_mean": r["sim_wall_s_mean"], "E_M_mm": r["E_M"] * 1e3}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--end", type=float, default=3.0)
    ap.add_argument("--max-sims", type=int, default=8)
    a = ap.parse_args()
    load0 = os.getloadavg()[0]
    runs = []
    for workers in (1, 2):
        with tempfile.TemporaryDirectory() as tmp:
            runs.append(one(workers, a.end, a.max_sims, Path(tmp)))
        print(f"{workers} worker(s): {runs[-1]['wall_s']:.1f} s wall for {runs[-1]['simulations']} simulations "
              f"of {a.end:g} s ({runs[-1]['sim_wall_s_mean']:.1f} s each)", flush=True)
    print(json.dumps({"benchmark": "validation_identify", "end_s": a.end, "max_sims": a.max_sims,
                      "wall_1_worker_s": runs[0]["wall_s"], "wall_2_workers_s": runs[1]["wall_s"],
                      "speedup_1_to_2": runs[0]["wall_s"] / runs[1]["wall_s"],
                      "sim_wall_s_mean": [r["sim_wall_s_mean"] for r in runs],
                      "same_result": abs(runs[0]["E_M_mm"] - runs[1]["E_M_mm"]) < 1e-9,
                      "loadavg_start": load0, "loadavg_end": os.getloadavg()[0],
                      "cpu_count": os.cpu_count()}))


if __name__ == "__main__":
    main()
