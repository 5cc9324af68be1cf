"""`washlab run` (minimal for now): run the stages that exist on the shipped data.

Today that is the ingest of every data/raw/<rig>/ folder with its shipped channel map
into <out>/recordings/<rig>/; the summary names the stages that do not exist yet. The
full orchestrator (caching, manifests, every stage) replaces this module.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

import click

from washlab.pipeline.cli import available_stages, emit, json_option, stage
from washlab.pipeline.cmd_ingest import PROJECT_ROOT, default_map
from washlab.pipeline.errors import PipelineInputError
from washlab.rigs.errors import RecordingError
from washlab.rigs.ingest import expand_paths, run_ingest
from washlab.rigs.signals import RIGS

RUNS = ("ingest",)     # the stages this minimal run carries out


def run_available(out_dir: Path, data_dir: Path) -> dict[str, Any]:
    """Ingest data/raw/<rig>/ for every rig that has raw files; report the missing stages."""
    if not (data_dir / "raw").is_dir():
        raise PipelineInputError(f"{data_dir}: no raw/ folder of recordings in this data folder")
    rigs: dict[str, Any] = {}
    for rig in RIGS:
        folder = data_dir / "raw" / rig
        if not (folder.is_dir() and expand_paths([folder])):
            rigs[rig] = {"status": "no raw files", "folder": str(folder)}
            continue
        result = run_ingest([folder], rig, default_map(rig, data_dir), out_dir / "recordings" / rig)
        rigs[rig] = {"status": "ingested", "folder": str(folder), "out_dir": result["out_dir"],
                     "ingested": len(result["ingested"]), "failed": result["failed"]}
    present = available_stages()
    return {"data": str(data_dir), "out": str(out_dir), "ingest": rigs,
            "missing_stages": [s for s, ok in present.items() if not ok and s != "run"],
            "not_yet_run": [s for s, ok in present.items() if ok and s not in RUNS and s != "run"]}


def summary_text(summary: dict[str, Any]) -> str:
    lines = [f"run: data {summary['data']} -> {summary['out']}"]
    for rig, r in summary["ingest"].items():
        if r["status"] != "ingested":
            lines.append(f"  ingest {rig:8s} {r['status']} in {r['folder']}")
            continue
        lines.append(f"  ingest {rig:8s} {r['ingested']} ingested, {len(r['failed'])} failed "
                     f"-> {r['out_dir']}")
        lines += [f"    FAIL {f['error']}" for f in r["failed"]]
    if summary["missing_stages"]:
        lines.append(f"  stages still missing: {', '.join(summary['missing_stages'])}")
    if summary["not_yet_run"]:
        lines.append(f"  stages present but not yet run by `washlab run`: "
                     f"{', '.join(summary['not_yet_run'])}")
    return "\n".join(lines)


@click.command()
@click.option("--out", "out_dir", type=click.Path(path_type=Path, file_okay=False),
              default=Path("build"), show_default=True, help="Folder for every stage's outputs.")
@click.option("--data", "data_dir", type=click.Path(path_type=Path, file_okay=False), default=None,
              help="Project data folder (default: the checkout's data/).")
@json_option
@stage
def run(out_dir: Path, data_dir: Path | None, as_json: bool) -> None:
    """Run the whole chain on the shipped data (today: ingest; lists the missing stages)."""
    summary = run_available(out_dir, data_dir or PROJECT_ROOT / "data")
    emit(summary, as_json, summary_text)
    failed = [f for r in summary["ingest"].values() for f in r.get("failed", [])]
    if failed:
        raise RecordingError(None, f"{len(failed)} raw files could not be ingested")
