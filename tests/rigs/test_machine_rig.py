"""The virtual machine rig: truth laws' step interfaces, the machine.forces hook, the raw
run (determinism, ingest with data/maps/machine.toml, no truth in the raw file)."""
from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest
from nptdms import TdmsFile

from washlab.machine.forces import elements as forces
from washlab.machine.model.machine_file import load_machine_toml
from washlab.rigs.ingest.stage import run_ingest
from washlab.rigs.virtual.machine.rig import generate
from washlab.rigs.virtual.machine.truth import (FootLaw, StrutDamperLaw, TruthChoice, paper_xi,
                                                truth_spec, truth_xi)
from washlab.rigs.virtual.truth import FootTruth, StrutTruth

ROOT = Path(__file__).resolve().parents[2]
MAP = ROOT / "data" / "maps" / "machine.toml"
SHIPPED = ROOT / "data" / "raw" / "machine" / "machine_01_validation_short.tdms"
MANIFEST = ROOT / "data" / "truth" / "machine.json"


def _history(n=4000, dt=1e-3):
    t = np.arange(n) * dt
    z = 4e-3 * np.sin(2 * np.pi * 3.0 * t) * np.minimum(1.0, t) + 1e-3 * np.sin(2 * np.pi * 17 * t)
    return t, z, np.gradient(z, dt), dt


def test_strut_step_law_reproduces_the_kinematic_truth():
    truth = StrutTruth()
    _, z, v, dt = _history()
    law = StrutDamperLaw(truth)
    state = law.initial_state(None, z[0])
    stepped = []
    for zi, vi in zip(z, v):
        state = law.update(state, zi, None)
        stepped.append(law.force(state, zi, vi, None))
    np.testing.assert_allclose(stepped, truth.damper_force(z, v, dt), rtol=1e-9, atol=1e-9)


def test_foot_step_law_reproduces_the_kinematic_truth():
    truth = FootTruth()
    _, z, v, dt = _history()
    z = truth.compression_at(180.0) + 0.05 * z          # around the preload, in contact
    law = FootLaw(truth)
    state = law.initial_state(None, z[0])
    stepped = [law.force(state, z[0], v[0], None)]
    for i in range(1, z.size):
        state = law.exact_update(state, z[i - 1], z[i], dt, None)
        stepped.append(law.force(state, z[i], v[i], None))
    np.testing.assert_allclose(stepped, truth.force(z, v, dt), rtol=1e-9)


def test_forces_hook_uses_the_choice_law():
    law = StrutDamperLaw(StrutTruth())
    elem = forces.Element(TruthChoice("strut_damper", "truth_strut", {}, law))
    assert elem.stateful and elem.law is law
    f = elem(1e-3, 1e-3, 0.0)            # 1 mm from relaxed: the stiff sliders saturate
    assert f == pytest.approx(StrutTruth().friction_force, rel=0.05)


def test_truth_machine_carries_truth_laws_and_stated_xi():
    base = load_machine_toml(ROOT / "data" / "machines" / "paper.toml")
    xi = truth_xi(base, {"K_x_upper": 1.5, "C_y_lower": 2.0})
    tm = truth_spec(base, xi)
    assert xi["K_x_upper"] == pytest.approx(1.5 * paper_xi(base)["K_x_upper"])
    for s in ("LF", "RB"):
        assert isinstance(tm.spec.components[f"strut_{s}.damper"].law, StrutDamperLaw)
        assert isinstance(tm.spec.components[f"foot_{s}"].law, FootLaw)
        assert tm.spec.components[f"strut_{s}.bushing_lower"].params["C_y"] == pytest.approx(
            2.0 * base.components[f"strut_{s}.bushing_lower"].params["C_y"])
    with pytest.raises(KeyError):
        truth_xi(base, {"K_z_upper": 2.0})


def test_machine_rig_is_deterministic_and_ingests(tmp_path):
    a = generate("machine_validation", tmp_path / "a", truth_path=tmp_path / "a.json", end_time=0.3)
    b = generate("machine_validation", tmp_path / "b", truth_path=tmp_path / "b.json", end_time=0.3)
    assert Path(a["file"]).read_bytes() == Path(b["file"]).read_bytes()
    assert (tmp_path / "a.json").read_bytes() == (tmp_path / "b.json").read_bytes()
    s = run_ingest([a["file"]], "machine", MAP, tmp_path / "rec")
    assert not s["failed"]
    cond = s["ingested"][0]["conditions"]
    assert cond["scenario"] == "validation_short"
    assert cond["unbalance_mass"] == pytest.approx(0.3)
    assert cond["unbalance_z"] == pytest.approx(0.215)
    assert {"force_LF", "disp_x", "tacho", "acc_a3z"} <= set(s["ingested"][0]["signals"])


def test_shipped_run_matches_manifest_and_hides_the_truth(tmp_path):
    manifest = json.loads(MANIFEST.read_text())
    entry = manifest["recordings"][0]
    assert hashlib.sha256(SHIPPED.read_bytes()).hexdigest() == entry["sha256"]
    f = TdmsFile.read(SHIPPED)
    text = json.dumps({k: str(v) for k, v in f.properties.items()}).lower()
    for word in ("truth", "xi", "iwan", "masing", "factor"):
        assert word not in text
    for value in manifest["xi_truth"].values():
        assert f"{value:.4g}" not in text
    s = run_ingest([SHIPPED], "machine", MAP, tmp_path)
    assert not s["failed"] and s["ingested"][0]["duration"] == pytest.approx(13.0, abs=1e-3)
    assert manifest["xi_truth"] != manifest["xi_paper"]


def test_second_shipped_run_declares_the_turned_test_mass(tmp_path):
    """data/raw/machine/machine_02_validation_short.tdms (campaign machine_validation_b):
    the same truth machine as the first run, the 0.3 kg test mass turned half a revolution
    about the drum axis (y, through the drum's centre at y 0.079, z 0.438 m); its raw
    file declares the moved mass, and it matches its manifest."""
    raw = SHIPPED.with_name("machine_02_validation_short.tdms")
    second = json.loads(MANIFEST.with_name("machine_b.json").read_text())
    assert hashlib.sha256(raw.read_bytes()).hexdigest() == second["recordings"][0]["sha256"]
    assert second["xi_truth"] == json.loads(MANIFEST.read_text())["xi_truth"]
    s = run_ingest([raw], "machine", MAP, tmp_path)
    assert not s["failed"]
    cond = s["ingested"][0]["conditions"]
    assert cond["unbalance_mass"] == pytest.approx(0.3)
    assert (cond["unbalance_x"], cond["unbalance_y"]) == pytest.approx((0.0, -0.167), abs=1e-12)
    assert cond["unbalance_z"] == pytest.approx(0.438 + (0.438 - 0.215), abs=1e-12)
