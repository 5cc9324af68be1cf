"""Machine variants: one record per slot (the paper's "switch groups", Fig. 8) plus a
geometry set (points, assumptions), and their assembly into a MachineSpec.

A variant never changes once created; a changed machine is a new variant made `--from` an
old one with some slots set to other records. `resolve_variant` refuses a variant with an
empty slot, naming every one.
"""
from __future__ import annotations

import sqlite3
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from washlab.machine.database.connection import now_utc, open_db, transaction
from washlab.rigs.fileio import washlab_version
from washlab.rigs.names import safe_name
from washlab.machine.database.records import (LOOP_EFFECT_FAMILY, Record, add_record, add_run, get_record,
                                        sha256_file)
from washlab.machine.database.effect_records import add_loop_effects
from washlab.machine.database.geometry import add_geometry, assumption_rows, read_geometry
from washlab.machine.database.integrity import RESTORE, database_file, insert_checked, next_id, read_checked
from washlab.machine.errors import MachineInputError
from washlab.machine.model.effects import EffectRecord
from washlab.machine.model.machine_file import read_machine_file
from washlab.machine.model.spec import BODY_NAMES, SLOT_FAMILIES, Body, ComponentChoice, MachineSpec

ALL_SLOTS = tuple(SLOT_FAMILIES) + BODY_NAMES


def variant_row(conn: sqlite3.Connection, name: str) -> sqlite3.Row:
    """The row of variant `name`, its checksum (over its slots and loop effects) verified."""
    return _stored(conn, name)[0]


def _stored(conn: sqlite3.Connection, name: str):
    row = conn.execute("SELECT id FROM variants WHERE name = ?", (name,)).fetchone()
    if row is None:
        known = [r[0] for r in conn.execute("SELECT name FROM variants ORDER BY id")]
        raise MachineInputError(f"no variant '{name}'; the variants are: {', '.join(known) or '(none)'}")
    stored = read_checked(conn, "variants", row["id"])
    if stored is None:      # the name's index entry points at no row
        raise MachineInputError(f"{database_file(conn)}: variant '{name}': the index of variant names "
                                f"is damaged; {RESTORE}")
    return stored


def assignments(conn: sqlite3.Connection, name: str) -> dict[str, int | None]:
    """slot -> record id (None for an empty slot), for every slot, in slot order."""
    got = {r["slot"]: r["record_id"] for r in _stored(conn, name)[1]["assignments"]}
    return {slot: got.get(slot) for slot in ALL_SLOTS}


def _check_assignment(conn: sqlite3.Connection, slot: str, record_id: int) -> Record:
    srow = conn.execute("SELECT * FROM slots WHERE name = ?", (slot,)).fetchone()
    if srow is None:
        raise MachineInputError(f"unknown slot '{slot}'; the slots are: {', '.join(ALL_SLOTS)}")
    record = get_record(conn, record_id)
    if record.family != srow["family"]:
        raise MachineInputError(f"slot '{slot}' takes a '{srow['family']}' record; record {record_id} "
                                f"is {record.family}/{record.model}")
    if srow["kind"] == "body" and record.model != slot:
        raise MachineInputError(f"slot '{slot}' takes the body '{slot}'; record {record_id} is body "
                                f"'{record.model}'")
    return record


def variant_effects(conn: sqlite3.Connection, name: str) -> list[Record]:
    """The machine-level loop effect records of variant `name`, in the order accepted
    (washlab.machine.loop.variant writes them); [] for a plain variant."""
    return [get_record(conn, r["record_id"]) for r in _stored(conn, name)[1]["variant_effects"]]


def insert_variant(conn, name: str, parent: str | None, note: str, geometry_id: int | None,
                    chosen: Mapping[str, int | None], effects: list[int] = ()) -> int:
    """Check and store a new variant with the records `chosen` in its slots and its loop
    `effects` in order (call inside a transaction); its id."""
    if conn.execute("SELECT 1 FROM variants WHERE name = ?", (name,)).fetchone():
        raise MachineInputError(f"variant '{name}' exists already; variants never change: create "
                                f"a new one, e.g. --from {name}")
    if not name or not name.strip():
        raise MachineInputError("a variant needs a non-empty name")
    db_file = conn.execute("PRAGMA database_list").fetchone()[2] or None   # None: in memory
    safe_name(name, "variant", db_file)        # it names <variant>.toml
    for slot in ALL_SLOTS:
        if chosen.get(slot) is not None:
            _check_assignment(conn, slot, chosen[slot])
    for rid in effects:
        record = get_record(conn, rid)
        if record.family != LOOP_EFFECT_FAMILY:
            raise MachineInputError(f"variant '{name}': record {rid} ({record.family}/{record.model}) is not "
                                    "a machine-level loop effect")
    row = {"id": next_id(conn, "variants"), "name": name, "parent": parent, "note": note,
           "created": now_utc(), "geometry_id": geometry_id}
    return insert_checked(conn, "variants", row, {
        "assignments": [{"slot": slot, "record_id": chosen.get(slot)} for slot in ALL_SLOTS],
        "variant_effects": [{"position": i, "record_id": rid} for i, rid in enumerate(effects)]})


