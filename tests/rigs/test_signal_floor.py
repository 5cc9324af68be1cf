"""Motion and force above their floor (issue 19, item 5): a record whose stroke or force
does not rise above its sensor's noise and resolution is refused by the averaging, naming
the file, the signal and both figures; the same record at a realistic stroke passes; the
rule is the same at any scale (rigs/signals/floor.py)."""
from __future__ import annotations

import re

import numpy as np
import pytest

from rig_records import scaled, strut_record
from washlab.rigs.average import run_average
from washlab.rigs.archive.write import write_recording
from washlab.rigs.errors import RecordingError
from washlab.rigs.recording import Recording, Signal
from washlab.rigs.signals.averaging import average_recording
from washlab.rigs.signals.floor import FLOOR_MULTIPLE, check_floor, value_step

SOURCE = "/lab/day1/strut_tiny.mcap"
SCALES = [dict(force=1.0, length=1.0), dict(force=1000.0, length=1e-3),
          dict(force=1000.0, length=1e3), dict(force=1e-3, length=1.0)]


def figures(message: str, unit: str) -> tuple[float, float]:
    """The periodic part and the floor a refusal names."""
    found = re.search(rf"its periodic part, (\S+) {unit} .* its floor of (\S+) {unit},", message)
    assert found, message
    return float(found.group(1)), float(found.group(2))


def tiny_stroke(**kw) -> Recording:
    """A 1e-9 mm stroke, the load cell's realistic 0.4 N of noise on the force it gives
    (1e-7 N). The displacement's noise is put below the stroke (1e-15 m): with an LVDT's
    real 5 um the spectral search already finds no excitation (next test), and it is the
    force's floor that must catch the record the issue describes, which passed the
    averaging before."""
    return strut_record(amplitude=1e-12, noise_x=1e-15, **kw)


def test_a_1e_9_mm_stroke_is_refused_for_its_force(tmp_path):
    write_recording(tiny_stroke(name="strut_tiny"), tmp_path / "strut_tiny.mcap")
    summary = run_average([tmp_path], tmp_path / "cycles")
    assert summary["n_ok"] == 0 and len(summary["failed"]) == 1
    error = summary["failed"][0]["error"]
    assert "strut_tiny.mcap" in error and "channel 'force'" in error
    part, floor = figures(error, "N")
    assert floor == pytest.approx(0.4, rel=0.1) and part < FLOOR_MULTIPLE * floor
    assert not list((tmp_path / "cycles").glob("*.cycle.json"))


def test_a_1e_9_mm_stroke_on_a_real_lvdt_is_refused_too():
    with pytest.raises(RecordingError, match="no periodic excitation"):
        average_recording(strut_record(amplitude=1e-12), source=SOURCE)


@pytest.mark.parametrize("snr", [2.0, 3.0])
def test_a_stroke_of_a_few_noise_deviations_is_refused_for_its_displacement(snr):
    """At 10 kHz and 5 Hz the steady detection takes a stroke of 2 or 3 noise deviations
    (2000 samples a period fit its amplitude well): the displacement's floor refuses it."""
    rec = strut_record(amplitude=2e-3, noise_x=2e-3 / snr, rate=10_000.0, frequency=5.0)
    with pytest.raises(RecordingError, match="channel 'displacement'") as info:
        average_recording(rec, source=SOURCE)
    part, floor = figures(str(info.value), "m")
    assert SOURCE in str(info.value) and floor == pytest.approx(2e-3 / snr, rel=0.1)
    assert part == pytest.approx(2e-3, rel=0.1)


@pytest.mark.parametrize("steps", [2, 3])
def test_a_stroke_of_a_few_quantisation_steps_is_refused(steps):
    """A noise-free displacement rounded to steps of 1/steps of the stroke: the quantiser's
    staircase, not a loop; its step is named."""
    step = 2e-3 / steps
    rec = strut_record(noise_x=0.0, quantum_x=step)
    with pytest.raises(RecordingError, match="channel 'displacement'") as info:
        average_recording(rec, source=SOURCE)
    assert f"its quantisation step, {step:.3g} m" in str(info.value)


def test_a_realistic_stroke_is_accepted_with_its_floors_recorded():
    cycle = average_recording(strut_record(amplitude=2e-3), source=SOURCE).cycle
    floor = cycle.provenance["floor"]
    assert floor["displacement"]["noise"] == pytest.approx(5e-6, rel=0.1)
    assert floor["force"]["noise"] == pytest.approx(0.4, rel=0.1)
    for record in floor.values():
        assert record["ratio"] > 10 * FLOOR_MULTIPLE
    quantised = average_recording(strut_record(noise_x=0.0, quantum_x=2e-3 / 20),
                                  source=SOURCE).cycle
    assert quantised.provenance["floor"]["displacement"]["step"] == pytest.approx(1e-4)


@pytest.mark.parametrize("scale", SCALES, ids=lambda s: f"F x{s['force']:g}, x x{s['length']:g}")
def test_the_rule_is_the_same_at_every_scale(scale):
    """Forces x1000, lengths in m or mm: the same verdicts, and the same ratios."""
    good = average_recording(scaled(strut_record(), **scale), source=SOURCE).cycle
    base = average_recording(strut_record(), source=SOURCE).cycle
    for name in ("displacement", "force"):
        assert good.provenance["floor"][name]["ratio"] == pytest.approx(
            base.provenance["floor"][name]["ratio"], rel=1e-6)
    with pytest.raises(RecordingError, match="channel 'force'"):
        average_recording(scaled(tiny_stroke(), **scale), source=SOURCE)
    noisy = strut_record(amplitude=2e-3, noise_x=1e-3, rate=10_000.0, frequency=5.0)
    with pytest.raises(RecordingError, match="channel 'displacement'"):
        average_recording(scaled(noisy, **scale), source=SOURCE)


def test_a_dead_channel_is_refused_as_one():
    rec = strut_record()
    force = rec["force"]
    rec.signals["force"] = Signal("force", np.full(force.values.size, 12.5), force.rate, "N")
    with pytest.raises(RecordingError, match="channel 'force'.*hold the one value 12.5 N"):
        average_recording(rec, source=SOURCE)


@pytest.mark.parametrize("value", [0.0, 1e-3])
def test_a_displacement_that_never_changes_is_refused_as_a_dead_channel(value):
    """A 1e-9 mm stroke that the ADC rounds away entirely: a displacement of zeros once
    passed the spectral search (a spectrum of zeros) and divided by its zero amplitude
    later (an internal error, exit 1)."""
    rec = strut_record()
    x = rec["displacement"]
    rec.signals["displacement"] = Signal("displacement", np.full(x.values.size, value),
                                         x.rate, "m")
    with pytest.raises(RecordingError, match="channel 'displacement'.*hold the one value"):
        average_recording(rec, source=SOURCE)


def test_the_step_is_a_quantiser_s_not_an_unquantised_signal_s():
    rng = np.random.default_rng(3)
    t = np.arange(20_000) / 2000.0
    noisy = np.sin(2 * np.pi * 3.3 * t) + rng.normal(0, 1e-3, t.size)
    assert value_step(noisy) == 0.0
    assert value_step(np.round(noisy / 0.01) * 0.01 * 1e-3) == pytest.approx(1e-5)
    clean = np.sin(2 * np.pi * np.arange(400) / 12)      # 12 samples a period: no grid
    assert value_step(clean) == 0.0
    record = check_floor(SOURCE, "force", "N", np.sin(np.linspace(0, 2 * np.pi, 64)), noisy)
    assert record["floor"] == pytest.approx(1e-3, rel=0.2)
