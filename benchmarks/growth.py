"""Growth curves (issue 23): how the cost of four stages grows with the size of their work.

    python benchmarks/growth.py [ingest|fit|simulate|study] [--x 10,100] [--figure PATH]

No curve named: all four, in this order. Each curve prints one JSON object on its last
line (with all four: one object holding the four); --figure draws the 2x2 figure of the
curves run (docs/figures/growth.png, docs/performance.md).

- ingest: a machine-rig TDMS recording (benchmarks/ingest_throughput.py's generator: the
  15 channels of data/maps/machine.toml at 10 kHz, LabVIEW's one-second segments) of 10,
  100 and 1000 MB, written in a temporary folder (not timed) and ingested by the stage
  function (`run_ingest`) in a fresh child process; deleted after each point.
- fit: the Iwan strut damper (Section 4.2, with the Table 5 spring, as
  benchmarks/fit_speed.py) fitted to 10, 40 and 160 synthetic experiments
  (washlab.components.fitting.synthetic; strokes 3-20 mm, 2-13 Hz, the strut campaign's
  ranges), without the leave-one-out error; up to --loo-max experiments (40) also with it,
  as `washlab fit` runs by default (one more polish per experiment: it grows faster).
- simulate: the first 2.5, 5, 10 and 20 s of the Section 5.1 ramp (data/scenarios/
  ramp_1000rpm.toml) on the paper's machine with the default SolverOptions
  (benchmarks/machine_speed.py's `simulate`).
- study: `run_study` of a one-at-a-time study of the strut damping (--study-points
  simulations of the first --study-end s of the ramp) on a Dask cluster of separate
  processes, `dask scheduler` and 1, 2, 4 `dask worker` processes (`--nworkers 1
  --nthreads 1` each, tests/pipeline/dask_processes.py), reached by its address as
  `washlab study --scheduler` does; a fresh cluster and work folder per worker count.

Every ingest, fit and simulation point runs in a child process of its own, so that its
peak resident memory is that of this point alone: the child's VmHWM at its end (Linux:
the high-water mark of its own address space, reset by exec; the ru_maxrss of
getrusage/os.wait4 is not, it starts from this process's resident size when the child
was forked, which after writing a 1000 MB file is that file's arrays). The child times
the work itself (wall, and CPU of all its threads by time.process_time) after its
imports; `process_cpu_s` is the whole child's (imports too), from os.wait4. A study point's CPU is that of the worker processes, the scheduler and
this process (psutil, before and after), its peak memory the largest worker's (VmHWM).

Per curve: the points {x, wall_s, cpu_s, peak_rss_mb, ...}, the growth exponents (the
least-squares slope of log time against log x, on wall and on CPU time: 1 is linear) and
`uptime` at start and end (the machine is shared: the wall clock suffers from the other
jobs far more than the CPU time). For ingest also the peak memory at each size and whether
it stays flat (the largest file's peak within FLAT_FACTOR of the smallest's); for the
study the throughput in simulations per minute and its exponent against the workers, the
cores the cluster got (its CPU time per wall second), the time its workers waited for a
CPU (schedstat: the other jobs' share of the machine) and, from its CPU time per
simulation, the throughput on min(workers, cores) otherwise idle cores.
"""
from __future__ import annotations

import argparse
import importlib
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

BENCH = Path(__file__).resolve().parent
ROOT = BENCH.parent
sys.path.insert(0, str(BENCH))                          # the sibling benchmarks' helpers
sys.path.insert(1, str(ROOT / "tests" / "pipeline"))    # the real Dask cluster of the tests

DEFAULT_X = {"ingest": (10.0, 100.0, 1000.0), "fit": (10, 40, 160),
             "simulate": (2.5, 5.0, 10.0, 20.0), "study": (1, 2, 4)}
CURVES = tuple(DEFAULT_X)
# "flat": the ingest's peak memory over the 100-fold size range within this factor (a
# whole-signal copy of the largest file alone would be 1000 MB, against the ~70 MB the
# 10 MB ingest needs in all: docs/notes/growth-curves.md)
FLAT_FACTOR = 2.0
SCENARIO = ROOT / "data" / "scenarios" / "ramp_1000rpm.toml"
MACHINE = ROOT / "data" / "machines" / "paper.toml"
# the strut campaign's ranges (synthetic.STRUT_CAMPAIGN): half strokes and frequencies
STROKE_M, FREQ_HZ = (3e-3, 20e-3), (2.0, 13.0)


