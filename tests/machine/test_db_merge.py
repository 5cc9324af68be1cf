"""Fitted records completed from a base variant (machine/database/merge.py), and migrations 4 and 5."""
from __future__ import annotations

import json
import sqlite3

import pytest

from washlab.machine.database import connection as dbm
from washlab.machine.database import variants
from washlab.machine.database.merge import fitted_variant
from washlab.machine.database.records import add_fit
from washlab.machine.database.variants import import_machine, list_variants, resolve_variant
from washlab.machine.errors import MachineInputError
from washlab.machine.model.spec import PAPER_MACHINE
from washlab.machine.model.machine_file import load_machine_toml


def bushing_fit(path, K_x=1500.0, K_y=160.0):
    """A bushing fit as the fit stage writes it: K varied (measured), C held at defaults."""
    doc = {"component": "bushing", "family": "bushing", "created": "2026-12-14T10:00:00+00:00",
           "washlab_version": "0.1.0", "inputs": [{"path": "cycles/b.cycle.json", "sha256": "ab" * 32}],
           "models": {"bushing_lower": {
               "model": "bushing", "family": "bushing", "equation": "Eq. (15)",
               "params": {"K_x": {"value": K_x, "unit": "N m/rad", "stderr": 3.0, "vary": True},
                          "K_y": {"value": K_y, "unit": "N m/rad", "stderr": 1.0, "vary": True},
                          "C_x": {"value": 1.0, "unit": "N m s/rad", "stderr": None, "vary": False},
                          "C_y": {"value": 1.0, "unit": "N m s/rad", "stderr": None, "vary": False}},
               "errors": {"E_M": 0.067, "E_E": 0.95}, "success": True, "message": "ok"}}}
    path.write_text(json.dumps(doc))
    return path


@pytest.fixture
def db_with_fit(tmp_path):
    db = tmp_path / "params.db"
    dbm.init_db(db)
    import_machine(db, PAPER_MACHINE)
    added = add_fit(db, bushing_fit(tmp_path / "bushing.fit.json"))
    return db, added["records"][0]["id"]


def test_measured_values_from_the_fit_held_ones_from_the_base(db_with_fit):
    db, rid = db_with_fit
    slots = {f"strut_{s}.bushing_lower": rid for s in ("LF", "LB", "RF", "RB")}
    made = fitted_variant(db, base="paper", fitted=slots)
    assert made["created"]
    spec = resolve_variant(db, made["variant"])
    paper = load_machine_toml(PAPER_MACHINE)
    for slot in slots:
        got, base = spec.components[slot].params, paper.components[slot].params
        assert (got["K_x"], got["K_y"]) == (1500.0, 160.0)
        # Table 7: lower bushing C = 0.04 Nms/deg, held by the rig, taken from the paper
        assert got["C_x"] == pytest.approx(base["C_x"]) and got["C_x"] != 1.0
    # the other slots are the paper's
    assert spec.components["foot_LF"] == paper.components["foot_LF"]


def test_same_fits_reuse_the_variant_and_new_fits_make_a_new_one(db_with_fit, tmp_path):
    db, rid = db_with_fit
    first = fitted_variant(db, base="paper", fitted={"strut_LF.bushing_lower": rid})
    again = fitted_variant(db, base="paper", fitted={"strut_LF.bushing_lower": rid})
    assert again == {"variant": first["variant"], "created": False, "slots": ["strut_LF.bushing_lower"]}
    other = add_fit(db, bushing_fit(tmp_path / "b2.fit.json", K_x=1400.0))["records"][0]["id"]
    third = fitted_variant(db, base="paper", fitted={"strut_LF.bushing_lower": other})
    assert third["created"] and third["variant"] != first["variant"]
    assert len([v for v in list_variants(db) if v["name"].startswith("fitted-")]) == 2


