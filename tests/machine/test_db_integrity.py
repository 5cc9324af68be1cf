"""A damaged parameter database (issue 19, item 4): an empty or foreign file and a damaged
page are refused on open, naming the file and leaving it as it was; a value changed under
SQLite's nose (a flipped bit, an edit outside washlab) fails its record's checksum on
read; a database of the schema before the checksums migrates and verifies."""
from __future__ import annotations

import json
import math
import sqlite3
from pathlib import Path

import pytest

from db_damage import (edit_outside_washlab, first_problem, flip_a_bit_in_a_stored_float,
                       flip_a_bit_in_stored_text, flip_a_byte_quick_check_sees, insert_old_fit_record,
                       quick_check)
from washlab.machine.database import connection as dbm
from washlab.machine.database import integrity
from washlab.machine.database.export import export_variant
from washlab.machine.database.merge import fitted_variant
from washlab.machine.database.records import add_fit, add_record, add_run, get_record, list_records
from washlab.machine.database.variants import create_variant, import_machine, resolve_variant
from washlab.machine.errors import MachineInputError

PAPER = Path(__file__).resolve().parents[2] / "data" / "machines" / "paper.toml"
F0 = 21.123456789012345       # a value stored once, to find its bytes in the file


@pytest.fixture
def paper_db(tmp_path):
    path = tmp_path / "params.db"
    dbm.init_db(path)
    import_machine(path, PAPER)
    return path


def add_damper(path, f0=F0) -> int:
    with dbm.open_db(path) as conn, dbm.transaction(conn):
        run = add_run(conn, kind="fit", source="fits/strut.fit.json", source_sha256="ab" * 32,
                      created="2026-12-14T10:00:00+00:00", version="0.1.0")
        return add_record(conn, run_id=run, family="strut_damper", model="haversine",
                          params={"F0": f0, "C": 65.0, "v_sat": 0.013}, units={"F0": "N"},
                          stderr={"F0": 0.2, "C": None}, vary={"F0": True, "C": True, "v_sat": False},
                          provenance="fit strut.fit.json", label="haversine", errors={"E_M": 0.12})


def every_open(path):
    """Each way washlab opens a database: readers, writers, and init."""
    yield "connect", lambda: dbm.connect(path)
    yield "init_db", lambda: dbm.init_db(path)
    yield "resolve_variant", lambda: resolve_variant(path, "paper")
    yield "create_variant", lambda: create_variant(path, "x", from_variant="paper")
    yield "add_damper", lambda: add_damper(path)


# ---------------------------------------------------------------- on open: the file

@pytest.mark.parametrize("content, message", [
    (b"", "the file is empty (0 bytes)"),
    (b"no database here\n" * 20, "not an SQLite database"),
    (b"SQLite format 3\x00\x10\x00", "shorter than an SQLite header"),
], ids=["empty", "foreign", "truncated"])
def test_an_empty_or_foreign_file_is_refused_by_every_open_and_left_alone(tmp_path, content, message):
    path = tmp_path / "params.db"
    path.write_bytes(content)
    for how, open_it in every_open(path):
        with pytest.raises(MachineInputError) as err:
            open_it()
        assert str(path) in str(err.value) and message in str(err.value), how
        assert path.read_bytes() == content, how
    assert sorted(p.name for p in tmp_path.iterdir()) == ["params.db"]      # no -wal, no -shm


def test_init_on_an_empty_file_says_to_restore_or_remove_it(tmp_path):
    path = tmp_path / "params.db"
    path.touch()
    with pytest.raises(MachineInputError, match="remove it and run `washlab db init") as err:
        dbm.init_db(path)
    assert "truncated" in str(err.value) and path.stat().st_size == 0
    path.unlink()
    assert dbm.init_db(path)["created"] is True        # no file: a new database, as before


# ---------------------------------------------------------------- on open: the pages

