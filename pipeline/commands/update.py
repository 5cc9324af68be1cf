"""`washlab update`: a machine's free parameters identified from modal data (model updating).

    washlab update data/updates/appendix_a.toml --machine data/machines/paper.toml --out build/update
    washlab update my_survey.toml --variant mine --db build/params.db --out build/update --write-variant
"""
from __future__ import annotations

from pathlib import Path

import click

from washlab.pipeline.cli import emit, json_option, stage
from washlab.pipeline.commands.machine_options import DEFAULT_DB
from washlab.pipeline.errors import PipelineInputError
from washlab.pipeline.stages.update import run_update


@click.command()
@click.argument("update_file", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--machine", "machine_file", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="The base machine: a machine TOML file (e.g. data/machines/paper.toml).")
@click.option("--variant", default=None, help="The base machine: a variant of --db.")
@click.option("--db", "db_path", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help=f"The parameter database (SQLite) of --variant and --write-variant [default: {DEFAULT_DB}].")
@click.option("--out", "out_dir", default=Path("build/update"), show_default=True,
              type=click.Path(file_okay=False, path_type=Path), help="Writes OUT/update.json.")
@click.option("--write-variant", is_flag=True,
              help="Store the updated machine as a variant of --db (a --machine file is imported first).")
@click.option("--variant-name", "name", default=None,
              help="Name of the new variant (default: <base>+update:<update name>).")
@click.option("--workers", default=2, show_default=True, type=click.IntRange(min=0),
              help="Local Dask workers for the linearisations (0: no Dask, in this process).")
@click.option("--scheduler", default=None, help="Address of a running Dask scheduler (tcp://host:8786).")
@click.option("--quiet", is_flag=True, help="No progress bars.")
@json_option
@stage
def update(update_file, machine_file, variant, db_path, out_dir, write_variant, name, workers, scheduler, quiet,
           as_json) -> None:
    """Update a machine's free parameters against modal data (natural frequencies, mode shapes or a published system matrix)."""

    if not update_file.exists():
        raise PipelineInputError(f"update file {update_file} does not exist")
    if machine_file is not None and not machine_file.exists():
        raise PipelineInputError(f"machine file {machine_file} does not exist")
    if (variant is not None or write_variant) and db_path is None:
        db_path = DEFAULT_DB
    if variant is not None and not db_path.exists():
        raise PipelineInputError(f"parameter database {db_path} does not exist (create it with `washlab db import`)")
    s = run_update(update_file, out_dir=out_dir, machine_file=machine_file, db_path=db_path, variant=variant,
                   store=write_variant, name=name, workers=workers, scheduler=scheduler,
                   progress=not (quiet or as_json))
    emit(s, as_json, _text)


def _text(s: dict) -> str:
    lines = [f"update {s['update']} of {s['base']['machine']} against {s['target']['name']}: "
             f"{s['iterations']} iterations, {s['evaluations']} linearisations, "
             f"{'converged' if s['converged'] else 'NOT converged'} ({s['wall_s']:.0f} s)",
             f"{'parameter':<24} {'start':>11} {'updated':>11} {'stderr':>10}  unit"]
    ident = s["identifiability"]["parameters"]
    for label, v in s["shown"].items():
        se = v["stderr"]
        flag = "" if ident[label]["identifiable"] else "  not identifiable"
        flag += "  at its bound" if label in s["at_bound"] else ""
        lines.append(f"{label:<24} {v['start']:11.4g} {v['value']:11.4g} "
                     f"{'-' if se is None else format(se, '10.3g'):>10}  {v['unit']}{flag}")
    lines.append(f"{'':4}{'quantity':<16} {'target':>8} {'start':>8} {'updated':>8} {'ratio':>6}")
    for row0, row in zip(s["start"]["modes"], s["modes"]):
        if "target_hz" in row:
            lines.append(f"{row['mode']:>4} {row['quantity']:<15} {row['target_hz']:8.2f} {row0['model_hz']:8.2f} "
                         f"{row['model_hz']:8.2f} {row['ratio']:6.3f}")
    lines.append(f"largest frequency error {s['max_frequency_error']:.1%}; RMS residual {s['start']['rms_residual']:.2f} "
                 f"-> {s['rms_residual']:.2f} stated uncertainties")
    pairs = s["identifiability"]["cannot_tell_apart"]
    if pairs:
        lines.append("cannot tell apart: " + "; ".join(f"{a} and {b} (correlation {c:+.3f})" for a, b, c in pairs))
    if s.get("stored"):
        st = s["stored"]
        lines.append(f"variant {st['variant']}" + (" (unchanged)" if st.get("unchanged") else
                                                   f" stored; machine file {st['exported']}"))
    lines.append(f"wrote {s['out']}")
    return "\n".join(lines)
