"""The parameter database: schema and migrations, append-only history, refusal of bad
records, the paper variant's round trip, variants and empty slots, fit import, and two
processes writing at once."""
from __future__ import annotations

import json
import sqlite3
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from db_damage import insert_old_fit_record
from washlab.components.registry import get_model
from washlab.machine.database import connection as dbm
from washlab.machine.database.export import export_variant
from washlab.machine.database.records import add_fit, add_record, get_record, list_records, sha256_file
from washlab.machine.database.variants import (create_variant, diff_variants, import_machine, resolve_variant)
from washlab.machine.errors import MachineInputError
from washlab.machine.model.spec import BODY_NAMES, SLOT_FAMILIES
from washlab.machine.model.machine_file import load_machine_toml

PAPER = Path(__file__).resolve().parents[2] / "data" / "machines" / "paper.toml"


def fit_doc(component="strut", models=("iwan", "haversine"), scale=1.1, bad=None) -> dict:
    """A fit-stage result in the form of contracts.md, with values from the registry."""
    out = {"component": component, "family": "strut_damper", "created": "2026-12-14T10:00:00+00:00",
           "washlab_version": "0.1.0",
           "inputs": [{"path": "cycles/strut_7p5Hz.cycle.json", "sha256": "ab" * 32},
                      {"path": "cycles/strut_13Hz.cycle.json", "sha256": "cd" * 32}],
           "models": {}}
    for name in models:
        spec = get_model("strut_damper", name)
        params = {p.name: {"value": p.default * scale, "unit": p.unit, "stderr": 0.01 * abs(p.default),
                           "vary": p.vary} for p in spec.params}
        out["models"][name] = {
            "model": name, "family": "strut_damper", "equation": spec.equation, "params": params,
            "companions": {"strut_spring": {"model": "strut_spring", "family": "strut_spring", "params": {
                "k_s": {"value": 2950.0, "unit": "N/m", "stderr": 12.0, "vary": True},
                "z0": {"value": 0.110, "unit": "m", "stderr": None, "vary": False}}}},
            "rig_params": {"offset": {"value": 0.4, "unit": "N", "stderr": 0.1, "vary": True}},
            "errors": {"E_M": 0.09, "E_E": 0.05, "E_j": {"strut_7p5Hz": 0.08}, "E_E_j": {}, "loo_E_M": None},
            "correlations": {"F0|C": -0.4}, "nfev": 42, "success": True, "message": "ok"}
    if bad:
        bad(out)
    return out


def write_fit(path: Path, doc: dict) -> Path:
    path.write_text(json.dumps(doc), encoding="utf-8")
    return path


@pytest.fixture
def paper_db(tmp_path):
    path = tmp_path / "params.db"
    dbm.init_db(path)
    import_machine(path, PAPER)
    return path


def count(path, table) -> int:
    with dbm.open_db(path) as conn:
        return conn.execute(f"SELECT COUNT(*) FROM {table}").fetchone()[0]


# ---------------------------------------------------------------- schema

def test_init_creates_current_schema_with_wal_and_foreign_keys(tmp_path):
    path = tmp_path / "new" / "params.db"
    s = dbm.init_db(path)
    assert (s["created"], s["schema_version_before"], s["schema_version"]) == (True, 0, dbm.SCHEMA_VERSION)
    with dbm.open_db(path) as conn:
        assert conn.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
        assert conn.execute("PRAGMA foreign_keys").fetchone()[0] == 1
        assert [r[0] for r in conn.execute("SELECT version FROM schema_version ORDER BY version")] == \
            [m.version for m in dbm.MIGRATIONS]
        with pytest.raises(sqlite3.IntegrityError):  # foreign keys are enforced
            conn.execute("INSERT INTO records (run_id, family, model, provenance, created) "
                         "VALUES (999, 'foot', 'foot_linear', 'x', 'now')")
    assert dbm.init_db(path)["created"] is False


