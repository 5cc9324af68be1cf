"""Acceptance of the validation identification on the shipped machine-rig run (issue 7).

The identification (paper variant against data/raw/machine/machine_01_validation_short.tdms,
the whole 13 s run, on a LocalCluster of 2 workers) runs with every open() of a truth file
refused in this process; the truth manifest is read only afterwards.

Stated tolerances on |log(xi*/truth)|, per parameter, fixed from the identifiability of the
run before the identification was run with them (docs/notes/validation-identification.md, "What the run
determines"): the Jacobian of the contour residual vector at the truth xi (13 simulations,
`python -m washlab.pipeline.stages.identifiability`) gives for each log-parameter the
Gauss-Newton offset b of the minimum of E_M from the truth (the paper variant's strut and
foot models differ from the truth machine's, and xi absorbs part of that) and the
Gauss-Newton standard deviation s (contour points as the independent residuals). The
tolerance is |b| + 2 s, rounded up:

| parameter | b | s | tolerance (factor) |
|---|---|---|---|
| C_x' lower | -0.46 | 0.17 | 2.25 |
| C_y' lower | -0.08 | 0.14 | 1.45 |
| C_x' upper | +0.52 | 0.15 | 2.3 |
| C_y' upper | -0.39 | 0.25 | 2.5 |
| K_x' upper | +0.36 | 0.04 | 1.6 |
| K_y' upper | +0.03 | 0.07 | 1.2 |

C_x' lower and upper are correlated -0.99 (the run determines a combination of the two),
hence their wide tolerances. About 80 simulations of 13 s (each ~7 s CPU on a free core).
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
TOLERANCE_FACTOR = {"C_x_lower": 2.25, "C_y_lower": 1.45, "C_x_upper": 2.3, "C_y_upper": 2.5,
                    "K_x_upper": 1.6, "K_y_upper": 1.2}
MAX_SIMS = 80        # the budget of the identification reported in docs/notes/validation-identification.md


@pytest.mark.acceptance
def test_identification_lowers_E_M_and_finds_xi_within_the_stated_tolerances(tmp_path, monkeypatch):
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
                                  "--out", str(tmp_path), "--identify", "--max-sims", str(MAX_SIMS),
                                  "--workers", "2", "--quiet", "--json"])
    monkeypatch.setattr(builtins, "open", real_open)
    monkeypatch.setattr(io, "open", real_open)
    assert r.exit_code == 0, r.output
    s = json.loads(r.stdout)        # stdout holds only the summary
    assert s["identification"]["simulations"] <= MAX_SIMS
    assert s["after"]["E_M"] < 0.8 * s["before"]["E_M"]
    truth = json.loads(TRUTH.read_text())["xi_truth"]
    off = {n: s["xi_after"][n] / truth[n] for n in TOLERANCE_FACTOR}
    for name, factor in TOLERANCE_FACTOR.items():
        assert abs(math.log(off[name])) < math.log(factor), f"{name}: xi*/truth {off[name]:.3g}, all: {off}"