def test_a_byte_flipped_in_a_page_is_refused_by_every_open_and_nothing_is_written(paper_db):
    add_damper(paper_db)
    offset, report = flip_a_byte_quick_check_sees(paper_db)
    damaged = paper_db.read_bytes()
    assert offset >= int.from_bytes(damaged[16:18], "big")            # page 2 or later
    assert report != ["ok"] and quick_check(paper_db) == report
    for how, open_it in every_open(paper_db):
        with pytest.raises(MachineInputError) as err:
            open_it()
        text = str(err.value)
        assert str(paper_db) in text and "damaged" in text and first_problem(report) in text, how
        assert paper_db.read_bytes() == damaged, how


def test_quick_check_problems_are_named_and_a_healthy_database_passes(paper_db):
    with dbm.open_db(paper_db) as conn:
        integrity.check_pages(conn, paper_db)            # "ok": nothing raised
    flip_a_byte_quick_check_sees(paper_db)
    conn = sqlite3.connect(paper_db)
    try:
        with pytest.raises(MachineInputError, match="quick_check reports: "):
            integrity.check_pages(conn, paper_db)
    finally:
        conn.close()


@pytest.mark.parametrize("text, column, field, value", [
    (b"DEFAULT '',\n            provenance", 5, 1, "provenancd"),         # a column's name
    (b"records (\n            id INTEGER PRIMARY", 0, 5, 0),             # PRIMARX: id is no key
])
def test_a_bit_flipped_in_the_schema_text_is_refused_on_open(paper_db, text, column, field, value):
    flip_a_bit_in_stored_text(paper_db, text)
    assert quick_check(paper_db) == ["ok"]                # valid SQL still: SQLite sees nothing
    conn = sqlite3.connect(paper_db)
    assert conn.execute("PRAGMA table_info(records)").fetchall()[column][field] == value
    conn.close()
    damaged = paper_db.read_bytes()
    for how, open_it in every_open(paper_db):
        with pytest.raises(MachineInputError, match=f"{paper_db}: the database's schema is damaged .*"
                                                    "table\\(s\\) records are not"):
            open_it()
        assert paper_db.read_bytes() == damaged, how


def test_a_damage_met_while_reading_is_an_input_error_naming_the_file(paper_db):
    with pytest.raises(MachineInputError, match=f"{paper_db}: the database is damaged .*malformed"):
        with dbm.open_db(paper_db):
            err = sqlite3.DatabaseError("database disk image is malformed")
            err.sqlite_errorcode = 11                     # SQLITE_CORRUPT, as sqlite3 sets it
            raise err
    with pytest.raises(sqlite3.IntegrityError, match="append-only"):  # not damage: passed on as it is
        with dbm.open_db(paper_db) as conn:
            conn.execute("DELETE FROM records")


# ---------------------------------------------------------------- on read: the checksums

def test_the_checksum_covers_every_bit_of_a_value_and_the_types_sqlite_stores():
    row = {"id": 1, "run_id": 1, "family": "foot", "model": "m", "label": "", "provenance": "p",
           "errors": "{}", "extra": "{}", "created": "t"}
    param = {"position": 0, "name": "k", "value": 3, "unit": "N/m", "stderr": None, "vary": True}
    base = integrity.checksum("records", row, {"record_params": [param]})
    # what SQLite gives back: REAL for the int, INTEGER for the bool
    assert integrity.checksum("records", row, {"record_params": [{**param, "value": 3.0, "vary": 1}]}) == base
    assert integrity.checksum("records", row, {"record_params": [
        {**param, "value": math.nextafter(3.0, 4.0)}]}) != base            # one ulp
    assert integrity.checksum("records", {**row, "id": 2}, {"record_params": [param]}) != base
    assert integrity.checksum("records", row, {"record_params": []}) != base
    slots = [{"slot": "tub", "record_id": 2}, {"slot": "drum", "record_id": 1}, {"slot": "foot_LF", "record_id": None}]
    variant = {"id": 1, "name": "v", "parent": None, "note": "", "created": "t", "geometry_id": 1}
    same = integrity.checksum("variants", variant, {"assignments": slots})    # read back in slot order
    assert integrity.checksum("variants", variant, {"assignments": sorted(slots, key=lambda r: r["slot"])}) == same
    assert integrity.checksum("variants", variant, {"assignments": [{**slots[0], "record_id": 1}, *slots[1:]]}) != same
    text = integrity.canonical("records", row, {"record_params": [{**param, "value": 0.1}]})
    assert json.loads(text)["children"]["record_params"][0]["value"] == 0.1 and '"value":0.1' in text