def test_missing_or_foreign_database_is_refused(tmp_path):
    with pytest.raises(MachineInputError, match="no parameter database"):
        resolve_variant(tmp_path / "none.db", "paper")
    junk = tmp_path / "junk.db"
    junk.write_bytes(b"this is not sqlite" * 100)
    with pytest.raises(MachineInputError, match="junk.db"):
        dbm.init_db(junk)


def test_a_process_stopped_while_making_the_database_leaves_none_or_a_whole_one(tmp_path, monkeypatch):
    """Stopped right after SQLite made the file (before its first write), as a `washlab run`
    SIGKILLed when params.db appeared was (tests/pipeline/test_run_fault_injection.py): the
    next open must not find an empty file, which it refuses, but none or a database."""
    db = tmp_path / "params.db"

    def stopped(conn, path):
        raise KeyboardInterrupt

    monkeypatch.setattr(dbm, "check_pages", stopped)
    with pytest.raises(KeyboardInterrupt):
        dbm.init_db(db)
    monkeypatch.undo()
    assert dbm.init_db(db)["schema_version"] == dbm.SCHEMA_VERSION
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []


def test_migration_from_version_1_keeps_data(tmp_path):
    path = tmp_path / "old.db"
    conn = dbm.connect(path, create=True, upto=1)
    assert dbm.schema_version(conn) == 1
    insert_old_fit_record(conn)
    conn.execute("INSERT INTO variants (id, name, created) VALUES (1, 'old', '2026-01-01')")
    conn.execute("INSERT INTO assignments VALUES (1, 'strut_LF.damper', 1)")
    conn.execute("UPDATE records SET label = 'editable before version 3' WHERE id = 1")
    conn.close()

    s = dbm.init_db(path)
    assert (s["schema_version_before"], s["schema_version"]) == (1, dbm.SCHEMA_VERSION)
    with dbm.open_db(path) as conn:
        r = get_record(conn, 1)
        assert (r.model, r.params["F0"].value, r.params["F0"].stderr) == ("coulomb", 25.6, 0.3)
        assert {row[0] for row in conn.execute("SELECT name FROM slots WHERE kind = 'body'")} == set(BODY_NAMES)
        with pytest.raises(sqlite3.IntegrityError, match="append-only"):
            conn.execute("UPDATE records SET label = 'x' WHERE id = 1")
    with pytest.raises(MachineInputError) as err:   # the old variant lacks bodies and geometry
        resolve_variant(path, "old")
    assert "drum" in str(err.value) and "no geometry" in str(err.value)
    assert "strut_LF.damper," not in str(err.value)


def test_database_newer_than_the_code_is_refused(tmp_path):
    path = tmp_path / "future.db"
    dbm.init_db(path)
    raw = sqlite3.connect(path)
    raw.execute("INSERT INTO schema_version VALUES (?, 'from the future', 'later')", (dbm.SCHEMA_VERSION + 1,))
    raw.commit()
    raw.close()
    with pytest.raises(MachineInputError, match="newer"):
        dbm.connect(path)


# ---------------------------------------------------------------- the paper variant

def test_paper_variant_resolves_to_the_machine_file(paper_db):
    spec = resolve_variant(paper_db, "paper")
    assert spec == load_machine_toml(PAPER)
    # Table 6, right back: F0 = 27.1 N, C = 0.077 Ns/mm, alpha_sat = 12.1 mm/s (SI from the db)
    assert spec.components["strut_RB.damper"].params == pytest.approx({"F0": 27.1, "C": 77.0, "v_sat": 0.0121})
    # Table 4: housing 26.8 kg, I_h = (3.0, 3.1, 2.4) 10^6 kg mm^2
    assert spec.bodies["housing"].inertia == pytest.approx((3.0, 3.1, 2.4))
    assert spec.components["strut_RB.damper"].source == "paper, Table 6"


