"""Channel maps: the shipped ones load, a foreign one converts, every mistake is named."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from washlab.rigs.formats.channel_map import SignalMapping, load_channel_map, parse_channel_map
from washlab.rigs.errors import RecordingError
from washlab.rigs.canonical import CONDITIONS, RIGS
from washlab.rigs.formats.units import to_si

MAPS = Path(__file__).resolve().parents[2] / "data" / "maps"

FOREIGN = """
rig = "strut"
group = "Data"
time = "Time_s"
[signals.displacement]
channel = "Stroke"
unit = "in"
[signals.force]
channel = "Axial Load"
unit = "kip"
scale = -1.0           # this lab's load cell reads tension positive
[conditions]
excitation_amplitude = { property = "Amp", unit = "in" }
excitation_frequency = { property = "Freq" }
specimen = { property = "Part", default = "unknown" }
"""


@pytest.mark.parametrize("rig", list(RIGS))
def test_shipped_maps_cover_every_required_signal(rig):
    cmap = load_channel_map(MAPS / f"{rig}.toml", rig=rig)
    assert set(RIGS[rig].required) <= set(cmap.signals)
    assert cmap.text == (MAPS / f"{rig}.toml").read_text()


def test_foreign_map_in_inch_and_kip():
    cmap = parse_channel_map(FOREIGN, path="lab.toml", rig="strut")
    disp, unit = cmap.signals["displacement"].to_si(np.array([1.0, -0.5]), None, expected_unit="m")
    assert unit == "in" and np.array_equal(disp, np.array([0.0254, -0.0127]))
    force, _ = cmap.signals["force"].to_si(np.array([2.0]), "kip", expected_unit="N")
    assert force[0] == pytest.approx(-2 * 4448.2216152605, rel=1e-15)
    cond = cmap.condition_values({"Amp": 0.5, "Freq": "12.5"})
    assert cond == {"excitation_amplitude": pytest.approx(0.0127), "excitation_frequency": 12.5,
                    "specimen": "unknown"}
    assert cmap.time == "Time_s" and cmap.group == "Data"


def test_file_unit_is_used_when_the_map_gives_none():
    cmap = parse_channel_map(FOREIGN.replace('unit = "in"\n', "", 1))
    values, unit = cmap.signals["displacement"].to_si(np.array([10.0]), "mm", expected_unit="m")
    assert unit == "mm" and values[0] == pytest.approx(0.01)
    with pytest.raises(RecordingError, match="channel 'Stroke': no unit"):
        cmap.signals["displacement"].to_si(np.array([1.0]), "", path="f.tdms")
    with pytest.raises(RecordingError, match="f.tdms: channel 'Stroke': unknown unit 'furlong'"):
        cmap.signals["displacement"].to_si(np.array([1.0]), "furlong", path="f.tdms")
    with pytest.raises(RecordingError, match="'N' is a N unit, but signal 'displacement' is in m"):
        cmap.signals["displacement"].to_si(np.array([1.0]), "N", path="f.tdms", expected_unit="m")


def test_map_and_file_disagreeing_on_the_unit_is_an_error():
    cmap = parse_channel_map(FOREIGN)
    with pytest.raises(RecordingError, match="file says unit 'mm' but the channel map says 'in'"):
        cmap.signals["displacement"].to_si(np.array([1.0]), "mm", path="f.tdms", expected_unit="m")
    forced = parse_channel_map(FOREIGN.replace('unit = "in"\n', 'unit = "in"\noverride_file_unit = true\n', 1))
    values, unit = forced.signals["displacement"].to_si(np.array([1.0]), "mm", expected_unit="m")
    assert unit == "in" and values[0] == 0.0254


def test_a_sign_flip_or_calibration_scale_does_not_hide_a_unit_the_file_contradicts():
    # the file's load cell channel is in kN; the map flips its sign (scale -1) but names
    # N: the samples would be read 1000 times too small (a new user's foreign strut)
    flipped = parse_channel_map(FOREIGN.replace('unit = "kip"', 'unit = "N"'))
    with pytest.raises(RecordingError, match="file says unit 'kN' but the channel map says 'N' "
                                             r"\(the map's unit is that of raw x scale \+ offset; "
                                             "scale -1 does not convert 'kN' to 'N', which takes 1000"):
        flipped.signals["force"].to_si(np.array([2.0]), "kN", path="f.tdms", expected_unit="N")
    calibrated = parse_channel_map(FOREIGN.replace('scale = -1.0', 'scale = 1.02').replace(
        'unit = "kip"', 'unit = "N"'))
    with pytest.raises(RecordingError, match="scale 1.02 does not convert"):
        calibrated.signals["force"].to_si(np.array([2.0]), "kN", path="f.tdms", expected_unit="N")
    # a scale that is the conversion (here with the sign flip and a 2 % calibration) is one
    converted = parse_channel_map(FOREIGN.replace('scale = -1.0', 'scale = -1020.0').replace(
        'unit = "kip"', 'unit = "N"'))
    force, unit = converted.signals["force"].to_si(np.array([2.0]), "kN", path="f.tdms",
                                                   expected_unit="N")
    assert unit == "N" and force[0] == pytest.approx(-2040.0)
    # a voltage channel scaled to newtons: the file's unit is another quantity, no check
    volts = parse_channel_map(FOREIGN.replace('scale = -1.0', 'scale = 250.0').replace(
        'unit = "kip"', 'unit = "N"'))
    assert volts.signals["force"].to_si(np.array([2.0]), "V", expected_unit="N")[0][0] == 500.0


def test_a_motor_speed_in_revolutions_per_second():
    # a motor controller's speed in rev/s (a foreign machine rig gave it as Hz, refused)
    mapping = SignalMapping("motor_speed", "n", "rev/s")
    values, unit = mapping.to_si(np.array([10.0]), None, expected_unit="rad/s")
    assert unit == "rev/s" and values[0] == pytest.approx(20 * np.pi, rel=1e-15)
    as_hz = SignalMapping("motor_speed", "n", "Hz")
    with pytest.raises(RecordingError, match="is in rad/s; a speed in revolutions per second is "
                                             "'rev/s'"):
        as_hz.to_si(np.array([10.0]), None, path="m.tdms", expected_unit="rad/s")


@pytest.mark.parametrize("edit, message", [
    (('unit = "kip"', 'unit = "kips"'), "unknown unit 'kips'"),
    (('unit = "kip"', 'unit = "mm"'), "unit 'mm' is a m unit, but 'force' is in N"),
    (('channel = "Axial Load"', 'channel = "Stroke"'), "channel 'Stroke': mapped twice"),
    (('[signals.force]\nchannel = "Axial Load"\nunit = "kip"\nscale = -1.0', ''),
     "required strut signals not mapped: force"),
    (('[signals.force]', '[signals.torque]'), "rig 'strut' has no signal 'torque'"),
    (('scale = -1.0', 'scale = 0'), "scale must not be zero"),
    (('scale = -1.0', 'sclae = -1.0'), "unknown key.*sclae"),
    (('rig = "strut"', 'rig = "dryer"'), "'dryer' is not one of"),
    (('Amp", unit = "in"', 'Amp", unit = "N"'), "unit 'N' is a N unit, but 'excitation_amplitude'"),
    (('specimen = ', 'colour = '), "unknown condition"),
    (('time = "Time_s"', 'time = "Stroke"'), "time channel is also mapped"),
    (('group = "Data"', 'group = ['), "not valid TOML"),
])
def test_map_mistakes_name_the_file_and_entry(edit, message):
    text = FOREIGN.replace(*edit)
    assert text != FOREIGN
    with pytest.raises(RecordingError, match=message) as err:
        parse_channel_map(text, path="labmap.toml")
    assert str(err.value).startswith("labmap.toml: ")


def test_wrong_rig_and_missing_file(tmp_path):
    with pytest.raises(RecordingError, match="for the strut rig, not foot"):
        parse_channel_map(FOREIGN, rig="foot")
    with pytest.raises(RecordingError, match="nothere.toml: cannot read"):
        load_channel_map(tmp_path / "nothere.toml")


def test_non_numeric_condition_is_named():
    cmap = parse_channel_map(FOREIGN)
    with pytest.raises(RecordingError, match="run.tdms: condition 'excitation_frequency'.*'fast'"):
        cmap.condition_values({"Freq": "fast"}, path="run.tdms")


def test_raw_data_doc_lists_every_signal_and_condition_with_its_unit():
    doc = (MAPS.parents[1] / "docs" / "raw-data.md").read_text()
    for spec in RIGS.values():
        for s in spec.signals:
            assert f"| `{s.name}` | {s.unit} | {s.quantity} |" in doc, (spec.name, s.name)
    for name, unit in CONDITIONS.items():
        assert f"| `{name}` | {unit or 'text'} |" in doc, name


def _mapping(**kw):
    return SignalMapping("force", "Load", **kw)


def test_identity_conversion_returns_the_samples_exactly_without_a_copy():
    raw = np.random.default_rng(0).normal(size=1000)
    before = raw.copy()
    si, unit = _mapping(unit="N").to_si(raw, None)
    assert si is raw and unit == "N" and np.array_equal(raw, before)
    # float32 samples become float64, exactly, in a new array
    raw32 = raw.astype(np.float32)
    si32, _ = _mapping(unit="N").to_si(raw32, None)
    assert si32.dtype == np.float64 and np.array_equal(si32, raw32.astype(np.float64))


@pytest.mark.parametrize("unit, scale, offset", [("kip", 1.0, 0.0), ("kip", -1.0, 0.002),
                                                 ("N", 2.5, 0.0), ("kN", 1.0, -3.0)])
def test_conversion_leaves_the_callers_samples_alone_unless_handed_over(unit, scale, offset):
    raw = np.random.default_rng(1).normal(size=1000)
    before = raw.copy()
    want = to_si(before * scale + offset, unit)       # the map's formula (no -0.0 in the data)
    mapping = _mapping(unit=unit, scale=scale, offset=offset)
    si, _ = mapping.to_si(raw, None)
    assert np.array_equal(si, want) and np.array_equal(raw, before) and si is not raw
    si, _ = mapping.to_si(raw, None, in_place=True)               # handed over: converted there
    assert si is raw and np.array_equal(raw, want)
    ints = (before * 1000).astype(np.int32)                        # another dtype: never touched
    si, _ = mapping.to_si(ints, None, in_place=True)
    assert np.array_equal(ints, (before * 1000).astype(np.int32)) and si.dtype == np.float64
    frozen = before.copy()
    frozen.flags.writeable = False                                 # read-only: a new array
    si, _ = mapping.to_si(frozen, None, in_place=True)
    assert np.array_equal(si, want) and np.array_equal(frozen, before)