def create_variant(db_path, name: str, *, from_variant: str | None = None,
                   sets: Mapping[str, int] | None = None, note: str = "") -> dict[str, Any]:
    """A new variant: a copy of `from_variant` (or all slots empty and no geometry) with the
    slots of `sets` pointing at other records. One transaction."""
    with open_db(db_path) as conn, transaction(conn):
        made = add_variant(conn, name, from_variant=from_variant, sets=sets, note=note)
    return {"db": str(db_path), **made}


def add_variant(conn: sqlite3.Connection, name: str, *, from_variant: str | None = None,
                sets: Mapping[str, int] | None = None, note: str = "") -> dict[str, Any]:
    """`create_variant` inside the caller's transaction (call inside one), so that the
    records a variant is made of and the variant are stored together or not at all."""
    sets = dict(sets or {})
    unknown = [s for s in sets if s not in ALL_SLOTS]
    if unknown:
        raise MachineInputError(f"unknown slot(s) {', '.join(unknown)}; the slots are: {', '.join(ALL_SLOTS)}")
    chosen: dict[str, int | None] = {s: None for s in ALL_SLOTS}
    geometry_id = None
    effects: list[int] = []
    if from_variant is not None:
        chosen.update(assignments(conn, from_variant))
        geometry_id = variant_row(conn, from_variant)["geometry_id"]
        effects = [r.id for r in variant_effects(conn, from_variant)]   # a loop's effects stay
    chosen.update(sets)
    vid = insert_variant(conn, name, from_variant, note, geometry_id, chosen, effects)
    empty = [s for s, r in chosen.items() if r is None]
    return {"variant": name, "id": vid, "from": from_variant, "set": sets, "empty_slots": empty,
            "has_geometry": geometry_id is not None, "loop_effects": effects}


def list_variants(db_path) -> list[dict[str, Any]]:
    with open_db(db_path) as conn:
        out = []
        for (vid,) in conn.execute("SELECT id FROM variants ORDER BY id").fetchall():
            row, children = read_checked(conn, "variants", vid)
            empty = sum(r["record_id"] is None for r in children["assignments"])
            out.append({"name": row["name"], "id": row["id"], "parent": row["parent"], "note": row["note"],
                        "created": row["created"], "empty_slots": empty,
                        "has_geometry": row["geometry_id"] is not None,
                        "loop_effects": len(children["variant_effects"])})
    return out


# ---------------------------------------------------------------- assembling a MachineSpec

def resolve(conn: sqlite3.Connection, name: str) -> MachineSpec:
    row = variant_row(conn, name)
    chosen = assignments(conn, name)
    empty = [s for s, r in chosen.items() if r is None]
    problems = []
    if empty:
        problems.append(f"empty slot(s): {', '.join(empty)}")
    if row["geometry_id"] is None:
        problems.append("no geometry (points of Table 8 and assumptions): create it --from a "
                        "variant that has one")
    if problems:
        raise MachineInputError(f"variant '{name}' cannot be assembled: " + "; ".join(problems))
    g, points, assumptions = read_geometry(conn, row["geometry_id"])
    bodies, components = {}, {}
    for slot, rid in chosen.items():
        record = get_record(conn, rid)
        if slot in SLOT_FAMILIES:
            components[slot] = ComponentChoice(record.family, record.model, record.values(), record.provenance)
        else:
            bodies[slot] = Body.from_params(slot, record.values(), record.provenance)
    effects = tuple(EffectRecord(r.model, r.extra.get("level", ""), dict(r.extra.get("target") or {}),
                                 r.values(), r.id, r.label, r.extra) for r in variant_effects(conn, name))
    return MachineSpec(name, bodies, points, assumptions, components, g["source"], effects=effects)


def resolve_variant(db_path, name: str) -> MachineSpec:
    """The variant `name` as a MachineSpec (SI), its loop effects as records (not applied:
    washlab.machine.loop.apply does that); MachineInputError naming its empty slots."""
    with open_db(db_path) as conn:
        return resolve(conn, name)


# ---------------------------------------------------------------- importing a machine file

def _spec_of(conn, name: str) -> MachineSpec | None:
    try:
        return resolve(conn, name)
    except MachineInputError:
        return None