def test_paper_provenance_is_recorded(paper_db):
    with dbm.open_db(paper_db) as conn:
        records = list_records(conn)
        run = dict(conn.execute("SELECT * FROM runs WHERE id = 1").fetchone())
    assert run["source_sha256"] == sha256_file(PAPER)
    assert run["kind"] == "machine_file"
    provenance = {r.provenance for r in records}
    assert {"paper, Table 4", "paper, Table 5", "paper, Table 6", "paper, Table 7",
            "paper, Section 4.2"} <= provenance
    iwan = next(r for r in records if r.model == "iwan")
    assert iwan.params["k_1"].value == pytest.approx(1.6e7)       # Section 4.2: k_1 = 16000 N/mm
    assert iwan.errors["E_M"] == pytest.approx(0.085)             # Table 2: Iwan E_M = 8.5 %


def test_import_export_import_round_trip(paper_db, tmp_path):
    first = tmp_path / "paper.toml"
    export_variant(paper_db, "paper", first)
    second_db = tmp_path / "second.db"
    dbm.init_db(second_db)
    import_machine(second_db, first)
    assert resolve_variant(second_db, "paper") == resolve_variant(paper_db, "paper")
    again = tmp_path / "again.toml"
    export_variant(second_db, "paper", again)
    assert again.read_text() == first.read_text()
    assert load_machine_toml(first) == load_machine_toml(PAPER)


def test_json_export_carries_provenance(paper_db, tmp_path):
    out = tmp_path / "paper.json"
    export_variant(paper_db, "paper", out)
    doc = json.loads(out.read_text())
    rid = doc["slots"]["strut_LF.damper"]
    record = doc["records"][str(rid)]
    assert record["params"]["F0"] == {"value": 15.9, "unit": "N", "stderr": None, "vary": None}
    assert doc["runs"][str(record["run"])]["source_sha256"] == sha256_file(PAPER)
    assert doc["machine"]["points"]["Q_RF"] == pytest.approx([0.207, -0.130, 0.247])


def test_export_refuses_unknown_format_and_leaves_nothing(paper_db, tmp_path):
    with pytest.raises(MachineInputError, match="format"):
        export_variant(paper_db, "paper", tmp_path / "paper.yaml")
    assert list(tmp_path.glob("paper.yaml*")) == []


def test_reimport_is_a_no_op_and_a_changed_file_is_refused(paper_db, tmp_path):
    before = count(paper_db, "records")
    assert import_machine(paper_db, PAPER)["unchanged"] is True
    assert count(paper_db, "records") == before
    changed = tmp_path / "changed.toml"
    changed.write_text(PAPER.read_text().replace("value = 15.9", "value = 16.9"))
    with pytest.raises(MachineInputError, match="exists already"):
        import_machine(paper_db, changed)
    assert import_machine(paper_db, changed, variant="paper_b")["unchanged"] is False
    diff = diff_variants(paper_db, "paper", "paper_b")
    assert "strut_LF.damper" in diff["differing_slots"]
    row = next(r for r in diff["rows"] if r["slot"] == "strut_LF.damper")
    assert row["changed_params"] == ["F0"]


# ---------------------------------------------------------------- append-only

@pytest.mark.parametrize("sql", [
    "UPDATE records SET model = 'coulomb' WHERE id = 16",
    "DELETE FROM records WHERE id = 30",
    "UPDATE record_params SET value = 0 WHERE record_id = 16",
    "DELETE FROM record_params WHERE record_id = 16",
    "UPDATE assignments SET record_id = 17 WHERE slot = 'strut_LF.damper'",
    "DELETE FROM variants",
    "UPDATE points SET z = 0",
    "DELETE FROM assumptions",
    "UPDATE runs SET source_sha256 = 'x'",
])
def test_history_is_append_only(paper_db, sql):
    before = resolve_variant(paper_db, "paper")
    raw = sqlite3.connect(paper_db)
    with pytest.raises(sqlite3.IntegrityError, match="append-only"):
        raw.execute(sql)
    raw.close()
    assert resolve_variant(paper_db, "paper") == before


# ---------------------------------------------------------------- refused records

