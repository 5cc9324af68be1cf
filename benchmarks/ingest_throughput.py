"""Ingest throughput against copies of the same file, on a machine-rig TDMS file of >= 100 MB.

Writes the file in a temporary folder (channels per data/maps/machine.toml, 10 kHz,
written in one-second segments as LabVIEW does), then times, alternating, in the same
run (wall clock, median of the repeats):

- plain copy: `shutil.copyfile` (on Linux a kernel `sendfile`, page cache to page cache;
  the copy is not on disk when it returns);
- durable copy: the same, then `os.fsync` of the copy (the copy is on disk);
- ingest: `run_ingest` of the file, as shipped: the archive is written to a temporary
  file, fsync'ed and renamed (rigs/archive.py), so it is on disk when ingest returns.

Target (issue 2): ingest takes at most 3 times as long as a copy. It is judged against
the durable copy, because that is the copy that does what the ingest does with its
output (puts it on disk before returning); against the plain copy the ingest would be
charged the disk flush that the copy skips. Both ratios are printed, and whether each
meets the target. The machine is shared, so the CPU time of each (all threads, user and
system) and the load average before and after are printed too: under load the wall clock
of the multi-threaded ingest suffers far more than that of a copy. The last line is one
JSON object.

    python benchmarks/ingest_throughput.py [--mb 100] [--repeats 5]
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


def durable_copy(src: Path, dst: Path) -> None:
    shutil.copyfile(src, dst)
    fd = os.open(dst, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--mb", type=float, default=100.0)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    from washlab.rigs.ingest import run_ingest

    load_before = os.getloadavg()[0]
    with tempfile.TemporaryDirectory(dir=ROOT / "benchmarks") as tmp:
        tmp = Path(tmp)
        src = tmp / "machine_bench.tdms"
        samples = write_machine_tdms(src, args.mb)
        size_mb = src.stat().st_size / 1e6
        copy = tmp / "copy.tdms"
        archive = tmp / "out" / "machine_bench.mcap"
        times: dict[str, list[float]] = {"plain": [], "durable": [], "ingest": []}
        cpu: dict[str, list[float]] = {"plain": [], "durable": [], "ingest": []}
        out_mb = 0.0
        for _ in range(args.repeats):
            t0, c0 = time.perf_counter(), time.process_time()
            shutil.copyfile(src, copy)
            times["plain"].append(time.perf_counter() - t0)
            cpu["plain"].append(time.process_time() - c0)
            copy.unlink()
            t0, c0 = time.perf_counter(), time.process_time()
            durable_copy(src, copy)
            times["durable"].append(time.perf_counter() - t0)
            cpu["durable"].append(time.process_time() - c0)
            copy.unlink()
            t0, c0 = time.perf_counter(), time.process_time()
            summary = run_ingest([src], "machine", MAP, tmp / "out")
            times["ingest"].append(time.perf_counter() - t0)
            cpu["ingest"].append(time.process_time() - c0)
            if summary["failed"]:
                sys.exit(f"ingest failed: {summary['failed']}")
            out_mb = archive.stat().st_size / 1e6
            archive.unlink()
    plain, durable, ingest = (statistics.median(times[k]) for k in ("plain", "durable", "ingest"))
    print(f"file {size_mb:.1f} MB ({samples} samples x 15 channels, archive {out_mb:.1f} MB): "
          f"plain copy {plain:.3f} s, durable copy {durable:.3f} s, ingest {ingest:.3f} s; "
          f"ingest / durable copy {ingest / durable:.2f}, ingest / plain copy {ingest / plain:.2f} "
          f"(target {TARGET_RATIO:g})", file=sys.stderr)
    print(json.dumps({
        "file_mb": round(size_mb, 2), "archive_mb": round(out_mb, 2), "repeats": args.repeats,
        "plain_copy_s": round(plain, 4), "plain_copy_mb_s": round(size_mb / plain, 1),
        "durable_copy_s": round(durable, 4), "durable_copy_mb_s": round(size_mb / durable, 1),
        "ingest_s": round(ingest, 4), "ingest_mb_s": round(size_mb / ingest, 1),
        # CPU time of this process (all threads, user + system; the copies' kernel work
        # counts): less disturbed by other jobs on a shared machine than the wall clock
        "plain_copy_cpu_s": round(statistics.median(cpu["plain"]), 4),
        "durable_copy_cpu_s": round(statistics.median(cpu["durable"]), 4),
        "ingest_cpu_s": round(statistics.median(cpu["ingest"]), 4),
        "ingest_durable": True,
        "ratio_vs_durable_copy": round(ingest / durable, 2),
        "ratio_vs_plain_copy": round(ingest / plain, 2),
        "target_ratio": TARGET_RATIO,
        "target_judged_against": "durable_copy",
        "target_met": ingest <= TARGET_RATIO * durable,
        "target_met_vs_plain_copy": ingest <= TARGET_RATIO * plain,
        "load_average_1min_before": round(load_before, 2),
        "load_average_1min_after": round(os.getloadavg()[0], 2)}))


if __name__ == "__main__":
    main()
