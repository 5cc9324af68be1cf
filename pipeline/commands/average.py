"""`washlab average`: component-rig recordings -> averaged cycles (Section 4.2, Fig. 10a)."""
from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import click

from washlab.pipeline.cli import EXIT_BAD_INPUT, emit, json_option, stage
from washlab.rigs.average import run_average
from washlab.rigs.signals.averaging import MIN_PERIODS, N_PHASE
from washlab.pipeline.figures.average import plot_averaging

_SCALE = {"bushing": (180 / 3.141592653589793, "deg")}   # display units; SI elsewhere
# A removed displacement drift above this fraction of the stroke is pointed out: sensor
# drift (a laser's) and creep of the specimen cannot be told apart, and the mean level
# kept is the window's (display only; the numbers are in the cycle's provenance).
DRIFT_NOTE = 0.01


@click.command("average")
@click.argument("recordings", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False, path_type=Path),
              help="Folder for the <name>.cycle.json files and their figures.")
@click.option("--min-periods", type=click.IntRange(min=1), default=MIN_PERIODS, show_default=True,
              help="Refuse a recording with fewer complete steady periods.")
@click.option("--n-phase", type=click.IntRange(min=8), default=N_PHASE, show_default=True,
              help="Points of the common phase grid.")
@click.option("--no-figures", is_flag=True, help="Do not draw the averaging figures.")
@json_option
@stage
def average(recordings: tuple[Path, ...], out_dir: Path, min_periods: int, n_phase: int,
            no_figures: bool, as_json: bool) -> None:
    """Average the steady periods of each RECORDING (MCAP file, or a folder of them).

    Each good recording gives OUT/<name>.cycle.json and OUT/<name>.average.png; each bad
    one is reported and the exit status is 2 if there was any.
    """
    figure = None
    if not no_figures:
        figure = plot_averaging
    summary = run_average(recordings, out_dir, min_periods=min_periods, n_phase=n_phase,
                          figure=figure, progress=True)
    for bad in summary["failed"]:
        click.echo(f"error: {bad['error']}", err=True)
    emit(summary, as_json, _text)
    if summary["failed"]:
        sys.exit(EXIT_BAD_INPUT)


def _text(summary: dict[str, Any]) -> str:
    total = summary["n_ok"] + summary["n_failed"]
    lines = [f"averaged {summary['n_ok']} of {total} recording(s) into {summary['out_dir']}"]
    for c in summary["cycles"]:
        scale, unit = _SCALE.get(c["rig"], (1e3, "mm"))
        declared = c["declared_frequency"]
        said = f" (declared {declared:.6g})" if declared is not None else ""
        lines.append(f"  {c['name']}: {c['frequency']:.6g} Hz{said}, amplitude "
                     f"{c['amplitude'] * scale:.4g} {unit}, {c['n_periods']} periods from "
                     f"{c['window'][0]:.4g} to {c['window'][1]:.4g} s")
        if c.get("spikes") or c.get("periods_left_out"):
            lines.append(f"    glitches: {c['spikes']} spike(s) repaired, {c['periods_left_out']} "
                         f"period(s) with a data dropout left out")
        drift = c.get("displacement_drift") or 0.0
        if drift > DRIFT_NOTE * 2 * c["amplitude"]:
            lines.append(f"    note: the {('angle' if c['rig'] == 'bushing' else 'displacement')} "
                         f"drifted {drift * scale:.3g} {unit} ({drift / (2 * c['amplitude']):.0%} "
                         f"of the stroke) over the window: sensor drift and creep of the "
                         f"specimen look alike, and the cycle keeps the window's mean level, so "
                         f"its absolute value (the foot law's compression) is uncertain by at "
                         f"least half that")
    if summary["failed"]:
        lines.append(f"refused {summary['n_failed']}:")
        lines.extend(f"  {bad['error']}" for bad in summary["failed"])
    return "\n".join(lines)
