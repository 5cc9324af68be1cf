"""Ingest: TDMS -> MCAP -> numpy for every rig, foreign maps, and every kind of bad input."""
from __future__ import annotations

import hashlib
import io

import numpy as np
import pytest
from labview import MAPS, rig_channels, rig_map, rig_properties, write_rig_tdms
from mcap.reader import NonSeekingReader

from washlab.rigs.archive.read import read_recording, read_speed
from washlab.rigs.formats.channel_map import load_channel_map
from washlab.rigs.errors import RecordingError
from washlab.rigs.ingest.stage import build_recording, run_ingest
from washlab.rigs.formats.raw import read_raw
from washlab.rigs.canonical import RIGS
from washlab.rigs.formats.units import to_si


@pytest.mark.parametrize("rig", list(RIGS))
def test_round_trip_tdms_to_mcap_to_numpy(tmp_path, rig):
    raw = rig_channels(rig)
    src = write_rig_tdms(tmp_path / f"{rig}_run.tdms", rig, raw)
    summary = run_ingest([src], rig, MAPS / f"{rig}.toml", tmp_path / "out")
    assert summary["failed"] == [] and len(summary["ingested"]) == 1
    out = tmp_path / "out" / f"{rig}_run.mcap"
    rec = read_recording(out)
    spec = rig_map(rig)
    assert set(rec.signals) == set(spec["signals"])
    for name, entry in spec["signals"].items():
        want = to_si(raw[entry["channel"]], entry["unit"])     # the declared conversion, exactly
        assert np.array_equal(rec[name].values, want), name
        assert rec[name].rate == 1000.0 and rec[name].t0 == 0.0
        assert rec[name].source_channel == entry["channel"] and rec[name].sensor == entry["sensor"]
        assert rec[name].unit == RIGS[rig].signal(name).unit
    expected_conditions = load_channel_map(MAPS / f"{rig}.toml").condition_values(rig_properties(rig))
    assert rec.conditions == expected_conditions
    meta = rec.metadata
    assert meta["source_sha256"] == hashlib.sha256(src.read_bytes()).hexdigest()
    assert meta["source_size"] == src.stat().st_size and meta["source_file"] == src.name
    assert meta["start_time"].startswith("2026-03-02T09:30:00")
    # the mcap library itself reads every message with CRC checks on
    n = sum(1 for _ in NonSeekingReader(io.BytesIO(out.read_bytes()), validate_crcs=True).iter_messages())
    assert n > 2 * len(spec["signals"])


def test_machine_speed_topic_from_the_tacho(tmp_path):
    src = write_rig_tdms(tmp_path / "spin.tdms", "machine", rig_channels("machine", n=4000))
    run_ingest([src], "machine", MAPS / "machine.toml", tmp_path)
    t, omega = read_speed(tmp_path / "spin.mcap")
    # the helper's tacho: 24 pulses per revolution at 240 pulses/s -> 10 rev/s
    assert t.size >= 30 and np.allclose(omega, 2 * np.pi * 10.0, rtol=2e-3)


FOREIGN = """
rig = "strut"
group = "Rig 2"
[signals.displacement]
channel = "Stroke"
unit = "in"
[signals.force]
channel = "Axial Load"
unit = "kip"
scale = -1.0
offset = 0.002
[conditions]
excitation_amplitude = { property = "Amp", unit = "in" }
excitation_frequency = { property = "Freq", unit = "Hz" }
specimen = { property = "Part" }
"""


def test_foreign_map_with_inch_and_kip(tmp_path):
    rng = np.random.default_rng(3)
    stroke, load = rng.normal(size=2500) * 0.3, rng.normal(size=2500) * 0.05
    src = write_rig_tdms(tmp_path / "lab.tdms", "strut", {"Stroke": stroke, "Axial Load": load},
                         rate=512.0, group="Rig 2", units={"Stroke": "in", "Axial Load": "kip"},
                         properties={"Amp": 0.5, "Freq": 4.0, "Part": "X-9"})
    cmap_path = tmp_path / "lab_map.toml"
    cmap_path.write_text(FOREIGN)
    summary = run_ingest([src], "strut", cmap_path, tmp_path / "out")
    assert summary["failed"] == []
    rec = read_recording(tmp_path / "out" / "lab.mcap")
    assert np.array_equal(rec["displacement"].values, stroke * 0.0254)
    assert np.array_equal(rec["force"].values, to_si(load * -1.0 + 0.002, "kip"))
    assert rec["force"].rate == 512.0
    assert rec.conditions == {"excitation_amplitude": pytest.approx(0.0127),
                              "excitation_frequency": 4.0, "specimen": "X-9"}


