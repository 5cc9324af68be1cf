"""Section 5.2 balancer study: the C_B sweep (Fig. 32d) and the time histories (Fig. 32a-c).

`run_balancer_study(spec, spec_path, out_dir, ...)` is what `washlab study SPEC.toml` calls
for a spec with `[study] kind = "balancer"` (format below; data/studies/balancer_cb.toml is
the paper's 300-step sweep). Every simulation is one point of `pipeline.cluster.
resumable_map` (Dask), stored as soon as it is done, so an interrupted study continues where
it stopped. The simulations run on a carrier in minimal coordinates (machine/balancer/carrier.py,
machine/balancer/tree.py: a carrier file, hand-placed or condensed from a machine variant by
machine/balancer/condense.py) or on the full machine (machine/balancer/machine_case.py), which
costs several times more CPU per point (docs/balancer/README.md).

Spec format (paths relative to the spec file; C_B values in `[sweep] unit`):

    [study]   kind = "balancer", name, title
    [files]   balancer, carrier, scenario          (optional; defaults: data/...)
    [carrier] kind = "file" (the tree carrier of [files] carrier, or of `file` here) or
              "machine" (the full machine: `machine` = a machine TOML, default
              data/machines/paper.toml, or `db` and `variant`)
    [sweep]   c_b_first, c_b_last, points  (or c_b = [...]), unit = "N mm s/rad" | "N m s/rad",
              robust_from (the paper's C_B > 80, in `unit`)
    [figure]  c_b = [...]  (Fig. 32a-c curves, besides the run without balancers)
    [scenario] ramp_rate_rpm_s, top_speed_rpm, hold_s  (optional overrides, for short tests)
"""
from __future__ import annotations

import dataclasses
import json
import math
import time
from pathlib import Path
from typing import Any

import numpy as np

from washlab.pipeline.cluster import resumable_map, write_point_json
from washlab.pipeline.errors import PipelineInputError
from washlab.data import shipped
from washlab.machine.balancer.carrier import load_carrier_toml
from washlab.machine.balancer.carrier_case import run_balancer_case
from washlab.machine.balancer.case import load_scenario_toml, peak_to_peak
from washlab.machine.balancer.spec import load_balancer_toml
from washlab.machine.balancer.machine_case import run_machine_case
from washlab.pipeline.machines import machine_of_source
from washlab.rigs.fileio import sha256_file, write_text_atomic
from washlab.pipeline.figures.balancer import plot_comparison, plot_history, plot_sweep, write_table

DATA = shipped()
DEFAULT_FILES = {
    "balancer": DATA / "balancer.toml",
    "carrier": DATA / "carriers" / "suspended_tub.toml",
    "scenario": DATA / "scenarios" / "balancer.toml",
}
UNITS = {"N m s/rad": 1.0, "N mm s/rad": 1e-3}  # -> SI (N m s/rad)
RPM = 2.0 * math.pi / 60.0
SERIES_RATE = 250.0  # Hz: samples kept of the Fig. 32a-c time histories
DEFAULT_MACHINE = DATA / "machines" / "paper.toml"
CARRIER_KINDS = ("file", "machine")
_KEYS = {"study": {"kind", "name", "title"}, "files": set(DEFAULT_FILES),
         "carrier": {"kind", "file", "machine", "db", "variant"},
         "sweep": {"c_b_first", "c_b_last", "points", "c_b", "unit", "robust_from"},
         "figure": {"c_b"}, "scenario": {"ramp_rate_rpm_s", "top_speed_rpm", "hold_s"}}


def _specs(files: dict[str, str] | None = None, overrides: dict[str, float] | None = None):

    f = {**DEFAULT_FILES, **(files or {})}
    scenario = load_scenario_toml(f["scenario"])
    o = overrides or {}
    scenario = dataclasses.replace(
        scenario, ramp_rate=o.get("ramp_rate_rpm_s", scenario.ramp_rate / RPM) * RPM,
        top_speed=o.get("top_speed_rpm", scenario.top_speed / RPM) * RPM,
        hold=o.get("hold_s", scenario.hold))
    return load_balancer_toml(f["balancer"]), load_carrier_toml(f["carrier"]), scenario


