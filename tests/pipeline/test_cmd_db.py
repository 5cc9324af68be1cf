"""`washlab db ...` through click's CliRunner: each command's summary, its --json object,
and exit status 2 with a message on bad input."""
from __future__ import annotations

import json
from pathlib import Path

import pytest
from click.testing import CliRunner

from washlab.components.registry import get_model
from washlab.machine.database.connection import SCHEMA_VERSION
from washlab.machine.model.machine_file import load_machine_toml
from washlab.pipeline.cli import main

PAPER = Path(__file__).resolve().parents[2] / "data" / "machines" / "paper.toml"


def run(*args, ok=True):
    result = CliRunner().invoke(main, ["db", *map(str, args)])
    if ok:
        assert result.exit_code == 0, result.output
    return result


def run_json(*args):
    return json.loads(run(*args, "--json").stdout)


@pytest.fixture
def db(tmp_path):
    path = tmp_path / "build" / "params.db"
    run("init", "--db", path)
    run("import", "--db", path)
    return path


def haversine_fit(path: Path) -> Path:
    spec = get_model("strut_damper", "haversine")
    doc = {"component": "strut", "family": "strut_damper", "created": "2026-12-14T10:00:00+00:00",
           "washlab_version": "0.1.0", "inputs": [{"path": "cycles/a.cycle.json", "sha256": "0" * 64}],
           "models": {"haversine": {
               "model": "haversine", "family": "strut_damper", "equation": "Eq. (7)",
               "params": {"F0": {"value": 21.0, "unit": "N", "stderr": 0.2, "vary": True},
                          "C": {"value": 65.0, "unit": "N s/m", "stderr": 1.5, "vary": True},
                          "v_sat": {"value": 0.013, "unit": "m/s", "stderr": 0.001, "vary": True}},
               "errors": {"E_M": 0.12, "E_E": 0.04}, "success": True}}}
    assert set(doc["models"]["haversine"]["params"]) == set(spec.param_names)
    path.write_text(json.dumps(doc))
    return path


def test_db_is_a_stage_of_washlab():
    result = CliRunner().invoke(main, ["--help"])
    assert result.exit_code == 0 and " db " in result.output


def test_init_reports_schema_and_json(tmp_path):
    path = tmp_path / "p.db"
    assert f"schema version {SCHEMA_VERSION}" in run("init", "--db", path).stdout
    s = run_json("init", "--db", path)
    assert (s["created"], s["schema_version"], s["counts"]["records"]) == (False, SCHEMA_VERSION, 0)


def test_import_defaults_to_the_paper(tmp_path):
    path = tmp_path / "p.db"
    s = run_json("import", "--db", path)
    assert (s["variant"], s["records"], s["library"], s["empty_slots"]) == ("paper", 22, 8, [])
    assert s["file"] == str(PAPER)
    assert "nothing changed" in run("import", "--db", path).stdout


