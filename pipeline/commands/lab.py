"""`washlab lab`: the virtual test lab (generate raw recordings from a campaign)."""
from __future__ import annotations

from pathlib import Path

import click

from washlab.pipeline.cli import emit, json_option, stage
from washlab.pipeline.stages.progress import SimulatedTime
from washlab.rigs.virtual.campaign import generate as generate_campaign
from washlab.rigs.virtual.machine.rig import generate as generate_machine_run
from washlab.rigs.virtual.effects import EFFECTS
from washlab.rigs.virtual import figures as fig


@click.group()
def lab() -> None:
    """Virtual test rigs: raw TDMS recordings from truth models, as a real rig writes them."""


@lab.command()
@click.argument("campaign")
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False, path_type=Path),
              help="Folder for the raw files (written into OUT/<rig>/).")
@click.option("--truth", "truth_path", type=click.Path(dir_okay=False, path_type=Path),
              default=None, help="Truth manifest (JSON); default OUT/<campaign>.truth.json. "
              "Keep it outside the raw data folders.")
@click.option("--quiet", is_flag=True, help="No progress bar.")
@json_option
@stage
def generate(campaign: str, out_dir: Path, truth_path: Path | None, quiet: bool,
             as_json: bool) -> None:
    """Run CAMPAIGN (a TOML file, or a name in data/campaigns/) on the virtual rigs."""

    summary = generate_campaign(campaign, out_dir, truth_path=truth_path,
                                progress=not (quiet or as_json))
    emit(summary, as_json, _generate_text)


def _generate_text(s: dict) -> str:
    rigs = ", ".join(f"{n} {rig}" for rig, n in s["recordings"].items() if n)
    effects = ", ".join(s["effects"]) or "none"
    return (f"campaign {s['campaign']} (seed {s['seed']}): {s['files']} raw files ({rigs}), "
            f"{s['bytes'] / 1e6:.1f} MB in {s['out']}\n"
            f"effects on: {effects}\ntruth manifest: {s['truth']}")


@lab.command()
@json_option
@stage
def effects(as_json: bool) -> None:
    """List the optional effects a campaign can switch on, with their parameters."""

    summary = {"effects": {
        name: {"rigs": list(spec.rigs), "doc": spec.doc,
               "params": {p.name: {"unit": p.unit, "default": p.default,
                                   "lower": p.lower, "upper": p.upper, "doc": p.doc}
                          for p in spec.params}}
        for name, spec in EFFECTS.items()}}
    emit(summary, as_json, _effects_text)


def _effects_text(s: dict) -> str:
    lines = []
    for name, e in s["effects"].items():
        params = ", ".join(f"{p}={v['default']:g} {v['unit']}" for p, v in e["params"].items())
        lines.append(f"{name} [{', '.join(e['rigs'])}]: {params}")
    return "\n".join(lines)


@lab.command()
@click.option("--raw", "raw_dir", required=True,
              type=click.Path(exists=True, file_okay=False, path_type=Path),
              help="Folder the campaign was generated into.")
@click.option("--truth", "truth_path", required=True,
              type=click.Path(exists=True, dir_okay=False, path_type=Path),
              help="The campaign's truth manifest (for the steady-state schedule).")
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False, path_type=Path),
              help="Folder for strut_loop.png and foot_loop.png.")
@click.option("--effects", "with_effects", is_flag=True,
              help="Also draw effects.png: every optional effect against the clean rig.")
@json_option
@stage
def figures(raw_dir: Path, truth_path: Path, out_dir: Path, with_effects: bool,
            as_json: bool) -> None:
    """Draw the strut and foot loops of a generated campaign (cf. Fig. 10, 12, 16-18)."""

    written = [str(p) for p in fig.loop_figures(raw_dir, truth_path, out_dir)]
    if with_effects:
        written.append(str(fig.effects_figure(out_dir / "effects.png")))
    emit({"figures": written}, as_json, lambda s: "wrote " + ", ".join(s["figures"]))


@lab.command()
@click.argument("campaign", default="machine_validation")
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False, path_type=Path),
              help="Folder for the raw file (written into OUT/machine/).")
@click.option("--truth", "truth_path", type=click.Path(dir_okay=False, path_type=Path),
              default=None, help="Truth manifest (JSON); default OUT/<campaign>.truth.json. "
              "Keep it outside the raw data folders.")
@click.option("--end", "end_time", default=None, type=click.FloatRange(min=0.0, min_open=True),
              help="Stop the run at this time (s) instead of the scenario's end.")
@click.option("--quiet", is_flag=True, help="No progress bar.")
@json_option
@stage
def machine(campaign: str, out_dir: Path, truth_path: Path | None, end_time: float | None,
            quiet: bool, as_json: bool) -> None:
    """The virtual machine rig: the truth machine's spin run (CAMPAIGN, default
    machine_validation) as raw machine-rig TDMS, seen through the sensors of Table 1."""

    with SimulatedTime("truth machine", enabled=not (quiet or as_json)) as bar:
        summary = generate_machine_run(campaign, out_dir, truth_path=truth_path, end_time=end_time,
                                       progress=bar)
    emit(summary, as_json, lambda s: (
        f"machine campaign {s['campaign']} (seed {s['seed']}): {s['simulated_s']:.1f} s of "
        f"{s['scenario']} on the truth machine in {s['wall_s']:.0f} s; wrote {s['file']} "
        f"({s['bytes'] / 1e6:.1f} MB, {len(s['channels'])} channels)\ntruth manifest: {s['truth']}"))
