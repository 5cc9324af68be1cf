"""Time of a single-effect machine-level loop case (issue 18): `python benchmarks/loop_machine_speed.py`.

Target: the housing case (data/campaigns/machine_effect_housing.toml: the virtual machine
rig's flexible bottom plate, 4.7 s of effect_ramp) ends in at most 2 minutes on 2 cores
with the same answer as before.

The case is generated and ingested once (not timed). Then, in this one run:
- baseline: the loop as it was before issue 18 (`LoopMachineOptions(fast=False,
  calibrate=False)`: Levenberg-Marquardt from the surrogate's estimate, finite-difference
  columns one after the other, the plain Gauss-Newton standard errors);
- new: the defaults (a start read back through the surrogate, the finite-difference columns
  side by side in 2 worker processes, the accepted effect's calibrated standard errors,
  which cost 2 more whole runs and one over the training window at half the step).
Each starts with an empty simulation cache. For each: wall time, CPU time of this process
and its workers, simulations and where they went (`where`), status, the accepted effect
and its parameters. "Same
answer": the same effect accepted, and the parameters within the new standard errors of
each other.

The machine is shared: the load average before and after each run is printed with it.
The last line printed is one JSON object with all figures.
"""
from __future__ import annotations

import json
import os
import resource
import sys
import tempfile
import time
from pathlib import Path

from washlab.machine.loop.context import LoopMachineOptions
from washlab.machine.loop.search import run
from washlab.machine.model.machine_file import load_machine_toml
from washlab.machine.solve import cache
from washlab.machine.validation.compare import scenario_of
from washlab.rigs.archive.read import read_recording
from washlab.rigs.ingest.stage import run_ingest
from washlab.rigs.virtual.machine.rig import generate

ROOT = Path(__file__).resolve().parents[1]
TARGET_S = 120.0
CAMPAIGN = "machine_effect_housing"


def cpu() -> float:
    own = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def where(r: dict) -> dict:
    """Where the simulations went: per fitted candidate the fit's training-window and whole
    runs, and the accepted effect's calibration (whole runs, half-step runs)."""
    out = {"base_and_check_runs": None}
    counted = 0
    for c in r["candidates"]:
        hist = c.get("fit_history") or []
        if not hist:
            continue
        half = [h for h in hist if h.get("solver_step_s")]
        whole = [h for h in hist if h.get("whole_run") and not h.get("solver_step_s")]
        out[c["label"]] = {"simulations": len(hist), "training_window": len(hist) - len(whole) - len(half),
                           "whole_runs": len(whole), "half_step_runs": len(half),
                           "half_step_whole_run": any(h.get("whole_run") for h in half)}
        counted += len(hist)
    out["base_and_check_runs"] = r["simulations"]["count"] - counted
    return out


def one(arch, spec, scenario, options: LoopMachineOptions) -> dict:
    cache._CACHE.clear()                 # noqa: SLF001 (a benchmark starts each run cold)
    load0 = os.getloadavg()[0]
    t0, c0 = time.perf_counter(), cpu()
    r = run(arch, spec, scenario, options)
    wall, used = time.perf_counter() - t0, cpu() - c0
    acc = r["accepted"][0] if r["accepted"] else None
    return {"where": where(r),"wall_s": wall, "cpu_s": used, "load_before": load0, "load_after": os.getloadavg()[0],
            "simulations": r["simulations"]["count"], "status": r["status"],
            "accepted": acc["label"] if acc else None,
            "params": {k: v["value"] for k, v in acc["params"].items()} if acc else None,
            "stderr": {k: v["stderr"] for k, v in acc["params"].items()} if acc else None,
            "held_out_gain": acc["held_out_gain"] if acc else None}


def main():
    folder = Path(sys.argv[1]) if len(sys.argv) > 1 else Path(tempfile.mkdtemp(prefix="loop_speed_"))
    s = generate(CAMPAIGN, folder, truth_path=folder / "truth.json")
    ing = run_ingest([Path(s["file"])], "machine", ROOT / "data" / "maps" / "machine.toml", folder / "rec")
    arch = Path(ing["ingested"][0]["output"])
    spec = load_machine_toml(ROOT / "data" / "machines" / "paper.toml")
    scenario = scenario_of(read_recording(arch, signals=["force_LF"]), arch)
    base = one(arch, spec, scenario, LoopMachineOptions(fast=False, calibrate=False))
    print("baseline", json.dumps(base), flush=True)
    new = one(arch, spec, scenario, LoopMachineOptions())
    print("new", json.dumps(new), flush=True)
    same = base["accepted"] == new["accepted"] and base["params"] is not None and all(
        abs(base["params"][k] - new["params"][k]) <= new["stderr"][k] for k in new["params"])
    print(json.dumps({"benchmark": "loop_machine_speed", "case": CAMPAIGN, "target_s": TARGET_S,
                      "baseline": base, "new": new, "speedup_wall": base["wall_s"] / new["wall_s"],
                      "speedup_cpu": base["cpu_s"] / new["cpu_s"], "same_answer": same,
                      "within_target": new["wall_s"] <= TARGET_S, "cpus": os.cpu_count()}))


if __name__ == "__main__":
    main()