@pytest.mark.parametrize("family,model,params,message", [
    ("strut_damper", "haversyne", {"F0": 1.0}, "haversine"),          # lists the valid names
    ("strut_damper", "haversine", {"F0": 20.0, "C": 60.0}, "lacks parameter(s) v_sat"),
    ("strut_damper", "coulomb", {"F0": 20.0, "C": 3.0}, "no parameter(s) C"),
    ("strut_damper", "coulomb", {"F0": float("nan")}, "non-finite"),
    ("dampers", "coulomb", {"F0": 20.0}, "unknown model family"),
    ("body", "drum", {"mass": 6.68}, "lacks parameter(s)"),
    ("body", "drumm", {}, "unknown body"),
])
def test_bad_record_is_refused_and_nothing_written(paper_db, family, model, params, message):
    before = count(paper_db, "records"), count(paper_db, "record_params")
    with dbm.open_db(paper_db) as conn, pytest.raises(MachineInputError) as err:
        with dbm.transaction(conn):
            add_record(conn, run_id=1, family=family, model=model, params=params, provenance="test")
    assert message in str(err.value)
    assert (count(paper_db, "records"), count(paper_db, "record_params")) == before


def test_record_in_wrong_unit_is_refused(paper_db):
    with dbm.open_db(paper_db) as conn, pytest.raises(MachineInputError, match="takes 'N s/m'"):
        with dbm.transaction(conn):
            add_record(conn, run_id=1, family="strut_damper", model="bingham", params={"F0": 15.1, "C": 0.1},
                       units={"F0": "N", "C": "Ns/mm"}, provenance="test")


# ---------------------------------------------------------------- fit results

def test_add_fit_creates_records_with_provenance(paper_db, tmp_path):
    fit = write_fit(tmp_path / "strut.fit.json", fit_doc())
    s = add_fit(paper_db, fit)
    assert [r["label"] for r in s["records"]] == ["iwan", "iwan/strut_spring", "haversine", "haversine/strut_spring"]
    with dbm.open_db(paper_db) as conn:
        iwan = get_record(conn, s["records"][0]["id"])
        spring = get_record(conn, s["records"][1]["id"])
        run = dict(conn.execute("SELECT * FROM runs WHERE id = ?", (s["run"],)).fetchone())
    spec = get_model("strut_damper", "iwan")
    assert iwan.values() == pytest.approx({p.name: 1.1 * p.default for p in spec.params})
    assert iwan.params["c0"].stderr == pytest.approx(0.01 * spec.param("c0").default)
    assert iwan.errors["E_M"] == 0.09 and iwan.extra["correlations"] == {"F0|C": -0.4}
    assert iwan.extra["rig_params"]["offset"]["value"] == 0.4
    assert spring.values() == {"k_s": 2950.0, "z0": 0.110}
    assert spring.extra["companion_of"] == iwan.id
    assert run["source_sha256"] == sha256_file(fit)
    assert json.loads(run["inputs"])[1]["sha256"] == "cd" * 32
    assert (run["washlab_version"], run["created"]) == ("0.1.0", "2026-12-14T10:00:00+00:00")


def test_the_same_fit_file_is_added_once(paper_db, tmp_path):
    fit = write_fit(tmp_path / "strut.fit.json", fit_doc())
    first = add_fit(paper_db, fit)
    before = count(paper_db, "records"), count(paper_db, "runs")
    again = add_fit(paper_db, fit)
    assert again["unchanged"] and again["run"] == first["run"]
    assert [r["id"] for r in again["records"]] == [r["id"] for r in first["records"]]
    assert (count(paper_db, "records"), count(paper_db, "runs")) == before
    changed = write_fit(tmp_path / "strut.fit.json", fit_doc(scale=1.2))   # a new fit: new records
    assert add_fit(paper_db, changed)["unchanged"] is False
    assert count(paper_db, "records") == before[0] + 4


def _drop_param(doc):
    del doc["models"]["haversine"]["params"]["v_sat"]


def _unknown_model(doc):
    doc["models"]["haversine"]["model"] = "haversinus"


def _bad_companion(doc):
    doc["models"]["haversine"]["companions"]["strut_spring"]["params"]["k_s"]["value"] = "stiff"


@pytest.mark.parametrize("bad,message", [(_drop_param, "lacks parameter(s) v_sat"),
                                         (_unknown_model, "haversinus"),
                                         (_bad_companion, "companions.strut_spring.params.k_s")])
