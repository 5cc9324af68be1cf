"""`washlab report [BUILD_DIR] [--out FILE] [--json]`: one self-contained HTML report."""
from __future__ import annotations

from pathlib import Path

import click

from washlab.pipeline.cli import emit, json_option, stage
from washlab.pipeline.errors import PipelineInputError
from washlab.pipeline.report.build import run_report


def file_link(path: str | Path) -> str:
    """The absolute file:// address of `path`, which a terminal lets one open."""
    return Path(path).resolve().as_uri()


def _text(summary: dict) -> str:
    lines = [f"report: {file_link(summary['report'])} ({summary['bytes'] / 1e6:.2f} MB, "
             f"{summary['figures']} figures, {summary['sections_run']} of "
             f"{summary['sections_total']} sections with results)"]
    lines += [f"  {key}: {status}" for key, status in summary["sections"].items()]
    return "\n".join(lines)


@click.command()
@click.argument("build_dir", default="build", type=click.Path(file_okay=False))
@click.option("--out", "out", type=click.Path(dir_okay=False), default=None,
              help="Where to write the report (default: BUILD_DIR/report.html).")
@json_option
@stage
def report(build_dir: str, out: str | None, as_json: bool) -> None:
    """Write the HTML report of BUILD_DIR (default: build)."""

    if out is not None and not Path(out).resolve().parent.is_dir():
        raise PipelineInputError(f"--out {out}: the folder {Path(out).resolve().parent} does not "
                                 "exist; create it first (the report is written into a folder "
                                 "that is there, never one made on the way)")
    emit(run_report(build_dir, out), as_json, _text)
