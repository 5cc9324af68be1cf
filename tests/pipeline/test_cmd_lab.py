"""`washlab lab generate|effects|figures` through click's CliRunner."""
import json
from pathlib import Path

from click.testing import CliRunner

from washlab.pipeline.cli import main

CAMPAIGN = """
name = "cli"
seed = 11
start_time = "2026-05-04T07:00:00"
gap = 5.0

[strut]
steady_periods = 4
ramp_periods = 1
hold = 0.05
experiments = [{ amplitude_mm = 5.0, frequency_hz = 13.0 }]

[foot]
preload = 180.0
preload_time = 0.05
hold = 0.02
steady_periods = 4
ramp_periods = 1
experiments = [{ amplitude_mm = 0.05, frequency_hz = 200.0 }]

[[effects]]
name = "inertia"
mass = 0.3
"""


def test_lab_generate_text_and_json(tmp_path):
    camp = tmp_path / "cli.toml"
    camp.write_text(CAMPAIGN)
    runner = CliRunner()
    res = runner.invoke(main, ["lab", "generate", str(camp), "--out", str(tmp_path / "a"),
                               "--quiet"])
    assert res.exit_code == 0, res.output
    assert "2 raw files (1 strut, 1 foot)" in res.output and "effects on: inertia" in res.output
    assert (tmp_path / "a" / "strut").is_dir() and (tmp_path / "a" / "foot").is_dir()
    res = runner.invoke(main, ["lab", "generate", str(camp), "--out", str(tmp_path / "b"),
                               "--truth", str(tmp_path / "t" / "cli.json"), "--quiet", "--json"])
    assert res.exit_code == 0, res.output
    summary = json.loads(res.output)
    assert summary["recordings"] == {"strut": 1, "foot": 1, "bushing": 0}
    assert summary["effects"] == ["inertia"]
    manifest = json.loads((tmp_path / "t" / "cli.json").read_text())
    assert manifest["effects"][0]["params"] == {"mass": 0.3}
    assert not list((tmp_path / "b").rglob("*.json"))


def test_lab_generate_bad_campaign_exits_2(tmp_path):
    camp = tmp_path / "bad.toml"
    camp.write_text(CAMPAIGN.replace('name = "inertia"', 'name = "gremlins"'))
    res = CliRunner().invoke(main, ["lab", "generate", str(camp), "--out", str(tmp_path / "o")])
    assert res.exit_code == 2
    assert "bad.toml" in res.output and "unknown effect 'gremlins'" in res.output
    assert not (tmp_path / "o").exists()
    res = CliRunner().invoke(main, ["lab", "generate", "nonesuch", "--out", str(tmp_path / "o")])
    assert res.exit_code == 2 and "known campaigns" in res.output


def test_lab_effects_lists_the_registry():
    res = CliRunner().invoke(main, ["lab", "effects", "--json"])
    assert res.exit_code == 0
    effects = json.loads(res.output)["effects"]
    assert {"breakaway", "backlash", "inertia", "warmup", "fixture_resonance",
            "crosstalk"} <= set(effects)
    assert effects["inertia"]["params"]["mass"]["unit"] == "kg"
    text = CliRunner().invoke(main, ["lab", "effects"]).output
    assert "fixture_resonance [foot]" in text


def test_lab_figures_draws_the_loops(tmp_path):
    camp = tmp_path / "cli.toml"
    camp.write_text(CAMPAIGN)
    runner = CliRunner()
    runner.invoke(main, ["lab", "generate", str(camp), "--out", str(tmp_path / "raw"),
                         "--truth", str(tmp_path / "truth.json"), "--quiet"])
    res = runner.invoke(main, ["lab", "figures", "--raw", str(tmp_path / "raw"), "--truth",
                               str(tmp_path / "truth.json"), "--out", str(tmp_path / "fig"),
                               "--json"])
    assert res.exit_code == 0, res.output
    written = [Path(p) for p in json.loads(res.output)["figures"]]
    assert [p.name for p in written] == ["strut_loop.png", "foot_loop.png"]
    assert all(p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for p in written)
    (tmp_path / "junk.json").write_text("{}")
    res = runner.invoke(main, ["lab", "figures", "--raw", str(tmp_path / "raw"), "--truth",
                               str(tmp_path / "junk.json"), "--out", str(tmp_path / "fig")])
    assert res.exit_code == 2 and "junk.json" in res.output


def test_lab_generate_into_an_unwritable_place_exits_2(tmp_path):
    camp = tmp_path / "cli.toml"
    camp.write_text(CAMPAIGN)
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    res = CliRunner().invoke(main, ["lab", "generate", str(camp), "--out", str(blocker / "x"),
                                    "--quiet"])
    assert res.exit_code == 2, res.output
    assert "cannot write" in res.output
