"""Fits to cycles of another lab's specimens (tests/rigs/foreign_data.py)."""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "rigs"))
from foreign_data import Foot, truth_cycle  # noqa: E402

from washlab.components.fitting.forward import CycleData, get_component  # noqa: E402
from washlab.components.fitting.fit import fit_model  # noqa: E402
from washlab.components.fitting.problem import Problem, unidentifiable  # noqa: E402
from washlab.components.registry import get_model  # noqa: E402


def foot_cycles(spec: Foot, runs=((5.0, 1e-4), (15.0, 1e-4), (40.0, 0.7e-4)), n=256):
    out = []
    for f, a in runs:
        z, force = truth_cycle(spec, f, a, n)
        out.append(CycleData(f"foot_{f:g}hz", z, force, 1.0 / (f * n)))
    return out


def test_a_small_foot_compression_still_depends_on_the_cubic_stiffness_term():
    """A foot compressed 0.12-0.32 mm: k3 (N/m^4) times z^4 is 1e-14 N at a unit value,
    below the rounding of a 200 N force. Before, the fitter's check of which parameters
    the cycles depend on saw no effect, held k3 at 0 and noted "the cycles do not depend
    on it"; every linear parameter is now probed at the scale of its bounds."""
    cycles = foot_cycles(Foot())
    problem = Problem(get_component("foot"), get_model("foot", "foot_maxwell"), cycles)
    assert unidentifiable(problem) == []
    # the check still finds a parameter the cycles truly do not depend on
    bushing = [CycleData("x_only", c.z, c.force, c.dt, {"bushing_axis": "x'"}) for c in cycles]
    problem = Problem(get_component("bushing"), get_model("bushing", "bushing"), bushing)
    assert unidentifiable(problem) == ["K_y"]


def test_foot_linear_fit_recovers_the_foreign_foot():
    """Stiffness exact; the damping carries the friction's equivalent viscous part
    (4 Ff / (pi omega A) averaged over the campaign), so it is checked against the truth
    within that."""
    spec = Foot()
    fit = fit_model("foot", "foot_linear", foot_cycles(spec))
    assert fit.values["k_z"] == pytest.approx(spec.k, rel=1e-3)
    assert spec.c < fit.values["c_z"] < spec.c + 4 * spec.friction / (np.pi * 2 * np.pi * 5.0 * 1e-4)
    assert fit.success and not fit.notes
