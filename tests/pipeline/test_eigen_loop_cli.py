"""`washlab eigen --machine FILE` (CliRunner) on a machine file exported from a variant with a
machine-level loop's housing_mode: the file's corners are applied, and the assumption
sensitivity is computed on the variant, saying why it is not held against Appendix A.
The variant is written through the database API (no loop is run)."""
from __future__ import annotations

import json
import sys
from pathlib import Path

from click.testing import CliRunner

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "machine"))

import test_loop_machine_variant as tv  # noqa: E402

from washlab.machine.linear.linearise import CANDIDATES  # noqa: E402
from washlab.pipeline.cli import main  # noqa: E402


def test_eigen_of_an_exported_housing_variant_computes_the_sensitivity_under_the_corners(tmp_path):
    db, rec = tv.paper_db_and_recording(tmp_path)
    name = tv._write(db, rec, tv._effect("housing_mode", {"k_c": 45e3, "c_c": 150.0}))["variant"]
    out = tmp_path / "housing.toml"
    runner = CliRunner()
    assert runner.invoke(main, ["db", "export", name, "--out", str(out), "--db", str(db)]).exit_code == 0
    r = runner.invoke(main, ["eigen", "--machine", str(out), "--rpm", "0", "--out", str(tmp_path / "eig")])
    assert r.exit_code == 0, r.output
    s = json.loads((tmp_path / "eig" / "eigen.json").read_text())
    assert s["machine"] == name and s["housing_corners"] == {"k_c": 45e3, "c_c": 150.0}
    # the corners are in the file's machine: the housing bounce is in the spin range
    bounce = [m for m in s["standstill"] if m["shape"].startswith("housing z")]
    assert bounce and bounce[0]["f_hz"] < 20.0, s["standstill"]
    sens = s["sensitivity"]
    assert [row["candidate"] for row in sens] == ["as assumed"] + [c[0] for c in CANDIDATES]
    assert sens[0]["f_hz"] == [m["f_hz"] for m in s["standstill"]]
    for row in sens[1:]:
        assert row["f_hz"] != sens[0]["f_hz"] and 0.0 < row["largest_change"]["mac"] <= 1.0
    assert "Appendix A is the paper's model on rigid corners" in r.stdout
    lines = [ln for ln in r.stdout.splitlines() if ln.startswith("  ") and " Hz (" in ln]
    assert len(lines) == len(CANDIDATES) and "likely causes" not in r.stdout, r.stdout