def test_import_of_a_bad_machine_file_exits_2(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(PAPER.read_text().replace('unit = "N/mm" }', 'unit = "N/inch" }', 1))
    result = run("import", bad, "--db", tmp_path / "p.db", ok=False)
    assert result.exit_code == 2
    assert "bad.toml" in result.stderr and "N/inch" in result.stderr


def test_add_fit_show_record(db, tmp_path):
    s = run_json("add-fit", haversine_fit(tmp_path / "strut.fit.json"), "--db", db)
    (rec,) = s["runs"][0]["records"]
    assert (rec["model"], rec["E_M"]) == ("haversine", 0.12)
    text = run("show", "--record", rec["id"], "--db", db).stdout
    assert "F0       = 21 +- 0.2 N" in text and "strut.fit.json" in text and "E_M 12 %" in text
    assert run_json("show", "--record", rec["id"], "--db", db)["params"]["v_sat"]["value"] == 0.013


def test_add_fit_and_show_print_a_fit_s_E_M_in_percent_as_fit_does(db, tmp_path):
    added = run("add-fit", haversine_fit(tmp_path / "strut.fit.json"), "--db", db).stdout
    assert "haversine  [haversine]  E_M 12 %" in added and "0.12" not in added
    listed = run("show", "--db", db).stdout
    assert "E_M 12 %" in listed                 # the new record
    assert "E_M 35.8 %" in listed               # a paper record (Table 2: 0.358)


def test_add_fit_of_a_broken_file_exits_2(db, tmp_path):
    broken = tmp_path / "broken.fit.json"
    broken.write_text("{")
    result = run("add-fit", broken, "--db", db, ok=False)
    assert result.exit_code == 2 and "broken.fit.json" in result.stderr


def test_show_database_and_variant(db):
    text = run("show", "--db", db).stdout
    assert "30 records" in text and "paper, Table 6" in text and "paper" in text
    s = run_json("show", "--variant", "paper", "--db", db)
    # Table 6, left front: F0 = 15.9 N
    assert s["slots"]["strut_LF.damper"]["params"]["F0"] == [15.9, "N"]
    assert "strut_RB.damper" in run("show", "--variant", "paper", "--db", db).stdout


def test_variant_create_list_diff_export(db, tmp_path):
    s = run_json("add-fit", haversine_fit(tmp_path / "strut.fit.json"), "--db", db)
    rid = s["runs"][0]["records"][0]["id"]
    created = run_json("variant", "create", "proto", "--from", "paper", "--set", f"strut_LF.damper={rid}",
                       "--note", "fitted LF damper", "--db", db)
    assert created["empty_slots"] == [] and created["set"] == {"strut_LF.damper": rid}
    listed = run_json("variant", "list", "--db", db)["variants"]
    assert [v["name"] for v in listed] == ["paper", "proto"]
    assert "fitted LF damper" in run("variant", "list", "--db", db).stdout
    diff = run("diff", "paper", "proto", "--db", db).stdout
    assert "* strut_LF.damper" in diff and "(F0, C, v_sat)" in diff and "1 slot(s) differ" in diff
    assert "strut_RB.damper" not in diff
    out = tmp_path / "out" / "proto.toml"
    assert "proto" in run("export", "proto", "--out", out, "--db", db).stdout
    spec = load_machine_toml(out)
    assert spec.components["strut_LF.damper"].params == {"F0": 21.0, "C": 65.0, "v_sat": 0.013}
    js = tmp_path / "proto.json"
    run("export", "proto", "--out", js, "--db", db)
    assert json.loads(js.read_text())["variant"] == "proto"


@pytest.mark.parametrize("args,message", [
    (["variant", "create", "x", "--from", "paper", "--set", "strut_LF.damper"], "SLOT=RECORD_ID"),
    (["variant", "create", "x", "--from", "nosuch"], "no variant 'nosuch'"),
    (["variant", "create", "x", "--from", "paper", "--set", "foot_LF=16"], "takes a 'foot' record"),
    (["diff", "paper", "nosuch"], "no variant 'nosuch'"),
    (["show", "--record", "999"], "no record with id 999"),
])
def test_bad_variant_input_exits_2(db, args, message):
    result = run(*args, "--db", db, ok=False)
    assert result.exit_code == 2, result.output
    assert message in result.output


def test_export_of_an_incomplete_variant_exits_2_and_writes_nothing(db, tmp_path):
    run("variant", "create", "bare", "--set", "drum=1", "--db", db)
    out = tmp_path / "bare.toml"
    result = run("export", "bare", "--out", out, "--db", db, ok=False)
    assert result.exit_code == 2 and "empty slot(s)" in result.stderr and "foot_RB" in result.stderr
    assert not out.exists()


def test_commands_on_a_missing_database_exit_2(tmp_path):
    result = run("show", "--db", tmp_path / "none.db", ok=False)
    assert result.exit_code == 2 and "washlab db init" in result.stderr