def _strut_file(tmp_path, name="s.tdms", **kw):
    return write_rig_tdms(tmp_path / name, "strut", rig_channels("strut", n=2000), **kw)


def _expect_bad(tmp_path, src, *patterns, cmap=MAPS / "strut.toml"):
    out = tmp_path / "out"
    summary = run_ingest([src], "strut", cmap, out)
    assert summary["ingested"] == [] and len(summary["failed"]) == 1
    message = summary["failed"][0]["error"]
    assert str(src) in message
    for pattern in patterns:
        assert pattern in message, message
    assert list(out.iterdir()) == []            # nothing written, not even a temporary file
    return message


def test_missing_channel(tmp_path):
    raw = rig_channels("strut", n=2000)
    del raw["Load_Cell"]
    src = write_rig_tdms(tmp_path / "s.tdms", "strut", raw)
    _expect_bad(tmp_path, src, "channel 'Load_Cell'", "missing", "LVDT")


def test_duplicated_channel_across_groups(tmp_path):
    raw = rig_channels("strut", n=2000)
    src = tmp_path / "dup.tdms"
    write_rig_tdms(src, "strut", raw)
    from nptdms import ChannelObject, TdmsWriter
    with TdmsWriter(src, mode="a") as w:            # a second group with the same channel
        w.write_segment([ChannelObject("Spare", "LVDT", raw["LVDT"], properties={"wf_increment": 1e-3})])
    cmap = tmp_path / "nogroup.toml"
    cmap.write_text((MAPS / "strut.toml").read_text().replace('group = "Measurement"\n', ""))
    _expect_bad(tmp_path, src, "channel 'LVDT'", "duplicated", cmap=cmap)


def test_unknown_unit_in_the_file(tmp_path):
    cmap = tmp_path / "nounit.toml"
    cmap.write_text((MAPS / "strut.toml").read_text().replace('unit = "mm"\n', ""))
    src = _strut_file(tmp_path, units={"LVDT": "furlong"})
    _expect_bad(tmp_path, src, "channel 'LVDT'", "unknown unit 'furlong'", cmap=cmap)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_samples(tmp_path, bad):
    raw = rig_channels("strut", n=2000)
    raw["Load_Cell"][1234] = bad
    src = write_rig_tdms(tmp_path / "s.tdms", "strut", raw)
    _expect_bad(tmp_path, src, "channel 'Load_Cell'", "NaN or infinite", "sample 1234")


@pytest.mark.parametrize("increment", [0.0, -1e-3])
def test_zero_or_negative_sample_rate(tmp_path, increment):
    src = _strut_file(tmp_path, channel_props={"LVDT": {"wf_increment": increment}})
    _expect_bad(tmp_path, src, "channel 'LVDT'", "zero or negative sample rate")


@pytest.mark.parametrize("keep", [0.1, 0.5, 0.97])
def test_truncated_tdms(tmp_path, keep):
    src = _strut_file(tmp_path)
    data = src.read_bytes()
    src.write_bytes(data[:int(keep * len(data))])
    _expect_bad(tmp_path, src, "TDMS")


def test_corrupted_tdms_header(tmp_path):
    src = _strut_file(tmp_path)
    data = bytearray(src.read_bytes())
    data[1] ^= 0xFF                                   # the "TDSm" lead-in tag
    src.write_bytes(bytes(data))
    _expect_bad(tmp_path, src, "TDMS")


def test_tacho_without_pulses_per_revolution(tmp_path):
    props = rig_properties("machine")
    del props["Tacho_Pulses_Per_Rev"]
    src = write_rig_tdms(tmp_path / "m.tdms", "machine", rig_channels("machine", n=2000),
                         properties=props)
    summary = run_ingest([src], "machine", MAPS / "machine.toml", tmp_path / "out")
    assert "channel 'Tacho'" in summary["failed"][0]["error"]
    assert "tacho_pulses_per_rev" in summary["failed"][0]["error"]
    assert list((tmp_path / "out").iterdir()) == []