def test_bad_fit_adds_nothing_at_all(paper_db, tmp_path, bad, message):
    """The first model is fine, the second is not: one transaction, so nothing stays."""
    fit = write_fit(tmp_path / "strut.fit.json", fit_doc(bad=bad))
    before = count(paper_db, "records"), count(paper_db, "runs")
    with pytest.raises(MachineInputError) as err:
        add_fit(paper_db, fit)
    assert str(fit) in str(err.value) and message in str(err.value)
    assert (count(paper_db, "records"), count(paper_db, "runs")) == before


def test_unreadable_fit_file_is_refused(paper_db, tmp_path):
    broken = tmp_path / "broken.fit.json"
    broken.write_text("{ not json")
    with pytest.raises(MachineInputError, match="broken.fit.json: not valid JSON"):
        add_fit(paper_db, broken)
    no_models = write_fit(tmp_path / "empty.fit.json", fit_doc(models=()))
    with pytest.raises(MachineInputError, match="no models"):
        add_fit(paper_db, no_models)


# ---------------------------------------------------------------- variants

def test_variant_from_paper_with_a_fitted_damper(paper_db, tmp_path):
    s = add_fit(paper_db, write_fit(tmp_path / "strut.fit.json", fit_doc()))
    iwan_id = s["records"][0]["id"]
    spring_id = s["records"][1]["id"]
    create_variant(paper_db, "proto", from_variant="paper",
                   sets={"strut_LF.damper": iwan_id, "strut_LF.spring": spring_id})
    proto, paper = resolve_variant(paper_db, "proto"), resolve_variant(paper_db, "paper")
    assert proto.components["strut_LF.damper"].model == "iwan"
    assert proto.components["strut_LF.spring"].params["k_s"] == 2950.0
    assert paper.components["strut_LF.damper"].model == "haversine"     # the paper stays
    assert proto.components["strut_RB.damper"] == paper.components["strut_RB.damper"]
    assert proto.points == paper.points and proto.bodies == paper.bodies
    diff = diff_variants(paper_db, "paper", "proto")
    assert diff["differing_slots"] == ["strut_LF.spring", "strut_LF.damper"]
    rows = {r["slot"]: r for r in diff["rows"]}
    assert rows["strut_LF.spring"]["changed_params"] == ["k_s"]          # z0 stays 110 mm
    assert rows["strut_LF.damper"]["other_model"] and not rows["strut_LF.spring"]["other_model"]


@pytest.mark.parametrize("sets,message", [
    ({"strut_LF.damper": 1}, "takes a 'strut_damper' record"),     # record 1 is the drum
    ({"piston_LF": 7}, "takes the body 'piston_LF'"),               # record 7 is piston_LB
    ({"strut_LF.damper": 9999}, "no record with id 9999"),
    ({"strut_LX.damper": 16}, "unknown slot"),
])
def test_bad_assignment_is_refused(paper_db, sets, message):
    with pytest.raises(MachineInputError, match=message.replace("(", r"\(")):
        create_variant(paper_db, "bad", from_variant="paper", sets=sets)
    assert count(paper_db, "variants") == 1


def test_variant_names_are_never_reused(paper_db):
    with pytest.raises(MachineInputError, match="exists already"):
        create_variant(paper_db, "paper", from_variant="paper")


def test_variant_with_empty_slots_cannot_be_assembled(paper_db):
    s = create_variant(paper_db, "partial", sets={"strut_LF.damper": 16, "drum": 1})
    assert len(s["empty_slots"]) == len(SLOT_FAMILIES) + len(BODY_NAMES) - 2
    with pytest.raises(MachineInputError) as err:
        resolve_variant(paper_db, "partial")
    message = str(err.value)
    assert "variant 'partial' cannot be assembled" in message
    for slot in s["empty_slots"]:
        assert slot in message
    assert "strut_LF.damper," not in message and " drum," not in message


# ---------------------------------------------------------------- two processes at once

