"""Steady-part detection on recordings of another lab (tests/rigs/foreign_data.py)."""
from __future__ import annotations

import pytest

from foreign_data import Defects, Foot, Strut, record
from washlab.rigs.errors import SteadyStateError
from washlab.rigs.signals.steady import find_steady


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


def test_a_declared_frequency_in_the_wrong_unit_is_named():
    """A lab that declares its excitation as an angular frequency (94.2 for 15 Hz) under a
    map that reads Hz. In a clean record a sidelobe of the 15 Hz line stood 20 times above
    the median spectrum near 94 Hz, was taken for the excitation, and the record was
    refused for "no steady part: the displacement amplitude varies by 33 %"; the refusal
    must say that nothing near the declared frequency is the excitation, and where it is."""
    rec = record(Foot(), 15.0, 1e-4, 5120.0, Defects(steady_periods=20), seed=1)
    with pytest.raises(SteadyStateError, match=r"within 10% of the declared excitation frequency "
                                               r"94\.25 Hz \(strongest component at 15"):
        find_steady(rec["t"], rec["z"], rec["f"], 94.25)
    assert find_steady(rec["t"], rec["z"], rec["f"], 15.2).n_periods == 20