def test_mixed_folder_ingests_the_good_and_reports_each_bad(tmp_path):
    folder = tmp_path / "raw"
    folder.mkdir()
    for i in range(2):
        _strut_file(folder, name=f"good{i}.tdms")
    raw = rig_channels("strut", n=2000)
    raw["LVDT"][5] = np.nan
    write_rig_tdms(folder / "nan.tdms", "strut", raw)
    (folder / "cut.tdms").write_bytes((folder / "good0.tdms").read_bytes()[:3000])
    (folder / "notes.txt").write_text("not a recording")
    summary = run_ingest([folder], "strut", MAPS / "strut.toml", tmp_path / "out")
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["good0.mcap", "good1.mcap"]
    failed = {f["source"].rsplit("/", 1)[-1]: f["error"] for f in summary["failed"]}
    assert set(failed) == {"nan.tdms", "cut.tdms"}
    assert "channel 'LVDT'" in failed["nan.tdms"]


def test_two_inputs_with_one_output_name(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    a.mkdir(), b.mkdir()
    _strut_file(a, name="run.tdms")
    _strut_file(b, name="run.tdms")
    summary = run_ingest([a, b], "strut", MAPS / "strut.toml", tmp_path / "out")
    assert len(summary["ingested"]) == 1 and "already taken" in summary["failed"][0]["error"]


def test_wf_start_times_align_channels(tmp_path):
    raw = rig_channels("strut", n=2000)
    late = {"wf_start_time": np.datetime64("2026-03-02T09:30:00.250000")}
    src = _strut_file(tmp_path, channel_props={"Load_Cell": late})
    src = write_rig_tdms(src, "strut", raw, channel_props={"Load_Cell": late})
    rec = build_recording(read_raw(src), load_channel_map(MAPS / "strut.toml"))
    assert rec["displacement"].t0 == 0.0 and rec["force"].t0 == pytest.approx(0.25, abs=1e-9)


def test_bad_map_stops_before_any_file(tmp_path):
    src = _strut_file(tmp_path)
    bad = tmp_path / "bad.toml"
    bad.write_text('rig = "strut"\n[signals.displacement]\nchannel = "LVDT"\nunit = "mm"\n')
    with pytest.raises(RecordingError, match="bad.toml: required strut signals not mapped: force"):
        run_ingest([src], "strut", bad, tmp_path / "out")


def test_glob_style_paths_skip_sidecars_and_report_missing_files_once(tmp_path):
    src = _strut_file(tmp_path)
    (tmp_path / "s.tdms_index").write_bytes(b"index")
    (tmp_path / "other.csv.toml").write_text("sample_rate = 10.0\n")
    paths = [src, tmp_path / "s.tdms_index", tmp_path / "other.csv.toml", tmp_path / "gone.tdms"]
    summary = run_ingest(paths, "strut", MAPS / "strut.toml", tmp_path / "out")
    assert [i["source"] for i in summary["ingested"]] == [str(src)]
    assert len(summary["failed"]) == 1 and "gone.tdms: cannot read" in summary["failed"][0]["error"]


def test_build_recording_converts_in_place_only_when_handed_the_raw_file(tmp_path):
    raw_values = rig_channels("machine", n=3000)
    src = write_rig_tdms(tmp_path / "m.tdms", "machine", raw_values)
    cmap = load_channel_map(MAPS / "machine.toml")
    raw = read_raw(src)
    kept = {c.name: c.values.copy() for c in raw.channels}
    rec = build_recording(raw, cmap)                        # default: the raw file is left alone
    for c in raw.channels:
        assert np.array_equal(c.values, kept[c.name])
    handed = read_raw(src)
    rec2 = build_recording(handed, cmap, in_place=True)
    for name, entry in rig_map("machine")["signals"].items():
        want = to_si(raw_values[entry["channel"]], entry["unit"])
        assert np.array_equal(rec[name].values, want) and np.array_equal(rec2[name].values, want)
        # handed over: the signal is the raw file's own array (no new one), now in SI
        assert np.shares_memory(rec2[name].values, handed.find(entry["channel"], None)[0].values)


def test_a_non_finite_sample_found_by_the_archive_names_the_raw_channel(tmp_path):
    raw = rig_channels("machine", n=3000)
    raw["a2y"][2500] = np.nan
    src = write_rig_tdms(tmp_path / "m.tdms", "machine", raw)
    summary = run_ingest([src], "machine", MAPS / "machine.toml", tmp_path / "out")
    message = summary["failed"][0]["error"]
    assert str(src) in message and "channel 'a2y'" in message and "sample 2500" in message
    assert "NaN" in message and list((tmp_path / "out").iterdir()) == []
