"""Damaging a parameter database the way a disk or a copy does, for the integrity tests
(tests/machine/test_db_integrity.py, tests/pipeline/test_cmd_db_integrity.py)."""
from __future__ import annotations

import sqlite3
import struct
import tempfile
from pathlib import Path

TABLE_LEAF = 0x0D        # b-tree page type of a table's leaf page (SQLite file format, 1.6)


def quick_check(path) -> list[str]:
    """SQLite's own quick_check of `path`, through the standard library (not washlab)."""
    conn = sqlite3.connect(path)
    try:
        return [str(r[0]) for r in conn.execute("PRAGMA quick_check")]
    finally:
        conn.close()


def first_problem(report: list[str]) -> str:
    """The first problem quick_check reports, without the "*** in database main ***" line
    before it."""
    return report[0].splitlines()[-1]


def flip_a_byte_quick_check_sees(path: Path) -> tuple[int, list[str]]:
    """Flip one byte (xor 0xFF) in a table leaf page holding rows, page 2 or later, from the
    middle of the page on, at the first offset whose damage quick_check reports (as rows,
    not as an exception); return the file offset and what quick_check reports."""
    data = path.read_bytes()
    page_size = int.from_bytes(data[16:18], "big")
    page_size = 65536 if page_size == 1 else page_size
    with tempfile.TemporaryDirectory() as tmp:
        trial = Path(tmp) / "trial.db"
        for page in range(2, len(data) // page_size + 1):
            start = (page - 1) * page_size
            if data[start] != TABLE_LEAF or int.from_bytes(data[start + 3:start + 5], "big") == 0:
                continue
            for off in [*range(page_size // 2, page_size), *range(8, page_size // 2)]:
                damaged = bytearray(data)
                damaged[start + off] ^= 0xFF
                trial.write_bytes(damaged)
                try:
                    report = quick_check(trial)
                except sqlite3.DatabaseError:
                    continue
                if report != ["ok"]:
                    path.write_bytes(damaged)
                    return start + off, report
    raise AssertionError(f"{path}: no byte found whose flip quick_check reports")


def flip_a_bit_in_a_stored_float(path: Path, value: float) -> None:
    """Flip the lowest mantissa bit of the one stored copy of `value` (an 8-byte big-endian
    REAL in the file): the pages stay well-formed, the value is the next float."""
    data = bytearray(path.read_bytes())
    packed = struct.pack(">d", value)
    assert data.count(packed) == 1, f"{value!r} is stored {data.count(packed)} times in {path}"
    at = data.index(packed) + 7
    data[at] ^= 0x01
    path.write_bytes(bytes(data))


def edit_outside_washlab(path, sql: str, params=(), table: str = "record_params") -> None:
    """Change stored values with plain sqlite3, as a flipped bit would, past the append-only
    trigger (dropped and made again around the change)."""
    conn = sqlite3.connect(path)
    try:
        trigger = conn.execute("SELECT sql FROM sqlite_master WHERE type = 'trigger' AND name = ?",
                               (f"{table}_no_update",)).fetchone()[0]
        conn.execute(f"DROP TRIGGER {table}_no_update")
        conn.execute(sql, params)
        conn.execute(trigger)
        conn.commit()
    finally:
        conn.close()


def flip_a_bit_in_stored_text(path: Path, text: bytes) -> None:
    """Flip the lowest bit of the last byte of the one stored copy of `text` (say, a column
    name in the schema's CREATE TABLE statement)."""
    data = bytearray(path.read_bytes())
    assert data.count(text) == 1, f"{text!r} is stored {data.count(text)} times in {path}"
    data[data.index(text) + len(text) - 1] ^= 0x01
    path.write_bytes(bytes(data))


def insert_old_fit_record(conn: sqlite3.Connection) -> None:
    """Run 1 and record 1 (a Coulomb strut damper, F0 = 25.6 +- 0.3 N) as a database of an
    older schema held them, written with SQL as that version's washlab wrote them."""
    conn.execute("INSERT INTO runs (id, kind, source, source_sha256, created, washlab_version, added, added_by) "
                 "VALUES (1, 'fit', 'fits/strut.fit.json', 'ff', '2026-01-01', '0.0.9', '2026-01-01', '0.0.9')")
    conn.execute("INSERT INTO records (id, run_id, family, model, provenance, created) "
                 "VALUES (1, 1, 'strut_damper', 'coulomb', 'fit strut', '2026-01-01')")
    conn.execute("INSERT INTO record_params VALUES (1, 0, 'F0', 25.6, 'N', 0.3, 1)")
