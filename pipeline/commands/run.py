"""`washlab run [PIPELINE.toml]`: the whole chain on the shipped data (or --data).

Stages whose inputs, parameters and code are unchanged since the last run are skipped
(`--force` reruns them); `<out>/manifest.json` records what ran, on what, with which
versions, for how long. See washlab.pipeline.chain for the stages.
"""
from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import click

from washlab.pipeline.cli import available_stages, emit, json_option, stage
from washlab.pipeline.errors import PipelineInputError
from washlab.data import shipped
from washlab.pipeline.chain import load_settings, plan_run
from washlab.pipeline.orchestrator import run_stages


def run_pipeline(pipeline_file: Path | None, out_dir: Path, data_dir: Path, *, force: bool = False,
                 progress: bool = True) -> dict[str, Any]:

    if not (data_dir / "raw").is_dir():
        raise PipelineInputError(f"{data_dir}: no raw/ folder of recordings in this data folder")
    pipeline_file = pipeline_file or data_dir / "pipeline.toml"
    settings = load_settings(pipeline_file)
    stages, left_out = plan_run(settings, data_dir, out_dir, progress=progress)
    _check_inputs(stages, out_dir, pipeline_file)

    def say(name: str, state: str) -> None:
        if progress and state != "done":
            click.echo(f"{'skip' if state == 'skip' else 'run '} {name}", err=True)

    results = run_stages(stages, out_dir / "manifest.json", force=force, on_stage=say,
                         extra={"pipeline_file": str(pipeline_file), "pipeline": settings,
                                "data": str(data_dir), "left_out": left_out})
    missing = [s for s, ok in available_stages().items() if not ok]
    return {"data": str(data_dir), "out": str(out_dir), "pipeline": str(pipeline_file),
            "stages": [{"stage": r.name, "skipped": r.skipped, "seconds": round(r.seconds, 2),
                        "summary": r.summary} for r in results],
            "left_out": left_out, "missing_stages": missing,
            "report": str(out_dir / "report.html"),
            "failed_inputs": [f for r in results for f in r.summary.get("failed", [])]}


def _check_inputs(stages, out_dir: Path, pipeline_file: Path) -> None:
    """Refuse a run, before any stage runs, whose stages read files that neither exist nor
    are made by the run (under out_dir): a machine, scenario or study file that a copied
    pipeline file names relative to another data folder, found missing only when its stage
    was reached, after the stages before it had run."""
    out = out_dir.resolve()
    missing = []
    for planned in stages:
        for path in map(Path, planned.inputs):
            if not path.resolve().is_relative_to(out) and not path.exists():
                missing.append(f"{planned.name}: {path}")
    if missing:
        raise PipelineInputError(f"{pipeline_file}: {len(missing)} input file(s) missing, nothing "
                                 f"run (paths in a pipeline file are relative to its --data "
                                 f"folder): {'; '.join(missing)}")


def summary_text(summary: dict[str, Any]) -> str:
    lines = [f"run: {summary['data']} -> {summary['out']} ({summary['pipeline']})"]
    for s in summary["stages"]:
        state = "skipped (unchanged)" if s["skipped"] else f"{s['seconds']:.1f} s"
        lines.append(f"  {s['stage']:22s} {state}{_brief(s['summary'])}")
    for f in summary["failed_inputs"]:
        lines.append(f"  FAIL {f.get('error', f)}")
    for item in summary["left_out"]:
        lines.append(f"  left out: {item}")
    if summary["missing_stages"]:
        lines.append(f"  stages not built yet: {', '.join(summary['missing_stages'])}")
    lines.append(f"  report: {summary['report']}")
    return "\n".join(lines)


def _brief(s: dict[str, Any]) -> str:
    if "ingested" in s:
        return f"  {s['ingested']} recordings"
    if "averaged" in s:
        return f"  {len(s['averaged'])} cycles"
    if "best_model" in s:
        return f"  best {s['best_model']}"
    if "variant" in s:
        return f"  variant {s['variant']}"
    if "standstill_hz" in s:
        return "  f = " + ", ".join(f"{f:.2f}" for f in s["standstill_hz"][:6]) + " ... Hz"
    if "real_time_factor" in s:
        return f"  {s['simulated_s']:.1f} s simulated at {s['real_time_factor']:.2f}x real time"
    if "status" in s:
        return f"  {s['status']}" + (f": {', '.join(s['accepted'])}" if s.get("accepted") else "")
    if "converged_step_s" in s:
        step = s["converged_step_s"]
        return "" if step is None else f"  converged at {step * 1e3:g} ms steps"
    if "validated" in s:
        return "".join(f"  E_D {v['before']['E_D_mm']:.2f} mm, E_F {v['before']['E_F']:.0f} N, E_M {v['before']['E_M_mm']:.2f}" if v.get("before") and "E_M_mm" in v["before"]
                       else "" for v in s["validated"])
    if "sections_run" in s:
        return f"  {s['sections_run']}/{s['sections_total']} sections"
    return ""


@click.command()
@click.argument("pipeline_file", required=False, type=click.Path(dir_okay=False, path_type=Path))
@click.option("--out", "out_dir", type=click.Path(path_type=Path, file_okay=False),
              default=Path("build"), show_default=True, help="Folder for every stage's outputs.")
@click.option("--data", "data_dir", type=click.Path(path_type=Path, file_okay=False), default=None,
              help="Data folder: raw/<rig>/, maps/<rig>.toml, pipeline.toml (default: the data shipped with washlab).")
@click.option("--force", is_flag=True, help="Rerun every stage, changed or not.")
@click.option("--quiet", is_flag=True, help="No progress output on stderr.")
@json_option
@stage
def run(pipeline_file: Path | None, out_dir: Path, data_dir: Path | None, force: bool, quiet: bool,
        as_json: bool) -> None:
    """Run the whole chain: ingest, average, fit, db, loop, eigen, verify, simulate, validate,
    the machine-level loop, study, report."""
    summary = run_pipeline(pipeline_file, out_dir, data_dir or shipped(), force=force,
                           progress=not quiet)
    emit(summary, as_json, summary_text)
    if summary["failed_inputs"]:
        sys.exit(2)
