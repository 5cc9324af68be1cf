"""Messages of the readers that say what is wrong with which file and channel (issue 19,
item 7), each from a real file of its format."""
from __future__ import annotations

import struct

import numpy as np
import pytest
from labview import MAPS, rig_channels, write_rig_tdms
from nptdms import ChannelObject, GroupObject, RootObject, TdmsWriter
from test_raw_formats import _lvm

from washlab.rigs.archive.read import read_recording
from washlab.rigs.formats.raw import read_raw
from washlab.rigs.ingest.stage import run_ingest


def _refused(tmp_path, src, cmap=MAPS / "strut.toml") -> str:
    out = tmp_path / "out"
    summary = run_ingest([src], "strut", cmap, out)
    assert summary["ingested"] == [] and len(summary["failed"]) == 1
    assert list(out.iterdir()) == []
    return summary["failed"][0]["error"]


# -- TDMS cut inside its first segment ----------------------------------------------------

@pytest.mark.parametrize("keep, where", [
    (10, "its 10 bytes end inside the 28-byte lead-in of its first segment's header"),
    (28, "its 28 bytes end inside its first segment's header"),
    (200, "its 200 bytes end inside its first segment's header"),
    ("data", "end inside its first segment's data"),
])
def test_a_tdms_cut_inside_its_first_segment_says_so(tmp_path, keep, where):
    src = write_rig_tdms(tmp_path / "s.tdms", "strut", rig_channels("strut", n=2000), segments=1)
    data = src.read_bytes()
    if keep == "data":                        # past the metadata, inside the samples
        raw_offset = struct.unpack("<Q", data[20:28])[0]
        keep = 28 + raw_offset + 100
    src.write_bytes(data[:keep])
    message = _refused(tmp_path, src)
    assert message.startswith(f"{src}: truncated TDMS file: ")
    assert where in message and "so it holds no complete segment" in message
    assert "groups: none" not in message and "missing" not in message


def test_a_tdms_without_any_channel_says_so(tmp_path):
    src = tmp_path / "empty.tdms"
    with TdmsWriter(src) as writer:               # whole, but its header names no channel
        writer.write_segment([RootObject(properties={"Specimen": "S-1"})])
    message = _refused(tmp_path, src)
    assert "channel 'LVDT': missing" in message and "the file has: no channel at all" in message
    assert "groups: none" not in message


# -- LVM header numbers -------------------------------------------------------------------

@pytest.mark.parametrize("field, column, bad", [
    ("Delta_X", 0, "abc"), ("Delta_X", 1, "1.2.3"), ("Delta_X", 1, "'0.002'"), ("X0", 0, "zero")])
def test_an_lvm_header_field_without_a_number_is_named_with_line_and_channel(tmp_path, field,
                                                                              column, bad):
    cols = {"LVDT": np.zeros(20), "Load_Cell": np.ones(20)}
    src = _lvm(tmp_path / "s.lvm", cols, {"LVDT": "mm", "Load_Cell": "N"}, 0.002)
    lines = src.read_text().split("\n")
    number = next(i for i, line in enumerate(lines) if line.startswith(field + "\t"))
    fields = lines[number].split("\t")
    fields[1 + column] = bad
    lines[number] = "\t".join(fields)
    src.write_text("\n".join(lines))
    message = _refused(tmp_path, src)
    channel = list(cols)[column]
    assert message == (f"{src}: channel '{channel}': line {number + 1}: the header field "
                       f"{field} holds {bad!r} where a number "
                       f"({'the sample interval, s' if field == 'Delta_X' else 'the time of the first sample, s'}) "
                       "is expected")


# -- TDMS string channels -----------------------------------------------------------------

def _with_text_channel(path, mapped: bool):
    raw = rig_channels("strut", n=400)
    props = {"wf_increment": 1e-3, "wf_start_offset": 0.0}
    text = [f"note {i}" for i in range(400)]
    with TdmsWriter(path) as writer:
        writer.write_segment([
            RootObject(properties={"Specimen": "S-1"}), GroupObject("Measurement"),
            ChannelObject("Measurement", "LVDT", text if mapped else raw["LVDT"],
                          properties={**props, "unit_string": "mm"}),
            ChannelObject("Measurement", "Load_Cell", raw["Load_Cell"],
                          properties={**props, "unit_string": "N"}),
            ChannelObject("Measurement", "Operator_Notes", text, properties=props)])
    return path, raw, text


def test_a_tdms_string_channel_mapped_as_a_signal_is_named(tmp_path):
    src, _, _ = _with_text_channel(tmp_path / "s.tdms", mapped=True)
    message = _refused(tmp_path, src)
    assert message == f"{src}: channel 'LVDT': holds text (strings), not numbers"


def test_a_tdms_string_channel_nobody_maps_does_not_stop_the_file(tmp_path):
    src, raw, text = _with_text_channel(tmp_path / "s.tdms", mapped=False)
    notes = read_raw(src).find("Operator_Notes", "Measurement")[0]
    assert list(notes.values) == text
    summary = run_ingest([src], "strut", MAPS / "strut.toml", tmp_path / "out")
    assert summary["failed"] == []
    assert np.array_equal(read_recording(tmp_path / "out" / "s.mcap")["force"].values,
                          raw["Load_Cell"])


# -- a unit washlab does not know, under a map that gives one -----------------------------

def test_an_unknown_file_unit_is_refused_even_where_the_map_gives_a_unit(tmp_path):
    raw = rig_channels("strut", n=2000)
    src = write_rig_tdms(tmp_path / "s.tdms", "strut", raw, units={"LVDT": "furlong"})
    message = _refused(tmp_path, src)                   # the shipped map says mm
    assert message.startswith(f"{src}: channel 'LVDT': the file says unit 'furlong', which "
                              "washlab does not know, and the channel map says 'mm'")
    assert "override_file_unit = true" in message
    # a map that says its unit wins takes it
    cmap = tmp_path / "override.toml"
    cmap.write_text((MAPS / "strut.toml").read_text().replace(
        'unit = "mm"\n', 'unit = "mm"\noverride_file_unit = true\n', 1))
    summary = run_ingest([src], "strut", cmap, tmp_path / "out")
    assert summary["failed"] == []
    got = read_recording(tmp_path / "out" / "s.mcap")["displacement"].values
    assert np.array_equal(got, raw["LVDT"] * 1e-3)