def uptime() -> str:
    """`uptime`'s line (balancer_sweep's helper, imported here: its module loads the study
    code, which would swell a child's baseline memory)."""
    from balancer_sweep import uptime as line

    return line()


def vm_kb(pid: int | str, field: str) -> float | None:
    """A size field of /proc/PID/status (VmHWM: peak resident, VmRSS: resident) in kB;
    None where there is no /proc."""
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return None
    return next((float(line.split()[1]) for line in status.splitlines()
                 if line.startswith(field + ":")), None)


def own_peak_rss_mb() -> float:
    """This process's peak resident memory in MB: VmHWM, else ru_maxrss (see the docstring)."""
    kb = vm_kb("self", "VmHWM")
    return (kb if kb is not None else resource.getrusage(resource.RUSAGE_SELF).ru_maxrss) / 1024.0


# --- the work of one point, in a child process ----------------------------------------

def strut_campaign(n: int) -> list[tuple[float, float, float]]:
    """`n` experiments over the strut campaign's ranges: frequencies log-spaced, strokes
    spread over theirs by the golden ratio (no two experiments alike at any n)."""
    freqs = np.geomspace(*FREQ_HZ, n)
    frac = (np.arange(n) * 0.6180339887) % 1.0
    strokes = STROKE_M[0] * (STROKE_M[1] / STROKE_M[0]) ** frac
    return [(float(a), float(f), 0.0) for a, f in zip(strokes, freqs)]


def ingest_point(size_mb: float, work: Path, loo: bool) -> dict:
    """The ingest of work/growth.tdms (written by the parent, `size_mb` MB) into work/out."""
    from ingest_throughput import MAP
    from washlab.rigs.ingest.stage import run_ingest

    src = work / "growth.tdms"
    before = own_peak_rss_mb()
    t0, c0 = time.perf_counter(), time.process_time()
    summary = run_ingest([src], "machine", MAP, work / "out")
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    if summary["failed"]:
        raise SystemExit(f"ingest of {src} failed: {summary['failed']}")
    archive = Path(summary["ingested"][0]["output"])
    return {"wall_s": wall, "cpu_s": cpu, "peak_rss_before_mb": before,
            "peak_rss_mb": own_peak_rss_mb(),
            "file_mb": src.stat().st_size / 1e6, "archive_mb": archive.stat().st_size / 1e6,
            "samples": summary["ingested"][0]["samples"]}


def fit_point(n: float, work: Path, loo: bool) -> dict:
    """The fit alone; with `loo` also the fit with the leave-one-experiment-out error
    (`washlab fit`'s default: one more polish per experiment, each over the others)."""
    from washlab.components.fitting.fit import FitOptions, fit_model
    from washlab.components.fitting.synthetic import synthetic_cycles
    from washlab.components.published import published

    truth = dict(published("section_4_2", "iwan").params,
                 k_s=published("table_5", "strut_spring").params["k_s"], force_offset=1.0)
    cycles = synthetic_cycles("strut", "iwan", truth, strut_campaign(int(n)), seed=1)
    before = own_peak_rss_mb()
    t0, c0 = time.perf_counter(), time.process_time()
    fit = fit_model("strut", "iwan", cycles, options=FitOptions(loo=False))
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    out = {"wall_s": wall, "cpu_s": cpu, "peak_rss_before_mb": before,
           "nfev": fit.nfev, "cpu_ms_per_nfev": 1e3 * cpu / fit.nfev, "E_M": fit.E_M,
           "success": bool(fit.success)}
    if loo:
        t0, c0 = time.perf_counter(), time.process_time()
        fit = fit_model("strut", "iwan", cycles, options=FitOptions(loo=True))
        out.update(with_loo_wall_s=time.perf_counter() - t0, with_loo_cpu_s=time.process_time() - c0,
                   loo_E_M=fit.loo_E_M)
    return {**out, "peak_rss_mb": own_peak_rss_mb()}


