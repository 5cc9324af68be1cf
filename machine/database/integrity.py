"""What washlab checks before it trusts the parameter database, and the checksums of
stored values.

On open (`check_file`, then `check_pages` on the connection): an existing file must be an
SQLite database (not empty, not truncated to less than its header, starting with the
SQLite header), and SQLite's `PRAGMA quick_check` must answer "ok"; anything else is a
MachineInputError naming the file, raised before anything is written. Its tables must
then have the columns of its schema version (`check_columns`). A damaged page that
quick_check does not see shows later as SQLITE_CORRUPT while reading; `damaged` turns that
into the same kind of error.

A flipped bit inside a stored value leaves every page well-formed, so SQLite cannot see
it. Each row of the tables in CHECKED (runs, records, geometry sets, variants) therefore
carries the sha256 of its values and of its child rows (a record's parameters, a geometry
set's points and assumptions, a variant's slot assignments and loop effects), written
with the row (`insert_checked`) and compared on every read (`read_checked`). The
canonical text (`canonical`) is JSON with sorted keys and fixed separators, each value
coerced to its column's type first (a float is written as its repr, so every bit
counts), the children in the order of their position (a variant's slots: by name).
"""
from __future__ import annotations

import hashlib
import json
import sqlite3
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from washlab.machine.errors import MachineInputError

SQLITE_HEADER = b"SQLite format 3\x00"
SQLITE_HEADER_SIZE = 100          # bytes of the database header (SQLite file format, section 1.3)
QUICK_CHECK_PROBLEMS = 5          # problems shown of those quick_check reports
_CORRUPT_CODES = (11, 26)         # SQLITE_CORRUPT, SQLITE_NOTADB (primary result codes)
RESTORE = "restore it from a copy (docs/database.md, \"A damaged database\")"


# ---------------------------------------------------------------- the file and its pages

def check_file(path: Path) -> None:
    """Refuse an existing `path` that cannot be an SQLite database, before SQLite opens it
    (SQLite would take a 0-byte file for a new, empty database and write into it)."""
    try:
        size = path.stat().st_size
        with path.open("rb") as f:
            head = f.read(len(SQLITE_HEADER))
    except OSError as exc:
        raise MachineInputError(f"{path}: cannot be read as a parameter database: {exc.strerror}") from None
    if size == 0:
        raise MachineInputError(
            f"{path}: the file is empty (0 bytes): not a parameter database, perhaps a truncated "
            f"copy of one, so washlab neither reads it nor starts a new database over it; "
            f"{RESTORE}, or remove it and run `washlab db init --db {path}` to start an empty one")
    if head != SQLITE_HEADER:
        raise MachineInputError(f"{path}: not an SQLite database (the file does not start with the "
                                f"SQLite header); {RESTORE}")
    if size < SQLITE_HEADER_SIZE:
        raise MachineInputError(f"{path}: {size} bytes, shorter than an SQLite header: a truncated "
                                f"database; {RESTORE}")


def check_pages(conn: sqlite3.Connection, path) -> None:
    """SQLite's quick_check (every page's b-tree structure and records, though not whether
    the indexes agree with their tables), refused unless it answers "ok"."""
    problems = [" ".join(str(r[0]).replace("*** in database main ***", "").split())
                for r in conn.execute(f"PRAGMA quick_check({QUICK_CHECK_PROBLEMS})")]
    if problems != ["ok"]:
        raise MachineInputError(f"{path}: the database is damaged, washlab neither reads nor writes it; "
                                f"SQLite's quick_check reports: {'; '.join(problems)}; {RESTORE}")


def table_columns(conn: sqlite3.Connection) -> dict[str, tuple[tuple, ...]]:
    """Each table's columns in their order: name, declared type, NOT NULL, default, primary key."""
    tables = [r[0] for r in conn.execute("SELECT name FROM sqlite_master WHERE type = 'table' "
                                         "AND name NOT LIKE 'sqlite_%' ORDER BY name")]
    return {t: tuple(tuple(r)[1:6] for r in conn.execute(f'PRAGMA table_info("{t}")')) for t in tables}


