"""Averaging recordings of another lab (tests/rigs/foreign_data.py) against their truth."""
from __future__ import annotations

import numpy as np
import pytest

from foreign_data import Defects, Foot, record, truth_cycle
from washlab.rigs.signals.averaging import average_recording
from washlab.rigs.errors import RecordingError
from washlab.rigs.recording import Recording, Signal


def as_recording(rig: str, rec: dict, name: str = "foreign") -> Recording:
    return Recording(rig, {"displacement": Signal("displacement", rec["z"], rec["rate"], "m"),
                           "force": Signal("force", rec["f"], rec["rate"], "N")},
                     {"excitation_frequency": rec["freq"]}, {"source_file": f"{name}.tdms"}, name)


def test_short_record_with_spikes_and_a_dropout_is_averaged():
    """Seven steady periods with sensor noise, single-sample spikes (twice the amplitude
    on the laser) and a 15 ms dropout. Before, the glitched blocks looked like period to
    period scatter of 4-6 % and the recording was refused ("no steady part"); now the
    spikes are repaired, the periods touching the dropout left out, and the cycle is the
    true one within the noise."""
    spec = Foot()
    d = Defects(on={"short", "noise", "spikes", "dropout"}, short_periods=7)
    rec = record(spec, 15.0, 1e-4, 5120.0, d, seed=7)
    avg = average_recording(as_recording("foot", rec), min_periods=4)
    cycle = avg.cycle
    assert 5 <= cycle.n_periods <= 7
    assert cycle.provenance["glitches"]["periods_left_out"] in (1, 2)
    assert cycle.provenance["glitches"]["displacement"]["spikes"] == 4
    z, f = truth_cycle(spec, 15.0, 1e-4, cycle.phase.size)
    assert np.sqrt(np.mean((cycle.displacement - z) ** 2)) < 0.01 * np.std(z)
    assert np.sqrt(np.mean((cycle.force - f) ** 2)) < 0.01 * np.std(f)
    assert cycle.frequency == pytest.approx(15.0, rel=2e-5)


@pytest.mark.parametrize("flip", ["force", "displacement", "both"])
def test_a_wrong_sign_in_the_channel_map_is_refused(flip):
    """A lab whose load cell reads tension positive (or whose transducer reads extension
    positive) and a channel map without scale = -1: the averaged foot gives out energy and
    softens as it is compressed. Before, it was averaged and fitted without a word (E_M
    100-340 %, 'best by E_M: foot_maxwell' with a negative stiffness); it is refused with
    the file and the fix. Both signs flipped is the same law and is accepted."""
    rec = record(Foot(), 15.0, 1e-4, 5120.0, Defects(on={"noise"}, steady_periods=10), seed=2)
    if flip in ("force", "both"):
        rec["f"] = -rec["f"]
    if flip in ("displacement", "both"):
        rec["z"] = -rec["z"]
    recording = as_recording("foot", rec, "lab2_run7")
    if flip == "both":
        assert average_recording(recording).cycle.n_periods >= 7   # 9 complete from 10
        return
    with pytest.raises(RecordingError, match=r"lab2_run7\.mcap: the force falls as the displacement"
                                             r" grows .* wrong sign .* scale = -1"):
        average_recording(recording, source="lab2_run7.mcap")
