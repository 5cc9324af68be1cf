"""The eigen stage's side-by-side modes and the report's table of them (issue 22, item 2)."""
from __future__ import annotations

import json

import numpy as np
import pytest

from washlab.data import shipped
from washlab.machine.linear.linearise import APPENDIX_A_HZ, linearise, undamped_modes
from washlab.pipeline.machines import load_machine
from washlab.pipeline.report.modes import comparison_columns, comparison_rows, comparison_table
from washlab.pipeline.stages.eigen import REFERENCE_MACHINES, run_eigen


@pytest.fixture(scope="module")
def eigen_json(tmp_path_factory):
    out = tmp_path_factory.mktemp("machine")
    # the appendix-a machine stands in for a run's fitted variant: any machine file will do
    summary = run_eigen(shipped("machines", "appendix_a.toml"), out, [0.0])
    return summary, json.loads((out / "eigen.json").read_text())


def _direct(path):
    f, _ = undamped_modes(linearise(load_machine(str(path)), damping=False))
    return np.asarray(f)


def test_the_comparison_holds_the_variant_paper_and_appendix_a_machines(eigen_json):
    summary, doc = eigen_json
    comp = doc["comparison"]
    assert len(comp["machines"]) == 3
    assert comp["appendix_a_hz"] == list(APPENDIX_A_HZ)
    direct = {p.name: _direct(p) for p in REFERENCE_MACHINES}
    variant, paper, appendix = comp["rows"]
    np.testing.assert_allclose(paper["f_hz"], direct["paper.toml"], rtol=1e-9)
    np.testing.assert_allclose(appendix["f_hz"], direct["appendix_a.toml"], rtol=1e-9)
    np.testing.assert_allclose(variant["f_hz"], direct["appendix_a.toml"], rtol=1e-9)
    # the variant's own standstill modes are the same linearisation
    np.testing.assert_allclose([m["f_hz"] for m in doc["standstill"]], variant["f_hz"], rtol=1e-9)
    # issue 22: the paper machine is up to 65 % off Appendix A, the appendix-a one within 5 %
    assert paper["max_error"] > 0.5 and appendix["max_error"] < 0.05
    assert summary["max_error_vs_appendix_a"][comp["machines"][2]] == round(appendix["max_error"], 4)


def test_the_report_table_shows_each_machine_beside_appendix_a(eigen_json):
    _, doc = eigen_json
    comp = doc["comparison"]
    cols = comparison_columns(comp)
    assert cols[:2] == ["mode", "Appendix A [Hz]"] and cols[-1] == "mode shape per machine"
    assert len(cols) == 2 + 2 * 3 + 1
    rows = comparison_rows(comp)
    assert len(rows) == len(APPENDIX_A_HZ) + 1
    paper = _direct(REFERENCE_MACHINES[0])
    for i, row in enumerate(rows[:-1]):
        assert row[0] == i + 1 and row[1] == APPENDIX_A_HZ[i]
        assert row[4] == pytest.approx(paper[i], rel=1e-9)                 # paper [Hz]
        assert row[5] == pytest.approx(paper[i] / APPENDIX_A_HZ[i], rel=1e-9)
        assert all(f"{m}: " in row[-1] for m in comp["machines"])
    worst = np.max(np.abs(paper[:12] / np.asarray(APPENDIX_A_HZ) - 1.0))
    assert rows[-1][5] == pytest.approx(100 * worst, rel=1e-6)
    html = comparison_table(comp, shipped("machines", "paper.toml"))
    assert html.count("<tr>") == len(rows) + 1 and "f/f_A" in html
