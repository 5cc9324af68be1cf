"""Acceptance on the shipped default campaign (issue 4): raw strut and foot recordings of
data/raw go through ingest -> average -> fit. The damper ranking by E_M must have the
paper's shape (Table 2: Coulomb worst, Iwan among the best), every model's E_E must come
from loop areas (finite for every cycle of a damper), and the Maxwell foot must beat the
linear one (Table 3)."""
import json
from pathlib import Path

import numpy as np
import pytest

from washlab.pipeline.stages.fit import run_fit
from washlab.rigs.average import run_average
from washlab.rigs.ingest.stage import run_ingest

ROOT = Path(__file__).resolve().parents[2]
RAW = ROOT / "data" / "raw"


def _chain(rig, tmp_path, models="all"):
    raw = RAW / rig
    # the campaign ships with the repository: its absence is a failure, not a reason to skip
    assert raw.is_dir() and any(raw.glob("*.tdms")), f"no shipped campaign in {raw}"
    ing = run_ingest([raw], rig, ROOT / "data" / "maps" / f"{rig}.toml", tmp_path / "rec")
    assert not ing["failed"], ing["failed"]
    avg = run_average([tmp_path / "rec"], tmp_path / "cyc")
    assert not avg["failed"], avg["failed"]
    return run_fit([tmp_path / "cyc"], rig, models, tmp_path / "fits", plots=False,
                   progress=False)


@pytest.mark.slow
def test_strut_campaign_ranks_the_dampers_like_table_2(tmp_path):
    summary = _chain("strut", tmp_path)
    e_m = {r["model"]: r["E_M"] for r in summary["table"]}
    assert set(e_m) == {"coulomb", "bingham", "arctan", "haversine", "bouc_wen", "iwan"}
    ranking = sorted(e_m, key=e_m.get)
    assert ranking[-1] == "coulomb", e_m
    assert "iwan" in ranking[:2], e_m
    doc = json.loads(Path(summary["fit_file"]).read_text())
    for name, m in doc["models"].items():
        ee = m["errors"]["E_E_j"]
        assert len(ee) == summary["n_cycles"]
        assert all(v is not None and np.isfinite(v) for v in ee.values()), name
        assert m["errors"]["E_E"] == pytest.approx(np.mean(list(ee.values())), rel=1e-12)


@pytest.mark.slow
def test_foot_campaign_prefers_the_maxwell_foot_like_table_3(tmp_path):
    summary = _chain("foot", tmp_path)
    e_m = {r["model"]: r["E_M"] for r in summary["table"]}
    assert e_m["foot_maxwell"] < 0.5 * e_m["foot_linear"], e_m
