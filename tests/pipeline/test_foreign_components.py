"""The component-rig chain (ingest -> average -> fit) on another lab's recordings.

The lab (tests/rigs/foreign_data.py) writes TDMS under its own channel names and units
(laser in um with a zero offset, a tension-positive load cell in lbf), with spikes, a
data dropout, laser drift, noise and a short excitation. Everything runs through the
click commands as a user runs it.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest
from click.testing import CliRunner

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "rigs"))
from foreign_data import Defects, Foot, lab_map, record, write_tdms  # noqa: E402

from washlab.pipeline.cli import main  # noqa: E402

RUNS = ((5.0, 1e-4), (15.0, 1e-4), (40.0, 0.7e-4))


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    root = tmp_path_factory.mktemp("foreign_lab")
    (root / "raw").mkdir()
    spec = Foot()
    d = Defects(on={"taper", "short", "noise", "spikes", "dropout", "drift"}, short_periods=8)
    for i, (f, a) in enumerate(RUNS):
        write_tdms(root / "raw" / f"foot_{f:g}hz.tdms", "foot", record(spec, f, a, 5120.0, d, i), spec)
    (root / "map.toml").write_text(lab_map("foot"))
    # the same lab's map without the load cell's sign flip
    (root / "map_nosign.toml").write_text(lab_map("foot").replace("scale = -1.0", "scale = 1.0"))
    return root, spec


def test_foreign_foot_through_ingest_average_fit(lab, tmp_path):
    root, spec = lab
    run = CliRunner().invoke
    r = run(main, ["ingest", str(root / "raw"), "--rig", "foot", "--map", str(root / "map.toml"),
                   "--out", str(tmp_path / "rec"), "--json"])
    assert r.exit_code == 0, r.output
    r = run(main, ["average", str(tmp_path / "rec"), "--out", str(tmp_path / "cyc"), "--no-figures"])
    assert r.exit_code == 0, r.output
    # before: the three recordings were refused ("no steady part ... varies by 4-6 %")
    assert "averaged 3 of 3" in r.output
    assert r.output.count("spike(s) repaired") == 3
    assert r.output.count("note: the displacement drifted") == 3
    r = run(main, ["fit", str(tmp_path / "cyc"), "--component", "foot", "--models", "foot_linear",
                   "--out", str(tmp_path / "fits"), "--no-figures", "--no-loo", "--json"])
    assert r.exit_code == 0, r.output
    params = json.loads(r.output[r.output.index("{"):])["params"]["foot_linear"]
    # the laser drift (up to 20 um) shifts the kept mean compression by ~8 um of 212 um
    assert params["k_z"] == pytest.approx(spec.k, rel=0.06)


def test_a_map_without_the_sign_flip_is_refused_by_name(lab, tmp_path):
    root, _ = lab
    run = CliRunner().invoke
    r = run(main, ["ingest", str(root / "raw" / "foot_15hz.tdms"), "--rig", "foot", "--map",
                   str(root / "map_nosign.toml"), "--out", str(tmp_path / "rec")])
    assert r.exit_code == 0, r.output
    r = run(main, ["average", str(tmp_path / "rec"), "--out", str(tmp_path / "cyc"), "--no-figures"])
    assert r.exit_code == 2
    assert "foot_15hz.mcap: the force falls as the displacement grows" in r.output
    assert "scale = -1" in r.output
    assert not list((tmp_path / "cyc").glob("*.cycle.json"))


def test_a_foot_laser_zeroed_under_the_preload_is_pointed_out(lab, tmp_path):
    """The lab zeroed its laser with the foot under its 180 N preload (the map's offset
    lacks the 0.21 mm preload compression): every foot law misses the force (E_M far
    above 100 %) and the fit exits 0 as before, but now says what to check. The law is
    the Maxwell foot, whose stiffness K(z) depends on the compression itself; the linear
    foot works about its static point since issue 22 (its force intercept f_z0 takes
    up an offset of z, so a zeroed laser no longer shows in it)."""
    root, spec = lab
    zeroed = lab_map("foot").replace("offset = -350.0",
                                     f"offset = {-350.0 - spec.preload / spec.k * 1e6:.3f}")
    (tmp_path / "map.toml").write_text(zeroed)
    run = CliRunner().invoke
    r = run(main, ["ingest", str(root / "raw" / "foot_15hz.tdms"), str(root / "raw" / "foot_5hz.tdms"),
                   "--rig", "foot", "--map", str(tmp_path / "map.toml"), "--out", str(tmp_path / "rec")])
    assert r.exit_code == 0, r.output
    r = run(main, ["average", str(tmp_path / "rec"), "--out", str(tmp_path / "cyc"), "--no-figures"])
    assert r.exit_code == 0, r.output
    r = run(main, ["fit", str(tmp_path / "cyc"), "--component", "foot", "--models", "foot_maxwell",
                   "--out", str(tmp_path / "fits"), "--no-figures", "--no-loo"])
    assert r.exit_code == 0, r.output
    assert "note: every model misses the measured force" in r.output
    assert "compression from the unloaded foot" in r.output
