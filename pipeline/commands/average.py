"""`washlab average`: component-rig recordings -> averaged cycles (Section 4.2, Fig. 10a)."""
from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import click

from washlab.pipeline.cli import EXIT_BAD_INPUT, emit, json_option, output_folder, stage
from washlab.rigs.average import run_average
from washlab.rigs.signals.settings import AverageSettings
from washlab.pipeline.figures.average import plot_averaging

_SCALE = {"bushing": (180 / 3.141592653589793, "deg")}   # display units; SI elsewhere
# A removed displacement drift above this fraction of the stroke is pointed out: sensor
# drift (a laser's) and creep of the specimen cannot be told apart, and the mean level
# kept is the window's (display only; the numbers are in the cycle's provenance).
DRIFT_NOTE = 0.01
_D = AverageSettings()
_POSITIVE = click.FloatRange(min=0.0, min_open=True)
_SHARE = click.FloatRange(min=0.0, max=1.0)


def _options(fn):
    """The tolerances of AverageSettings as options (docs/averaging.md says what each is)."""
    for name, kind, help_ in reversed([
        ("min-periods", click.IntRange(min=1), "Refuse a recording with fewer complete "
                                               "steady periods."),
        ("n-phase", click.IntRange(min=8), "Points of the common phase grid."),
        ("amplitude-tol", _POSITIVE, "Half-width of the band, relative, that displacement "
                                     "and force amplitudes of a steady part stay in."),
        ("frequency-tol", _POSITIVE, "Half-width of the band, relative, of the local "
                                     "frequency of a steady part."),
        ("noise-sigmas", _POSITIVE, "A band widens to this many deviations of the "
                                    "period-to-period scatter on noisy data."),
        ("max-tol", _POSITIVE, "Refuse an excitation whose band would have to be wider "
                               "than this (relative)."),
        ("edge-sigmas", _POSITIVE, "An end period must lie within this many deviations of "
                                   "the scatter of its inner neighbours."),
        ("edge-tol", _POSITIVE, "The least edge limit (relative), and a short run's least "
                                "scatter of displacement and phase."),
        ("drift-order", click.IntRange(min=0), "Order of the polynomial drift removed from "
                                               "the period means (0: none)."),
        ("outlier-sigmas", click.FloatRange(min=0.0), "Leave values beyond this many robust "
                                                      "deviations out of a phase point (0: "
                                                      "keep all)."),
        ("max-repair-share", _SHARE, "Refuse a record whose glitch repair would change more "
                                     "than this share of a signal's samples."),
    ]):
        key = name.replace("-", "_")
        fn = click.option(f"--{name}", key, type=kind, default=getattr(_D, key),
                          show_default=True, help=help_)(fn)
    return click.option("--no-glitch-repair", "no_glitch_repair", is_flag=True,
                        help="Do not repair spikes and dropouts (the robust average still "
                             "leaves outliers out).")(fn)


@click.command("average")
@click.argument("recordings", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False, path_type=Path),
              help="Folder for the <name>.cycle.json files and their figures.")
@_options
@click.option("--no-figures", is_flag=True, help="Do not draw the averaging figures.")
@json_option
@stage
def average(recordings: tuple[Path, ...], out_dir: Path, no_figures: bool, as_json: bool,
            no_glitch_repair: bool, **tolerances: Any) -> None:
    """Average the steady periods of each RECORDING (MCAP file, or a folder of them).

    Each good recording gives OUT/<name>.cycle.json and OUT/<name>.average.png; each bad
    one is reported and the exit status is 2 if there was any. The tolerances are those of
    a pipeline file's [average] section (docs/averaging.md).
    """
    settings = AverageSettings(repair_glitches=not no_glitch_repair, **tolerances)
    with output_folder(out_dir):          # no new empty folder if every recording is refused
        summary = run_average(recordings, out_dir, settings=settings,
                              figure=None if no_figures else plot_averaging, progress=not as_json)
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
        first, last = c["steady_periods"]
        lines.append(f"  {c['name']}: {c['frequency']:.6g} Hz{said}, amplitude "
                     f"{c['amplitude'] * scale:.4g} {unit}, {c['n_periods']} periods "
                     f"(periods {first}-{last} of the recording) from "
                     f"{c['window'][0]:.4g} to {c['window'][1]:.4g} s")
        changed = c.get("samples_changed") or {}
        if c.get("spikes") or c.get("periods_left_out") or any(changed.values()):
            per_signal = ", ".join(f"{name} {n}" for name, n in changed.items())
            lines.append(f"    glitches: {c['spikes']} spike(s) repaired, {c['periods_left_out']} "
                         f"period(s) with a data dropout left out; samples changed: "
                         f"{per_signal}")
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
