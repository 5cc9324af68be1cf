"""Steady-part detection on recordings of another lab (tests/rigs/foreign_data.py)."""
from __future__ import annotations

import numpy as np
import pytest

from foreign_data import Defects, Strut, record
from washlab.rigs.steady import AMPLITUDE_TOL, find_steady


@pytest.mark.parametrize("freq, periods", [(6.0, 7), (4.5, 8)])
def test_blocks_of_a_short_friction_record_are_fitted_at_its_frequency(freq, periods):
    """A short excitation (7-8 periods between rests) of a friction damper: the spectral
    frequency of so short a record is off by ~0.1 %, and one-period block fits of a force
    with sharp friction reversals at a slightly wrong frequency drift in amplitude from
    block to block (2.6 % over 6 blocks at 6 Hz), as a ramp would: before, the steady
    part found in them was a single period. The blocks the steady part is detected in
    must be fitted at the record's frequency, their force amplitudes within the band."""
    d = Defects(on={"short"}, short_periods=periods)
    rec = record(Strut(), freq, 5e-3, 2048.0, d, seed=3)
    win = find_steady(rec["t"], rec["z"], rec["f"], freq)
    assert win.blocks.frequency == pytest.approx(freq, rel=2e-5)
    inside = (win.blocks.edges[:-1] >= rec["t"][rec["steady"]][0]) & \
             (win.blocks.edges[1:] <= rec["t"][rec["steady"]][-1])
    assert inside.sum() >= periods - 2
    assert np.ptp(np.log(win.blocks.amp_f[inside])) < 2 * AMPLITUDE_TOL
    assert win.frequency == pytest.approx(freq, rel=1e-5)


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
