"""CliRunner tests of washlab simulate, eigen and verify."""
import json
from pathlib import Path

import numpy as np
from click.testing import CliRunner

from washlab.pipeline.cli import main

ROOT = Path(__file__).resolve().parents[2]
PAPER = ROOT / "data" / "machines" / "paper.toml"
SCENARIO = ROOT / "data" / "scenarios" / "validation.toml"


def test_simulate_writes_a_machine_rig_recording(tmp_path):
    from washlab.rigs.archive.read import read_recording
    from washlab.rigs.canonical import rig

    r = CliRunner().invoke(main, ["simulate", "--machine", str(PAPER), "--scenario", str(SCENARIO),
                                  "--out", str(tmp_path), "--end", "0.3", "--json"])
    assert r.exit_code == 0, r.output
    s = json.loads(r.output.strip().splitlines()[-1])
    rec = read_recording(s["path"])
    assert rec.rig == "machine"
    assert set(rig("machine").required) <= set(rec.signals)
    assert rec.conditions["unbalance_mass"] == 0.3
    # at the start the feet carry the machine's weight (Table 4 masses, 0.3 kg unbalance)
    from washlab.machine.model.machine_file import load_machine_toml
    mass = sum(b.mass for b in load_machine_toml(PAPER).bodies.values())
    total = sum(rec[f"force_{k}"].values[0] for k in ("LF", "LB", "RF", "RB"))
    assert abs(total - mass * 9.80665) < 1e-3
    assert rec["disp_x"].values[0] == 0.0          # from the static rest position
    assert s["equilibrium_offset_mm"] < 1.0


def test_simulate_bad_scenario_exits_2(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[profile]\ntime = [0, 1]\nrpm = [0]\n")
    r = CliRunner().invoke(main, ["simulate", "--machine", str(PAPER), "--scenario", str(bad),
                                  "--out", str(tmp_path)])
    assert r.exit_code == 2
    assert "bad.toml" in r.output
    assert not list(tmp_path.glob("*.mcap"))


def test_simulate_needs_exactly_one_machine_source(tmp_path):
    r = CliRunner().invoke(main, ["simulate", "--scenario", str(SCENARIO), "--out", str(tmp_path)])
    assert r.exit_code == 2
    assert "--variant" in r.output


def test_eigen_prints_the_appendix_a_table(tmp_path):
    r = CliRunner().invoke(main, ["eigen", "--machine", str(PAPER), "--rpm", "0,1000", "--json",
                                  "--out", str(tmp_path)])
    assert r.exit_code == 0, r.output
    s = json.loads(r.output.strip().splitlines()[-1])
    f = [m["f_hz"] for m in s["standstill"]]
    assert len(f) == 12 and f == sorted(f)
    assert [m["appendix_a_hz"] for m in s["standstill"]][0] == 2.16
    # six soft suspension modes below 10 Hz, then the housing on its feet above 15 Hz
    assert max(f[:6]) < 10.0 < 15.0 < min(f[6:])
    assert (tmp_path / "eigen_vs_speed.png").stat().st_size > 1000
    text = CliRunner().invoke(main, ["eigen", "--machine", str(PAPER), "--rpm", "0"]).output
    assert "App. A" in text and "likely causes" in text


def test_eigen_bad_rpm_exits_2():
    r = CliRunner().invoke(main, ["eigen", "--machine", str(PAPER), "--rpm", "fast"])
    assert r.exit_code == 2


def test_verify_writes_the_convergence_figure(tmp_path):
    r = CliRunner().invoke(main, ["verify", "--machine", str(PAPER), "--scenario", str(SCENARIO),
                                  "--steps", "4,2", "--end", "0.2", "--out", str(tmp_path), "--json"])
    assert r.exit_code == 0, r.output
    s = json.loads(r.output.strip().splitlines()[-1])
    assert [run["step_s"] for run in s["runs"]] == [0.004, 0.002]
    assert s["runs"][-1]["max_abs_diff"] == 0.0
    assert (tmp_path / "convergence.png").stat().st_size > 1000
    assert json.loads((tmp_path / "convergence.json").read_text())["signal"] == "force_LF"


def test_eigen_of_a_database_variant_equals_the_machine_file(tmp_path):
    from washlab.machine.database.connection import init_db
    from washlab.machine.database.variants import import_machine

    db = tmp_path / "params.db"
    init_db(db)
    import_machine(db, PAPER)
    a = CliRunner().invoke(main, ["eigen", "--variant", "paper", "--db", str(db), "--rpm", "0", "--json"])
    b = CliRunner().invoke(main, ["eigen", "--machine", str(PAPER), "--rpm", "0", "--json"])
    assert a.exit_code == 0, a.output
    fa = [m["f_hz"] for m in json.loads(a.output.strip().splitlines()[-1])["standstill"]]
    fb = [m["f_hz"] for m in json.loads(b.output.strip().splitlines()[-1])["standstill"]]
    assert np.allclose(fa, fb, rtol=1e-6)
    missing = CliRunner().invoke(main, ["eigen", "--variant", "nosuch", "--db", str(db)])
    assert missing.exit_code == 2
