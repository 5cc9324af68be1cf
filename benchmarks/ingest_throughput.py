"""Ingest throughput against a plain file copy, on a machine-rig TDMS file of >= 100 MB.

Writes the file in a temporary folder (channels per data/maps/machine.toml, 10 kHz,
written in one-second segments as LabVIEW does), then times `shutil.copyfile` of it and
`run_ingest` of it, alternating, and keeps the median of each (wall clock; the CPU time
of the ingest and the machine's load average are printed too, since the machine is
shared). Target (issue 2): ingest takes at most 3 times as long as the copy. The last
line is one JSON object.

    python benchmarks/ingest_throughput.py [--mb 100] [--repeats 3]
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import sys
import tempfile
import time
import tomllib
from pathlib import Path

import numpy as np
from nptdms import ChannelObject, GroupObject, RootObject, TdmsWriter

ROOT = Path(__file__).resolve().parents[1]
MAP = ROOT / "data" / "maps" / "machine.toml"
RATE = 10_000.0
TARGET_RATIO = 3.0


def write_machine_tdms(path: Path, megabytes: float) -> int:
    spec = tomllib.loads(MAP.read_text())
    signals = spec["signals"]
    n = int(np.ceil(megabytes * 1e6 / (8 * len(signals))))
    rng = np.random.default_rng(0)
    t = np.arange(n) / RATE
    rev_per_s = np.minimum(t / 20.0, 1.0) * 1000.0 / 60.0           # ramp to 1000 rpm
    pulses = np.cumsum(rev_per_s) / RATE * 24.0
    data = {}
    for name, entry in signals.items():
        if name == "tacho":
            x = np.where(pulses % 1.0 < 0.3, 10.0, 0.3)
        elif name == "motor_speed":
            x = rev_per_s * 60.0
        else:
            x = np.sin(2 * np.pi * rev_per_s * t + rng.uniform(0, 6)) * rng.uniform(0.1, 3)
        data[entry["channel"]] = x + 0.01 * rng.normal(size=n)
    props = {"Scenario": "benchmark ramp", "Tacho_Pulses_Per_Rev": 24, "Unbalance_Mass": 0.5}
    step = int(RATE)
    with TdmsWriter(path) as writer:
        for k, lo in enumerate(range(0, n, step)):
            objects = [RootObject(properties=props), GroupObject(spec["group"])] if k == 0 else []
            for name, entry in signals.items():
                chan_props = {"wf_increment": 1.0 / RATE, "unit_string": entry["unit"],
                              "wf_start_time": np.datetime64("2026-03-02T09:30:00")} if k == 0 else {}
                objects.append(ChannelObject(spec["group"], entry["channel"],
                                             data[entry["channel"]][lo:lo + step], properties=chan_props))
            writer.write_segment(objects)
    return n


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--mb", type=float, default=100.0)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    from washlab.rigs.ingest import run_ingest

    with tempfile.TemporaryDirectory(dir=ROOT / "benchmarks") as tmp:
        tmp = Path(tmp)
        src = tmp / "machine_bench.tdms"
        samples = write_machine_tdms(src, args.mb)
        size_mb = src.stat().st_size / 1e6
        copies, ingests, ingest_cpu, out_mb = [], [], [], 0.0
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            shutil.copyfile(src, tmp / "copy.tdms")
            copies.append(time.perf_counter() - t0)
            (tmp / "copy.tdms").unlink()
            t0, c0 = time.perf_counter(), time.process_time()
            summary = run_ingest([src], "machine", MAP, tmp / "out")
            ingests.append(time.perf_counter() - t0)
            ingest_cpu.append(time.process_time() - c0)
            if summary["failed"]:
                sys.exit(f"ingest failed: {summary['failed']}")
            out_mb = (tmp / "out" / "machine_bench.mcap").stat().st_size / 1e6
            (tmp / "out" / "machine_bench.mcap").unlink()
    copy_s, ingest_s = statistics.median(copies), statistics.median(ingests)
    print(f"file {size_mb:.1f} MB ({samples} samples x 15 channels); copy {copy_s:.3f} s, "
          f"ingest {ingest_s:.3f} s (archive {out_mb:.1f} MB)", file=sys.stderr)
    print(json.dumps({
        "file_mb": round(size_mb, 2), "archive_mb": round(out_mb, 2), "repeats": args.repeats,
        "copy_s": round(copy_s, 4), "copy_mb_s": round(size_mb / copy_s, 1),
        "ingest_s": round(ingest_s, 4), "ingest_mb_s": round(size_mb / ingest_s, 1),
        "ingest_cpu_s": round(statistics.median(ingest_cpu), 4),
        "load_average_1min": round(os.getloadavg()[0], 2),
        "ratio": round(ingest_s / copy_s, 2), "target_ratio": TARGET_RATIO,
        "target_met": ingest_s <= TARGET_RATIO * copy_s}))


if __name__ == "__main__":
    main()
