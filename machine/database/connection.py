"""The parameter database: SQLite through the standard library, schema under migrations.

Every connection turns foreign keys on, uses WAL journalling (readers never block the one
writer) and waits on a busy database instead of failing. Every change runs inside
`transaction(conn)`, a `BEGIN IMMEDIATE` ... `COMMIT` block: the write lock is taken up
front, so two processes adding records at the same time queue rather than lose or
interleave work, and a failure anywhere rolls the whole change back.

The schema is an ordered list of migrations; `schema_version` records which ran. Opening a
database applies the missing ones in one transaction. Records, runs, variants, their slot
assignments and the geometry are append-only: triggers refuse UPDATE and DELETE, so a new
fit is a new record and the history stays.

A new database is made whole in a temporary file and then given its name, so a process
killed while making it leaves none rather than an empty file. Opening refuses a file that
is not a healthy SQLite database (empty, foreign, or with a
page that SQLite's quick_check finds damaged) before anything is written, and a damage
found later while reading ends `open_db` with the same kind of error
(washlab.machine.database.integrity, which also keeps the checksums of runs, records,
geometry sets and variants).
"""
from __future__ import annotations

import contextlib
import functools
import os
import sqlite3
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path

from washlab.machine.database.integrity import (CHECKED, check_columns, check_file, check_pages, damaged,
                                                fill_checksums, is_corruption, table_columns)
from washlab.machine.errors import MachineInputError
from washlab.machine.model.spec import BODY_NAMES, SLOT_FAMILIES
from washlab.rigs.fileio import temporary_path

DEFAULT_DB = Path("build/params.db")
BUSY_TIMEOUT_S = 60.0


@dataclass(frozen=True)
class Migration:
    version: int
    description: str
    statements: tuple[str, ...]
    apply: Callable[[sqlite3.Connection], None] | None = None   # after the statements


def _widen_run_kinds(before: tuple[str, ...], added: str, version: int) -> Callable[[sqlite3.Connection], None]:
    """A migration step that widens the CHECK on runs.kind from the kinds `before` to admit
    `added` as well. SQLite cannot ALTER a CHECK constraint, and rebuilding `runs` would
    break the foreign keys of every record; this is the in-place schema edit the SQLite
    documentation gives for changes that leave the stored data valid (section "Making Other
    Kinds Of Table Schema Changes" of its ALTER TABLE page)."""
    def quoted(kinds):
        return ", ".join(f"'{k}'" for k in kinds)
    old = f"CHECK (kind IN ({quoted(before)}))"
    new = f"CHECK (kind IN ({quoted(before + (added,))}))"

    def apply(conn: sqlite3.Connection) -> None:
        sql = conn.execute("SELECT sql FROM sqlite_master WHERE type = 'table' AND name = 'runs'").fetchone()[0]
        if old not in sql:
            raise MachineInputError(f"schema migration {version}: the runs table does not have the "
                                    f"expected {old}")
        schema = conn.execute("PRAGMA schema_version").fetchone()[0]
        conn.execute("PRAGMA writable_schema = ON")
        try:
            conn.execute("UPDATE sqlite_master SET sql = replace(sql, ?, ?) "
                         "WHERE type = 'table' AND name = 'runs'", (old, new))
            conn.execute(f"PRAGMA schema_version = {int(schema) + 1}")
        finally:
            conn.execute("PRAGMA writable_schema = OFF")
        if conn.execute("PRAGMA integrity_check").fetchone()[0] != "ok":
            raise MachineInputError(f"schema migration {version} left the database inconsistent")
    return apply


# 4: records completed from a base variant (machine/database/merge.py)
_allow_merge_runs = _widen_run_kinds(("machine_file", "fit"), "merge", 4)
# 5: xi (Eq. 23) identified by validation against a machine-rig run (washlab validate --identify)
_allow_validation_runs = _widen_run_kinds(("machine_file", "fit", "merge"), "validation", 5)
# 6: effects the machine-level loop accepted (washlab loop --recording --write-variant)
_allow_loop_runs = _widen_run_kinds(("machine_file", "fit", "merge", "validation"), "loop", 6)
# 7: a machine updated against modal data (washlab update; machine/database/updates.py)
_allow_update_runs = _widen_run_kinds(("machine_file", "fit", "merge", "validation", "loop"), "update", 7)


