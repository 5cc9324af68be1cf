"""Machines as the stages use them: from a machine file or a database variant, effects applied.

A machine file or variant may carry effects of the machine-level loop as records
(washlab.machine.model.effects); `load_machine` gives the machine with them applied
(washlab.machine.loop.apply), ready to be simulated or linearised. `evaluate_point` is the
unit of work of the validation identification (Eq. 23): one simulation and its E_M for
one xi, plain JSON in and out, so that Dask workers can run it.
"""
from __future__ import annotations

import functools
import time
from pathlib import Path

import numpy as np

from washlab.machine.database.variants import resolve_variant
from washlab.machine.errors import MachineInputError
from washlab.machine.loop.apply import applied
from washlab.machine.model.machine_file import load_machine_toml
from washlab.machine.model.spec import MachineSpec
from washlab.machine.validation.compare import compare, with_xi
from washlab.machine.validation.envelope import residual_vector
from washlab.rigs.fileio import sha256_file


def load_machine(machine_file: str | None = None, db: str | None = None,
                 variant: str | None = None) -> MachineSpec:
    """The machine of `machine_file`, or of `variant` in the database `db`, with its loop
    effects applied. Cached per process and file content (a Dask worker evaluates many
    points of one machine; an edited file is read again): callers must not change the spec
    they get (MachineSpec copies are made with dataclasses.replace)."""
    source = machine_file or db
    digest = sha256_file(source) if source and Path(source).is_file() else None
    return _load(machine_file, db, variant, digest)


@functools.lru_cache(maxsize=4)
def _load(machine_file, db, variant, digest) -> MachineSpec:
    if machine_file:
        return applied(load_machine_toml(machine_file))
    return applied(resolve_variant(db, variant))


def machine_of_source(source: dict) -> MachineSpec:
    """The machine of a study's carrier source {"machine": path} or {"db": path, "variant":
    name}, effects applied; MachineInputError naming a file that does not exist."""
    if "machine" in source:
        path = Path(source["machine"])
        if not path.is_file():
            raise MachineInputError(f"machine file {path} does not exist")
        return load_machine(str(path))
    db = Path(source["db"])
    if not db.is_file():
        raise MachineInputError(f"parameter database {db} does not exist")
    return load_machine(db=str(db), variant=source["variant"])


def evaluate_point(point: dict) -> dict:
    """One identification simulation: point = {"xi": {name: SI value}, "db", "variant"
    (or "machine_file"), "recording", "scenario_file", "step", "end"}; returns E_D, E_F,
    E_M and the simulation's wall and CPU time (process time of the worker); with
    "residual_grid": [t0, t1, n] also "residual", the contour residual vector on that time
    grid (`washlab.machine.validation.envelope.residual_vector`). Module level, so Dask
    workers can import it."""
    spec = load_machine(point.get("machine_file"), point.get("db"), point.get("variant"))
    t0, c0 = time.perf_counter(), time.process_time()
    out = compare(with_xi(spec, point["xi"]), point["recording"], scenario_file=point.get("scenario_file"),
                  step=float(point["step"]), end=point.get("end"))
    e = out["errors"]
    result = {"E_D": e.E_D, "E_F": e.E_F, "E_M": e.E_M, "sim_wall_s": time.perf_counter() - t0,
              "sim_cpu_s": time.process_time() - c0}
    if point.get("residual_grid"):
        t0_, t1_, n = point["residual_grid"]
        grid = np.linspace(float(t0_), float(t1_), int(n))
        result["residual"] = [float(f"{v:.6g}") for v in residual_vector(out["sim"], out["meas"], grid)]
    return result
