"""A variant's geometry in the database: a geometry set (the points of Table 8 and the
machine file's assumptions), stored with the checksum of its values and read back checked
(washlab.machine.database.integrity).
"""
from __future__ import annotations

import json
import sqlite3
from collections.abc import Mapping, Sequence

from washlab.machine.database.connection import now_utc
from washlab.machine.database.integrity import insert_checked, next_id, read_checked
from washlab.machine.errors import MachineInputError
from washlab.machine.model.spec import Assumption

ASSUMPTION_FIELDS = ("name", "value", "unit", "note", "source")   # value: its JSON text


def add_geometry(conn: sqlite3.Connection, *, run_id: int, name: str, source: str,
                 points: Mapping[str, Sequence[float]], assumptions: Sequence[Sequence[str]]) -> int:
    """A new geometry set (call inside a transaction); its id. `assumptions` are rows of
    ASSUMPTION_FIELDS, in order."""
    row = {"id": next_id(conn, "geometry_sets"), "run_id": run_id, "name": name, "source": source,
           "created": now_utc()}
    return insert_checked(conn, "geometry_sets", row, {
        "points": [{"position": i, "name": n, "x": x, "y": y, "z": z}
                   for i, (n, (x, y, z)) in enumerate(points.items())],
        "assumptions": [{"position": i, **dict(zip(ASSUMPTION_FIELDS, a, strict=True))}
                        for i, a in enumerate(assumptions)]})


def assumption_rows(assumptions) -> list[tuple[str, str, str, str, str]]:
    """A MachineSpec's assumptions as rows of ASSUMPTION_FIELDS."""
    return [(a.name, json.dumps(a.value), a.unit, a.note, a.source) for a in assumptions.values()]


def geometry_rows(conn: sqlite3.Connection, geometry_id: int):
    """The stored geometry set, its points and its assumptions (sqlite3 rows), checked."""
    stored = read_checked(conn, "geometry_sets", geometry_id)
    if stored is None:
        raise MachineInputError(f"no geometry set with id {geometry_id}")
    row, children = stored
    return row, children["points"], children["assumptions"]


def read_geometry(conn: sqlite3.Connection, geometry_id: int):
    """The geometry set's row, its points {name: (x, y, z)} and assumptions {name: Assumption}."""
    g, point_rows, assumption_list = geometry_rows(conn, geometry_id)
    points = {r["name"]: (float(r["x"]), float(r["y"]), float(r["z"])) for r in point_rows}
    assumptions = {}
    for r in assumption_list:
        value = json.loads(r["value"])
        value = tuple(float(v) for v in value) if isinstance(value, list) else value
        assumptions[r["name"]] = Assumption(r["name"], value, r["unit"], r["note"], r["source"])
    return g, points, assumptions
