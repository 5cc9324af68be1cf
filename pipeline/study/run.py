"""The study stage: `run_study(spec_path, out_dir)` runs the points of a study spec through
Dask and writes its table, figures and summary.

    <out>/<name>.csv             one row per point: the parameters (SI), each as a multiple of
                                 its base value, the responses (SI), the point's key and time
    <out>/<name>.parquet         the same table, if pyarrow is installed
    <out>/<name>_eigen.png       eigenfrequencies against each parameter (Fig. 26)
    <out>/<name>_scenario.png    F_Kp, F_D, walking margin, named outputs (Fig. 27)
    <out>/<name>.json            the summary (the stage's return value)
    <work>/points/<key>.json     each finished point, stored at once (pipeline.cluster)

The work folder defaults to <out>/work; the chain keeps it outside <build>/studies/, which
the report reads whole. A run that is interrupted and started again computes only the
points that are not stored yet. A spec with `[study] kind = "balancer"` goes to
washlab.pipeline.study.balancer.run_balancer_study (Section 5.2), which owns its outputs.
"""
from __future__ import annotations

import hashlib
import importlib.util
import io
import json
import math
import time
from pathlib import Path
from typing import Any

import numpy as np

from washlab.pipeline.errors import PipelineInputError
from washlab.pipeline.study.spec import PlannedPoint, Study, expand, load_study, read_toml, study_kind
from washlab.pipeline.cluster import load_results, point_key, resumable_map
from washlab.rigs.fileio import write_json_atomic, sha256_file, write_bytes_atomic, write_text_atomic
from washlab.rigs.names import safe_name
from washlab.machine.objectives import load_objective_settings
from washlab.pipeline.study import responses as study_responses
from washlab.pipeline.study import balancer as balancer_study
from washlab.pipeline import orchestrator
from washlab.pipeline.figures.study import curves, eigen_figure, scenario_figure

DEFAULT_OUT = Path("build/studies")


def run_study(spec_path: str | Path, out_dir: str | Path | None = None, *,
              work_dir: str | Path | None = None, workers: int = 2, scheduler: str | None = None,
              progress: bool = True, base_override: dict[str, Any] | None = None,
              client: Any = None) -> dict[str, Any]:
    """Run the study of `spec_path`; returns its summary (JSON-ready).

    out_dir defaults to build/studies/<study name>; workers=0 runs the points in this
    process, without Dask. base_override: {"machine": path} or {"db": path, "variant":
    name} in place of the spec's [base]."""
    spec_path = Path(spec_path)
    doc = read_toml(spec_path)
    if study_kind(doc, spec_path) == "balancer":
        return _balancer(doc, spec_path, out_dir, workers=workers, scheduler=scheduler,
                         progress=progress)
    study = load_study(spec_path, base_override=base_override)
    out = Path(out_dir) if out_dir is not None else DEFAULT_OUT / study.name
    work = Path(work_dir) if work_dir is not None else out / "work"
    planned = expand(study)
    context = point_context(study)
    points = [{**context, "setting": p.setting} for p in planned]

    stored = set(load_results(work))
    keys = [point_key(p) for p in points]
    t0 = time.perf_counter()
    # the evaluator as the responses module holds it when called (a test puts its own there)
    records = resumable_map(study_responses.evaluate_point, points, work, client=client,
                            workers=workers, scheduler=scheduler, progress=progress,
                            description=f"study {study.name}")
    wall = time.perf_counter() - t0
    table = results_table(study, planned, records)
    files = write_outputs(study, table, out)
    summary = {
        "study": study.name, "title": study.title, "kind": study.kind, "design": study.design,
        "spec": str(spec_path), "base": context["base"], "out": str(out), "work": str(work),
        "points": len(points), "computed": sum(k not in stored for k in keys),
        "reused": sum(k in stored for k in keys), "wall_s": wall,
        "point_seconds_total": sum(r["seconds"] for r in records),
        "workers": None if scheduler else workers, "scheduler": scheduler,
        "parameters": [_parameter_summary(p) for p in study.parameters],
        "responses": response_columns(study, table),
        "effects": effects(study, table) if study.design == "one_at_a_time" else [],
        **files}
    # a response undefined at the base (a walking margin after a lift-off) is None, as in
    # the file: NaN is no JSON (`--json`) and the text summary says "undefined" for None
    summary = _finite(summary)
    _remove_stale(out / f"{study.name}.json", files)
    write_json_atomic(out / f"{study.name}.json", summary)
    summary["summary_file"] = str(out / f"{study.name}.json")
    return summary


# the code that computes a point's responses: a point stored by other code is not reused
RESPONSE_CODE = ("machine", "components", "rigs")


def point_context(study: Study) -> dict[str, Any]:
    """What every point of the study shares: the base machine (with the machine file's
    sha256, so an edited file is a new base), the resolved responses and the hash of the
    code that computes them (a point stored before a change of that code is recomputed)."""

    base = dict(study.base)
    if "machine" in base:
        base["sha256"] = sha256_file(base["machine"])
    r = study.responses
    settings = load_objective_settings()
    kp = settings.kinematic_point
    responses: dict[str, Any] = {"eigenfrequencies": r.eigenfrequencies}
    if r.scenario is not None:
        responses.update({
            "scenario": str(r.scenario), "scenario_sha256": sha256_file(r.scenario),
            "objectives": list(r.objectives), "step": r.step, "end": r.end,
            "friction_coefficient": (r.friction_coefficient if r.friction_coefficient is not None
                                     else settings.friction_coefficient),
            "kinematic_point": {"name": kp.name, "body": kp.body, "point": kp.point,
                                "direction": list(kp.direction)},
            "outputs": [{"name": o.name, "signal": o.signal, "statistic": o.statistic,
                         "window": None if o.window is None else list(o.window)} for o in r.outputs]})
    # orchestrator.code_hash as the module holds it when called (a test holds it fixed)
    code = orchestrator.code_hash(RESPONSE_CODE) + sha256_file(study_responses.__file__)
    return {"base": base, "responses": responses,
            "code": hashlib.sha256(code.encode()).hexdigest()[:16]}