def import_machine(db_path, toml_path, *, variant: str | None = None) -> dict[str, Any]:
    """Load a machine file (data/machines/paper.toml) as a variant, in one transaction: a
    run, one record per body, per distinct component entry and per library entry, the
    geometry set, the variant's assignments, and its [[loop_effect]] entries as loop_effect
    records (washlab.machine.database.effect_records). Importing the same machine again under
    the same name changes nothing."""
    toml_path = Path(toml_path)
    mf = read_machine_file(toml_path)
    spec = mf.spec
    name = variant or spec.name
    sha = sha256_file(toml_path)
    with open_db(db_path) as conn, transaction(conn):
        if conn.execute("SELECT 1 FROM variants WHERE name = ?", (name,)).fetchone():
            existing = _spec_of(conn, name)
            if existing is not None and existing.content() == spec.content():
                return {"db": str(db_path), "file": str(toml_path), "variant": name, "unchanged": True,
                        "records": 0, "library": 0}
            raise MachineInputError(f"{toml_path}: variant '{name}' exists already with a different "
                                    f"machine; import under another name (--variant NAME)")
        run_id = add_run(conn, kind="machine_file", source=str(toml_path), source_sha256=sha,
                         created=now_utc(), version=washlab_version())
        chosen: dict[str, int] = {}
        for body in spec.bodies.values():
            chosen[body.name] = add_record(conn, run_id=run_id, family="body", model=body.name,
                                           params=body.params(), provenance=body.source or str(toml_path),
                                           label=body.name)
        for entry in mf.slot_records:
            rid = _add_entry(conn, run_id, entry, toml_path, label=", ".join(entry.slots))
            for slot in entry.slots:
                chosen[slot] = rid
        library = [_add_entry(conn, run_id, entry, toml_path, label="library") for entry in mf.library]
        effects = add_loop_effects(conn, run_id, mf.loop_effects, toml_path)   # [[loop_effect]], in order
        gid = add_geometry(conn, run_id=run_id, name=spec.name, source=spec.source, points=spec.points,
                           assumptions=assumption_rows(spec.assumptions))
        insert_variant(conn, name, None, f"imported from {toml_path.name}", gid, chosen, effects)
    empty = [s for s in ALL_SLOTS if s not in chosen]
    return {"db": str(db_path), "file": str(toml_path), "sha256": sha, "variant": name,
            "unchanged": False, "run": run_id, "records": len(spec.bodies) + len(mf.slot_records),
            "library": len(library), "empty_slots": empty, "loop_effects": effects}


def _add_entry(conn, run_id: int, entry, toml_path: Path, label: str) -> int:
    extra = {"note": entry.note} if entry.note else {}
    try:
        return add_record(conn, run_id=run_id, family=entry.family, model=entry.model,
                          params=entry.params, units=entry.units, stderr=entry.stderr,
                          provenance=entry.source or str(toml_path), label=label,
                          errors=entry.errors, extra=extra)
    except MachineInputError as exc:
        raise MachineInputError(f"{toml_path}: {exc}") from None


# ---------------------------------------------------------------- looking at variants

def variant_table(db_path, name: str) -> dict[str, Any]:
    """Every slot of a variant with its record (id, model, provenance, values)."""
    with open_db(db_path) as conn:
        row = variant_row(conn, name)
        slots = {}
        for slot, rid in assignments(conn, name).items():
            slots[slot] = None if rid is None else _brief(get_record(conn, rid))
        effects = [{"id": r.id, "effect": r.model, "label": r.label, "level": r.extra.get("level"),
                    "provenance": r.provenance,
                    "params": {n: [p.value, p.unit, p.stderr] for n, p in r.params.items()}}
                   for r in variant_effects(conn, name)]
        return {"variant": name, "parent": row["parent"], "note": row["note"], "created": row["created"],
                "has_geometry": row["geometry_id"] is not None, "slots": slots, "loop_effects": effects}


def _brief(r: Record) -> dict[str, Any]:
    return {"id": r.id, "family": r.family, "model": r.model, "provenance": r.provenance,
            "E_M": r.errors.get("E_M"), "params": {n: [p.value, p.unit] for n, p in r.params.items()}}


def diff_variants(db_path, a: str, b: str) -> dict[str, Any]:
    """Two variants slot by slot: the rows where they differ, and their geometry."""
    ta, tb = variant_table(db_path, a), variant_table(db_path, b)
    rows = []
    for slot in ALL_SLOTS:
        ra, rb = ta["slots"][slot], tb["slots"][slot]
        same = (ra or {}).get("id") == (rb or {}).get("id")
        changed = []
        other_model = bool(ra and rb and ra["model"] != rb["model"])
        if not same and ra and rb and not other_model:
            changed = [n for n in ra["params"] if ra["params"][n] != rb["params"].get(n)]
        rows.append({"slot": slot, "same": same, "a": ra, "b": rb, "other_model": other_model,
                     "changed_params": changed})
    with open_db(db_path) as conn:
        ga, gb = (variant_row(conn, v)["geometry_id"] for v in (a, b))
    ea = [e["id"] for e in ta["loop_effects"]]
    eb = [e["id"] for e in tb["loop_effects"]]
    return {"a": a, "b": b, "rows": rows, "differing_slots": [r["slot"] for r in rows if not r["same"]],
            "same_geometry": ga == gb, "same_loop_effects": ea == eb,
            "loop_effects": {"a": ta["loop_effects"], "b": tb["loop_effects"]}}
