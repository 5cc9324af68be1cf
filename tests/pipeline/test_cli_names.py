"""Every kind of name that becomes a file name, given as `../` (or with a `/`): the command
exits 2 with a message naming where the name came from, and writes nothing outside --out
(issue 19, item 1). The pattern itself: tests/rigs/test_names.py."""
from __future__ import annotations

import sys
from pathlib import Path

import pytest
from click.testing import CliRunner

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "rigs"))
from labview import rig_channels, write_rig_tdms  # noqa: E402

from washlab.machine.database.stage import refresh_variants  # noqa: E402
from washlab.machine.database import variants as database_variants  # noqa: E402
from washlab.machine.database.variants import create_variant, list_variants  # noqa: E402
from washlab.pipeline.cli import main  # noqa: E402
from washlab.rigs.archive.write import write_recording  # noqa: E402
from washlab.rigs.names import UnsafeName  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_cmd_average import strut_recording  # noqa: E402
from test_cmd_lab import CAMPAIGN  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
PAPER = ROOT / "data" / "machines" / "paper.toml"
SCENARIO = ROOT / "data" / "scenarios" / "validation.toml"
STUDY = ROOT / "data" / "studies" / "fig26_bushing_eigen.toml"


def invoke(*args):
    result = CliRunner().invoke(main, [str(a) for a in args])
    assert result.exit_code == 2, result.output
    assert "Traceback" not in result.output
    return result


def written(tmp_path: Path, out: Path) -> list[Path]:
    """Files under tmp_path, outside `out`, other than the test's own inputs (in in/)."""
    return [p for p in tmp_path.rglob("*") if p.is_file()
            and not p.is_relative_to(tmp_path / "in") and not p.is_relative_to(out)]


@pytest.fixture
def out(tmp_path):
    (tmp_path / "in").mkdir(exist_ok=True)
    return tmp_path / "o1" / "o2"        # out/../../x is tmp_path/x


@pytest.fixture
def db(tmp_path):
    path = tmp_path / "in" / "params.db"
    path.parent.mkdir(exist_ok=True)
    CliRunner().invoke(main, ["db", "import", "--db", str(path)])
    assert [v["name"] for v in list_variants(path)] == ["paper"]
    return path


def test_variant_create_refuses_a_path_name(db, out, tmp_path):
    r = invoke("db", "variant", "create", "../../x", "--from", "paper", "--db", db)
    assert f"{db}: variant name '../../x' cannot be a file name" in r.output
    assert [v["name"] for v in list_variants(db)] == ["paper"]            # nothing stored
    r = invoke("db", "import", "--variant", "a/b", "--db", db)
    assert "variant name 'a/b'" in r.output and str(db) in r.output
    assert [v["name"] for v in list_variants(db)] == ["paper"]


def test_a_path_name_already_in_a_database_is_not_exported_outside_out(db, out, tmp_path, monkeypatch):
    with monkeypatch.context() as m:       # a database written before names were checked
        m.setattr(database_variants, "safe_name", lambda *args: None)
        create_variant(db, "../../x", from_variant="paper")
    bad = [v for v in list_variants(db) if v["name"] == "../../x"]
    assert bad and bad[0]["empty_slots"] == 0 and bad[0]["has_geometry"]      # one it would export
    with pytest.raises(UnsafeName, match=f"{db}: variant name '../../x'"):
        refresh_variants(db, out, {})
    assert not (tmp_path / "x.toml").exists() and written(tmp_path, out) == []


def test_simulate_refuses_a_machine_file_whose_name_is_a_path(out, tmp_path):
    bad = tmp_path / "in" / "evil.toml"
    bad.write_text(PAPER.read_text().replace('[machine]\nname = "paper"', '[machine]\nname = "../../x"', 1))
    assert '"../../x"' in bad.read_text()
    r = invoke("simulate", "--machine", bad, "--scenario", SCENARIO, "--out", out, "--end", "0.01")
    assert f"{bad}: machine name '../../x'" in r.output
    assert written(tmp_path, out) == [] and not list(tmp_path.rglob("*.mcap"))


def test_simulate_refuses_a_scenario_name_with_a_slash(out, tmp_path):
    bad = tmp_path / "in" / "slash.toml"
    bad.write_text(SCENARIO.read_text().replace('name = "validation"', 'name = "a/b"', 1))
    r = invoke("simulate", "--machine", PAPER, "--scenario", bad, "--out", out, "--end", "0.01")
    assert f"{bad}: scenario name 'a/b'" in r.output
    assert written(tmp_path, out) == [] and not list(tmp_path.rglob("*.mcap"))


def test_ingest_refuses_a_raw_file_whose_name_cannot_name_the_archive(out, tmp_path):
    raw = tmp_path / "in" / "run\t1.tdms"       # a tab: a space is fine (other labs use them)
    write_rig_tdms(raw, "strut", rig_channels("strut", n=1500))
    r = invoke("ingest", raw, "--rig", "strut", "--out", out)
    assert f"{raw}: recording name 'run\\t1'" in r.output
    assert not list(tmp_path.rglob("*.mcap"))


def test_average_refuses_an_archive_whose_recording_name_is_a_path(out, tmp_path):
    archive = tmp_path / "in" / "evil.mcap"
    write_recording(strut_recording("../../x", 8.13, 8.0, 1.0, 1), archive)
    r = invoke("average", archive, "--out", out)
    assert f"{archive}: recording name '../../x'" in r.output
    assert not (tmp_path / "x.cycle.json").exists() and written(tmp_path, out) == []


def test_study_refuses_a_study_name_that_is_a_path(out, tmp_path):
    spec = tmp_path / "in" / "s.toml"
    spec.write_text(STUDY.read_text().replace('name = "fig26_bushing_eigen"', 'name = "../../x"', 1))
    r = invoke("study", spec, "--out", out, "--workers", "0")
    assert f"{spec}: study name '../../x'" in r.output
    assert written(tmp_path, out) == [] and not out.exists()


def test_lab_refuses_a_campaign_name_that_is_a_path(out, tmp_path):
    camp = tmp_path / "in" / "c.toml"
    camp.write_text(CAMPAIGN.replace('name = "cli"', 'name = "../../x"', 1))
    r = invoke("lab", "generate", camp, "--out", out)
    assert f"{camp}: campaign name '../../x'" in r.output
    assert not (tmp_path / "x.truth.json").exists() and written(tmp_path, out) == [] and not out.exists()
