"""The paper machine and data/machines/appendix_a.toml against Appendix A (issue 22)."""
import math

import numpy as np
import pytest

from washlab.data import shipped
from washlab.machine.linear.comparison import compare_machines
from washlab.machine.model.machine_file import load_machine_toml

PAPER = shipped("machines", "paper.toml")
APPENDIX_A = shipped("machines", "appendix_a.toml")

# the paper machine's standstill frequencies over Appendix A's as measured on 2026-12-22
# (washlab eigen --machine data/machines/paper.toml; issue 22): modes 4-8 39-66 % high
PAPER_RATIOS_NOW = (0.882, 1.164, 1.067, 1.456, 1.620, 1.387, 1.655, 1.491, 1.013, 1.195, 0.954, 0.960)
WIDEN = 0.01      # a mode's gap may grow by at most 1 % (log) before this test says so


@pytest.fixture(scope="module")
def comparison():
    return compare_machines([load_machine_toml(PAPER), load_machine_toml(APPENDIX_A)])


def test_the_paper_machines_gap_to_appendix_a_does_not_widen(comparison):
    paper = comparison["rows"][0]
    assert paper["machine"] == "paper"
    for k, (r, r0) in enumerate(zip(paper["ratio"], PAPER_RATIOS_NOW)):
        assert abs(math.log(r)) <= abs(math.log(r0)) + WIDEN, (k + 1, r, r0)
    assert paper["max_error"] < 0.66


def test_the_appendix_a_machine_meets_appendix_a_within_5_percent(comparison):
    row = comparison["rows"][1]
    assert row["machine"] == "appendix-a"
    assert np.all(np.abs(np.asarray(row["ratio"]) - 1.0) < 0.05), row["ratio"]
    # and the tub's yaw and vertical modes come in Fig. 25's order (mode 3 the vertical
    # translation, mode 4 the rotation about the vertical axis)
    assert row["shapes"][2].startswith("tub z") and row["shapes"][3].startswith("tub rot z")


def test_the_appendix_a_machine_is_the_paper_machine_but_for_its_named_assumptions():
    paper, upd = load_machine_toml(PAPER), load_machine_toml(APPENDIX_A)
    assert upd.bodies == paper.bodies
    for name, p in paper.points.items():
        q = upd.points[name]
        if name.startswith("R_"):
            assert q[:2] == p[:2] and q[2] == pytest.approx(upd.assumption("foot_point_z"))
        else:
            assert q == p, name
    assert set(paper.assumptions) < set(upd.assumptions)
    changed = {n for n in paper.assumptions if upd.assumptions[n].value != paper.assumptions[n].value}
    assert changed == {"foot_point_z"}
    factor = upd.assumption("appendix_a_foot_K_factor")
    rad = math.pi / 180.0
    for slot, c in paper.components.items():
        u = upd.components[slot].params
        expected = dict(c.params)
        if slot.endswith("bushing_lower") or slot.endswith("bushing_upper"):
            kind = slot.rsplit("_", 1)[1]
            for axis in ("x", "y"):
                expected[f"K_{axis}"] = upd.assumption(f"appendix_a_K_{axis}_{kind}")
        if slot.startswith("foot_"):
            expected.update({k: c.params[k] * factor for k in ("k0", "k1", "k2", "k3")})
            expected.update(k_x=upd.assumption("appendix_a_foot_k_x"), k_y=upd.assumption("appendix_a_foot_k_y"))
        assert u == pytest.approx(expected, rel=1e-12), slot
    # the bushing values as the notes give them, in Nm/deg (Table 7's unit)
    assert upd.assumption("appendix_a_K_x_lower") * rad == pytest.approx(1.74)
