"""A machine updated against modal data (washlab update) as a variant with provenance.

`store_updated_variant` compares the updated machine with its base variant slot by slot:
every slot or body whose values the update changed gets a new record (its freed values
with their standard errors, `vary` true for those, the rest the base record's), and changed
points a new geometry set (the base's assumptions plus one saying what the update moved).
The records' errors hold the residual per mode, their extra data the whole update: the
target, the free set, standard errors, correlations and what the target cannot tell apart.
All of it goes under one run of kind "update" whose inputs are the target and update files
with their sha256; one transaction. The same update again (same base, same values to 10
digits) finds its variant and changes nothing.
"""
from __future__ import annotations

import hashlib
import json
from typing import Any

from washlab.machine.database.connection import now_utc, open_db, transaction
from washlab.machine.database.geometry import ASSUMPTION_FIELDS, add_geometry, geometry_rows
from washlab.machine.database.records import add_record, add_run, get_record
from washlab.machine.database.variants import (assignments, insert_variant, resolve, variant_effects,
                                               variant_row)
from washlab.machine.errors import MachineInputError
from washlab.machine.model.spec import BODY_NAMES, SLOT_FAMILIES, MachineSpec
from washlab.rigs.fileio import washlab_version


def update_digest(base: str, setting: dict[str, float]) -> str:
    """10 hex digits naming an update by its base and its values (10 significant digits)."""
    text = json.dumps({"base": base, "setting": {k: f"{v:.10g}" for k, v in sorted(setting.items())}},
                      sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:10]


def _changes(base: MachineSpec, spec: MachineSpec) -> tuple[list[str], list[str], bool]:
    slots = [s for s in SLOT_FAMILIES if spec.components[s].params != base.components[s].params]
    bodies = [b for b in BODY_NAMES if spec.bodies[b].params() != base.bodies[b].params()]
    return slots, bodies, spec.points != base.points


def store_updated_variant(db_path, *, base: str, spec: MachineSpec, name: str, setting: dict[str, float],
                          stderr: dict[str, float | None], inputs: list[dict], source: str,
                          errors: dict[str, Any], extra: dict[str, Any], note: str) -> dict[str, Any]:
    """Store `spec` (the base variant with the values of `setting` changed) as variant `name`.

    setting / stderr: concrete address -> SI value / its standard error (None: not
    determined); inputs: the run's input files [{"path", "sha256"}]; errors: the per-mode
    residual (each new record's errors); extra: the update's result (each new record's
    extra data, under "model_update")."""
    with open_db(db_path) as conn, transaction(conn):
        base_row = variant_row(conn, base)
        base_spec = resolve(conn, base)
        slots, bodies, moved = _changes(base_spec, spec)
        if not (slots or bodies or moved):
            raise MachineInputError(f"the update changes nothing of variant '{base}'")
        if conn.execute("SELECT 1 FROM variants WHERE name = ?", (name,)).fetchone():
            if _changes(resolve(conn, name), spec) == ([], [], False) and variant_row(conn, name)["parent"] == base:
                return {"db": str(db_path), "variant": name, "base": base, "unchanged": True}
            raise MachineInputError(f"{db_path}: variant '{name}' exists already with other values; "
                                    "variants never change: give another --name")
        chosen = assignments(conn, base)
        run_id = add_run(conn, kind="update", source=source, source_sha256=update_digest(base, setting),
                         created=now_utc(), version=washlab_version(), inputs=inputs)
        provenance = f"{source}: updated from variant {base}"
        made: dict[str, int] = {}
        for slot in slots:
            made[slot] = _component_record(conn, run_id, chosen[slot], slot, spec, setting, stderr,
                                           provenance, errors, extra, made)
            chosen[slot] = made[slot]
        for body in bodies:
            b = spec.bodies[body]
            freed = {p for p in b.params() if f"{body}.{p}" in setting}
            chosen[body] = add_record(conn, run_id=run_id, family="body", model=body, params=b.params(),
                                      stderr={p: stderr.get(f"{body}.{p}") for p in freed},
                                      vary={p: p in freed for p in b.params()}, provenance=provenance,
                                      label=f"{body} (model update)", errors=errors,
                                      extra={"model_update": extra})
        geometry_id = base_row["geometry_id"]
        if moved:
            geometry_id = _geometry(conn, run_id, spec, base_row["geometry_id"], setting, source)
        vid = insert_variant(conn, name, base, note, geometry_id, chosen,
                             effects=[r.id for r in variant_effects(conn, base)])
    return {"db": str(db_path), "variant": name, "id": vid, "base": base, "unchanged": False,
            "run": run_id, "slots": slots, "bodies": bodies, "points_moved": moved,
            "records": sorted(set(made.values()))}


def _component_record(conn, run_id, base_id, slot, spec, setting, stderr, provenance, errors, extra,
                      made) -> int:
    """A record for `slot` with the updated values; slots that share a base record and get
    the same values share the new record too (the four feet, the four struts' bushings)."""
    c = spec.components[slot]
    base = get_record(conn, base_id)
    for rid in made.values():
        r = get_record(conn, rid)
        if r.extra.get("base_record") == base_id and r.values() == c.params:
            return rid
    freed = {p for p in c.params if f"{slot}.{p}" in setting}
    return add_record(conn, run_id=run_id, family=c.family, model=c.model, params=c.params,
                      units={n: p.unit for n, p in base.params.items()},
                      stderr={p: (stderr.get(f"{slot}.{p}") if p in freed else base.params[p].stderr)
                              for p in c.params},
                      vary={p: p in freed for p in c.params}, provenance=provenance,
                      label=f"{base.label} (model update)", errors=errors,
                      extra={"base_record": base_id, "model_update": extra})


def _geometry(conn, run_id: int, spec: MachineSpec, base_geometry: int, setting: dict, source: str) -> int:
    """A geometry set with the updated points and the base's assumptions, plus one entry
    saying which coordinates the update moved."""
    _, _, base_rows = geometry_rows(conn, base_geometry)
    moved = sorted(a for a in setting if a.startswith("points."))
    rows = [tuple(r[f] for f in ASSUMPTION_FIELDS) for r in base_rows] + [(
        "model_update_points", json.dumps(", ".join(moved)), "",
        f"{source}: these point coordinates are the update's values, not the base variant's "
        "(the base's assumptions above name what they were)", "washlab update")]
    return add_geometry(conn, run_id=run_id, name=spec.name, source=source, points=spec.points,
                        assumptions=rows)