WORKER = textwrap.dedent("""
    import sys, pathlib
    from washlab.machine.database.records import add_fit
    db, fit, n = sys.argv[1], sys.argv[2], int(sys.argv[3])
    text = pathlib.Path(fit).read_text()
    copies = []
    for i in range(n):   # distinct results (an identical fit file is added once only)
        copies.append(pathlib.Path(f"{fit}.{i}.json"))
        copies[-1].write_text(text.replace('"nfev": 42', f'"nfev": {i}'))
    print("ready", flush=True)
    for copy in copies:
        if sys.stdin.readline() != "go\\n":
            sys.exit("no go from the test")
        assert not add_fit(db, copy)["unchanged"]
        print("added", flush=True)
""")


def test_two_processes_adding_records_lose_nothing(paper_db, tmp_path):
    """Two processes add fits to one database in lock step: at each step both are let go
    together and both finish before the next, so their writes meet at every step however
    fast or slow the machine is (the handshake is over their stdin and stdout: no timing)."""
    n = 20
    fits = [write_fit(tmp_path / f"p{i}.fit.json", fit_doc(scale=1.0 + i)) for i in range(2)]
    logs = [tmp_path / f"p{i}.stderr" for i in range(2)]   # a file: a full pipe would block
    procs = []
    for f, log in zip(fits, logs):
        with log.open("w") as err:
            procs.append(subprocess.Popen([sys.executable, "-c", WORKER, str(paper_db), str(f), str(n)],
                                          stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=err,
                                          text=True))

    def hear(word):
        for p, log in zip(procs, logs):
            line = p.stdout.readline()       # blocks until the writer says it (or exits)
            assert line == f"{word}\n", (line, log.read_text())

    try:
        hear("ready")                        # both have imported washlab
        for _ in range(n):
            for p in procs:
                p.stdin.write("go\n")
                p.stdin.flush()
            hear("added")
    finally:
        for p in procs:
            p.stdin.close()
        codes = [p.wait() for p in procs]
        for p in procs:
            p.stdout.close()
    assert codes == [0, 0], [log.read_text() for log in logs]
    with dbm.open_db(paper_db) as conn:
        per_run = conn.execute("SELECT r.source, COUNT(*) FROM records JOIN runs r ON r.id = records.run_id "
                               "WHERE r.kind = 'fit' GROUP BY r.id ORDER BY r.id").fetchall()
        ids = [row[0] for row in conn.execute("SELECT id FROM records")]
    assert len(per_run) == 2 * n
    assert all(c == 4 for _, c in per_run)                      # every run complete
    assert sorted(src for src, _ in per_run) == sorted(f"{f}.{i}.json" for f in fits for i in range(n))
    assert len(ids) == len(set(ids)) == 30 + 2 * n * 4
    # the two writers interleaved: in the order they were stored, step i of both comes
    # before step i + 1 of either
    steps = [int(src.rsplit(".", 2)[-2]) for src, _ in per_run]
    assert steps == sorted(steps) and sorted(set(steps)) == list(range(n))


# ---------------------------------------------------------------- the db stage of the chain

def test_db_stage_is_idempotent_and_writes_its_outputs(tmp_path):
    from washlab.machine.database.stage import run_db

    db, out = tmp_path / "params.db", tmp_path / "db"
    fit = write_fit(tmp_path / "strut.fit.json", fit_doc())
    first = run_db(db, out, fit_files=[fit])
    assert first["imported"] and first["fits"][0]["added"] and len(first["fits"][0]["records"]) == 4
    summary = json.loads((out / "summary.json").read_text())
    # Table 6: the paper variant's LF damper is the haversine record from Table 6
    assert summary["variants"]["paper"]["strut_LF.damper"]["provenance"] == "paper, Table 6"
    assert load_machine_toml(out / "paper.toml") == load_machine_toml(PAPER)
    records = count(db, "records")
    second = run_db(db, out, fit_files=[fit])
    assert not second["imported"] and not second["fits"][0]["added"]
    assert second["fits"][0]["records"] == first["fits"][0]["records"]
    assert count(db, "records") == records