def simulate_point(end: float, work: Path, loo: bool) -> dict:
    """The first `end` s of the ramp on the paper's machine, default SolverOptions."""
    from machine_speed import simulate
    from washlab.machine.model.machine_file import load_machine_toml
    from washlab.machine.solve.scenarios import load_scenario
    from washlab.machine.solve.simulate import SolverOptions

    spec, scenario = load_machine_toml(MACHINE), load_scenario(SCENARIO)
    before = own_peak_rss_mb()
    t0, c0 = time.perf_counter(), time.process_time()
    _, stats = simulate(spec, scenario, SolverOptions(), end)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    return {"wall_s": wall, "cpu_s": cpu, "peak_rss_before_mb": before,
            "peak_rss_mb": own_peak_rss_mb(),
            "solver_cpu_s": stats["cpu_s"], "steps": stats["steps"],
            "newton_iterations_per_step": stats["newton_iterations_per_step"],
            "real_time_factor_cpu": end / cpu}


POINTS = {"ingest": ingest_point, "fit": fit_point, "simulate": simulate_point}


def in_child(curve: str, x: float, work: Path, flags: tuple[str, ...] = ()) -> dict:
    """One point of `curve` in a fresh Python process: its figures, and the whole child's
    CPU time from os.wait4."""
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    proc = subprocess.Popen([sys.executable, __file__, "point", curve, repr(x), "--work", str(work), *flags],
                            stdout=subprocess.PIPE, text=True, env=env)
    out = proc.stdout.read()
    proc.stdout.close()
    _, status, usage = os.wait4(proc.pid, 0)
    proc.returncode = os.waitstatus_to_exitcode(status)
    if proc.returncode != 0:
        raise SystemExit(f"{curve} point x={x} failed (exit status {proc.returncode})")
    return {"x": x, **json.loads(out.strip().splitlines()[-1]),
            "process_cpu_s": usage.ru_utime + usage.ru_stime}


# --- the curves, in this process -------------------------------------------------------

def exponent(x, y) -> float | None:
    """Slope of log y against log x (least squares): 1 for linear growth; None for fewer
    than two sizes."""
    if len(set(x)) < 2:
        return None
    return round(float(np.polyfit(np.log(np.asarray(x, float)), np.log(np.asarray(y, float)), 1)[0]), 3)


def curve_result(curve: str, points: list[dict], start: str, **extra) -> dict:
    """The curve's JSON: its points, the exponents over the whole range and between
    neighbouring points (fixed costs flatten the first segments: the last one is the growth
    at large sizes), the load."""
    xs, cpu = [p["x"] for p in points], [p["cpu_s"] for p in points]
    return {"curve": curve, "points": points, "uptime_start": start, "uptime_end": uptime(),
            "exponent_wall": exponent(xs, [p["wall_s"] for p in points]),
            "exponent_cpu": exponent(xs, cpu),
            "exponent_cpu_by_segment": [exponent(xs[i:i + 2], cpu[i:i + 2]) for i in range(len(xs) - 1)],
            **extra}


def ingest_curve(sizes) -> dict:
    from ingest_throughput import write_machine_tdms

    start, points = uptime(), []
    with tempfile.TemporaryDirectory(dir=BENCH) as tmp:
        work = Path(tmp)
        for size in sizes:
            write_machine_tdms(work / "growth.tdms", size)
            points.append(in_child("ingest", size, work))
            (work / "growth.tdms").unlink()
            for archive in (work / "out").glob("*"):
                archive.unlink()
            print(f"ingest {size:g} MB: {points[-1]}", file=sys.stderr, flush=True)
    peaks = [p["peak_rss_mb"] for p in points]
    return curve_result("ingest", points, start, x_unit="MB (nominal file size)",
                        peak_rss_mb=peaks, memory_ratio_largest_to_smallest=round(peaks[-1] / peaks[0], 3),
                        flat_factor=FLAT_FACTOR, memory_flat=peaks[-1] <= FLAT_FACTOR * peaks[0],
                        mb_per_cpu_s=[round(p["file_mb"] / p["cpu_s"], 1) for p in points])


