"""Spikes and dropouts in recordings of another lab (tests/rigs/foreign_data.py)."""
from __future__ import annotations

import numpy as np
import pytest

from foreign_data import Defects, Foot, Strut, record
from washlab.rigs.signals.glitches import find_glitches, repair
from washlab.rigs.signals.steady import sample_noise


@pytest.mark.parametrize("samples_per_period", [8.3, 12.7, 25.0, 341.3])
def test_no_glitch_in_clean_signals(samples_per_period):
    """Smooth extrema at few samples a period, the sharp friction reversal of a strut,
    a laser quantised to 1 um and a rig at rest before its excitation are not glitches."""
    rate = 2048.0
    d = Defects(on={"taper"}, steady_periods=12)
    rec = record(Strut(), rate / samples_per_period, 5e-3, rate, d, seed=1)
    for y in (rec["z"], rec["f"], np.round(rec["z"] * 1e6) * 1e-6):
        g = find_glitches(y, sample_noise(y))
        assert g.spikes.size == 0 and not g.held
    noisy = Defects(on={"taper", "noise"}, steady_periods=12, noise_x=5e-6, noise_f=0.3)
    rec = record(Strut(), rate / samples_per_period, 5e-3, rate, noisy, seed=2)
    quantum = 0.9155e-6          # a 16-bit laser over 60 mm, noise of about one step
    for y in (rec["z"], rec["f"], np.round((rec["z"] + 0.7e-6 * np.sin(7.3 * rec["t"] ** 2)
                                            + 0.75e-6 * np.random.default_rng(3).standard_normal(
                                                rec["t"].size)) / quantum) * quantum):
        g = find_glitches(y, sample_noise(y))
        assert g.spikes.size == 0 and not g.held


def test_spikes_and_a_dropout_are_found_and_repaired():
    d = Defects(on={"noise", "spikes", "dropout"}, n_spikes=4)
    rec = record(Foot(), 15.0, 1e-4, 5120.0, d, seed=4)
    clean = record(Foot(), 15.0, 1e-4, 5120.0, Defects(on={"noise"}), seed=4)
    gz = find_glitches(rec["z"], sample_noise(rec["z"]))
    gf = find_glitches(rec["f"], sample_noise(rec["f"]))
    assert gz.spikes.size == 4 and gf.spikes.size == 4
    assert len(gz.held) == 1 and not gf.held
    a, b = gz.held[0]
    assert b - a == pytest.approx(0.015 * 5120, abs=2)
    fixed = repair(rec["t"], rec["z"], gz, 1 / 15.0)
    # the filled stretch comes from the period before: within the noise of the truth
    assert np.max(np.abs(fixed[a:b] - clean["z"][a:b])) < 6 * 0.5e-6 * np.sqrt(2)
    assert np.max(np.abs(fixed[gz.spikes] - clean["z"][gz.spikes])) < 5e-6

