"""The balancer study (`washlab study` with kind = "balancer"): spec checks, outputs,
interruption and resumption, and the CLI."""
import json
import tomllib
from pathlib import Path

import pandas as pd
import pytest
from click.testing import CliRunner

from washlab.pipeline.study import balancer as balancer_sweep
from washlab.pipeline.study.balancer import parse_spec, run_balancer_study
from washlab.pipeline.errors import PipelineInputError

STUDIES = Path(__file__).resolve().parents[2] / "data" / "studies"
SMALL = STUDIES / "balancer_cb_small.toml"


def _spec(path=SMALL):
    return tomllib.loads(path.read_text())


def test_the_paper_sweep_spec_is_300_steps_from_1_to_200_in_n_mm():
    p = parse_spec(_spec(STUDIES / "balancer_cb.toml"), STUDIES / "balancer_cb.toml")
    assert len(p["values"]) == 300 and p["values"][0] == 1.0 and p["values"][-1] == 200.0
    assert p["unit"] == "N mm s/rad"
    assert p["si"][0] == pytest.approx(1e-3) and p["si"][-1] == pytest.approx(0.2)  # N m s/rad
    assert p["robust_from"] == 80.0
    # the default carrier: condensed from the paper variant (docs/balancer/README.md)
    assert p["carrier"]["kind"] == "file" and p["carrier"]["file"].endswith("paper_condensed.toml")


@pytest.mark.parametrize("edit, key", [
    (lambda s: s["sweep"].update(unit="Nms/rad"), "unit"),
    (lambda s: s["sweep"].update(c_b=[10.0, -1.0]), "c_b"),
    (lambda s: s["sweep"].update(speed=3), "speed"),
    (lambda s: s.update(files={"carrier": "missing.toml"}), "carrier"),
])
def test_bad_spec_names_the_file_and_the_key(edit, key):
    spec = _spec()
    edit(spec)
    with pytest.raises(PipelineInputError, match=rf"balancer_cb_small\.toml.*{key}"):
        parse_spec(spec, SMALL)


@pytest.fixture(scope="module")
def interrupted_then_resumed(tmp_path_factory):
    """Run the small study, interrupted at its fourth simulation, then again."""
    out = tmp_path_factory.mktemp("balancer_study")
    real = balancer_sweep.balancer_point
    calls = []

    def failing(point):
        calls.append(point)
        if len(calls) == 4:
            raise KeyboardInterrupt("stopped")
        return real(point)

    balancer_sweep.balancer_point = failing
    try:
        with pytest.raises(KeyboardInterrupt):
            run_balancer_study(_spec(), SMALL, out, workers=0, progress=False)
        stored = sorted((out / "work" / "points").glob("*.json"))
        counted = []

        def counting(point):
            counted.append(point)
            return real(point)

        balancer_sweep.balancer_point = counting
        summary = run_balancer_study(_spec(), SMALL, out, workers=0, progress=False)
    finally:
        balancer_sweep.balancer_point = real
    return out, stored, counted, summary


def test_an_interrupted_study_resumes_without_recomputing(interrupted_then_resumed):
    out, stored, counted, summary = interrupted_then_resumed
    assert len(stored) == 3            # the three finished before the interruption were kept
    # 1 run without balancers + 3 sweep points (C_B = 60, the Fig. 32a-c curve, is one of
    # them, run once with its series) = 4
    assert len(counted) == 1
    assert summary["points"] == 3


def test_study_outputs_and_findings(interrupted_then_resumed):
    out, _, _, summary = interrupted_then_resumed
    table = pd.read_csv(out / "balancer_sweep.csv")
    assert list(table["c_b"]) == [20.0, 60.0, 120.0]                  # the spec's unit
    assert list(table["c_b_si"]) == pytest.approx([0.02, 0.06, 0.12])  # N m s/rad
    for name in ("fig32d_sweep.png", "fig32abc_com.png", "summary.json"):
        assert (out / name).stat().st_size > 1000 or name == "summary.json"
    assert json.loads((out / "summary.json").read_text()) == json.loads(json.dumps(summary))
    # the summary is the table's: ranges in mm, the bare run's reduction against the worst point
    assert summary["pp_x_mm_range"] == pytest.approx([1e3 * table["pp_x"].min(), 1e3 * table["pp_x"].max()])
    assert summary["hold_reduction_z_min"] == pytest.approx(
        summary["no_balancer_pp_hold_mm"][2] / (1e3 * table["pp_hold_z"].max()))
    assert {"balls_vs_unbalance_deg_0", "balls_vs_unbalance_deg_1"} <= set(table.columns)  # two planes
    # the CoM of drum + unbalance circles the axis at m_u R_u / (m_drum + m_u) = 17.5 mm: at
    # least that diameter, less the tub's motion, shows in the run without balancers
    assert summary["no_balancer_pp_hold_mm"][0] > 30.0
    assert summary["unit"] == "N mm s/rad" and summary["robust_from"] == 80.0


