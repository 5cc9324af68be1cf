"""`washlab run [PIPELINE.toml]`: the whole chain on the shipped data (or --data).

Stages whose inputs, parameters and code are unchanged since the last run are skipped
(`--force` reruns them); `<out>/manifest.json` records what ran, on what, with which
versions, for how long. See washlab.pipeline.chain for the stages and
washlab.pipeline.run_all for the run.
"""
from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import click

from washlab.data import shipped
from washlab.pipeline.cli import emit, json_option, stage
from washlab.pipeline.commands.report import file_link
from washlab.pipeline.run_all import run_pipeline
from washlab.pipeline.stages.fit import best_models, best_text


def summary_text(summary: dict[str, Any]) -> str:
    lines = [f"run: {summary['data']} -> {summary['out']} ({summary['pipeline']})"]
    for s in summary["stages"]:
        state = "skipped (unchanged)" if s["skipped"] else f"{s['seconds']:.1f} s"
        lines.append(f"  {s['stage']:22s} {state}{_brief(s['summary'])}")
    for f in summary["failed_inputs"]:
        lines.append(f"  FAIL {f.get('error', f)}")
    for item in summary["left_out"]:
        lines.append(f"  left out: {item}")
    if summary.get("removed_temporaries"):
        lines.append(f"  removed {len(summary['removed_temporaries'])} temporary file(s) that "
                     f"killed runs left")
    if summary["missing_stages"]:
        lines.append(f"  stages not built yet: {', '.join(summary['missing_stages'])}")
    lines.append(f"  report: {file_link(summary['report'])}")
    return "\n".join(lines)


def _brief(s: dict[str, Any]) -> str:
    if "ingested" in s:
        return f"  {s['ingested']} recordings"
    if "averaged" in s:
        return f"  {len(s['averaged'])} cycles"
    if "best_model" in s:
        return "  best " + best_text(best_models(s["table"]))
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
        return "".join(f"\n    {_validated(v)}" for v in s["validated"])
    if "sections_run" in s:
        return f"  {s['sections_run']}/{s['sections_total']} sections"
    return ""


def _validated(v: dict[str, Any]) -> str:
    """One validated machine-rig run: its recording and E_D, E_F, E_M (Eq. 23-25), before
    and, where xi was identified, after."""
    def errors(e):
        return f"E_D {e['E_D_mm']:.3g} mm, E_F {e['E_F']:.3g} N, E_M {e['E_M_mm']:.3g} mm"
    line = f"{Path(v['recording']).stem}: " + (errors(v["before"]) if v.get("before") else "no result")
    return line + (f"; with xi identified {errors(v['after'])}" if v.get("after") else "")


@click.command()
@click.argument("pipeline_file", required=False, type=click.Path(dir_okay=False, path_type=Path))
@click.option("--out", "out_dir", type=click.Path(path_type=Path, file_okay=False),
              default=Path("build"), show_default=True, help="Folder for every stage's outputs.")
@click.option("--data", "data_dir", type=click.Path(path_type=Path, file_okay=False), default=None,
              help="Data folder: raw/<rig>/, maps/<rig>.toml, pipeline.toml (default: the data shipped with washlab).")
@click.option("--force", is_flag=True, help="Rerun every stage, changed or not.")
@click.option("--quiet", is_flag=True, help="No progress output on stderr (--json has none either).")
@click.option("--jobs", type=click.IntRange(min=1), default=None,
              help="Stages at once, each in a process of its own; 1 runs them one after the other "
                   "in this process. Default: the pipeline file's [run] jobs, else the number of "
                   "cores, at most 2.")
@json_option
@stage
def run(pipeline_file: Path | None, out_dir: Path, data_dir: Path | None, force: bool, quiet: bool,
        jobs: int | None, as_json: bool) -> None:
    """Run the whole chain: ingest, average, fit, db, loop, eigen, verify, simulate, validate,
    the machine-level loop, study, report."""
    summary = run_pipeline(pipeline_file, out_dir, data_dir or shipped(), force=force,
                           progress=not (quiet or as_json), jobs=jobs)
    emit(summary, as_json, summary_text)
    if summary["failed_inputs"]:
        sys.exit(2)