def balancer_point(point: dict[str, Any]) -> dict[str, Any]:
    """One simulation; plain-JSON results. point: {"c_b": SI or None (no balancers),
    "files": {...}, "scenario": {...overrides}, "series": bool}.

    pp_*: peak-to-peak of the rotating system's CoM over the whole run (Fig. 32d), m;
    pp_hold_*: over the last 2 s at top speed, m; balls_vs_unbalance_deg: angle of each
    plane's ball mass centre from the unbalance at the end (180 = opposite); series: the CoM
    history at SERIES_RATE (Fig. 32a-c) when asked for.
    """

    balancer, carrier, scenario = _specs(point.get("files"), point.get("scenario"))
    c_b = point.get("c_b")
    source = point.get("carrier", {"kind": "file"})
    cpu = time.process_time()
    if source["kind"] == "machine":

        run = run_machine_case(machine_of_source(source), scenario, None if c_b is None else balancer,
                               c_b=None if c_b is None else float(c_b))
    else:
        run = run_balancer_case(carrier, scenario, None if c_b is None else balancer,
                                c_b=None if c_b is None else float(c_b))
    cpu = time.process_time() - cpu
    pp = peak_to_peak(run)
    hold = peak_to_peak(run, start=run.time[-1] - min(2.0, scenario.hold))
    out = {"c_b": c_b, "pp_x": pp[0], "pp_y": pp[1], "pp_z": pp[2],
           "pp_hold_x": hold[0], "pp_hold_y": hold[1], "pp_hold_z": hold[2],
           "sim_seconds": float(run.time[-1]), "solver_seconds": run.wall_time, "cpu_seconds": cpu,
           **{f"solver_{k}": v for k, v in run.stats.items()}}
    if run.ball_angles is not None:
        balls = np.exp(1j * run.ball_angles[-1]).sum(axis=1)
        rel = np.degrees(np.angle(balls * np.exp(-1j * run.unbalance_angle[-1]))) % 360.0
        out["balls_vs_unbalance_deg"] = [float(v) for v in rel]
    if point.get("series"):
        every = max(1, int(round(1.0 / (SERIES_RATE * np.median(np.diff(run.time))))))
        rel = (run.com - run.com_reference)[::every]
        out["series"] = {"time": np.round(run.time[::every], 6).tolist(),
                         **{a: np.round(rel[:, k], 7).tolist() for k, a in enumerate("xyz")}}
    return {k: (float(v) if isinstance(v, (np.floating, np.integer)) else v) for k, v in out.items()}


def _fail(path: Path, key: str, why: str):
    raise PipelineInputError(f"{path}: {key}: {why}")


def parse_spec(spec: dict, spec_path: Path) -> dict[str, Any]:
    """Check a balancer spec; returns the C_B values (spec unit and SI), files and overrides."""
    for table, allowed in _KEYS.items():
        got = spec.get(table, {})
        if not isinstance(got, dict):
            _fail(spec_path, f"[{table}]", "must be a table")
        extra = sorted(set(got) - allowed)
        if extra:
            _fail(spec_path, f"[{table}] {', '.join(extra)}", f"unknown; valid: {', '.join(sorted(allowed))}")
    extra = sorted(set(spec) - set(_KEYS))
    if extra:
        _fail(spec_path, ", ".join(extra), f"unknown table(s); valid: {', '.join(_KEYS)}")
    sweep = spec.get("sweep", {})
    unit = sweep.get("unit")
    if unit not in UNITS:
        _fail(spec_path, "[sweep] unit", f"must be one of {', '.join(UNITS)} (see data/balancer.toml), got {unit!r}")
    try:
        if "c_b" in sweep:
            values = np.asarray(sweep["c_b"], dtype=float).ravel()
        else:
            values = np.linspace(float(sweep["c_b_first"]), float(sweep["c_b_last"]), int(sweep["points"]))
        figure = np.asarray(spec.get("figure", {}).get("c_b", []), dtype=float).ravel()
        robust = float(sweep.get("robust_from", 80.0))
        overrides = {k: float(v) for k, v in spec.get("scenario", {}).items()}
    except (KeyError, TypeError, ValueError) as exc:
        _fail(spec_path, "[sweep]/[figure]/[scenario]", f"need c_b = [...] or c_b_first, c_b_last, points; numbers only ({exc!r})")
    if not len(values) or not np.all(np.isfinite(values)) or np.any(values <= 0) or np.any(figure <= 0):
        _fail(spec_path, "[sweep] c_b", "values must be finite and positive")
    if any(v <= 0 for v in overrides.values()):
        _fail(spec_path, "[scenario]", "overrides must be positive")
    files = {}
    for name, rel in spec.get("files", {}).items():
        p = (spec_path.parent / str(rel)).resolve()
        if not p.is_file():
            _fail(spec_path, f"[files] {name}", f"no such file {p}")
        files[name] = str(p)
    carrier = _carrier(spec.get("carrier", {}), spec_path, files)
    scale = UNITS[unit]
    return {"unit": unit, "values": values, "si": [round(float(v) * scale, 12) for v in values],
            "figure": figure, "figure_si": [round(float(v) * scale, 12) for v in figure],
            "robust_from": robust, "files": files, "scenario": overrides, "carrier": carrier,
            "name": str(spec.get("study", {}).get("name", spec_path.stem)),
            "title": str(spec.get("study", {}).get("title", "Section 5.2 balancer sweep"))}


