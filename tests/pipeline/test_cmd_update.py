"""CliRunner tests of washlab update and of washlab eigen --compare."""
import json
from pathlib import Path

import pytest
from click.testing import CliRunner

from washlab.pipeline.cli import main

ROOT = Path(__file__).resolve().parents[2]
PAPER = ROOT / "data" / "machines" / "paper.toml"
APPENDIX_A = ROOT / "data" / "machines" / "appendix_a.toml"
TARGET = ROOT / "data" / "published" / "appendix_a.toml"


def _update_file(tmp_path, free: str) -> Path:
    path = tmp_path / "update.toml"
    path.write_text(f'[update]\nname = "again"\ntarget = "{TARGET}"\n\n' + free)
    return path


def test_update_refuses_a_bad_update_file_naming_it(tmp_path):
    bad = _update_file(tmp_path, '[[free]]\ntarget = "strut_*.bushing_lower.K_x"\nrange = [1, 60]\ncolour = "red"\n')
    out = tmp_path / "out"
    r = CliRunner().invoke(main, ["update", str(bad), "--machine", str(PAPER), "--out", str(out)])
    assert r.exit_code == 2
    assert "update.toml: free[0]: unknown key(s) colour" in r.output
    assert not out.exists()
    r = CliRunner().invoke(main, ["update", str(tmp_path / "none.toml"), "--machine", str(PAPER)])
    assert r.exit_code == 2 and "none.toml does not exist" in r.output
    good = _update_file(tmp_path, '[[free]]\ntarget = "foot_*.k_x"\nfactors = [0.5, 2]\n')
    r = CliRunner().invoke(main, ["update", str(good), "--out", str(out)])
    assert r.exit_code == 2 and "exactly one of --machine FILE or --variant NAME" in r.output


@pytest.mark.slow
def test_update_from_the_command_line(tmp_path):
    # one value freed again on the Appendix A machine: it stays where the full update put it
    upd = _update_file(tmp_path, '[[free]]\nlabel = "foot k_y"\ntarget = "foot_*.k_y"\nrange = [100, 5000]\n'
                                 'unit = "N/mm"\n')
    r = CliRunner().invoke(main, ["update", str(upd), "--machine", str(APPENDIX_A), "--out", str(tmp_path / "out"),
                                  "--workers", "0", "--quiet", "--db", str(tmp_path / "p.db"), "--write-variant"])
    assert r.exit_code == 0, r.output
    r = CliRunner().invoke(main, ["update", str(upd), "--machine", str(APPENDIX_A), "--out", str(tmp_path / "out"),
                                  "--workers", "0", "--quiet", "--json"])
    s = json.loads(r.output.strip().splitlines()[-1])
    assert s["converged"] and s["shown"]["foot k_y"]["unit"] == "N/mm"
    assert s["shown"]["foot k_y"]["value"] == pytest.approx(993.0, rel=0.05)
    assert s["max_frequency_error"] < 0.05
    assert (tmp_path / "out" / "appendix-a_update_again.toml").exists()


def test_eigen_compares_machines_side_by_side(tmp_path):
    r = CliRunner().invoke(main, ["eigen", "--machine", str(PAPER), "--compare", str(APPENDIX_A), "--rpm", "0",
                                  "--out", str(tmp_path)])
    assert r.exit_code == 0, r.output
    assert "side by side" in r.output and "appendix-a" in r.output
    s = json.loads((tmp_path / "eigen.json").read_text())
    rows = s["comparison"]["rows"]
    assert [row["machine"] for row in rows] == ["paper", "appendix-a"]
    assert rows[0]["max_error"] > 0.6 and rows[1]["max_error"] < 0.05
    assert (tmp_path / "eigen_comparison.png").stat().st_size > 1000
    r = CliRunner().invoke(main, ["eigen", "--machine", str(PAPER), "--compare", str(tmp_path / "nope.toml")])
    assert r.exit_code == 2 and "nope.toml does not exist" in r.output