def check_columns(conn: sqlite3.Connection, path, expected: Mapping[str, tuple[tuple, ...]]) -> None:
    """Refuse a database whose tables lack the columns of its schema version (`expected`,
    `table_columns` of a database the migrations made): a flipped byte in the schema's
    text that leaves it valid SQL, which quick_check accepts."""
    got = table_columns(conn)
    wrong = sorted(t for t, columns in expected.items() if got.get(t) != columns)
    if wrong:
        raise MachineInputError(f"{path}: the database's schema is damaged (or not washlab's): the "
                                f"columns of table(s) {', '.join(wrong)} are not those of its schema "
                                f"version; {RESTORE}")


def is_corruption(exc: sqlite3.DatabaseError) -> bool:
    """Whether `exc` says the file is damaged (not a locked database, a constraint, ...)."""
    code = getattr(exc, "sqlite_errorcode", None)
    return (code & 0xFF) in _CORRUPT_CODES if code is not None else type(exc) is sqlite3.DatabaseError


def damaged(path, exc: sqlite3.DatabaseError) -> MachineInputError:
    return MachineInputError(f"{path}: the database is damaged (SQLite: {exc}); {RESTORE}")


def database_file(conn: sqlite3.Connection) -> str:
    """The file of `conn`'s main database ("(in memory)" for none)."""
    return conn.execute("PRAGMA database_list").fetchone()[2] or "(in memory)"


# ---------------------------------------------------------------- checksums of stored values

@dataclass(frozen=True)
class Child:
    table: str
    parent_key: str                        # the column naming the parent row's id
    columns: tuple[tuple[str, type], ...]
    order: str = "position"                # the column the rows are in order of


@dataclass(frozen=True)
class Checked:
    """A table whose rows carry a `checksum` of their columns and of their children."""
    columns: tuple[tuple[str, type], ...]
    children: tuple[Child, ...]
    names: str                             # how a message names a row: str.format over it


CHECKED: dict[str, Checked] = {
    "runs": Checked(
        (("id", int), ("kind", str), ("source", str), ("source_sha256", str), ("created", str),
         ("washlab_version", str), ("inputs", str), ("added", str), ("added_by", str)),
        (), "run {id} ({kind} {source})"),
    "records": Checked(
        (("id", int), ("run_id", int), ("family", str), ("model", str), ("label", str),
         ("provenance", str), ("errors", str), ("extra", str), ("created", str)),
        (Child("record_params", "record_id", (("position", int), ("name", str), ("value", float),
                                              ("unit", str), ("stderr", float), ("vary", int))),),
        "record {id} ({family}/{model})"),
    "geometry_sets": Checked(
        (("id", int), ("run_id", int), ("name", str), ("source", str), ("created", str)),
        (Child("points", "geometry_id", (("position", int), ("name", str), ("x", float), ("y", float),
                                         ("z", float))),
         Child("assumptions", "geometry_id", (("position", int), ("name", str), ("value", str),
                                              ("unit", str), ("note", str), ("source", str)))),
        "geometry set {id} ({name})"),
    # a variant holds no values, but which record each slot takes decides the machine's
    "variants": Checked(
        (("id", int), ("name", str), ("parent", str), ("note", str), ("created", str), ("geometry_id", int)),
        (Child("assignments", "variant_id", (("slot", str), ("record_id", int)), order="slot"),
         Child("variant_effects", "variant_id", (("position", int), ("record_id", int)))),
        "variant {id} ('{name}')"),
}


def _typed(columns, row: Mapping[str, Any]) -> dict[str, Any]:
    # the type SQLite stores for the column (REAL turns an int into a float), so the text is
    # the same whether made from the values inserted or from those read back
    return {name: None if row[name] is None else kind(row[name]) for name, kind in columns}


