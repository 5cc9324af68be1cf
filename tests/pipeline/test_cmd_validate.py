"""`washlab validate`: CliRunner tests (validation, bad input, a tiny identification on Dask)."""
from __future__ import annotations

import json
from pathlib import Path

import pytest
from click.testing import CliRunner

from washlab.pipeline.cli import main

ROOT = Path(__file__).resolve().parents[2]
RAW = ROOT / "data" / "raw" / "machine" / "machine_01_validation_short.tdms"
PAPER = ROOT / "data" / "machines" / "paper.toml"


def _json(r):
    assert r.exit_code == 0, r.output
    return json.loads(r.output.strip().splitlines()[-1])


def test_validate_shipped_run_writes_errors_and_figures(tmp_path):
    r = CliRunner().invoke(main, ["validate", "--machine", str(PAPER), "--recording", str(RAW),
                                  "--out", str(tmp_path), "--end", "2.5", "--quiet", "--json"])
    s = _json(r)
    doc = json.loads((tmp_path / "validation" / "errors.json").read_text())
    assert doc["E_M"] == pytest.approx(doc["E_D"] + 1e-4 * doc["E_F"])
    assert doc["E_M"] == pytest.approx(s["before"]["E_M"]) and doc["E_M"] > 0
    assert set(doc["channels"]) == {"disp_x", "disp_y", "disp_z", "force_LF", "force_LB", "force_RF", "force_RB"}
    assert doc["channels"]["disp_x"]["span"][1] <= 2.5 + 1e-9
    for name in ("displacements.png", "forces.png"):
        assert (tmp_path / "validation" / name).stat().st_size > 10_000
    text = CliRunner().invoke(main, ["validate", "--machine", str(PAPER), "--recording",
                                     str(tmp_path / "validate_work" / "recording" / "machine_01_validation_short.mcap"),
                                     "--out", str(tmp_path / "again"), "--end", "2.5", "--quiet"])
    assert text.exit_code == 0 and "E_M" in text.output


def test_validate_bad_input_exits_2(tmp_path):
    r = CliRunner().invoke(main, ["validate", "--machine", str(PAPER), "--recording",
                                  str(tmp_path / "nope.mcap"), "--out", str(tmp_path)])
    assert r.exit_code == 2 and "nope.mcap" in r.output
    r = CliRunner().invoke(main, ["validate", "--machine", str(PAPER), "--variant", "paper",
                                  "--recording", str(RAW), "--out", str(tmp_path)])
    assert r.exit_code == 2 and "exactly one" in r.output
    bad = tmp_path / "bad.tdms"
    bad.write_bytes(b"not a tdms file at all")
    r = CliRunner().invoke(main, ["validate", "--machine", str(PAPER), "--recording", str(bad),
                                  "--out", str(tmp_path)])
    assert r.exit_code == 2 and "bad.tdms" in r.output


@pytest.mark.slow
def test_identify_tiny_on_two_dask_workers_stores_a_variant(tmp_path):
    from washlab.machine.database.variants import resolve_variant
    from washlab.machine.validation.compare import xi_of

    db = tmp_path / "params.db"
    assert CliRunner().invoke(main, ["db", "import", "--db", str(db)]).exit_code == 0
    r = CliRunner().invoke(main, ["validate", "--variant", "paper", "--db", str(db), "--recording", str(RAW),
                                  "--out", str(tmp_path), "--end", "2.5", "--identify", "--max-sims", "3",
                                  "--workers", "2", "--quiet", "--json"])
    s = _json(r)
    ident = json.loads((tmp_path / "validation" / "identification.json").read_text())
    assert s["identification"]["simulations"] == 3 == len(ident["history"])
    assert s["identification"]["workers"] == 2 and all(h["seconds"] > 0 for h in ident["history"])
    from washlab.pipeline.stages.identify_xi import MIN_GAIN
    at_xi = [h["E_M"] for h in ident["history"] if h["xi"] == s["xi_after"]]
    assert at_xi and s["after"]["E_M"] == pytest.approx(at_xi[0], rel=1e-9)   # the workers' run of xi* is reproduced
    # xi* is the best simulated point, up to the gain a move must buy
    assert s["after"]["E_M"] <= min(h["E_M"] for h in ident["history"]) / (1.0 - MIN_GAIN)
    assert s["after"]["E_M"] <= s["before"]["E_M"] * (1 + 1e-6)
    from washlab.machine.database.connection import open_db
    with open_db(db) as conn:                         # xi* records come from a run of their own kind
        kinds = [row[0] for row in conn.execute(
            "SELECT DISTINCT runs.kind FROM records JOIN runs ON runs.id = records.run_id "
            "WHERE records.id IN (?, ?)", tuple(s["stored"]["records"].values()))]
    assert kinds == ["validation"]
    stored = resolve_variant(db, s["stored"]["variant"])
    assert xi_of(stored) == pytest.approx(s["xi_after"], rel=1e-9)
    errors = json.loads((tmp_path / "validation" / "errors.json").read_text())
    assert errors["before"]["E_M"] == pytest.approx(s["before"]["E_M"])
    assert errors["after"]["E_M"] == pytest.approx(s["after"]["E_M"])
    assert (tmp_path / "validation" / "forces_after.png").exists()