def test_merged_records_and_their_variant_are_stored_together(db_with_fit, monkeypatch):
    """A failure while the variant is stored leaves no merged records behind: a `washlab run`
    killed there (tests/pipeline/test_run_fault_injection.py) stored them a second time on
    its rerun, as an extra merge run no variant used."""
    db, rid = db_with_fit
    with dbm.open_db(db) as conn:
        before = dbm.table_counts(conn)

    def fails(*args, **kwargs):
        raise RuntimeError("killed while the variant is stored")

    monkeypatch.setattr(variants, "insert_variant", fails)
    with pytest.raises(RuntimeError):
        fitted_variant(db, base="paper", fitted={"strut_LF.bushing_lower": rid})
    with dbm.open_db(db) as conn:
        assert dbm.table_counts(conn) == before
    monkeypatch.undo()
    made = fitted_variant(db, base="paper", fitted={"strut_LF.bushing_lower": rid})
    with dbm.open_db(db) as conn:
        assert dbm.table_counts(conn) == {"runs": before["runs"] + 1, "records": before["records"] + 1,
                                          "variants": before["variants"] + 1}
    assert made["created"]


def test_unknown_slot_is_refused(db_with_fit):
    db, rid = db_with_fit
    with pytest.raises(MachineInputError, match="unknown slot"):
        fitted_variant(db, base="paper", fitted={"strut_XX.bushing_lower": rid})


# a bare run of a given kind, for the migrations' CHECK on runs.kind
RUN_OF_KIND = ("INSERT INTO runs (kind, source, source_sha256, created, washlab_version, added, added_by) "
               "VALUES (?, 's', 'ff', 't', 'v', 't', 'v')")


def test_migration_4_admits_merge_runs_only(tmp_path):
    path = tmp_path / "v3.db"
    conn = dbm.connect(path, create=True, upto=3)
    insert = RUN_OF_KIND
    conn.execute(insert, ("fit",))
    with pytest.raises(sqlite3.IntegrityError):
        conn.execute(insert, ("merge",))
    conn.close()
    dbm.init_db(path)
    with dbm.open_db(path) as conn:
        conn.execute(insert, ("merge",))
        with pytest.raises(sqlite3.IntegrityError):
            conn.execute(insert, ("bogus",))
        assert [r[0] for r in conn.execute("SELECT kind FROM runs ORDER BY id")] == ["fit", "merge"]
        assert conn.execute("PRAGMA integrity_check").fetchone()[0] == "ok"


def test_migration_5_admits_validation_runs_and_keeps_older_databases(tmp_path):
    path = tmp_path / "v4.db"
    conn = dbm.connect(path, create=True, upto=4)
    insert = RUN_OF_KIND
    conn.execute(insert, ("fit",))
    conn.execute(insert, ("merge",))
    conn.execute("INSERT INTO records (run_id, family, model, provenance, created) "
                 "VALUES (1, 'bushing', 'bushing', 'fit', 't')")
    with pytest.raises(sqlite3.IntegrityError):
        conn.execute(insert, ("validation",))
    conn.close()
    s = dbm.init_db(path)
    assert (s["schema_version_before"], s["schema_version"]) == (4, dbm.SCHEMA_VERSION)
    with dbm.open_db(path) as conn:
        conn.execute(insert, ("validation",))
        with pytest.raises(sqlite3.IntegrityError):
            conn.execute(insert, ("bogus",))
        assert [r[0] for r in conn.execute("SELECT kind FROM runs ORDER BY id")] == ["fit", "merge", "validation"]
        assert conn.execute("SELECT run_id FROM records").fetchone()[0] == 1        # foreign keys intact
        assert conn.execute("PRAGMA foreign_key_check").fetchall() == []
        assert conn.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
        with pytest.raises(sqlite3.IntegrityError, match="append-only"):      # still append-only
            conn.execute("UPDATE runs SET kind = 'fit' WHERE kind = 'validation'")


def test_migration_from_version_1_reaches_validation_runs(tmp_path):
    path = tmp_path / "v1.db"
    dbm.connect(path, create=True, upto=1).close()
    dbm.init_db(path)
    with dbm.open_db(path) as conn:
        sql = conn.execute("SELECT sql FROM sqlite_master WHERE name = 'runs'").fetchone()[0]
        assert "'machine_file', 'fit', 'merge', 'validation'" in sql
        assert dbm.schema_version(conn) == dbm.SCHEMA_VERSION >= 5