def _fill_checksums(conn: sqlite3.Connection) -> None:
    """Migration 8: the checksum of every row written before it (the append-only UPDATE
    trigger is lifted for this one change, inside the migration's transaction)."""
    for table in CHECKED:
        conn.execute(f"DROP TRIGGER IF EXISTS {table}_no_update")
        fill_checksums(conn, table)
        conn.execute(_append_only(table)[0])


def _append_only(table: str) -> tuple[str, str]:
    return (
        f"CREATE TRIGGER {table}_no_update BEFORE UPDATE ON {table} "
        f"BEGIN SELECT RAISE(ABORT, '{table} are append-only: add a new row instead'); END",
        f"CREATE TRIGGER {table}_no_delete BEFORE DELETE ON {table} "
        f"BEGIN SELECT RAISE(ABORT, '{table} are append-only: rows cannot be deleted'); END",
    )


_COMPONENT_SLOTS = tuple(
    f"INSERT INTO slots (name, kind, family) VALUES ('{slot}', 'component', '{family}')"
    for slot, family in SLOT_FAMILIES.items())
_BODY_SLOTS = tuple(
    f"INSERT INTO slots (name, kind, family) VALUES ('{body}', 'body', 'body')" for body in BODY_NAMES)

APPEND_ONLY_TABLES = ("slots", "runs", "records", "record_params", "variants", "assignments",
                      "geometry_sets", "points", "assumptions")

# 6: a variant's machine-level loop effects, in the order the loop accepted them (each a
# record of family "loop_effect"; washlab.machine.loop.variant applies them)
_VARIANT_EFFECTS = (
    """CREATE TABLE variant_effects (
        variant_id INTEGER NOT NULL REFERENCES variants(id),
        position INTEGER NOT NULL,
        record_id INTEGER NOT NULL REFERENCES records(id),
        PRIMARY KEY (variant_id, position))""",
) + _append_only("variant_effects")

MIGRATIONS: tuple[Migration, ...] = (
    Migration(1, "slots, runs, model records with parameters, variants and slot assignments", (
        """CREATE TABLE slots (
            name TEXT PRIMARY KEY,
            kind TEXT NOT NULL CHECK (kind IN ('component', 'body')),
            family TEXT NOT NULL)""",
        """CREATE TABLE runs (
            id INTEGER PRIMARY KEY,
            kind TEXT NOT NULL CHECK (kind IN ('machine_file', 'fit')),
            source TEXT NOT NULL,
            source_sha256 TEXT NOT NULL,
            created TEXT NOT NULL,
            washlab_version TEXT NOT NULL,
            inputs TEXT NOT NULL DEFAULT '[]',
            added TEXT NOT NULL,
            added_by TEXT NOT NULL)""",
        """CREATE TABLE records (
            id INTEGER PRIMARY KEY,
            run_id INTEGER NOT NULL REFERENCES runs(id),
            family TEXT NOT NULL,
            model TEXT NOT NULL,
            label TEXT NOT NULL DEFAULT '',
            provenance TEXT NOT NULL,
            errors TEXT NOT NULL DEFAULT '{}',
            extra TEXT NOT NULL DEFAULT '{}',
            created TEXT NOT NULL)""",
        "CREATE INDEX records_by_model ON records (family, model)",
        """CREATE TABLE record_params (
            record_id INTEGER NOT NULL REFERENCES records(id),
            position INTEGER NOT NULL,
            name TEXT NOT NULL,
            value REAL NOT NULL,
            unit TEXT NOT NULL,
            stderr REAL,
            vary INTEGER,
            PRIMARY KEY (record_id, name))""",
        """CREATE TABLE variants (
            id INTEGER PRIMARY KEY,
            name TEXT NOT NULL UNIQUE,
            parent TEXT,
            note TEXT NOT NULL DEFAULT '',
            created TEXT NOT NULL)""",
        """CREATE TABLE assignments (
            variant_id INTEGER NOT NULL REFERENCES variants(id),
            slot TEXT NOT NULL REFERENCES slots(name),
            record_id INTEGER REFERENCES records(id),
            PRIMARY KEY (variant_id, slot))""",
    ) + _COMPONENT_SLOTS),
    Migration(2, "geometry (points of Table 8, assumptions) per variant; Table 4 bodies as slots", (
        """CREATE TABLE geometry_sets (
            id INTEGER PRIMARY KEY,
            run_id INTEGER NOT NULL REFERENCES runs(id),
            name TEXT NOT NULL,
            source TEXT NOT NULL DEFAULT '',
            created TEXT NOT NULL)""",
        """CREATE TABLE points (
            geometry_id INTEGER NOT NULL REFERENCES geometry_sets(id),
            position INTEGER NOT NULL,
            name TEXT NOT NULL,
            x REAL NOT NULL, y REAL NOT NULL, z REAL NOT NULL,
            PRIMARY KEY (geometry_id, name))""",
        """CREATE TABLE assumptions (
            geometry_id INTEGER NOT NULL REFERENCES geometry_sets(id),
            position INTEGER NOT NULL,
            name TEXT NOT NULL,
            value TEXT NOT NULL,
            unit TEXT NOT NULL,
            note TEXT NOT NULL,
            source TEXT NOT NULL,
            PRIMARY KEY (geometry_id, name))""",
        "ALTER TABLE variants ADD COLUMN geometry_id INTEGER REFERENCES geometry_sets(id)",
    ) + _BODY_SLOTS),
    Migration(3, "append-only: triggers refuse UPDATE and DELETE of history",
              tuple(s for table in APPEND_ONLY_TABLES for s in _append_only(table))),
    Migration(4, "runs of kind 'merge': fitted records completed from a base variant", (),
              apply=_allow_merge_runs),
    Migration(5, "runs of kind 'validation': xi (Eq. 23) identified against a machine-rig run", (),
              apply=_allow_validation_runs),
    Migration(6, "machine-level loop effects of variants (table variant_effects); runs of kind 'loop'",
              _VARIANT_EFFECTS, apply=_allow_loop_runs),
    Migration(7, "runs of kind 'update': a machine updated against modal data (washlab update)", (),
              apply=_allow_update_runs),
    Migration(8, "checksums (sha256), verified on read, of each run's provenance, each record's "
                 "values and parameters, each geometry set's points and assumptions and each "
                 "variant's slots and loop effects; rows written before this migration get the "
                 "checksum of their values as stored",
              tuple(f"ALTER TABLE {table} ADD COLUMN checksum TEXT" for table in CHECKED),
              apply=_fill_checksums),
)
SCHEMA_VERSION = MIGRATIONS[-1].version