def test_a_value_edited_outside_washlab_fails_its_checksum_on_read(paper_db):
    rid = add_damper(paper_db)
    with dbm.open_db(paper_db) as conn:
        assert get_record(conn, rid).params["F0"].value == F0
    edit_outside_washlab(paper_db, "UPDATE record_params SET value = ? WHERE record_id = ? AND name = 'F0'",
                         (F0 * 2, rid))
    assert quick_check(paper_db) == ["ok"]                # SQLite sees nothing wrong
    with dbm.open_db(paper_db) as conn:
        assert conn.execute("SELECT value FROM record_params WHERE record_id = ? AND name = 'F0'",
                            (rid,)).fetchone()[0] == F0 * 2
        for read in (lambda: get_record(conn, rid), lambda: list_records(conn)):
            with pytest.raises(MachineInputError) as err:
                read()
            assert f"{paper_db}: record {rid} (strut_damper/haversine)" in str(err.value)
            assert "do not match their checksum" in str(err.value)
        assert get_record(conn, 1).model == "drum"       # the other records still read


def test_a_bit_flipped_in_a_stored_value_on_disk_fails_its_checksum(paper_db, tmp_path):
    rid = add_damper(paper_db)
    flip_a_bit_in_a_stored_float(paper_db, F0)
    assert quick_check(paper_db) == ["ok"]
    with dbm.open_db(paper_db) as conn:
        stored = conn.execute("SELECT value FROM record_params WHERE record_id = ? AND name = 'F0'",
                              (rid,)).fetchone()[0]
        assert stored != F0 and abs(stored - F0) < 1e-14      # the next float: the bit flipped
        with pytest.raises(MachineInputError, match=f"record {rid} .*do not match their checksum"):
            get_record(conn, rid)


@pytest.mark.parametrize("table, sql", [
    ("record_params", "UPDATE record_params SET value = value * 1.5 WHERE record_id = "
                      "(SELECT record_id FROM assignments WHERE slot = 'strut_LF.damper') AND position = 0"),
    ("record_params", "UPDATE record_params SET unit = 'kN' WHERE record_id = 1 AND name = 'mass'"),
    ("records", "UPDATE records SET provenance = 'paper, Table 5' WHERE id = 1"),
    ("points", "UPDATE points SET z = z + 0.001 WHERE position = 0"),
    ("assumptions", "UPDATE assumptions SET value = '0.5' WHERE position = 0"),
    ("assignments", "UPDATE assignments SET record_id = (SELECT record_id FROM assignments "
                    "WHERE slot = 'strut_LB.damper') WHERE slot = 'strut_LF.damper'"),
    ("runs", "UPDATE runs SET source_sha256 = '00' || substr(source_sha256, 3) WHERE id = 1"),
])
def test_a_changed_value_of_a_variant_is_refused_on_export(paper_db, tmp_path, table, sql):
    edit_outside_washlab(paper_db, sql, table=table)
    out = tmp_path / "paper.toml"
    with pytest.raises(MachineInputError, match=f"{paper_db}: (run|record|geometry set|variant) .*checksum"):
        export_variant(paper_db, "paper", out)
    assert not out.exists()
    if table != "runs":                   # a run is provenance: the machine itself does not need it
        with pytest.raises(MachineInputError, match="checksum"):
            resolve_variant(paper_db, "paper")


