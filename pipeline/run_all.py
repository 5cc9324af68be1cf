"""`washlab run`: the whole chain planned from a pipeline file, checked, and run with its manifest.

`run_pipeline` plans the stages (washlab.pipeline.chain), refuses a run whose stages read
files that neither exist nor are made by the run, removes the temporary files that killed
runs left in the build folder, runs the stages through the orchestrator (hashed inputs,
parameters and code; unchanged stages skipped) and returns the summary the command prints.
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import click

from washlab.pipeline.chain import load_settings, plan_run
from washlab.pipeline.cli import available_stages
from washlab.pipeline.errors import PipelineInputError
from washlab.pipeline.orchestrator import run_stages
from washlab.rigs.fileio import remove_stale_temporaries


def run_pipeline(pipeline_file: Path | None, out_dir: Path, data_dir: Path, *, force: bool = False,
                 progress: bool = True, jobs: int | None = None) -> dict[str, Any]:
    """Plan the chain from the pipeline file (default: the data folder's), refuse missing
    inputs up front, run the stages (skipping the unchanged ones) and say what ran.

    `jobs`: stages at once (None: the pipeline file's [run] jobs, else run_jobs()'s default)."""
    if not (data_dir / "raw").is_dir():
        raise PipelineInputError(f"{data_dir}: no raw/ folder of recordings in this data folder")
    pipeline_file = pipeline_file or data_dir / "pipeline.toml"
    settings = load_settings(pipeline_file)
    jobs = run_jobs(settings, pipeline_file) if jobs is None else jobs
    if jobs < 1:
        raise PipelineInputError(f"--jobs {jobs}: the number of stages at once must be at least 1")
    stages, left_out = plan_run(settings, data_dir, out_dir, progress=progress)
    _check_inputs(stages, out_dir, pipeline_file)
    removed = remove_dead_temporaries(out_dir)

    def say(name: str, state: str) -> None:
        # one stage at a time: its start is enough; several: each start and end
        if progress and (state != "done" or jobs > 1):
            click.echo(f"{state if state != 'run' else 'run '} {name}", err=True)

    results = run_stages(stages, out_dir / "manifest.json", force=force, on_stage=say, jobs=jobs,
                         extra={"pipeline_file": str(pipeline_file), "pipeline": settings,
                                "data": str(data_dir), "left_out": left_out})
    missing = [s for s, ok in available_stages().items() if not ok]
    return {"data": str(data_dir), "out": str(out_dir), "pipeline": str(pipeline_file),
            "stages": [{"stage": r.name, "skipped": r.skipped, "seconds": round(r.seconds, 2),
                        "summary": r.summary} for r in results],
            "left_out": left_out, "missing_stages": missing,
            "report": str((out_dir / "report.html").absolute()), "removed_temporaries": removed,
            "failed_inputs": [f for r in results for f in r.summary.get("failed", [])]}


def default_jobs() -> int:
    """The cores this process may use, at most 2 (the shipped chain seldom has more than
    two stages ready at once)."""
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return max(1, min(2, cores or 1))


def run_jobs(settings: dict[str, Any], pipeline_file: Path) -> int:
    """`jobs` of the pipeline file's [run] table, or default_jobs()."""
    table = settings.get("run", {})
    if not isinstance(table, dict):
        raise PipelineInputError(f"{pipeline_file}: [run] must be a table")
    jobs = table.get("jobs", default_jobs())
    if isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1:
        raise PipelineInputError(f"{pipeline_file}: [run] jobs must be a whole number of at least 1, "
                                 f"got {jobs!r}")
    return jobs


def remove_dead_temporaries(out_dir: Path) -> list[str]:
    """Remove the temporary files (`.NAME.PID.tmp`, `.NAME.XXXXXXXX.PID.tmp`) that killed
    runs left anywhere in the build folder; the removed paths.

    A stage that reruns rewrites its own folder, but not every temporary is in one: those
    of manifest.json and report.html, and those in fits/, which two stages share, stayed
    for good (and a figure's made every later report fail, pipeline/figures/files.py).
    Those of a process still alive stay (washlab.rigs.fileio.remove_stale_temporaries)."""
    if not out_dir.is_dir():
        return []
    folders = [out_dir, *sorted(p for p in out_dir.rglob("*") if p.is_dir())]
    return [str(path) for folder in folders for path in remove_stale_temporaries(folder)]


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