def canonical(table: str, row: Mapping[str, Any], children: Mapping[str, Sequence[Mapping[str, Any]]]) -> str:
    """The text a checksum is taken of: the row's values and its children's, in order."""
    spec = CHECKED[table]
    doc = {"table": table, "row": _typed(spec.columns, row),
           "children": {c.table: [_typed(c.columns, r) for r in
                                  sorted(children.get(c.table, ()), key=lambda r: r[c.order])]
                        for c in spec.children}}
    return json.dumps(doc, sort_keys=True, separators=(",", ":"), ensure_ascii=True)


def checksum(table: str, row: Mapping[str, Any], children: Mapping[str, Sequence[Mapping[str, Any]]]) -> str:
    """sha256 (hex) of `canonical`: the one definition every writer and reader uses."""
    return hashlib.sha256(canonical(table, row, children).encode("ascii")).hexdigest()


def next_id(conn: sqlite3.Connection, table: str) -> int:
    """The id the next row of `table` gets (call inside a transaction, which holds the write
    lock): the id is part of the checksum, so it is chosen before the row is inserted."""
    return int(conn.execute(f"SELECT COALESCE(MAX(id), 0) + 1 FROM {table}").fetchone()[0])


def insert_checked(conn: sqlite3.Connection, table: str, row: Mapping[str, Any],
                   children: Mapping[str, Sequence[Mapping[str, Any]]]) -> int:
    """Insert `row` (with its id) and its children, the row carrying their checksum; the id."""
    spec = CHECKED[table]
    names = [n for n, _ in spec.columns]
    conn.execute(f"INSERT INTO {table} ({', '.join(names)}, checksum) VALUES ({', '.join('?' * (len(names) + 1))})",
                 [row[n] for n in names] + [checksum(table, row, children)])
    for c in spec.children:
        cols = [c.parent_key] + [n for n, _ in c.columns]
        conn.executemany(f"INSERT INTO {c.table} ({', '.join(cols)}) VALUES ({', '.join('?' * len(cols))})",
                         [[row["id"]] + [r[n] for n, _ in c.columns] for r in children.get(c.table, ())])
    return int(row["id"])


def stored_children(conn: sqlite3.Connection, table: str, row_id: int) -> dict[str, list[sqlite3.Row]]:
    return {c.table: conn.execute(f"SELECT * FROM {c.table} WHERE {c.parent_key} = ? ORDER BY {c.order}",
                                  (row_id,)).fetchall() for c in CHECKED[table].children}


def read_checked(conn: sqlite3.Connection, table: str, row_id: int
                 ) -> tuple[sqlite3.Row, dict[str, list[sqlite3.Row]]] | None:
    """The row of `table` with id `row_id` and its children, their checksum verified (None if
    there is no such row); MachineInputError naming the database and the row if the values
    read are not those written."""
    row = conn.execute(f"SELECT * FROM {table} WHERE id = ?", (int(row_id),)).fetchone()
    if row is None:
        return None
    children = stored_children(conn, table, row_id)
    try:
        ok = row["checksum"] is not None and checksum(table, row, children) == row["checksum"]
    except (TypeError, ValueError):       # a value no longer of its column's type
        ok = False
    if not ok:
        try:
            name = CHECKED[table].names.format(**dict(row))
        except (KeyError, ValueError):
            name = f"{table} row {row_id}"
        raise MachineInputError(
            f"{database_file(conn)}: {name}: the stored values do not match their checksum (a flipped "
            f"bit on disk, or a change made outside washlab), so washlab will not use them; {RESTORE}")
    return row, children


def fill_checksums(conn: sqlite3.Connection, table: str) -> int:
    """Give every row of `table` without a checksum the checksum of its values as stored
    (the migration that added the column; the table's UPDATE trigger must be off); how
    many."""
    ids = [r[0] for r in conn.execute(f"SELECT id FROM {table} WHERE checksum IS NULL ORDER BY id")]
    for row_id in ids:
        row = conn.execute(f"SELECT * FROM {table} WHERE id = ?", (row_id,)).fetchone()
        conn.execute(f"UPDATE {table} SET checksum = ? WHERE id = ?",
                     (checksum(table, row, stored_children(conn, table, row_id)), row_id))
    return len(ids)