def child_curve(curve: str, xs, unit: str, loo_max: float = 0.0) -> dict:
    start, points = uptime(), []
    with tempfile.TemporaryDirectory() as tmp:
        for x in xs:
            points.append(in_child(curve, x, Path(tmp), ("--loo",) if x <= loo_max else ()))
            print(f"{curve} {x:g}: {points[-1]}", file=sys.stderr, flush=True)
    extra = {}
    loo = [p for p in points if "with_loo_cpu_s" in p]
    if len(loo) >= 2:
        extra["exponent_cpu_with_loo"] = exponent([p["x"] for p in loo], [p["with_loo_cpu_s"] for p in loo])
    return curve_result(curve, points, start, x_unit=unit, **extra)


def study_spec(path: Path, n_points: int, end: float) -> Path:
    """A one-at-a-time study of the strut damping C: the base and n_points - 1 factors."""
    factors = [float(f) for f in np.geomspace(0.5, 2.0, n_points) if not np.isclose(f, 1.0)]
    factors = factors[:n_points - 1]
    path.write_text(f"""[study]
name = "growth_study"
design = "one_at_a_time"
[base]
machine = "{MACHINE}"
[[parameters]]
target = "strut_*.damper.C"
factors = {factors}
[responses]
scenario = "{SCENARIO}"
objectives = ["F_D", "F_Kp"]
end = {end}
""")
    return path


def process_tree_cpu(pids) -> float:
    """User + system CPU of the processes `pids` and their live descendants."""
    import psutil

    total = 0.0
    for pid in pids:
        root = psutil.Process(pid)
        for p in (root, *root.children(recursive=True)):
            t = p.cpu_times()
            total += t.user + t.system
    return total


def thread_schedstat(pids) -> dict[tuple[int, str], tuple[int, int]] | None:
    """(CPU ns, ns runnable but waiting for a CPU) of every thread of the descendants of
    `pids` (/proc/PID/task/TID/schedstat); None without schedstat."""
    import psutil

    if not Path("/proc/self/schedstat").exists():
        return None
    out = {}
    for pid in pids:
        for p in psutil.Process(pid).children(recursive=True):
            for stat in Path(f"/proc/{p.pid}/task").glob("*/schedstat"):
                try:
                    cpu, wait = (int(v) for v in stat.read_text().split()[:2])
                except (OSError, ValueError):          # a thread that has just ended
                    continue
                out[(p.pid, stat.parent.name)] = (cpu, wait)
    return out


def computing_threads_wait_s(before, after) -> float | None:
    """Seconds the computing thread of each worker process (the one whose CPU time grew
    most between `before` and `after`) waited for a CPU, summed over the workers."""
    if before is None or after is None:
        return None
    best: dict[int, tuple[int, int]] = {}
    for (pid, tid), (cpu, wait) in after.items():
        cpu0, wait0 = before.get((pid, tid), (0, 0))
        if cpu - cpu0 > best.get(pid, (-1, 0))[0]:
            best[pid] = (cpu - cpu0, wait - wait0)
    return sum(w for _, w in best.values()) / 1e9


def worker_peak_rss_mb(pids) -> float | None:
    """The largest peak resident memory (VmHWM) among the descendants of `pids` (the
    worker processes under their nannies), MB; None where /proc has none."""
    import psutil

    peaks = [vm_kb(p.pid, "VmHWM") for pid in pids for p in psutil.Process(pid).children(recursive=True)]
    return None if not peaks or None in peaks else max(peaks) / 1024.0


