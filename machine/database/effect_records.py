"""A machine file's effects ([[loop_effect]] entries) stored as records of family "loop_effect".

`add_loop_effects` stores the entries that washlab.machine.model.effect_entries read, each
under its loop run (one already in the database is reused) or the machine file's own run.
"""
from __future__ import annotations

import json

from washlab.machine.database.records import LOOP_EFFECT_FAMILY, add_record, add_run
from washlab.machine.errors import MachineInputError
from washlab.machine.model.effect_entries import EffectEntry


def add_loop_effects(conn, file_run_id: int, entries: list[EffectEntry], path) -> list[int]:
    """Store the entries as loop_effect records (call inside a transaction); their ids.
    An entry with a run goes under a loop run of those fields (one already in the database
    is reused); one without, under the machine file's own run."""
    ids = []
    for e in entries:
        run_id = file_run_id if e.run is None else _loop_run(conn, e.run)
        try:
            ids.append(add_record(conn, run_id=run_id, family=LOOP_EFFECT_FAMILY, model=e.effect,
                                  params=e.params, units=e.units, stderr=e.stderr, provenance=e.source,
                                  label=e.label, errors=e.errors, extra=e.extra))
        except MachineInputError as exc:
            raise MachineInputError(f"{path}: loop effect {e.label}: {exc}") from None
    return ids


def _loop_run(conn, run: dict) -> int:
    inputs = json.dumps(run["inputs"])
    row = conn.execute("SELECT id FROM runs WHERE kind = 'loop' AND source = ? AND source_sha256 = ? AND "
                       "created = ? AND washlab_version = ? AND inputs = ? ORDER BY id",
                       (run["source"], run["source_sha256"], run["created"], run["washlab_version"],
                        inputs)).fetchone()
    if row is not None:
        return int(row[0])
    return add_run(conn, kind="loop", source=run["source"], source_sha256=run["source_sha256"],
                   created=run["created"], version=run["washlab_version"], inputs=run["inputs"])
