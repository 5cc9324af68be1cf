"""The machine-level loop on a run whose model error is not an effect of the registry.

The shipped validation run (data/raw/machine/machine_01_validation_short.tdms) comes from
a truth machine with the declared 0.3 kg unbalance, exact sensors and a rigid housing; its
strut, foot and bushing laws differ from the paper variant's (docs/validation.md), so the
paper variant leaves a residual 100x the sensor noise that no candidate is the cause of.
Before the objections of `loop_machine_objections.objection`, the loop "accepted" an extra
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


# The variant `washlab run` loops on: the fitted strut, foot and bushing records
# (tests/machine/data/fitted_washlab_run.toml). On the shipped run its residual looks like
# a smaller unbalance at every speed (the extra mass fitted on the slower and the faster
# half of the run agreed within 11 %), and the loop had accepted an extra 0.094 kg at
# 158 deg (held-out residual -59 %, E_M -34 %); the truth has no extra mass.
FITTED = Path(__file__).resolve().parent / "data" / "fitted_washlab_run.toml"
RAW_B = ROOT / "data" / "raw" / "machine" / "machine_02_validation_short.tdms"


def _loop(tmp_path, *recordings):
    args = ["loop", "--machine-file", str(FITTED), "--out", str(tmp_path), "--no-figures", "--json"]
    for rec in recordings:
        args += ["--recording", str(rec)]
    r = CliRunner().invoke(main, args)
    assert r.exit_code == 0, r.output
    return json.loads(r.stdout)


def test_fitted_variant_unbalance_is_refused_on_one_run_and_fails_the_second(tmp_path):
    one = _loop(tmp_path / "one", RAW)
    assert one["status"] == "unexplained", one["message"]
    ub = {c["effect"]: c for c in one["candidates"]}["extra_unbalance"]
    assert ub["held_out_gain"] > 0.3 and "second run" in ub["objection"]
    # the second shipped run: the same truth machine, the test mass turned half a revolution
    two = _loop(tmp_path / "two", RAW, RAW_B)
    assert two["status"] == "unexplained", two["message"]
    assert [c["scenario"] for c in two["check_runs"]] == ["validation_short"]
    ub = {c["effect"]: c for c in two["candidates"]}["extra_unbalance"]
    (check,) = ub["check_runs"]
    assert check["gain"] < 0 and "does not carry over" in ub["objection"], ub["objection"]
    # a load cell's crosstalk "explains" the too large forces on one channel, and as well on another
    xt = {c["effect"]: c for c in two["candidates"]}["sensor_crosstalk"]
    assert xt.get("rank_score", 0) <= 0 or xt["objection"], xt
