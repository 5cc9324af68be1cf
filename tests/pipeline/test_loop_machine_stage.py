"""`washlab loop --recording` (CliRunner): the machine-level loop's files and summary on a
virtual machine-rig run with a load-cell gain error (tests/machine/loop_machine_runs.py),
from the raw TDMS file as a user would give it; bad input exits 2 naming the problem."""
import json
import sys
from pathlib import Path

import pytest
from click.testing import CliRunner

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "machine"))

from loop_machine_runs import ROOT, effect_run  # noqa: E402

from washlab.pipeline.cli import main as cli  # noqa: E402


@pytest.fixture(scope="session")
def lab(tmp_path_factory):
    return tmp_path_factory.mktemp("machine_effects_cli")


def test_loop_machine_cli_writes_its_files(lab, tmp_path):
    raw = effect_run("gain", lab)["raw"]
    out = tmp_path / "build"
    r = CliRunner().invoke(cli, ["loop", "--recording", str(raw), "--machine-file",
                                 str(ROOT / "data" / "machines" / "paper.toml"), "--out", str(out), "--json"])
    assert r.exit_code == 0, r.output
    s = json.loads(r.output.strip().splitlines()[-1])     # Exudyn prints its warnings on stdout
    assert s["level"] == "machine" and s["status"] == "accepted"
    assert [e["label"] for e in s["accepted"]] == ["sensor_gain[force_RF]"]
    folder = out / "loop" / "machine"
    doc = json.loads((folder / "machine_loop.json").read_text())
    assert doc["before"]["held_out"]["E_M"] > doc["after"]["held_out"]["E_M"]
    record = json.loads((folder / "augmented_model.json").read_text())
    assert record["effects"][0]["params"]["gain"]["stderr"] > 0
    for png in ("envelope_residual.png", "residual_orders.png", "envelope_residual_after.png",
                "residual_orders_after.png"):
        assert (folder / png).stat().st_size > 10_000
    # nothing but the results under loop/ (the report renders all of it); the ingested
    # recording lies beside it
    assert sorted(p.name for p in (out / "loop").iterdir()) == ["machine"]
    assert list((out / "loop_machine_work").rglob("*.mcap"))
    # the human summary
    r2 = CliRunner().invoke(cli, ["loop", "--recording", str(raw), "--machine-file",
                                  str(ROOT / "data" / "machines" / "paper.toml"), "--out", str(out),
                                  "--no-figures"])
    assert r2.exit_code == 0, r2.output
    assert "sensor_gain[force_RF]: gain = 1.0" in r2.output and "E_M held-out" in r2.output


def test_loop_machine_cli_bad_input(tmp_path):
    runner = CliRunner()
    r = runner.invoke(cli, ["loop", "--recording", str(tmp_path / "missing.mcap"), "--machine-file",
                            str(ROOT / "data" / "machines" / "paper.toml"), "--out", str(tmp_path)])
    assert r.exit_code == 2 and "missing.mcap" in r.output
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not an archive")
    r = runner.invoke(cli, ["loop", "--recording", str(bad), "--machine-file",
                            str(ROOT / "data" / "machines" / "paper.toml"), "--out", str(tmp_path)])
    assert r.exit_code == 2 and "bad.mcap" in r.output
    r = runner.invoke(cli, ["loop", "--recording", str(bad), "--out", str(tmp_path)])
    assert r.exit_code == 2 and "--variant" in r.output
    r = runner.invoke(cli, ["loop", "--out", str(tmp_path)])
    assert r.exit_code == 2 and "--recording" in r.output
    # a check run (a second --recording) is read and refused like the first, before any simulation
    good = ROOT / "data" / "raw" / "machine" / "machine_01_validation_short.tdms"
    paper = str(ROOT / "data" / "machines" / "paper.toml")
    r = runner.invoke(cli, ["loop", "--recording", str(good), "--recording", str(bad), "--machine-file",
                            paper, "--out", str(tmp_path / "check")])
    assert r.exit_code == 2 and "bad.mcap" in r.output
    mcap = next((tmp_path / "check").rglob("machine_01_validation_short.mcap"))
    r = runner.invoke(cli, ["loop", "--recording", str(mcap), "--recording", str(mcap), "--machine-file",
                            paper, "--out", str(tmp_path / "twice")])
    assert r.exit_code == 2 and "as a check run" in r.output


def test_washlab_run_plans_the_machine_loop_by_default_after_validate(tmp_path):
    import tomllib

    from washlab.pipeline.chain import plan_run

    settings = tomllib.loads((ROOT / "data" / "pipeline.toml").read_text())
    names = [s.name for s in plan_run(settings, ROOT / "data", tmp_path, progress=False)[0]]
    assert names.index("loop:machine") == names.index("validate") + 1
    stage = next(s for s in plan_run(settings, ROOT / "data", tmp_path, progress=False)[0]
                 if s.name == "loop:machine")
    assert stage.params["max_effects"] == 1          # as `washlab loop`
    settings["loop"]["machine"] = False
    stages, left_out = plan_run(settings, ROOT / "data", tmp_path, progress=False)
    assert "loop:machine" not in [s.name for s in stages]
    assert any(item.startswith("loop machine") for item in left_out)


def test_loop_takes_the_machine_as_validate_does(tmp_path):
    # --machine, as validate, eigen and simulate name it (--machine-file still works): the
    # file given is the machine read, so a missing one is refused by name
    raw = ROOT / "data" / "raw" / "machine" / "machine_02_validation_short.tdms"
    for flag in ("--machine", "--machine-file"):
        r = CliRunner().invoke(cli, ["loop", "--recording", str(raw), flag,
                                     str(tmp_path / "nomachine.toml"), "--out", str(tmp_path)])
        assert r.exit_code == 2 and "nomachine.toml" in r.output, r.output
