"""Acceptance of the validation identification on the shipped machine-rig run (issue 7).

One iteration of the identification (14 simulations of the first 8 s: run-up through all
suspension modes and the 600 rpm plateau) on a LocalCluster of 2 workers, the paper
variant against data/raw/machine/machine_01_validation_short.tdms. The truth manifest is
read only here, after the identification, which runs with every open() of a truth file
refused in this process.

Stated tolerance: the bushing dampings (C_x', C_y' lower and upper), which the run
determines (moving C_x' alone from the paper value to the truth changes E_M by about
35 %), within 25 % of the truth. The upper stiffnesses K_x', K_y' are not asserted: the
run determines them weakly (7 % and 3 % of E_M) and the identification uses them to absorb
the difference between the paper's strut and foot models and the truth's (see
docs/validation.md).
"""
from __future__ import annotations

import builtins
import io
import json
import math
from pathlib import Path

import pytest
from click.testing import CliRunner

from washlab.pipeline.cli import main

ROOT = Path(__file__).resolve().parents[2]
RAW = ROOT / "data" / "raw" / "machine" / "machine_01_validation_short.tdms"
TRUTH = ROOT / "data" / "truth" / "machine.json"
TOLERANCE = math.log(1.25)


@pytest.mark.slow
def test_identification_lowers_E_M_and_finds_the_truth_dampings(tmp_path, monkeypatch):
    db = tmp_path / "params.db"
    assert CliRunner().invoke(main, ["db", "import", "--db", str(db)]).exit_code == 0
    real_open = builtins.open

    def guarded(file, *args, **kwargs):
        if "truth" in str(file):
            raise AssertionError(f"the identification opened {file}")
        return real_open(file, *args, **kwargs)
    monkeypatch.setattr(builtins, "open", guarded)
    monkeypatch.setattr(io, "open", guarded)            # pathlib's read_text / open
    r = CliRunner().invoke(main, ["validate", "--variant", "paper", "--db", str(db), "--recording", str(RAW),
                                  "--out", str(tmp_path), "--end", "8", "--identify", "--max-sims", "14",
                                  "--workers", "2", "--quiet", "--json"])
    monkeypatch.setattr(builtins, "open", real_open)
    monkeypatch.setattr(io, "open", real_open)
    assert r.exit_code == 0, r.output
    s = json.loads(r.output.strip().splitlines()[-1])
    assert s["identification"]["simulations"] == 14
    assert s["after"]["E_M"] < 0.8 * s["before"]["E_M"]
    truth = json.loads(TRUTH.read_text())["xi_truth"]
    for name in ("C_x_lower", "C_y_lower", "C_x_upper", "C_y_upper"):
        off = abs(math.log(s["xi_after"][name] / truth[name]))
        assert off < TOLERANCE, f"{name}: identified {s['xi_after'][name]:.4g}, truth {truth[name]:.4g}"
