"""Options shared by the machine-model commands (simulate, eigen, verify): which machine.

A machine comes from the parameter database (`--variant NAME [--db PATH]`) or straight
from a machine file (`--machine data/machines/paper.toml`), its loop effects applied
(washlab.pipeline.machines.load_machine).
"""
from __future__ import annotations

from pathlib import Path

import click

from washlab.pipeline.errors import PipelineInputError
from washlab.pipeline.machines import load_machine

DEFAULT_DB = Path("build/params.db")


def machine_options(fn):
    fn = click.option("--machine", "machine_file", type=click.Path(dir_okay=False, path_type=Path),
                      default=None, help="Read the machine from a machine TOML file instead of the database.")(fn)
    fn = click.option("--db", "db_path", type=click.Path(dir_okay=False, path_type=Path),
                      default=DEFAULT_DB, show_default=True, help="The parameter database (SQLite).")(fn)
    fn = click.option("--variant", default=None, help="Machine variant in the parameter database.")(fn)
    return fn


def load_spec(variant: str | None, db_path: Path, machine_file: Path | None):
    """The MachineSpec chosen on the command line (exactly one of --variant, --machine)."""
    if (variant is None) == (machine_file is None):
        raise PipelineInputError("give exactly one of --variant NAME (with --db) or --machine FILE")
    if machine_file is not None:
        if not machine_file.exists():
            raise PipelineInputError(f"machine file {machine_file} does not exist")
        return load_machine(str(machine_file))
    if not db_path.exists():
        raise PipelineInputError(f"parameter database {db_path} does not exist "
                                 "(create it with `washlab db import`)")
    return load_machine(db=str(db_path), variant=variant)
