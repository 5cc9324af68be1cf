"""`washlab ingest`: raw rig recordings -> one MCAP archive per recording."""
from __future__ import annotations

from pathlib import Path
from typing import Any

import click

from washlab.pipeline.cli import emit, json_option, output_folder, stage
from washlab.rigs.archive.write import ZSTD_LEVEL
from washlab.rigs.errors import RecordingError
from washlab.rigs.ingest.stage import run_ingest
from washlab.rigs.canonical import RIGS
from washlab.data import shipped



def default_map(rig: str, data_dir: Path | None = None) -> Path:
    """The shipped channel map of `rig` (data/maps/<rig>.toml); RecordingError if absent."""
    path = (data_dir or shipped()) / "maps" / f"{rig}.toml"
    if not path.is_file():
        raise RecordingError(path, f"no shipped channel map for the {rig} rig here; pass "
                                   "your own with --map FILE")
    return path


def summary_text(summary: dict[str, Any]) -> str:
    lines = [f"ingest ({summary['rig']} rig, map {summary['map']}): "
             f"{len(summary['ingested'])} ingested, {len(summary['failed'])} failed -> "
             f"{summary['out_dir']}"]
    for item in summary["ingested"]:
        lines.append(f"  ok    {Path(item['source']).name}: {len(item['signals'])} signals, "
                     f"{item['duration']:.3g} s -> {Path(item['output']).name}")
    for item in summary["failed"]:
        lines.append(f"  FAIL  {item['error']}")
    if summary.get("removed"):
        lines.append(f"  removed {len(summary['removed'])} temporary file(s) that killed runs "
                     f"left: {', '.join(Path(p).name for p in summary['removed'])}")
    return "\n".join(lines)


@click.command()
@click.argument("paths", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option("--rig", required=True, type=click.Choice(list(RIGS)), help="The rig that recorded the files.")
@click.option("--map", "map_path", type=click.Path(path_type=Path), default=None,
              help="Channel map TOML (default: the shipped data/maps/<rig>.toml).")
@click.option("--out", "out_dir", required=True, type=click.Path(path_type=Path, file_okay=False),
              help="Folder for the MCAP archives.")
@click.option("--attach-raw", is_flag=True, help="Store each original raw file in its archive too.")
@click.option("--compression-level", type=click.IntRange(-7, 22), default=ZSTD_LEVEL, show_default=True,
              help="zstd level of the archive's chunks (higher: smaller and slower; docs/raw-data.md).")
@json_option
@stage
def ingest(paths: tuple[Path, ...], rig: str, map_path: Path | None, out_dir: Path,
           attach_raw: bool, compression_level: int, as_json: bool) -> None:
    """Ingest raw recordings (TDMS, CSV + sidecar, LVM; folders expand to their files)."""
    with output_folder(out_dir):          # no new empty folder if nothing is ingested
        summary = run_ingest(list(paths), rig, map_path or default_map(rig), out_dir,
                             attach_raw=attach_raw, progress=not as_json,
                             compression_level=compression_level)
    emit(summary, as_json, summary_text)
    failed = summary["failed"]
    if failed:
        n = len(failed) + len(summary["ingested"])
        raise RecordingError(None, f"{len(failed)} of {n} raw files could not be ingested: "
                                   + "; ".join(f["error"] for f in failed))
