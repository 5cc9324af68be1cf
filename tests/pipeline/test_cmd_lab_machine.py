"""`washlab lab machine`: CliRunner test (summary, JSON, bad campaign exit 2)."""
from __future__ import annotations

import json

from click.testing import CliRunner

from washlab.pipeline.cli import main


def test_lab_machine_writes_raw_run_and_separate_truth(tmp_path):
    r = CliRunner().invoke(main, ["lab", "machine", "--out", str(tmp_path / "raw"), "--truth",
                                  str(tmp_path / "truth" / "m.json"), "--end", "0.2", "--quiet", "--json"])
    assert r.exit_code == 0, r.output
    s = json.loads(r.output.strip().splitlines()[-1])
    assert s["file"].endswith("machine/machine_01_validation_short.tdms")
    assert "Tacho" in s["channels"] and len(s["channels"]) == 15
    truth = json.loads((tmp_path / "truth" / "m.json").read_text())
    assert set(truth["xi_truth"]) == set(truth["xi_paper"])
    assert not any(p.suffix == ".json" for p in (tmp_path / "raw").rglob("*"))


def test_lab_machine_bad_campaign_exits_2(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "x"\nseed = 1\nstart_time = "2024-01-01T00:00:00"\nscenario = "validation"\n'
                   '[xi_factors]\nK_z_upper = 2.0\n')
    r = CliRunner().invoke(main, ["lab", "machine", str(bad), "--out", str(tmp_path / "o"), "--quiet"])
    assert r.exit_code == 2
    assert "bad.toml" in r.output and "K_z_upper" in r.output
    assert not (tmp_path / "o").exists()
