"""`washlab db ...` on a damaged database (issue 19, item 4): an empty params.db, a byte
flipped in a page and a value changed outside washlab each exit 2 with a message naming
the file (and the record), no traceback, and the database file left byte for byte."""
from __future__ import annotations

import json
import sqlite3
import sys
from pathlib import Path

import pytest
from click.testing import CliRunner

from washlab.pipeline.cli import main

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "machine"))
from db_damage import edit_outside_washlab, first_problem, flip_a_byte_quick_check_sees, quick_check  # noqa: E402


def db(*args):
    return CliRunner().invoke(main, ["db", *map(str, args)])


def fit_file(path: Path, f0: float) -> Path:
    path.write_text(json.dumps({
        "component": "strut", "family": "strut_damper", "created": "2026-12-14T10:00:00+00:00",
        "washlab_version": "0.1.0", "inputs": [{"path": "cycles/a.cycle.json", "sha256": "0" * 64}],
        "models": {"haversine": {"model": "haversine", "family": "strut_damper", "errors": {"E_M": 0.12},
                                 "params": {"F0": {"value": f0, "unit": "N", "stderr": 0.2, "vary": True},
                                            "C": {"value": 65.0, "unit": "N s/m", "stderr": 1.5},
                                            "v_sat": {"value": 0.013, "unit": "m/s"}}}}}))
    return path


@pytest.fixture
def params_db(tmp_path):
    """A database made with the CLI: the paper's machine and one fit (record 31)."""
    path = tmp_path / "build" / "params.db"
    for args in (("import",), ("add-fit", fit_file(tmp_path / "strut.fit.json", 21.0))):
        assert db(*args, "--db", path).exit_code == 0
    return path


def commands(tmp_path):
    """The commands of the issue, each reading or writing the database."""
    return {"show": ("show",), "show --record": ("show", "--record", 31),
            "show --variant": ("show", "--variant", "paper"),
            "add-fit": ("add-fit", fit_file(tmp_path / "new.fit.json", 23.5)),
            "variant create": ("variant", "create", "proto", "--from", "paper", "--set", "strut_LF.damper=31"),
            "export": ("export", "paper", "--out", tmp_path / "out" / "paper.toml"),
            "init": ("init",), "import": ("import",)}


def refused(path: Path, args, *expected: str) -> str:
    before = path.read_bytes()
    r = db(*args, "--db", path)
    assert r.exit_code == 2, (args, r.output)
    assert str(path) in r.stderr and "Traceback" not in r.output, (args, r.output)
    for text in expected:
        assert text in r.stderr, (args, text, r.stderr)
    assert path.read_bytes() == before, f"{args}: the database file changed"
    return r.stderr


@pytest.mark.parametrize("command", ["show", "show --record", "show --variant", "add-fit", "variant create",
                                     "export", "init", "import"])
def test_an_empty_params_db_is_refused_and_left_empty(tmp_path, command):
    path = tmp_path / "build" / "params.db"
    path.parent.mkdir()
    path.touch()
    refused(path, commands(tmp_path)[command], "the file is empty (0 bytes)")
    assert path.read_bytes() == b"" and sorted(p.name for p in path.parent.iterdir()) == ["params.db"]
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("command", ["show", "show --record", "show --variant", "add-fit", "variant create",
                                     "export", "init", "import"])
def test_a_byte_flipped_in_a_page_is_refused_by_every_command(params_db, tmp_path, command):
    _, report = flip_a_byte_quick_check_sees(params_db)
    assert report != ["ok"]                                        # SQLite sees the damage
    refused(params_db, commands(tmp_path)[command], "the database is damaged", "quick_check", first_problem(report))
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("command", ["show", "show --record", "variant create", "export"])
def test_a_value_changed_outside_washlab_is_refused_on_read_naming_the_record(params_db, tmp_path, command):
    args = commands(tmp_path)[command]
    if command == "export":       # a record of the variant exported: the paper's strut damper
        edit_outside_washlab(params_db, "UPDATE record_params SET value = value + 1 WHERE position = 0 AND "
                             "record_id = (SELECT record_id FROM assignments WHERE slot = 'strut_LF.damper')")
        rid = sqlite3.connect(params_db).execute(
            "SELECT record_id FROM assignments WHERE slot = 'strut_LF.damper'").fetchone()[0]
    else:
        edit_outside_washlab(params_db, "UPDATE record_params SET value = 21.000000000000004 "
                             "WHERE record_id = 31 AND name = 'F0'")
        rid = 31
    assert quick_check(params_db) == ["ok"]                        # SQLite does not see it
    refused(params_db, args, f"record {rid} (strut_damper/", "do not match their checksum")
    assert not (tmp_path / "out").exists()
    listed = json.loads(db("variant", "list", "--json", "--db", params_db).stdout)["variants"]
    assert [v["name"] for v in listed] == ["paper"]                # no variant was made


@pytest.mark.parametrize("args", [("show", "--variant", "paper"), ("variant", "list"),
                                  ("variant", "create", "proto", "--from", "paper"), ("diff", "paper", "paper")])
def test_a_slot_pointed_at_another_record_outside_washlab_is_refused(params_db, args):
    edit_outside_washlab(params_db, "UPDATE assignments SET record_id = 31 WHERE slot = 'strut_LF.damper'",
                         table="assignments")
    assert quick_check(params_db) == ["ok"]
    refused(params_db, args, "variant 1 ('paper')", "do not match their checksum")


def test_a_healthy_database_still_works_after_the_checks(params_db, tmp_path):
    out = tmp_path / "out" / "proto.toml"
    for args in commands(tmp_path).values():
        if args[0] != "export":
            assert db(*args, "--db", params_db).exit_code == 0, args
    r = db("export", "proto", "--out", out, "--db", params_db)
    assert r.exit_code == 0 and "F0 = { value = 21.0" in out.read_text().replace("params.", "")