def now_utc() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="seconds")



def connect(db_path, *, create: bool = False, upto: int | None = None) -> sqlite3.Connection:
    """Open the database (creating it if `create` and there is no file), migrated to the
    current schema (or to version `upto`, which the tests use to build an older database).

    An existing file is checked before anything is written to it: an empty or non-SQLite
    file, or one whose pages fail SQLite's quick_check, is refused with MachineInputError
    naming it (even with `create`: an empty file may be a truncated database)."""
    db_path = Path(db_path)
    if not db_path.exists():
        if not create:
            raise MachineInputError(f"{db_path}: no parameter database here; create it with "
                                    f"`washlab db init --db {db_path}`")
        db_path.parent.mkdir(parents=True, exist_ok=True)
        _create(db_path, upto)
    check_file(db_path)
    conn = None
    try:
        conn = sqlite3.connect(db_path, timeout=BUSY_TIMEOUT_S, isolation_level=None)
        conn.row_factory = sqlite3.Row
        conn.execute(f"PRAGMA busy_timeout = {int(BUSY_TIMEOUT_S * 1000)}")
        check_pages(conn, db_path)            # before the first write (journal mode, migrations)
        conn.execute("PRAGMA foreign_keys = ON")
        conn.execute("PRAGMA journal_mode = WAL")
        migrate(conn, upto=upto)
        check_columns(conn, db_path, schema_columns(schema_version(conn)))
    except (sqlite3.DatabaseError, MachineInputError) as exc:
        if conn is not None:
            conn.close()
        if isinstance(exc, MachineInputError):
            raise
        if is_corruption(exc):
            raise damaged(db_path, exc) from None
        raise MachineInputError(f"{db_path}: not a usable washlab parameter database: {exc}") from None
    return conn


def _create(db_path: Path, upto: int | None) -> None:
    """A new database at `db_path`, whole or not at all: migrated in a temporary file beside
    it (`.NAME.PID.tmp`, which the next `washlab run` removes if this process dies), then
    linked to its name, which does not replace a database another process made meanwhile.

    SQLite itself makes the file empty and writes its header later: a `washlab run` killed
    in between left a 0-byte params.db, which is refused (integrity.check_file), and so
    every later run stopped at the db stage."""
    tmp = temporary_path(db_path)
    tmp.unlink(missing_ok=True)
    try:
        conn = sqlite3.connect(tmp, isolation_level=None)
        try:
            conn.execute("PRAGMA journal_mode = OFF")   # no journal file: on a failure it is thrown away
            migrate(conn, upto=upto)
        finally:
            conn.close()
        with open(tmp, "rb") as fh:
            os.fsync(fh.fileno())
        try:
            os.link(tmp, db_path)
        except FileExistsError:                # made meanwhile: that one is opened
            pass
        except OSError:                        # a file system without hard links
            if not db_path.exists():
                os.replace(tmp, db_path)
    finally:
        tmp.unlink(missing_ok=True)


