"""Coverage of the machine-level loop's standard errors (issue 18): `python benchmarks/loop_machine_coverage.py`.

Repeated synthetic machine-rig cases with different sensor-noise seeds and truths, each
run through the loop as a user would (generate with the virtual machine rig, ingest, run
`washlab.machine.loop.search.run` with its defaults), and for every parameter whose truth
is known the question: does the reported +-2 standard-error interval hold the truth?

Cases (`--groups`, each `--seeds` seeds per truth):
- housing: the virtual lab's flexible plate with massless corners, equal at the four feet
  (rigs/virtual/machine/housing.py): the candidate's physics written independently (its
  own corner integration), so k_c = k_plate and c_c = c_plate are the truth. Four truths
  (30-55 kN/m, 150-300 N s/m);
- delay: a delayed channel (1-6 ms, three channels), the candidate's own law;
- joint: the housing plate (38 kN/m, 220 N s/m) and a 3 ms delay on force_RF at once,
  `max_effects = 2`: the joint refit's values against both truths (issue 18's case).

A plate with corner masses, unequal front and back (the shipped housing campaign), has no
truth in the candidate's parameters; its recovery is tested on the housing's modes
(tests/machine/test_loop_machine_effects.py), not here.

Cases with the same truth and another seed differ only in the sensors' noise, and share
one truth simulation. The loop runs in this process with its default 2 workers.

Prints per case a line, and last one JSON object: the coverage per parameter and over
all, the cases, their z-scores (error over standard error), the wall and CPU time.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import tempfile
import time
from pathlib import Path

from washlab.machine.loop.context import LoopMachineOptions
from washlab.machine.loop.search import run
from washlab.machine.model.machine_file import load_machine_toml
from washlab.machine.validation.compare import scenario_of
from washlab.rigs.archive.read import read_recording
from washlab.rigs.ingest.stage import run_ingest
from washlab.rigs.virtual.machine.rig import generate

ROOT = Path(__file__).resolve().parents[1]
HOUSINGS = [(30000.0, 300.0), (38000.0, 220.0), (45000.0, 150.0), (55000.0, 250.0)]
DELAYS = [("force_RF", 0.003), ("disp_z", 0.001), ("force_LB", 0.006)]

HEADER = """name = "{name}"
seed = {seed}
start_time = "2024-05-06T09:30:00"
scenario = "effect_ramp"
specimen = "washing machine WM-03, tub assembly 2"
machine = "paper"
truth = "machine"
step = {step}
"""


def plate(k, c):
    return f"[effects.flexible_plate]\nm_plate = 0.0\nk_front = {k}\nk_back = {k}\nc_plate = {c}\n"


def delay(channel, d):
    return f"[effects.sensor_delay]\nchannel = \"{channel}\"\ndelay_s = {d}\n"


def cases(groups, seeds):
    out = []
    for g in groups:
        for j in range(seeds):
            if g == "housing":
                for i, (k, c) in enumerate(HOUSINGS):
                    out.append((f"housing_{i}_s{j}", 200 + j, plate(k, c), {},
                                {"housing_mode": {"k_c": k, "c_c": c}}))
            elif g == "delay":
                for i, (ch, d) in enumerate(DELAYS):
                    out.append((f"delay_{i}_s{j}", 300 + j, delay(ch, d), {},
                                {f"sensor_delay[{ch}]": {"delay": d}}))
            elif g == "joint":
                out.append((f"joint_s{j}", 400 + j, plate(38000.0, 220.0) + delay("force_RF", 0.003),
                            {"max_effects": 2},
                            {"housing_mode": {"k_c": 38000.0, "c_c": 220.0},
                             "sensor_delay[force_RF]": {"delay": 0.003}}))
            else:
                raise SystemExit(f"unknown group '{g}'; valid: housing, delay, joint")
    return out


def run_case(folder: Path, name, seed, effects, options, truth, spec, step=5e-4):
    folder.mkdir(parents=True, exist_ok=True)
    campaign = folder / f"{name}.toml"
    campaign.write_text(HEADER.format(name=name, seed=seed, step=step) + "\n" + effects)
    t0 = time.perf_counter()
    s = generate(campaign, folder, truth_path=folder / "truth.json")
    r = run_ingest([Path(s["file"])], "machine", ROOT / "data" / "maps" / "machine.toml", folder / "rec")
    arch = Path(r["ingested"][0]["output"])
    t1, c1 = time.perf_counter(), time.process_time()
    res = run(arch, spec, scenario_of(read_recording(arch, signals=["force_LF"]), arch),
              LoopMachineOptions(**options))
    got = {e["label"]: e["params"] for e in res["accepted"]}
    parts = {e["label"]: e.get("uncertainty", {}).get("parts_external", {}) for e in res["accepted"]}
    rows = []
    for label, params in truth.items():
        for p, value in params.items():
            est = got.get(label, {}).get(p)
            if est is None:
                rows.append({"case": name, "param": f"{label}:{p}", "truth": value, "named": False})
                continue
            z = (est["value"] - value) / est["stderr"] if est["stderr"] else math.inf
            rows.append({"case": name, "param": f"{label}:{p}", "truth": value, "named": True,
                         "value": est["value"], "stderr": est["stderr"], "z": z, "covered": abs(z) <= 2.0,
                         "stderr_parts": {t: v.get(p) for t, v in parts.get(label, {}).items()}})
    return rows, {"case": name, "status": res["status"], "accepted": list(got), "lab_s": t1 - t0,
                  "loop_s": time.perf_counter() - t1, "loop_cpu_s": time.process_time() - c1,
                  "simulations": res["simulations"]["count"]}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--groups", default="housing,delay,joint")
    ap.add_argument("--seeds", type=int, default=5, help="seeds per truth")
    ap.add_argument("--out", type=Path, default=None, help="folder for the cases (default: a temporary one)")
    ap.add_argument("--step", type=float, default=5e-4,
                    help="the truth's solver step [s] (default 0.5 ms, the half step of the loop's 1 ms model: its discretisation term is then the exact distance; 0.25 ms is nearer a continuous-time truth)")
    args = ap.parse_args()
    spec = load_machine_toml(ROOT / "data" / "machines" / "paper.toml")
    base = args.out or Path(tempfile.mkdtemp(prefix="loop_coverage_"))
    rows, runs = [], []
    t0, c0 = time.perf_counter(), time.process_time()
    for name, seed, effects, options, truth in cases(args.groups.split(","), args.seeds):
        r, info = run_case(base / name, name, seed, effects, options, truth, spec, args.step)
        rows += r
        runs.append(info)
        print(json.dumps({"case": info, "params": r}), flush=True)
    by = {}
    for row in rows:
        by.setdefault(row["param"].split("[")[0].split(":")[0] + ":" + row["param"].split(":")[-1], []).append(row)
    cover = {k: sum(1 for x in v if x.get("covered")) / len(v) for k, v in by.items()}
    named = [x for x in rows if x["named"]]
    print(json.dumps({"benchmark": "loop_machine_coverage", "cases": len(runs), "parameters": len(rows),
                      "named": len(named) / max(len(rows), 1),
                      "coverage_2sigma": sum(1 for x in rows if x.get("covered")) / max(len(rows), 1),
                      "coverage_by_parameter": cover, "n_by_parameter": {k: len(v) for k, v in by.items()},
                      "max_abs_z": max((abs(x["z"]) for x in named), default=None),
                      "wall_s": time.perf_counter() - t0, "cpu_s": time.process_time() - c0,
                      "cpus": os.cpu_count(), "truth_step_s": args.step, "folder": str(base)}))


if __name__ == "__main__":
    main()
