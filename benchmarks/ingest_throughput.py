"""Ingest throughput against a copy of the same file, on a machine-rig TDMS file of >= 100 MB.

Writes the file in a temporary folder (the 15 channels of data/maps/machine.toml, 10 kHz,
written in one-second segments as LabVIEW does), then times, alternating, in the same
run (wall clock, median of the repeats):

- plain copy: `shutil.copyfile` (on Linux a kernel `sendfile`, page cache to page cache;
  the copy is not on disk when it returns);
- durable copy: the same, then `os.fsync` of the copy (the copy is on disk);
- floor: the bulk work of an ingest alone (benchmarks/ingest_floor.py: read, sha256,
  previews, CRCs, zstd, durable write, nothing else), a lower bound on any ingest's time;
- ingest: `run_ingest` of the file, as shipped (default zstd level, the archive fsync'ed
  before its rename, so it is on disk when ingest returns).

Target (issue 2): "ingest takes at most 3 times as long as the copy", the copy being "a
plain copy of the same file in the same run": the target is judged against the plain
copy (`target_met`). The durable copy, which like the ingest puts its output on disk
before it returns, is reported beside it (`target_met_vs_durable_copy`).

The data are meant to compress as a real rig's do: the analogue channels (load cells,
accelerometers, Hall displacement sensor, tachometer) carry a noise floor (0.2 N, 2 mg,
5 um, 10 mV) in float64, which zstd can hardly shrink; the motor controller's speed
(1 rpm steps, updated at 100 Hz) and unbalance estimate (10 g steps, once a second) are
held between updates, as a DAQ samples a slow digital value.

Also printed: the CPU time of each (this process, all threads, user + system), the load
average before and after (the machine is shared: the wall clock of a multi-threaded
ingest suffers far more from other jobs than that of a copy), the per-phase wall and CPU
time of one extra ingest (washlab.rigs.timing; phases in different threads overlap in
wall time), and for each zstd level in --levels one ingest's archive size, compression
ratio and time. The last line is one JSON object.

    python benchmarks/ingest_throughput.py [--mb 100] [--repeats 5]
        [--compression-level N] [--levels=-5,-1,1,3]
    python benchmarks/ingest_throughput.py --kind-survey    # zstd per level and kind of signal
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

from washlab.rigs.archive.write import ZSTD_LEVEL
from washlab.rigs.ingest.stage import run_ingest
from washlab.rigs.timing import recording_phases

ROOT = Path(__file__).resolve().parents[1]
MAP = ROOT / "data" / "maps" / "machine.toml"
RATE = 10_000.0
TARGET_RATIO = 3.0


def _held(values: np.ndarray, every: int) -> np.ndarray:
    """A slow digital value as a DAQ samples it: updated every `every` samples, held between."""
    return np.repeat(values[::every], every)[:values.size]


def write_machine_tdms(path: Path, megabytes: float) -> int:
    """A machine-rig recording of about `megabytes` MB: a spin-up to 1000 rpm in 20 s."""
    spec = tomllib.loads(MAP.read_text())
    signals = spec["signals"]
    n = int(np.ceil(megabytes * 1e6 / (8 * len(signals))))
    rng = np.random.default_rng(0)
    t = np.arange(n) / RATE
    rev_per_s = np.minimum(t / 20.0, 1.0) * 1000.0 / 60.0           # ramp to 1000 rpm
    revs = np.cumsum(rev_per_s) / RATE
    drum = 2 * np.pi * revs
    data = {}
    for name, entry in signals.items():
        phase = rng.uniform(0, 2 * np.pi)
        if name == "tacho":                                          # 24 pulses per revolution
            x = np.where((revs * 24.0) % 1.0 < 0.3, 10.0, 0.3) + 0.01 * rng.normal(size=n)
        elif name == "motor_speed":                                  # rpm, 1 rpm steps, 100 Hz
            x = _held(np.round(rev_per_s * 60.0 * 9.6), 100)         # motor/drum pulley ratio
        elif name == "unbalance_estimate":                           # kg, 10 g steps, 1 Hz
            x = _held(np.round((0.5 + 0.02 * np.sin(t / 7.0)) * 100.0) / 100.0, int(RATE))
        elif name.startswith("force"):                               # N: preload + dynamic
            x = 180.0 + 25.0 * (rev_per_s / 16.7) ** 2 * np.sin(drum + phase) + 0.2 * rng.normal(size=n)
        elif name.startswith("acc"):                                 # g
            x = 0.3 * (rev_per_s / 16.7) ** 2 * np.sin(drum + phase) + 2e-3 * rng.normal(size=n)
        else:                                                        # disp_*: mm
            x = 4.0 * np.sin(drum + phase) + 5e-3 * rng.normal(size=n)
        data[entry["channel"]] = x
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


def kind_survey(levels: list[int]) -> list[dict]:
    """zstd ratio and speed per level on 8 MiB of each kind of signal a rig records, in
    1 MiB chunks as the archive compresses them (the figures behind archive.write.ZSTD_LEVEL)."""
    import zstandard

    rng = np.random.default_rng(1)
    n = 1 << 20
    t = np.arange(n) / RATE
    kinds = {
        "noise floor (load cell, N)": 180 + 25 * np.sin(2 * np.pi * 10 * t) + 0.2 * rng.normal(size=n),
        "held controller value (rpm)": _held(np.round(900 + 50 * np.sin(t)), 100),
        "1 um steps (laser, mm)": np.round((0.3 * np.sin(2 * np.pi * 20 * t)
                                            + 1e-3 * rng.normal(size=n)) * 1000) / 1000,
        "pulse train + noise (V)": np.where((t * 240) % 1 < 0.3, 10.0, 0.3) + 0.01 * rng.normal(size=n),
    }
    rows = []
    for level in levels:
        compressor = zstandard.ZstdCompressor(level=level)
        for kind, x in kinds.items():
            data = x.view(np.uint8)
            chunks = [data[i:i + (1 << 20)] for i in range(0, data.size, 1 << 20)]
            best, stored = float("inf"), 0
            for _ in range(3):
                c0 = time.thread_time()
                stored = sum(len(compressor.compress(c)) for c in chunks)
                best = min(best, time.thread_time() - c0)
            rows.append({"level": level, "kind": kind, "ratio": round(data.size / stored, 2),
                         "cpu_mb_s": round(data.size / best / 1e6)})
    return rows


def durable_copy(src: Path, dst: Path) -> None:
    shutil.copyfile(src, dst)
    fd = os.open(dst, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _timed(func) -> tuple[float, float]:
    t0, c0 = time.perf_counter(), time.process_time()
    func()
    return time.perf_counter() - t0, time.process_time() - c0


def main() -> None:
    args = _arguments()
    if args.kind_survey:
        rows = kind_survey([-1000, -50, -10, -5, -3, -1, 1, 3])
        for row in rows:
            print(f"level {row['level']:>5}  {row['kind']:30s} {row['ratio']:8.2f}x "
                  f"{row['cpu_mb_s']:6d} MB/s", file=sys.stderr)
        print(json.dumps({"kind_survey": rows, "load_average_1min": round(os.getloadavg()[0], 2)}))
        return
    level = args.compression_level
    levels = [int(v) for v in args.levels.split(",") if v.strip()]

    load_before = os.getloadavg()[0]
    run = _measure(args.mb, args.repeats, level, levels)
    _report(run, args.repeats, level, load_before)


def _arguments() -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--mb", type=float, default=100.0)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--compression-level", type=int, default=ZSTD_LEVEL,
                        help=f"zstd level of the timed ingests (default: the archive's, {ZSTD_LEVEL})")
    parser.add_argument("--levels", default="-5,-1,1,3",
                        help="zstd levels to survey (size and time), comma-separated; '' for none")
    parser.add_argument("--kind-survey", action="store_true",
                        help="only print zstd ratio and speed per level and kind of signal")
    return parser.parse_args()


def _measure(megabytes: float, repeats: int, level: int, levels: list[int]) -> dict:
    """The timings on a benchmark file of `megabytes` MB: the copies, the floor and the
    ingest at `level`, alternating, `repeats` times; one more ingest with its phases
    recorded; one ingest at each of `levels`."""
    # the floor of its sibling script, which imports this one (not a washlab module)
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from ingest_floor import floor_pipeline

    with tempfile.TemporaryDirectory(dir=ROOT / "benchmarks") as tmp:
        tmp = Path(tmp)
        src = tmp / "machine_bench.tdms"
        samples = write_machine_tdms(src, megabytes)
        size_mb = src.stat().st_size / 1e6
        copy = tmp / "copy.tdms"
        out = tmp / "out"
        archive = out / "machine_bench.mcap"

        def ingest(at_level: int) -> None:
            summary = run_ingest([src], "machine", MAP, out, compression_level=at_level)
            if summary["failed"]:
                sys.exit(f"ingest failed: {summary['failed']}")

        times: dict[str, list[float]] = {"plain": [], "durable": [], "floor": [], "ingest": []}
        cpu: dict[str, list[float]] = {"plain": [], "durable": [], "floor": [], "ingest": []}
        ingest(level)                                    # warm-up: imports, first-use costs
        archive.unlink()
        for _ in range(repeats):
            for key, func in (("plain", lambda: shutil.copyfile(src, copy)),
                              ("durable", lambda: durable_copy(src, copy)),
                              ("floor", lambda: floor_pipeline(src, copy, level)),
                              ("ingest", lambda: ingest(level))):
                wall, used = _timed(func)
                times[key].append(wall)
                cpu[key].append(used)
                if key == "ingest":
                    out_mb = archive.stat().st_size / 1e6
                    archive.unlink()
                else:
                    copy.unlink()
        with recording_phases() as table:                # one more ingest, phases recorded
            ingest_wall, ingest_cpu = _timed(lambda: ingest(level))
        archive.unlink()
        survey = []
        for at in levels:
            wall, used = _timed(lambda: ingest(at))
            mb = archive.stat().st_size / 1e6
            archive.unlink()
            survey.append({"level": at, "archive_mb": round(mb, 2), "ratio": round(size_mb / mb, 3),
                           "saved_percent": round(100 * (1 - mb / size_mb), 1),
                           "ingest_s": round(wall, 4), "ingest_cpu_s": round(used, 4)})
    return {"samples": samples, "size_mb": size_mb, "out_mb": out_mb, "times": times, "cpu": cpu,
            "table": table, "ingest_wall": ingest_wall, "ingest_cpu": ingest_cpu, "survey": survey}


def _report(run: dict, repeats: int, level: int, load_before: float) -> None:
    """The figures of `_measure` on stderr, then one JSON object on stdout."""
    times, cpu, table, survey = run["times"], run["cpu"], run["table"], run["survey"]
    size_mb, out_mb, samples = run["size_mb"], run["out_mb"], run["samples"]
    ingest_wall, ingest_cpu = run["ingest_wall"], run["ingest_cpu"]
    plain, durable, floor, ing = (statistics.median(times[k])
                                  for k in ("plain", "durable", "floor", "ingest"))
    phases = {name: {"wall_s": round(v["wall_s"], 4), "cpu_s": round(v["cpu_s"], 4),
                     "calls": v["calls"]}
              for name, v in sorted(table.items(), key=lambda kv: -kv[1]["cpu_s"])}
    print(f"file {size_mb:.1f} MB ({samples} samples x 15 channels, archive {out_mb:.1f} MB at "
          f"zstd level {level}): plain copy {plain:.3f} s, durable copy {durable:.3f} s, "
          f"ingest {ing:.3f} s (CPU {statistics.median(cpu['ingest']):.3f} s); ingest / plain "
          f"copy {ing / plain:.2f} (target {TARGET_RATIO:g}), ingest / durable copy "
          f"{ing / durable:.2f}; load {load_before:.2f} -> {os.getloadavg()[0]:.2f}", file=sys.stderr)
    print(f"the bulk work alone (benchmarks/ingest_floor.py) {floor:.3f} s (CPU "
          f"{statistics.median(cpu['floor']):.3f} s): {floor / plain:.2f} plain copies; the "
          f"ingest takes {ing / floor:.2f} times the bulk work", file=sys.stderr)
    print(f"{'phase':20s} {'wall s':>8s} {'CPU s':>8s} {'calls':>6s}  (one ingest: "
          f"{ingest_wall:.3f} s wall, {ingest_cpu:.3f} s CPU)", file=sys.stderr)
    for name, v in phases.items():
        print(f"{name:20s} {v['wall_s']:8.4f} {v['cpu_s']:8.4f} {v['calls']:6d}", file=sys.stderr)
    for row in survey:
        print(f"zstd level {row['level']:>3}: archive {row['archive_mb']:.2f} MB "
              f"(ratio {row['ratio']:.3f}, {row['saved_percent']:.1f} % saved), ingest "
              f"{row['ingest_s']:.3f} s, CPU {row['ingest_cpu_s']:.3f} s", file=sys.stderr)
    print(json.dumps({
        "file_mb": round(size_mb, 2), "archive_mb": round(out_mb, 2), "repeats": repeats,
        "compression_level": level, "compression_ratio": round(size_mb / out_mb, 3),
        "plain_copy_s": round(plain, 4), "plain_copy_mb_s": round(size_mb / plain, 1),
        "durable_copy_s": round(durable, 4), "durable_copy_mb_s": round(size_mb / durable, 1),
        "ingest_s": round(ing, 4), "ingest_mb_s": round(size_mb / ing, 1),
        "ingest_s_all": [round(v, 4) for v in times["ingest"]],
        # CPU time of this process (all threads, user + system; the copies' kernel work
        # counts): less disturbed by other jobs on a shared machine than the wall clock
        "plain_copy_cpu_s": round(statistics.median(cpu["plain"]), 4),
        "durable_copy_cpu_s": round(statistics.median(cpu["durable"]), 4),
        "ingest_cpu_s": round(statistics.median(cpu["ingest"]), 4),
        "ingest_durable": True,
        # the work no ingest can leave out, alone (benchmarks/ingest_floor.py)
        "floor_s": round(floor, 4), "floor_cpu_s": round(statistics.median(cpu["floor"]), 4),
        "floor_ratio_vs_plain_copy": round(floor / plain, 2),
        "ratio_vs_floor": round(ing / floor, 2),
        "ratio_vs_plain_copy": round(ing / plain, 2),
        "ratio_vs_durable_copy": round(ing / durable, 2),
        "target_ratio": TARGET_RATIO,
        "target_judged_against": "plain_copy",
        "target_met": ing <= TARGET_RATIO * plain,
        "target_met_vs_durable_copy": ing <= TARGET_RATIO * durable,
        "phases": {"ingest_s": round(ingest_wall, 4), "ingest_cpu_s": round(ingest_cpu, 4),
                   "by_phase": phases},
        "level_survey": survey,
        "load_average_1min_before": round(load_before, 2),
        "load_average_1min_after": round(os.getloadavg()[0], 2)}))


if __name__ == "__main__":
    main()
