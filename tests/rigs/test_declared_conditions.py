"""Declared conditions against the measured signal (issue 19, item 2): a recording whose
declared excitation amplitude or preload is not what its signals show is refused, naming
the file, the condition and both values; a rig's usual tracking error passes; the rule is
the same at any scale (rigs/signals/declared.py)."""
from __future__ import annotations

import re

import numpy as np
import pytest
from click.testing import CliRunner

from rig_records import F_REF, foot_record, scaled, strut_record
from washlab.pipeline.cli import main
from washlab.rigs.archive.write import write_recording
from washlab.rigs.errors import RecordingError
from washlab.rigs.signals.averaging import average_recording
from washlab.rigs.signals.declared import CONDITION_TOL, compare_declared

SOURCE = "/lab/day1/strut_08.mcap"
SCALES = [dict(force=1.0, length=1.0), dict(force=1000.0, length=1e-3),
          dict(force=1000.0, length=1e3), dict(force=1e-3, length=1.0)]


def test_a_flipped_byte_in_the_declared_amplitude_is_refused_naming_the_file(tmp_path):
    """A flipped byte turned the 2 mm stroke's property into 126.976 m: `washlab average`
    refuses the file (exit 2), naming it, the condition, and both values with their unit."""
    write_recording(strut_record(declared_amplitude=126.976, name="strut_08"),
                    tmp_path / "strut_08.mcap")
    result = CliRunner().invoke(main, ["average", str(tmp_path / "strut_08.mcap"),
                                       "--out", str(tmp_path / "cycles"), "--no-figures"])
    assert result.exit_code == 2, result.output
    message = result.output
    assert "strut_08.mcap" in message and "excitation_amplitude" in message
    assert "126.976 m" in message
    measured = re.search(r"the measured (\S+) m ", message)
    assert measured and float(measured.group(1)) == pytest.approx(2e-3, rel=1e-3)
    assert not list((tmp_path / "cycles").glob("*.cycle.json"))


@pytest.mark.parametrize("off", [0.9, 1.1, 1.2, 1 / 1.2])
def test_a_rig_missing_its_stroke_by_10_to_20_percent_is_accepted(off):
    """What was declared is 10-20 % off what the rig did (a tapered test, a servo near its
    bandwidth): accepted, and the comparison is in the provenance."""
    cycle = average_recording(strut_record(declared_amplitude=2e-3 * off), source=SOURCE).cycle
    check = cycle.provenance["declared_conditions"]["excitation_amplitude"]
    assert check["declared"] == pytest.approx(2e-3 * off) and check["unit"] == "m"
    assert check["measured"] == pytest.approx(2e-3, rel=1e-3)
    assert check["ratio"] == pytest.approx(1 / off, rel=1e-3)


@pytest.mark.parametrize("factor", [2.0, 0.5, 25.4, 1 / 25.4])
def test_a_factor_of_2_or_a_unit_slip_in_the_amplitude_is_refused(factor):
    """The peak-to-peak stroke given as the amplitude (2), or inches read as mm (25.4)."""
    with pytest.raises(RecordingError, match="excitation_amplitude") as info:
        average_recording(strut_record(declared_amplitude=2e-3 * factor), source=SOURCE)
    assert SOURCE in str(info.value) and f"{2e-3 * factor:.6g} m" in str(info.value)


def test_the_declared_frequency_goes_through_the_same_rule():
    cycle = average_recording(strut_record(declared_amplitude=2e-3), source=SOURCE).cycle
    check = cycle.provenance["declared_conditions"]["excitation_frequency"]
    assert check["unit"] == "Hz" and check["ratio"] == pytest.approx(1.0, abs=1e-3)
    with pytest.raises(RecordingError, match=r"declared excitation_frequency, -7.5 Hz"):
        compare_declared(SOURCE, "excitation_frequency", -7.5, 7.5)


def test_nothing_declared_nothing_compared():
    cycle = average_recording(strut_record(declared_amplitude=None), source=SOURCE).cycle
    assert set(cycle.provenance["declared_conditions"]) == {"excitation_frequency"}


@pytest.mark.parametrize("declared, ok", [(F_REF, True), (0.9 * F_REF, True),
                                          (1.1 * F_REF, True), (2 * F_REF, False),
                                          (0.5 * F_REF, False), (1000 * F_REF, False)])
def test_the_preload_is_the_force_at_the_centre_of_the_stroke(declared, ok):
    """A foot stroked about its static compression under 180 N: a declared preload within
    10 % passes, a factor of 2 or a kN/N slip is refused naming the preload and both values."""
    rec = foot_record(declared_preload=declared)
    if ok:
        check = average_recording(rec, source=SOURCE).cycle.provenance["declared_conditions"]
        assert check["preload"]["measured"] == pytest.approx(F_REF, rel=0.02)
        assert check["preload"]["unit"] == "N"
    else:
        with pytest.raises(RecordingError, match=f"declared preload, {declared:.6g} N") as info:
            average_recording(rec, source=SOURCE)
        measured = re.search(r"the measured (\S+) N ", str(info.value))
        assert SOURCE in str(info.value) and float(measured.group(1)) == pytest.approx(
            F_REF, rel=0.02)


def test_a_foot_that_lifts_off_keeps_its_preload_though_its_mean_force_does_not():
    """0.5 mm about 0.28 mm of static compression: the foot lifts off and its progressive
    law pulls the mean force far above the preload (the shipped foot_01: 1258 N on 180 N);
    the force at the centre of the stroke is still the preload, and the record passes."""
    cycle = average_recording(foot_record(amplitude=0.5e-3, frequency=5.0),
                              source=SOURCE).cycle
    assert cycle.force.mean() > (1 + CONDITION_TOL) * F_REF
    assert cycle.provenance["declared_conditions"]["preload"]["ratio"] == pytest.approx(1.0,
                                                                                        abs=0.05)


@pytest.mark.parametrize("scale", SCALES, ids=lambda s: f"F x{s['force']:g}, x x{s['length']:g}")
def test_the_rule_is_the_same_at_every_scale(scale):
    """The same records in kN or mN, m or mm: accepted and refused alike."""
    good = scaled(strut_record(declared_amplitude=2.2e-3), **scale)
    check = average_recording(good, source=SOURCE).cycle.provenance["declared_conditions"]
    assert check["excitation_amplitude"]["ratio"] == pytest.approx(1 / 1.1, rel=1e-3)
    for bad in (scaled(strut_record(declared_amplitude=4e-3), **scale),
                scaled(foot_record(declared_preload=2 * F_REF), **scale)):
        with pytest.raises(RecordingError, match="does not match the measured"):
            average_recording(bad, source=SOURCE)
    foot = average_recording(scaled(foot_record(), **scale), source=SOURCE).cycle
    measured = foot.provenance["declared_conditions"]["preload"]["measured"]
    assert measured == pytest.approx(F_REF * scale["force"], rel=0.02)
    assert np.isfinite(measured)