def test_every_writer_stores_a_checksum_that_verifies(paper_db, tmp_path):
    """Imports, fits, merged records (washlab run's fitted variant) and an export imported
    again: every record and geometry set carries a checksum, and it verifies."""
    fit = tmp_path / "strut.fit.json"
    doc = {"component": "strut", "family": "strut_damper", "created": "2026-12-14T10:00:00+00:00",
           "washlab_version": "0.1.0", "inputs": [], "models": {"haversine": {
               "model": "haversine", "family": "strut_damper", "errors": {"E_M": 0.1},
               "params": {"F0": {"value": 22.0, "unit": "N", "stderr": 0.2, "vary": True},
                          "C": {"value": 60.0, "unit": "N s/m", "stderr": 1.0, "vary": True},
                          "v_sat": {"value": 0.02, "unit": "m/s", "stderr": None, "vary": False}}}}}
    fit.write_text(json.dumps(doc))
    rid = add_fit(paper_db, fit)["records"][0]["id"]
    merged = fitted_variant(paper_db, base="paper", fitted={"strut_LF.damper": rid})
    export_variant(paper_db, merged["variant"], tmp_path / "fitted.toml")
    import_machine(paper_db, tmp_path / "fitted.toml", variant="again")
    with dbm.open_db(paper_db) as conn:
        for table in integrity.CHECKED:
            ids = [r[0] for r in conn.execute(f"SELECT id FROM {table}")]
            assert ids and conn.execute(f"SELECT COUNT(*) FROM {table} WHERE checksum IS NULL").fetchone()[0] == 0
            for i in ids:
                assert integrity.read_checked(conn, table, i) is not None
        merged_ids = [r[0] for r in conn.execute("SELECT id FROM records WHERE run_id IN "
                                                 "(SELECT id FROM runs WHERE kind = 'merge')")]
    assert merged_ids and resolve_variant(paper_db, "again").content() == \
        resolve_variant(paper_db, merged["variant"]).content()


# ---------------------------------------------------------------- a database from before

def test_a_database_of_schema_7_migrates_and_its_rows_then_verify(tmp_path):
    path = tmp_path / "v7.db"
    conn = dbm.connect(path, create=True, upto=7)
    assert "checksum" not in [r[1] for r in conn.execute("PRAGMA table_info(records)")]
    insert_old_fit_record(conn)
    conn.execute("INSERT INTO geometry_sets (id, run_id, name, created) VALUES (1, 1, 'old', '2026-01-01')")
    conn.execute("INSERT INTO points VALUES (1, 0, 'A', 0.1, 0.2, 0.3)")
    conn.close()

    s = dbm.init_db(path)
    assert (s["schema_version_before"], s["schema_version"]) == (7, dbm.SCHEMA_VERSION)
    with dbm.open_db(path) as conn:
        description = conn.execute("SELECT description FROM schema_version WHERE version = 8").fetchone()[0]
        assert "written before this migration get the checksum" in description
        r = get_record(conn, 1)
        assert (r.model, r.params["F0"].value, r.params["F0"].stderr, r.params["F0"].vary) == \
            ("coulomb", 25.6, 0.3, True)
        assert integrity.read_checked(conn, "geometry_sets", 1) is not None
        with pytest.raises(sqlite3.IntegrityError, match="append-only"):     # the trigger is back
            conn.execute("UPDATE records SET checksum = NULL WHERE id = 1")
    edit_outside_washlab(path, "UPDATE record_params SET value = 25.7 WHERE record_id = 1")
    with pytest.raises(MachineInputError, match="record 1 .*checksum"), dbm.open_db(path) as conn:
        get_record(conn, 1)                               # a real checksum was filled in


def test_the_paper_database_of_schema_7_migrates_and_resolves_as_before(paper_db):
    before = resolve_variant(paper_db, "paper")
    conn = sqlite3.connect(paper_db)                     # back to schema 7: no checksums
    for table in integrity.CHECKED:
        conn.execute(f"ALTER TABLE {table} DROP COLUMN checksum")
    conn.execute("DELETE FROM schema_version WHERE version = 8")
    conn.commit()
    conn.close()
    assert dbm.init_db(paper_db)["schema_version_before"] == 7
    assert resolve_variant(paper_db, "paper") == before
    with dbm.open_db(paper_db) as conn:
        assert len(list_records(conn)) == conn.execute("SELECT COUNT(*) FROM records").fetchone()[0] > 20