def study_curve(workers, n_points: int, end: float) -> dict:
    from dask_processes import dask_processes
    from washlab.pipeline.study.run import run_study

    start, points = uptime(), []
    with tempfile.TemporaryDirectory(dir=BENCH) as tmp:
        tmp = Path(tmp)
        spec = study_spec(tmp / "growth_study.toml", n_points, end)
        for n in workers:
            with dask_processes(tmp / f"dask_{n}", n_workers=int(n)) as cluster:
                # every worker imports the study's code before the clock starts
                cluster.client.run(importlib.import_module, "washlab.pipeline.study.responses")
                pids = [p.pid for p in (cluster.scheduler, *cluster.workers)]
                worker_pids = [p.pid for p in cluster.workers]
                sched0 = thread_schedstat(worker_pids)
                cpu0, own0, t0 = process_tree_cpu(pids), time.process_time(), time.perf_counter()
                summary = run_study(spec, tmp / f"out_{n}", scheduler=cluster.address, progress=False)
                wall = time.perf_counter() - t0
                cpu = process_tree_cpu(pids) - cpu0 + time.process_time() - own0
                wait = computing_threads_wait_s(sched0, thread_schedstat(worker_pids))
                peak = worker_peak_rss_mb(worker_pids)
            if summary["computed"] != n_points:
                raise SystemExit(f"study on {n} workers computed {summary['computed']} of {n_points} points")
            # cores_used: the CPU the cluster got per second of wall time; below the
            # worker count (and the cores) when other jobs share the machine
            points.append({"x": n, "wall_s": wall, "cpu_s": cpu, "peak_rss_mb": peak,
                           "simulations": n_points, "sims_per_min": 60.0 * n_points / wall,
                           "cpu_s_per_sim": cpu / n_points, "cores_used": cpu / wall,
                           # the workers' computing threads' time runnable but without a
                           # CPU: the other jobs' share (or, past the cores, each other's)
                           "workers_waiting_for_cpu_s": wait,
                           # the same CPU per simulation on min(workers, cores) idle cores
                           "sims_per_min_idle_cores": 60.0 * min(n, os.cpu_count()) * n_points / cpu,
                           "point_seconds_total": summary["point_seconds_total"]})
            print(f"study {n} workers: {points[-1]}", file=sys.stderr, flush=True)
    xs = [p["x"] for p in points]
    return curve_result("study", points, start, x_unit="Dask worker processes",
                        cpus=os.cpu_count(), simulated_s_per_simulation=end,
                        sims_per_min=[round(p["sims_per_min"], 2) for p in points],
                        exponent_throughput=exponent(xs, [p["sims_per_min"] for p in points]))


def run_curve(curve: str, xs, args) -> dict:
    if curve == "ingest":
        return ingest_curve(xs)
    if curve == "study":
        return study_curve(xs, args.study_points, args.study_end)
    if curve == "fit":
        return child_curve(curve, xs, "experiments", args.loo_max)
    return child_curve(curve, xs, "simulated s")


def main() -> None:
    if sys.argv[1:2] == ["point"]:                       # the child of `in_child`
        ap = argparse.ArgumentParser()
        ap.add_argument("point")
        ap.add_argument("curve", choices=list(POINTS))
        ap.add_argument("x", type=float)
        ap.add_argument("--work", type=Path, required=True)
        ap.add_argument("--loo", action="store_true")
        args = ap.parse_args()
        print(json.dumps(POINTS[args.curve](args.x, args.work, args.loo)))
        return
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("curve", nargs="?", choices=CURVES, help="one curve (default: all four)")
    ap.add_argument("--x", help="the curve's sizes, comma-separated (default: the issue's)")
    ap.add_argument("--figure", type=Path, help="draw the curves run into this PNG")
    ap.add_argument("--loo-max", type=float, default=40,
                    help="fit: also time the fit with the leave-one-out error up to this many experiments")
    ap.add_argument("--study-points", type=int, default=16, help="simulations per study run")
    ap.add_argument("--study-end", type=float, default=5.0, help="simulated s per study simulation")
    args = ap.parse_args()
    if args.x and not args.curve:
        ap.error("--x needs a curve")
    curves = [args.curve] if args.curve else list(CURVES)
    results = {}
    for curve in curves:
        xs = [float(v) for v in args.x.split(",")] if args.x else DEFAULT_X[curve]
        results[curve] = run_curve(curve, xs, args)
        print(json.dumps(results[curve]), file=sys.stderr, flush=True)   # kept if a later curve fails
    if args.figure:
        from growth_figure import growth_figure

        growth_figure(results, args.figure)
    print(json.dumps(results[curves[0]] if args.curve else {"benchmark": "growth", **results}))


if __name__ == "__main__":
    main()
