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
