"""benchmarks/growth.py on its smallest points: the JSON each curve prints, work that grows
with the size asked for, and nothing left behind (the full run: docs/performance.md)."""
from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

BENCH = Path(__file__).resolve().parents[1] / "benchmarks"
POINT_KEYS = {"x", "wall_s", "cpu_s", "peak_rss_mb", "peak_rss_before_mb", "process_cpu_s"}


def growth(*args: str) -> dict:
    before = set(BENCH.iterdir())
    r = subprocess.run([sys.executable, str(BENCH / "growth.py"), *args],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    assert set(BENCH.iterdir()) == before, "the benchmark left files in benchmarks/"
    return json.loads(r.stdout.strip().splitlines()[-1])


def check_curve(result: dict, curve: str, xs: list[float]) -> None:
    assert result["curve"] == curve
    assert [p["x"] for p in result["points"]] == xs
    for p in result["points"]:
        assert POINT_KEYS <= set(p), set(p)
        assert p["cpu_s"] > 0 and p["wall_s"] > 0
        assert p["peak_rss_mb"] >= p["peak_rss_before_mb"] > 0
    assert math.isfinite(result["exponent_wall"]) and math.isfinite(result["exponent_cpu"])
    assert len(result["exponent_cpu_by_segment"]) == len(xs) - 1
    assert "load average" in result["uptime_start"] and "load average" in result["uptime_end"]


def test_simulation_cost_grows_with_the_simulated_time():
    result = growth("simulate", "--x", "0.5,2")
    check_curve(result, "simulate", [0.5, 2.0])
    a, b = result["points"]
    from washlab.machine.solve.simulate import DEFAULT_STEP
    # the default step (SolverOptions): the first sample at t = 0, then one per step
    assert (a["steps"], b["steps"]) == tuple(round(t / DEFAULT_STEP) + 1 for t in (0.5, 2.0))
    assert b["cpu_s"] > a["cpu_s"] and b["solver_cpu_s"] > 2 * a["solver_cpu_s"]


def test_ingest_points_measure_the_file_they_were_asked_for():
    result = growth("ingest", "--x", "2,20")
    check_curve(result, "ingest", [2.0, 20.0])
    a, b = result["points"]
    for p in (a, b):
        assert abs(p["file_mb"] / p["x"] - 1.0) < 0.05
        assert 0 < p["archive_mb"] < 1.1 * p["file_mb"]
    assert 9 < b["samples"] / a["samples"] < 11
    assert result["peak_rss_mb"] == [a["peak_rss_mb"], b["peak_rss_mb"]]
    assert result["memory_flat"] == (b["peak_rss_mb"] <= result["flat_factor"] * a["peak_rss_mb"])