@functools.lru_cache(maxsize=None)
def schema_columns(version: int) -> dict[str, tuple[tuple, ...]]:
    """The tables and columns that the migrations up to `version` make (built once, in
    memory): what `connect` expects of a database of that version."""
    mem = sqlite3.connect(":memory:", isolation_level=None)
    try:
        mem.row_factory = sqlite3.Row
        migrate(mem, upto=version)
        return table_columns(mem)
    finally:
        mem.close()


@contextlib.contextmanager
def open_db(db_path, *, create: bool = False, upto: int | None = None) -> Iterator[sqlite3.Connection]:
    """`connect`, closed at the end; a damaged page met while reading (one quick_check did
    not see) is a MachineInputError naming the file, not an sqlite3 traceback."""
    conn = connect(db_path, create=create, upto=upto)
    try:
        yield conn
    except sqlite3.DatabaseError as exc:
        if is_corruption(exc):
            raise damaged(db_path, exc) from None
        raise
    finally:
        conn.close()


@contextlib.contextmanager
def transaction(conn: sqlite3.Connection) -> Iterator[sqlite3.Connection]:
    """One atomic change: BEGIN IMMEDIATE (take the write lock now), COMMIT, or ROLLBACK on
    any exception."""
    conn.execute("BEGIN IMMEDIATE")
    try:
        yield conn
    except BaseException:
        conn.execute("ROLLBACK")
        raise
    conn.execute("COMMIT")


def schema_version(conn: sqlite3.Connection) -> int:
    has = conn.execute("SELECT 1 FROM sqlite_master WHERE type = 'table' AND name = 'schema_version'").fetchone()
    if not has:
        return 0
    row = conn.execute("SELECT MAX(version) FROM schema_version").fetchone()
    return int(row[0] or 0)


def migrate(conn: sqlite3.Connection, upto: int | None = None) -> list[int]:
    """Apply the migrations the database lacks (up to `upto`), in one transaction; return the
    versions applied."""
    target = SCHEMA_VERSION if upto is None else upto
    if schema_version(conn) >= target:  # fast path, no write lock
        _refuse_newer(conn)
        return []
    applied = []
    with transaction(conn):
        conn.execute("""CREATE TABLE IF NOT EXISTS schema_version (
            version INTEGER PRIMARY KEY, description TEXT NOT NULL, applied TEXT NOT NULL)""")
        current = schema_version(conn)  # again, under the lock: another process may have migrated
        for m in MIGRATIONS:
            if current < m.version <= target:
                for statement in m.statements:
                    conn.execute(statement)
                if m.apply is not None:
                    m.apply(conn)
                conn.execute("INSERT INTO schema_version (version, description, applied) VALUES (?, ?, ?)",
                             (m.version, m.description, now_utc()))
                applied.append(m.version)
    return applied


def _refuse_newer(conn: sqlite3.Connection) -> None:
    version = schema_version(conn)
    if version > SCHEMA_VERSION:
        raise MachineInputError(f"database schema version {version} is newer than this washlab "
                                f"understands ({SCHEMA_VERSION}); upgrade washlab")


def init_db(db_path) -> dict:
    """Create the database, or migrate an existing one; the summary says which."""
    db_path = Path(db_path)
    existed = db_path.exists()
    before = 0
    if existed:           # checked like any open: an empty or damaged file is refused, not replaced
        with open_db(db_path, upto=0) as probe:
            before = schema_version(probe)
    with open_db(db_path, create=True) as conn:
        version = schema_version(conn)
        counts = table_counts(conn)
    return {"db": str(db_path), "created": not existed, "schema_version_before": before,
            "schema_version": version, "counts": counts}


def table_counts(conn: sqlite3.Connection) -> dict[str, int]:
    return {t: int(conn.execute(f"SELECT COUNT(*) FROM {t}").fetchone()[0])
            for t in ("records", "runs", "variants")}
