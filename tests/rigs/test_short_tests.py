"""Standard short tests of a friction damper, as another lab runs them (issue 24).

The records come from tests/rigs/friction_rig.py, a friction damper on a servo-hydraulic
rig simulated with its own small ODE (set-valued stick-slip friction with a breakaway, a
fixture mode that rings after each reversal, asperity chatter, stroke-to-stroke friction
scatter of 1 %, 25 % more friction one way, an actuator lag, a wandering stroke): no
washlab law. Each test is 7 periods at 1 kHz, 2 of them cosine ramps at each end, so 3
steady periods, at three force scales. Before, `average` refused every such record ("no
steady part: the displacement amplitude varies by 4.6-6.7 % from period to period" or
"only 1 complete steady period"), and its glitch repair changed up to 61 samples of the
chatter of one record.
"""
from __future__ import annotations

import re

import numpy as np
import pytest

from friction_rig import FrictionTest, channel_map, record, write_csv
from washlab.rigs.archive.read import read_recording
from washlab.rigs.errors import RecordingError
from washlab.rigs.ingest.stage import run_ingest
from washlab.rigs.average import run_average
from washlab.rigs.recording import Recording, Signal
from washlab.rigs.signals.averaging import average_recording
from washlab.rigs.signals.cycles import load_cycle
from washlab.rigs.signals.glitches import find_glitches
from washlab.rigs.signals.steady import sample_noise

SCALES = (20.0, 1e3, 2e4)                 # N of friction
TESTS = ((0.5, 0.02), (1.0, 0.03), (2.0, 0.012))   # Hz, m (half the stroke)
_CACHE: dict = {}


def simulated(**kw) -> dict:
    test = FrictionTest(**kw)
    if test not in _CACHE:
        _CACHE[test] = (test, record(test))
    return _CACHE[test][1]


def as_recording(rec: dict, name: str = "damper", part: slice = slice(None)) -> Recording:
    t0 = float(rec["t"][part][0])
    return Recording("strut", {
        "displacement": Signal("displacement", rec["x"][part], rec["rate"], "m", t0=t0),
        "force": Signal("force", rec["f"][part], rec["rate"], "N", t0=t0)},
        {"excitation_frequency": rec["frequency"]}, {"source_file": f"{name}.csv"}, name)


def steady_truth(rec: dict, cycle) -> np.ndarray:
    """The noise-free force averaged over the cycle's periods, on its phase grid."""
    t = cycle.provenance["window_start"] + (np.arange(cycle.n_periods)[:, None]
                                            + cycle.phase[None, :]) / cycle.frequency
    return np.interp(t, rec["t"], rec["f_true"]).mean(axis=0)


@pytest.mark.parametrize("friction", SCALES)
@pytest.mark.parametrize("frequency, amplitude", TESTS)
def test_keeps_exactly_the_three_steady_periods(friction, frequency, amplitude):
    seed = SCALES.index(friction) + 3 * TESTS.index((frequency, amplitude))
    rec = simulated(friction=friction, frequency=frequency, amplitude=amplitude, seed=seed)
    cycle = average_recording(as_recording(rec)).cycle           # default options
    assert cycle.n_periods == 3
    one_sample = 1.0 / rec["rate"]
    assert cycle.provenance["window_start"] == pytest.approx(rec["steady_start"], abs=one_sample)
    assert cycle.provenance["window_stop"] == pytest.approx(rec["steady_stop"], abs=one_sample)
    assert cycle.frequency == pytest.approx(frequency, rel=1e-3)
    # the average is the true force of those periods within the sensor noise (0.2 % of the
    # friction per sample, 1/sqrt 3 of it after averaging, plus the spline between samples
    # at the breakaway)
    err = cycle.force - steady_truth(rec, cycle)
    assert np.sqrt(np.mean(err ** 2)) < 0.01 * friction
    # three periods give a spread, which the fit's weights and the loop's noise floor use
    assert np.median(cycle.force_std) > 0.5 * 2e-3 * friction


def test_a_record_trimmed_to_its_steady_part_keeps_its_three_periods():
    """The lab trimmed a record by hand to its 3 steady periods; before, the edge check cut
    the end periods, whose force amplitude differs by about 1 % (the stroke-to-stroke
    friction scatter), and kept 1."""
    rec = simulated(friction=1e3, frequency=1.0, amplitude=0.03, seed=11)
    t = rec["t"]
    part = slice(int(np.searchsorted(t, rec["steady_start"])),
                 int(np.searchsorted(t, rec["steady_stop"])) + 1)
    cycle = average_recording(as_recording(rec, part=part)).cycle
    assert cycle.n_periods == 3


def test_a_longer_record_with_sensor_drift_keeps_every_steady_period():
    rec = simulated(friction=1e3, frequency=2.0, amplitude=0.02, periods=16, seed=12,
                    drift_x=0.05, drift_f=0.05)
    cycle = average_recording(as_recording(rec)).cycle
    assert cycle.n_periods == rec["steady_periods"] == 12
    assert cycle.provenance["window_start"] == pytest.approx(rec["steady_start"], abs=1e-3)