def _carrier(table: dict, spec_path: Path, files: dict) -> dict[str, Any]:
    """The carrier a spec names, as stored in every point (with the content hash of its
    file, so that a regenerated carrier or an edited machine is a new point)."""

    kind = table.get("kind", "file")
    if kind not in CARRIER_KINDS:
        _fail(spec_path, "[carrier] kind", f"must be one of {', '.join(CARRIER_KINDS)}, got {kind!r}")
    if kind == "file":
        if set(table) - {"kind", "file"}:
            _fail(spec_path, "[carrier]", "kind = 'file' takes only `file` (or [files] carrier)")
        if "file" in table:
            path = (spec_path.parent / str(table["file"])).resolve()
            if not path.is_file():
                _fail(spec_path, "[carrier] file", f"no such file {path}")
            files["carrier"] = str(path)
        path = Path(files.get("carrier", DEFAULT_FILES["carrier"]))
        return {"kind": "file", "file": str(path), "sha256": sha256_file(path)}
    if "file" in table:
        _fail(spec_path, "[carrier] file", "only with kind = 'file'")
    if "db" in table or "variant" in table:
        if "machine" in table or not ("db" in table and "variant" in table):
            _fail(spec_path, "[carrier]", "give either `machine` or both `db` and `variant`")
        db = (spec_path.parent / str(table["db"])).resolve()
        if not db.is_file():
            _fail(spec_path, "[carrier] db", f"no such file {db}")
        return {"kind": "machine", "db": str(db), "variant": str(table["variant"]), "sha256": sha256_file(db)}
    path = (spec_path.parent / str(table["machine"])).resolve() if "machine" in table else DEFAULT_MACHINE
    if not path.is_file():
        _fail(spec_path, "[carrier] machine", f"no such file {path}")
    return {"kind": "machine", "machine": str(path), "sha256": sha256_file(path)}


def describe_carrier(carrier: dict) -> str:
    if carrier["kind"] == "machine":
        what = carrier.get("machine") or f"{carrier['db']} variant {carrier['variant']}"
        return f"full machine ({what}), balls as bodies (machine/balancer/machine_case.py)"
    return f"carrier {Path(carrier['file']).name}, minimal coordinates (machine/balancer/tree.py)"


def run_balancer_study(spec: dict, spec_path: Path, out_dir: Path, *, workers: int = 2,
                       scheduler: str | None = None, progress: bool = True, client: Any = None) -> dict:
    """Run the balancer study of `spec` (the parsed TOML of `spec_path`) into out_dir.

    Writes out_dir/balancer_sweep.csv (one row per C_B), fig32d_sweep.png, fig32abc_com.png
    and summary.json; the points are stored in out_dir/work (resumable). Returns the summary.
    """
    import pandas as pd     # heavy: imported when a study runs

    spec_path, out_dir = Path(spec_path), Path(out_dir)
    p = parse_spec(spec, spec_path)
    common = {"files": p["files"], "scenario": p["scenario"], "carrier": p["carrier"]}
    # a Fig. 32a-c value that is also a sweep value is one simulation (with its series)
    shown = set(p["figure_si"])
    sweep = [{**common, "c_b": v, **({"series": True} if v in shown else {})} for v in p["si"]]
    figure = [{**common, "c_b": v, "series": True} for v in [None] + [v for v in p["figure_si"] if v not in p["si"]]]
    t0 = time.perf_counter()
    records = resumable_map(balancer_point, figure + sweep, out_dir / "work", client=client, workers=workers,
                            scheduler=scheduler, progress=progress, description="balancer study")
    wall = time.perf_counter() - t0
    res = [r["result"] for r in records]
    bare, points = res[0], res[len(figure):]
    with_series = {r["c_b"]: r for r in res[1:] if "series" in r}
    curves = [with_series[v] for v in p["figure_si"]]
    scale = UNITS[p["unit"]]
    table = pd.DataFrame([{"c_b": r["c_b"] / scale, "c_b_si": r["c_b"],
                           **{k: r[k] for k in ("pp_x", "pp_y", "pp_z", "pp_hold_x", "pp_hold_y", "pp_hold_z",
                                                "cpu_seconds", "solver_seconds")},
                           **{f"balls_vs_unbalance_deg_{i}": a for i, a in enumerate(r.get("balls_vs_unbalance_deg", []))}}
                          for r in points]).sort_values("c_b")

    out_dir.mkdir(parents=True, exist_ok=True)
    write_table(table, out_dir / "balancer_sweep.csv")
    what = describe_carrier(p["carrier"])
    plot_sweep(table, bare, p["unit"], out_dir / "fig32d_sweep.png", what)
    plot_history(bare, curves, p["unit"], scale, out_dir / "fig32abc_com.png", what)
    cpu = [r["cpu_seconds"] for r in points]
    summary = {"kind": "balancer", "study": p["name"], "title": p["title"], "unit": p["unit"],
               "points": len(points), "c_b_range": [float(p["values"].min()), float(p["values"].max())],
               "carrier": describe_carrier(p["carrier"]),
               "wall_s": round(wall, 1), "cpu_s_per_point_mean": float(np.mean(cpu)),
               "cpu_s_per_point_max": float(np.max(cpu)),
               "no_balancer_cpu_s": bare["cpu_seconds"],
               "no_balancer_pp_mm": [1e3 * bare[f"pp_{a}"] for a in "xyz"],
               "no_balancer_pp_hold_mm": [1e3 * bare[f"pp_hold_{a}"] for a in "xyz"],
               **sweep_findings(table, p["robust_from"], bare),
               "table": str(out_dir / "balancer_sweep.csv"),
               "figures": [str(out_dir / "fig32d_sweep.png"), str(out_dir / "fig32abc_com.png")]}
    write_point_json(out_dir / "summary.json", summary)
    return summary


