"""Steady-part detection on recordings of another lab (tests/rigs/foreign_data.py)."""
from __future__ import annotations

import numpy as np
import pytest

from foreign_data import Defects, Strut, record
from washlab.rigs.steady import find_steady


@pytest.mark.parametrize("seed", range(6))
def test_short_untapered_friction_record_keeps_its_steady_periods(seed):
    """8 periods at 6 Hz started and stopped without a taper, with sensor noise: the run
    is too short to show its own period-to-period scatter, and the sub-sample placement
    of the sharp friction reversals moves a half period's force fit by about a percent,
    beyond what the sample noise alone allows. Before, 1-4 of the 8 periods were kept
    in four of these six records (and the record refused with min_periods 5)."""
    d = Defects(on={"short", "noise"}, short_periods=8, noise_x=5e-6, noise_f=0.3)
    rec = record(Strut(), 6.0, 5e-3, 2048.0, d, seed=seed)
    win = find_steady(rec["t"], rec["z"], rec["f"], 6.0)
    steady_t = rec["t"][rec["steady"]]
    assert win.n_periods >= 7
    assert win.start >= steady_t[0] - 1e-3 and win.stop <= steady_t[-1] + 1e-3