def results_table(study: Study, planned: list[PlannedPoint], records: list[dict]):
    """One row per planned point: varied, each parameter's value and factor, responses."""
    import pandas as pd     # heavy: imported when a study has its results


    rows = []
    for p, rec in zip(planned, records):
        row: dict[str, Any] = {"varied": p.varied}
        for q in study.parameters:
            k = p.index[q.label]
            value = q.base[0] if k is None else q.shown(k)
            row[q.label] = value
            row[f"{q.label} / base"] = 1.0 if k is None else q.factor(k)
        row.update(rec["result"])
        row["seconds"] = rec["seconds"]
        row["key"] = rec["key"]
        rows.append(row)
    table = pd.DataFrame(rows)
    for col in table.columns:      # a response that is undefined at some points (None) -> NaN
        values = table[col].dropna()
        if table[col].dtype == object and values.map(lambda v: isinstance(v, (int, float))).all():
            table[col] = pd.to_numeric(table[col])
    return table


def response_columns(study: Study, table) -> list[str]:
    """The headline responses: the chosen modes, the objectives, the named outputs."""
    r = study.responses
    cols = [f"f{m}_hz" for m in r.modes] if r.eigenfrequencies else []
    cols += [c for c, o in (("F_Kp_m", "F_Kp"), ("F_D_N", "F_D"), ("walking_margin", "walking_margin"))
             if o in r.objectives]
    cols += [o.name for o in r.outputs]
    return [c for c in cols if c in table.columns]


def effects(study: Study, table) -> list[dict[str, Any]]:
    """Per parameter and headline response: the response at base and its range over the
    parameter's values (one-at-a-time), and that range relative to the base response."""

    out = []
    base_row = table[table["varied"] == "base"].iloc[0]
    for p in study.parameters:
        for col in response_columns(study, table):
            (_, x, y), = curves(table, study, p, col)
            base = float(base_row[col])
            finite = y[np.isfinite(y)]
            lo, hi = (float(finite.min()), float(finite.max())) if finite.size else (None, None)
            out.append({"parameter": p.label, "response": col, "at_base": base,
                        "at_lowest_value": float(y[0]), "at_highest_value": float(y[-1]),
                        "min": lo, "max": hi, "undefined_points": int(y.size - finite.size),
                        "relative_range": (hi - lo) / abs(base)
                        if finite.size and np.isfinite(base) and base else None})
    return out


def write_outputs(study: Study, table, out: Path) -> dict[str, Any]:
    """The table (CSV, Parquet when pyarrow is there) and the figures, each atomically."""

    out.mkdir(parents=True, exist_ok=True)
    name = study.name
    files: dict[str, Any] = {"table": str(write_text_atomic(out / f"{name}.csv",
                                                            table.to_csv(index=False)))}
    files["parquet"] = None
    if importlib.util.find_spec("pyarrow") is not None:
        buf = io.BytesIO()
        table.to_parquet(buf, index=False)
        files["parquet"] = str(write_bytes_atomic(out / f"{name}.parquet", buf.getvalue()))
    figures = []
    r = study.responses
    if r.eigenfrequencies:
        figures.append(str(eigen_figure(table, study, out / f"{name}_eigen.png", list(r.modes))))
    scenario_cols = [c for c in response_columns(study, table) if not _is_mode(c)]
    if scenario_cols:
        figures.append(str(scenario_figure(table, study, out / f"{name}_scenario.png", scenario_cols)))
    files["figures"] = figures
    return files


def _is_mode(column: str) -> bool:
    return column.startswith("f") and column.endswith("_hz") and column[1:-3].isdigit()


def _remove_stale(summary_path: Path, files: dict[str, Any]) -> None:
    """Delete what the previous run of this study wrote and this one did not."""
    if not summary_path.is_file():
        return
    try:
        old = json.loads(summary_path.read_text())
    except (OSError, ValueError):
        return
    keep = {files.get("table"), files.get("parquet"), *files.get("figures", [])}
    for f in [old.get("table"), old.get("parquet"), *old.get("figures", [])]:
        if f and f not in keep and Path(f).parent == summary_path.parent:
            Path(f).unlink(missing_ok=True)


def _parameter_summary(p) -> dict[str, Any]:
    return {"label": p.label, "targets": ", ".join(p.targets), "unit": p.unit,
            "base": p.base[0], "values": [v[0] for v in p.values],
            "given_as": "factors" if p.relative else "values"}


def _finite(obj: Any) -> Any:
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_finite(v) for v in obj]
    return obj


def _balancer(doc: dict, spec_path: Path, out_dir, *, workers: int, scheduler: str | None,
              progress: bool) -> dict[str, Any]:
    """A Section 5.2 balancer study: handed whole to the balancer sweep's owner (looked up
    when called, so that a build without it says so)."""
    fn = getattr(balancer_study, "run_balancer_study", None)
    if fn is None:
        raise PipelineInputError(
            f"{spec_path}: [study] kind = \"balancer\" needs "
            "washlab.pipeline.study.balancer.run_balancer_study, which this installation "
            "does not have yet")
    name = safe_name(str(doc.get("study", {}).get("name", spec_path.stem)), "study", spec_path)
    out = Path(out_dir) if out_dir is not None else DEFAULT_OUT / name
    return fn(doc, spec_path, out, workers=workers, scheduler=scheduler, progress=progress)