def sweep_findings(table, robust_from: float, bare: dict) -> dict[str, Any]:
    """The paper's three observations, measured: local maxima of the whole-run peak-to-peak
    per direction (C_B in the table's unit), the sensitivity |d pp / d C_B| (mm per unit of
    C_B, median) below and above `robust_from`, and the hold-window reduction against the
    run without balancers."""
    out: dict[str, Any] = {"robust_from": robust_from}
    c = table["c_b"].to_numpy()
    for a in "xyz":
        pp = 1e3 * table[f"pp_{a}"].to_numpy()
        hold = 1e3 * table[f"pp_hold_{a}"].to_numpy()
        interior = np.flatnonzero((pp[1:-1] > pp[:-2]) & (pp[1:-1] > pp[2:])) + 1
        out[f"local_maxima_{a}"] = [round(float(c[i]), 3) for i in interior]
        out[f"pp_{a}_mm_range"] = [float(pp.min()), float(pp.max())]
        slope = np.abs(np.gradient(pp, c)) if len(c) > 2 else np.full_like(pp, np.nan)
        for name, sel in (("below", c < robust_from), ("above", c >= robust_from)):
            out[f"sensitivity_{a}_{name}_mm_per_unit"] = float(np.median(slope[sel])) if sel.sum() > 2 else None
            out[f"pp_hold_{a}_{name}_mm_max"] = float(hold[sel].max()) if sel.any() else None
        ref = 1e3 * bare[f"pp_hold_{a}"]
        out[f"hold_reduction_{a}_min"] = float(ref / hold.max()) if hold.max() > 0 else None
        out[f"ramp_worse_than_no_balancer_{a}"] = int(np.sum(pp > 1e3 * bare[f"pp_{a}"]))
    return out


def compare_studies(studies: dict[str, Path], out_dir: Path) -> "Any":
    """Side by side, the balancer studies run on different carriers over the same C_B values:
    studies maps a label to a study's output folder (balancer_sweep.csv, summary.json).
    Writes out_dir/carrier_comparison.csv (mm, s; the row c_b = 0 is the run without
    balancers) and carrier_comparison.png (whole-run and last-2-s peak-to-peak per
    direction against C_B). Returns the table."""
    import pandas as pd     # heavy: imported when a comparison is made

    rows = []
    for label, folder in studies.items():
        folder = Path(folder)
        summary = json.loads((folder / "summary.json").read_text())
        table = pd.read_csv(folder / "balancer_sweep.csv")
        rows.append({"carrier": label, "c_b": 0.0, "cpu_s": summary.get("no_balancer_cpu_s"),
                     **{f"pp_{a}_mm": v for a, v in zip("xyz", summary["no_balancer_pp_mm"])},
                     **{f"pp_hold_{a}_mm": v for a, v in zip("xyz", summary["no_balancer_pp_hold_mm"])}})
        for _, r in table.iterrows():
            rows.append({"carrier": label, "c_b": float(r["c_b"]), "cpu_s": float(r["cpu_seconds"]),
                         **{f"pp_{a}_mm": 1e3 * float(r[f"pp_{a}"]) for a in "xyz"},
                         **{f"pp_hold_{a}_mm": 1e3 * float(r[f"pp_hold_{a}"]) for a in "xyz"}})
    out = pd.DataFrame(rows)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)

    write_text_atomic(out_dir / "carrier_comparison.csv", out.to_csv(index=False, float_format="%.5g"))
    plot_comparison(out, out_dir / "carrier_comparison.png")
    return out