def test_a_ramp_only_record_is_refused_naming_periods_measure_value_and_threshold():
    """Two periods up and two down: no steady part. The refusal says which periods were
    taken for steady, what keeps their neighbours out, by how much, and the limit."""
    rec = simulated(friction=1e3, frequency=1.0, amplitude=0.02, periods=4, seed=13)
    with pytest.raises(RecordingError) as info:
        average_recording(as_recording(rec), source="ramps.mcap")
    message = str(info.value)
    assert message.startswith("ramps.mcap: ")
    # which periods were taken for steady, by index and time ...
    assert re.search(r"(only [0-2] complete steady period\(s\), |stretch, )periods? [\d-]+ "
                     r"\([\d.]+-[\d.]+ s\)", message), message
    # ... and for a neighbour, the measure that keeps it out, its value and the threshold
    assert re.search(r"period \d+ \([\d.]+-[\d.]+ s\) (before|after) it:? (its|the) "
                     r"(displacement amplitude|frequency)[a-z ]* (differs by|would span) "
                     r"[\d.]+%, beyond the (limit|band) of [\d.]+%", message), message


def test_chatter_is_not_repaired_and_a_true_spike_is():
    """The chatter jumps up and down between samples thousands of times a record, and
    stick-slip steps stay; none of that is a glitch. A sensor spike on top of it is."""
    rec = dict(simulated(friction=1e3, frequency=0.5, amplitude=0.02, seed=14))
    friction, noise = 1e3, 2e-3 * 1e3
    jumps = np.abs(np.diff(rec["f_true"])) > 8 * noise
    assert jumps.sum() > 1000
    # two interference spikes where the damper slides fast (no chatter there)
    crossings = rec["steady_start"] + np.array([0.25, 1.25]) / rec["frequency"]
    planted = np.searchsorted(rec["t"], crossings)
    rec["f"] = rec["f"].copy()
    rec["f"][planted] += np.array([0.3, -0.25]) * friction
    g = find_glitches(rec["f"], sample_noise(rec["f"]))
    assert set(planted) <= set(g.spikes.tolist())
    others = np.setdiff1d(g.spikes, planted)
    assert others.size <= 0.01 * jumps.sum()
    # what else it repaired (one or two samples at a time) leaves its neighbours and comes
    # back in the truth too: a stick-slip blip of a millisecond, as a glitch looks
    yt = rec["f_true"]
    for run in np.split(others, np.flatnonzero(np.diff(others) > 1) + 1):
        if run.size:
            a, b = run[0] - 1, run[-1] + 1
            line = yt[a] + (yt[b] - yt[a]) * (run - a) / (b - a)
            off = yt[run] - line
            assert run.size <= 2 and np.all(np.abs(off) > 8 * noise), (run, off)
            assert np.all(off > 0) or np.all(off < 0)
    cycle = average_recording(as_recording(rec)).cycle
    glitches = cycle.provenance["glitches"]
    assert glitches["force"]["samples_changed"] == g.spikes.size
    assert glitches["displacement"]["samples_changed"] == 0


def test_a_repair_of_more_than_a_small_share_is_refused_naming_the_signal():
    """Isolated spikes in 3 % of the force samples are not rare glitches: the record is
    refused, naming the signal and the share, unless the share is allowed."""
    rate, f = 1000.0, 2.0
    t = np.arange(int(6 / f * rate)) / rate
    x = 0.01 * np.sin(2 * np.pi * f * t)
    rng = np.random.default_rng(5)
    force = 3e4 * x + rng.normal(0, 0.5, t.size)
    spikes = np.arange(20, t.size - 20, 33)           # 3 % of the samples, each isolated
    force[spikes] += 60.0
    rec = Recording("strut", {"displacement": Signal("displacement", x, rate, "m"),
                              "force": Signal("force", force, rate, "N")},
                    {"excitation_frequency": f}, {}, "spiky")
    with pytest.raises(RecordingError, match=r"spiky\.mcap: channel 'force': the glitch repair "
                                             r"would change 90 of its 3000 samples \(3\.00%\), "
                                             r"more than the 2\.00% a repair may change "
                                             r"\(max_repair_share\)"):
        average_recording(rec, source="spiky.mcap")
    cycle = average_recording(rec, source="spiky.mcap", max_repair_share=0.05).cycle
    assert cycle.provenance["glitches"]["force"]["spikes"] == spikes.size


@pytest.mark.parametrize("layout", ["inch_kip", "kN_um"])
def test_a_foreign_layout_through_its_sidecar_and_map(tmp_path, layout):
    """The lab's CSV in inch and kip (or kN and um) with a TOML sidecar, read through its
    own channel map: ingest and average with default options keep the 3 steady periods
    and give the cycle in SI."""
    friction = 1e4
    rec = simulated(friction=friction, frequency=1.0, amplitude=0.03, seed=15)
    raw = tmp_path / "raw"
    raw.mkdir()
    write_csv(raw / "fd10_1hz.csv", rec, layout)
    (tmp_path / "map.toml").write_text(channel_map(layout))
    ing = run_ingest([raw], "strut", tmp_path / "map.toml", tmp_path / "rec")
    assert not ing["failed"], ing["failed"]
    summary = run_average([tmp_path / "rec"], tmp_path / "cyc")
    assert summary["n_ok"] == 1, summary["failed"]
    entry = summary["cycles"][0]
    assert entry["n_periods"] == 3
    assert entry["samples_changed"]["displacement"] == 0
    cycle = load_cycle(entry["cycle"])
    assert cycle.amplitude == pytest.approx(0.03, rel=5e-3)
    recording = read_recording(tmp_path / "rec" / "fd10_1hz.mcap")
    assert recording.conditions["excitation_frequency"] == pytest.approx(1.0)
    err = cycle.force - steady_truth(rec, cycle)
    assert np.sqrt(np.mean(err ** 2)) < 0.01 * friction