def test_cli_study_reuses_the_stored_points(interrupted_then_resumed, monkeypatch):
    from washlab.pipeline.cli import main

    out, _, _, summary = interrupted_then_resumed

    def never(point):
        raise AssertionError("every point is stored; nothing should be computed")

    monkeypatch.setattr(balancer_sweep, "balancer_point", never)
    result = CliRunner().invoke(main, ["study", str(SMALL), "--out", str(out), "--workers", "0", "--json"])
    assert result.exit_code == 0, result.output
    got = json.loads(result.stdout.strip().splitlines()[-1])
    assert got["points"] == 3 and got["hold_reduction_x_min"] == pytest.approx(summary["hold_reduction_x_min"])


def test_cli_bad_balancer_spec_exits_2(tmp_path):
    from washlab.pipeline.cli import main

    bad = tmp_path / "bad.toml"
    bad.write_text(SMALL.read_text().replace('unit = "N mm s/rad"', 'unit = "lb ft s/rad"'))
    result = CliRunner().invoke(main, ["study", str(bad), "--out", str(tmp_path / "o"), "--workers", "0"])
    assert result.exit_code == 2 and "bad.toml" in result.output and "unit" in result.output


def test_carrier_kinds_name_the_carrier_and_its_content():
    base = _spec()
    p = parse_spec(base, SMALL)
    assert p["carrier"]["kind"] == "file" and p["carrier"]["file"].endswith("suspended_tub.toml")
    assert len(p["carrier"]["sha256"]) == 64          # a regenerated carrier is a new point
    spec = _spec()
    spec["carrier"] = {"kind": "machine"}              # the paper variant by default
    p = parse_spec(spec, SMALL)
    assert p["carrier"]["machine"].endswith("machines/paper.toml") and len(p["carrier"]["sha256"]) == 64
    spec["carrier"] = {"kind": "file", "file": "../carriers/paper_condensed.toml"}
    assert parse_spec(spec, SMALL)["files"]["carrier"].endswith("paper_condensed.toml")


@pytest.mark.parametrize("carrier, key", [
    ({"kind": "rig"}, "kind"),
    ({"kind": "machine", "db": "../../build/params.db"}, "carrier"),
    ({"kind": "machine", "machine": "missing.toml"}, "machine"),
    ({"kind": "file", "variant": "paper"}, "carrier"),
])
def test_bad_carrier_names_the_file_and_the_key(carrier, key):
    spec = _spec()
    spec["carrier"] = carrier
    with pytest.raises(PipelineInputError, match=rf"balancer_cb_small\.toml.*{key}"):
        parse_spec(spec, SMALL)


def test_compare_studies_puts_the_carriers_side_by_side(interrupted_then_resumed, tmp_path):
    out, _, _, summary = interrupted_then_resumed
    table = balancer_sweep.compare_studies({"a": out, "b": out}, tmp_path)
    assert list(table["carrier"]) == ["a"] * 4 + ["b"] * 4
    bare = table[(table["carrier"] == "a") & (table["c_b"] == 0.0)].iloc[0]
    assert [bare[f"pp_hold_{a}_mm"] for a in "xyz"] == pytest.approx(summary["no_balancer_pp_hold_mm"])
    sweep = pd.read_csv(out / "balancer_sweep.csv")
    got = table[(table["carrier"] == "b") & (table["c_b"] == 60.0)].iloc[0]
    assert got["pp_z_mm"] == pytest.approx(1e3 * sweep.loc[sweep["c_b"] == 60.0, "pp_z"].iloc[0], rel=1e-4)
    assert (tmp_path / "carrier_comparison.png").stat().st_size > 1000
    assert pd.read_csv(tmp_path / "carrier_comparison.csv").shape == table.shape
