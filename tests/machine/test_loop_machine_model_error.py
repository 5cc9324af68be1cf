"""The machine-level loop on a run whose model error is not an effect of the registry.

The shipped validation run (data/raw/machine/machine_01_validation_short.tdms) comes from
a truth machine with the declared 0.3 kg unbalance, exact sensors and a rigid housing; its
strut, foot and bushing laws differ from the paper variant's (docs/validation.md), so the
paper variant leaves a residual 100x the sensor noise that no candidate is the cause of.
Before the objections of `loop_machine_search._objection`, the loop "accepted" an extra
unbalance there (E_F -32 %, E_D +63 %), and each sensor candidate paid for its parameter.
"""
import json
from pathlib import Path

from click.testing import CliRunner

from washlab.pipeline.cli import main

ROOT = Path(__file__).resolve().parents[2]
RAW = ROOT / "data" / "raw" / "machine" / "machine_01_validation_short.tdms"


def test_model_error_is_left_unexplained_with_its_reasons(tmp_path):
    r = CliRunner().invoke(main, ["loop", "--recording", str(RAW), "--machine-file",
                                  str(ROOT / "data" / "machines" / "paper.toml"),
                                  "--out", str(tmp_path), "--no-figures", "--json"])
    assert r.exit_code == 0, r.output
    s = json.loads(r.stdout)
    assert s["status"] == "unexplained", s["message"]
    assert "signature" in s["message"]
    by = {c["effect"]: c for c in s["candidates"]}
    # the unbalance pays for its parameters on the residual but trades E_D for E_F
    ub = by["extra_unbalance"]
    assert ub["rank_score"] > 0 and "E_D grows" in ub["objection"]
    # every sensor candidate that paid for its parameter has a stated objection
    paying = [c for c in s["candidates"] if c["level"] == "sensor" and c.get("rank_score", 0) > 0]
    assert paying and all(c["objection"] for c in paying)
