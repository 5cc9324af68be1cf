"""Raw readers: TDMS properties, CSV with a TOML sidecar, LVM; damaged files are refused."""
from __future__ import annotations

import hashlib
import os

import numpy as np
import pytest
from labview import MAPS, START, rig_channels, write_rig_tdms
from nptdms import ChannelObject, GroupObject, RootObject, TdmsFile, TdmsWriter

from washlab.rigs.archive.read import read_recording
from washlab.rigs.formats.channel_map import parse_channel_map
from washlab.rigs.errors import RecordingError
from washlab.rigs.ingest.stage import build_recording, run_ingest
from washlab.rigs.formats import tdms as tdms_reader
from washlab.rigs.formats.raw import read_raw
from washlab.rigs.formats.raw_file import FileHasher


def test_tdms_channels_waveform_and_properties(tmp_path):
    raw = rig_channels("foot", n=1200)
    src = write_rig_tdms(tmp_path / "f.tdms", "foot", raw, rate=10_000.0,
                         properties={"Specimen": "F-3", "Preload": 120.5})
    got = read_raw(src)
    assert got.format == "tdms" and got.properties == {"Specimen": "F-3", "Preload": 120.5}
    assert got.sha256 == hashlib.sha256(src.read_bytes()).hexdigest()
    chan = got.find("Laser_Displacement", "Measurement")[0]
    assert np.array_equal(chan.values, raw["Laser_Displacement"])   # both segments, in order
    assert chan.increment == pytest.approx(1e-4, rel=1e-15) and chan.unit == "mm"
    assert chan.start_time == START
    assert "Measurement" in got.group_properties


def _csv(tmp_path, rows, header="Time_s,Stroke,Axial Load", sidecar=None, name="run.csv"):
    src = tmp_path / name
    src.write_text(header + "\n" + "\n".join(",".join(repr(float(v)) for v in r) for r in rows) + "\n")
    if sidecar is not None:
        (tmp_path / f"{name}.toml").write_text(sidecar)
    return src


CSV_MAP = """
rig = "strut"
[signals.displacement]
channel = "Stroke"
unit = "mm"
[signals.force]
channel = "Axial Load"
unit = "lbf"
[conditions]
excitation_frequency = { property = "frequency", unit = "Hz" }
specimen = { property = "specimen" }
"""
SIDE = 'sample_rate = 250.0\n[conditions]\nfrequency = 2.0\nspecimen = "S-1"\n'


def _rows(n=600, seed=0):
    rng = np.random.default_rng(seed)
    return np.column_stack([np.arange(n) / 250.0, rng.normal(size=n), rng.normal(size=n) * 30])


def test_csv_with_sidecar_round_trip(tmp_path):
    rows = _rows()
    src = _csv(tmp_path, rows, sidecar=SIDE)
    cmap = tmp_path / "csv.toml"
    cmap.write_text(CSV_MAP)
    summary = run_ingest([src], "strut", cmap, tmp_path / "out")
    assert summary["failed"] == []
    rec = read_recording(tmp_path / "out" / "run.mcap")
    assert np.array_equal(rec["displacement"].values, rows[:, 1] * 1e-3)
    assert np.array_equal(rec["force"].values, rows[:, 2] * 4.4482216152605)
    assert rec["force"].rate == 250.0
    assert rec.conditions == {"excitation_frequency": 2.0, "specimen": "S-1"}
    assert rec.metadata["format"] == "csv" and rec.metadata["sidecar"] == "run.csv.toml"


def _european_csv(path, rows, sep=";"):
    """A CSV written with European settings: `sep` between columns, a decimal comma."""
    lines = [sep.join(("Time_s", "Stroke", "Axial Load"))] + [
        sep.join(repr(float(v)).replace(".", ",") for v in r) for r in rows]
    path.write_text("\n".join(lines) + "\n")
    return path


def test_csv_with_european_delimiter_and_decimal_comma(tmp_path):
    rows = _rows(n=50)
    src = _european_csv(tmp_path / "eu.csv", rows)
    (tmp_path / "eu.csv.toml").write_text('sample_rate = 250.0\ndelimiter = ";"\ndecimal = ","\n')
    rec = build_recording(read_raw(src), parse_channel_map(CSV_MAP))
    assert np.array_equal(rec["displacement"].values, rows[:, 1] * 1e-3)
    (tmp_path / "eu.csv.toml").write_text('sample_rate = 250.0\ndelimiter = ","\ndecimal = ","\n')
    with pytest.raises(RecordingError, match="eu.csv.toml: delimiter and decimal mark must differ"):
        read_raw(src)


def test_csv_sidecar_keys_below_units_and_a_missing_delimiter_are_named(tmp_path):
    # a new user's sidecar: delimiter and decimal written below [units], where TOML makes
    # them column units; before, they were ignored and the file read as one column
    rows = _rows(n=50)
    src = _european_csv(tmp_path / "eu.csv", rows)
    side = tmp_path / "eu.csv.toml"
    side.write_text('sample_rate = 250.0\n[units]\nStroke = "mm"\ndelimiter = ";"\ndecimal = ","\n')
    with pytest.raises(RecordingError, match=r"eu.csv: one column, named 'Time_s;Stroke;Axial "
                                             r"Load': the columns look separated by ';'; say so "
                                             r"in the sidecar eu.csv.toml \(delimiter = ';'"):
        read_raw(src)
    _european_csv(src, rows, sep="\t")
    side.write_text('sample_rate = 250.0\ndelimiter = "\\t"\n[units]\nStroke = "mm"\ndecimal = ","\n')
    with pytest.raises(RecordingError, match=r"eu.csv.toml: \[units\] names 'decimal', not a "
                                             r"column of eu.csv \(columns: Time_s, Stroke, Axial "
                                             r"Load\); decimal belong\(s\) above \[units\]"):
        read_raw(src)
    side.write_text('sample_rate = 250.0\ndelimiter = "\\t"\ndecimal = ","\n[units]\nStroke = "mm"\n')
    assert [c.name for c in read_raw(src).channels] == ["Time_s", "Stroke", "Axial Load"]


def test_csv_time_column_gives_the_rate(tmp_path):
    rows = _rows()
    src = _csv(tmp_path, rows, sidecar='time_column = "Time_s"\n')
    rec = build_recording(read_raw(src), parse_channel_map(CSV_MAP))
    assert rec["force"].rate == pytest.approx(250.0, rel=1e-12) and rec["force"].t0 == 0.0


@pytest.mark.parametrize("swap", [(10, 11), (50, 50)])
def test_csv_time_that_does_not_increase(tmp_path, swap):
    rows = _rows()
    i, j = swap
    rows[[i, j], 0] = rows[[j, i], 0]
    if i == j:
        rows[i + 1, 0] = rows[i, 0]                  # a repeated time stamp
    src = _csv(tmp_path, rows, sidecar='time_column = "Time_s"\n')
    with pytest.raises(RecordingError, match=r"run.csv: channel 'Time_s': time does not increase"):
        build_recording(read_raw(src), parse_channel_map(CSV_MAP))


def test_csv_non_uniform_time_is_refused(tmp_path):
    rows = _rows()
    rows[300:, 0] += 0.5                              # a gap of half a second
    src = _csv(tmp_path, rows, sidecar='time_column = "Time_s"\n')
    with pytest.raises(RecordingError, match="channel 'Time_s': not uniformly sampled"):
        build_recording(read_raw(src), parse_channel_map(CSV_MAP))


@pytest.mark.parametrize("rate", ["0.0", "-250"])
def test_csv_zero_or_negative_rate(tmp_path, rate):
    src = _csv(tmp_path, _rows(), sidecar=f"sample_rate = {rate}\n")
    with pytest.raises(RecordingError, match=r"run.csv.toml: sample_rate = .*positive"):
        read_raw(src)


def test_csv_without_any_rate_names_the_sidecar(tmp_path):
    src = _csv(tmp_path, _rows())
    with pytest.raises(RecordingError, match=r"run.csv: channel 'Stroke': no sample rate.*run.csv.toml"):
        build_recording(read_raw(src), parse_channel_map(CSV_MAP))


def test_csv_duplicated_column(tmp_path):
    src = _csv(tmp_path, _rows(), header="Time_s,Stroke,Stroke", sidecar=SIDE)
    with pytest.raises(RecordingError, match="run.csv: channel 'Stroke': duplicated column"):
        read_raw(src)


def test_csv_corrupted_cell_names_column_and_line(tmp_path):
    src = _csv(tmp_path, _rows(), sidecar=SIDE)
    lines = src.read_text().split("\n")
    lines[42] = lines[42].rsplit(",", 1)[0] + ",12.3.4"
    src.write_text("\n".join(lines))
    with pytest.raises(RecordingError, match=r"run.csv: channel 'Axial Load': row 42 \(line 43\)"):
        read_raw(src)


def test_csv_truncated_mid_row(tmp_path):
    src = _csv(tmp_path, _rows(), sidecar=SIDE)
    text = src.read_text()
    lines = text.split("\n")
    lines[300] = lines[300].rsplit(",", 1)[0]         # a row inside loses its last field
    src.write_text("\n".join(lines))
    with pytest.raises(RecordingError, match=r"run.csv: line 301 has 2 field\(s\) where the "
                                             "header row has 3 names: a row cut short"):
        read_raw(src)                                 # (pandas would fill in a NaN)


@pytest.mark.parametrize("cut", [1, 3, "field"])
def test_csv_cut_inside_its_last_row_is_refused(tmp_path, cut):
    """A file cut inside its last number would read as a shorter number, or a NaN."""
    src = _csv(tmp_path, _rows(), sidecar=SIDE)
    text = src.read_text()
    src.write_text(text[:text.rindex(",")] if cut == "field" else text[:-1 - cut])
    with pytest.raises(RecordingError, match=r"run.csv: the last row \(line 601\) has no line end"):
        read_raw(src)
    src.write_text(text + "\n\n")                     # blank lines after the last row: fine
    assert read_raw(src).find("Stroke", None)[0].values.size == 600


def test_csv_blank_line_between_rows_is_refused_naming_the_line(tmp_path):
    src = _csv(tmp_path, _rows(), sidecar=SIDE)
    lines = src.read_text().split("\n")
    for blank in ("", " \r"):
        src.write_text("\n".join(lines[:120] + [blank] + lines[120:]))
        with pytest.raises(RecordingError, match="run.csv: line 121 is blank, between rows"):
            read_raw(src)


def test_csv_extra_field_is_malformed(tmp_path):
    src = _csv(tmp_path, _rows(), sidecar=SIDE)
    lines = src.read_text().split("\n")
    lines[7] += ",9.9"
    src.write_text("\n".join(lines))
    with pytest.raises(RecordingError, match="run.csv: malformed CSV"):
        read_raw(src)


def _lvm(path, columns: dict[str, np.ndarray], units: dict[str, str], dx: float):
    names = list(columns)
    n = len(next(iter(columns.values())))
    tab = "\t"
    head = ["LabVIEW Measurement\t", "Writer_Version\t2", "Reader_Version\t2", "Separator\tTab",
            "Decimal_Separator\t.", "Multi_Headings\tNo", "X_Columns\tOne", "Time_Pref\tRelative",
            "Operator\tlab", "Description\tstrut run", "Date\t2026/03/02", "Time\t09:30:00",
            "***End_of_Header***\t", "\t",
            f"Channels\t{len(names)}\t", "Samples\t" + tab.join([str(n)] * len(names)) + "\t",
            "Y_Unit_Label\t" + tab.join(units[c] for c in names) + "\t",
            "X_Dimension\t" + tab.join(["Time"] * len(names)) + "\t",
            "X0\t" + tab.join(["0.0000000000000000E+0"] * len(names)) + "\t",
            "Delta_X\t" + tab.join([repr(dx)] * len(names)) + "\t",
            "***End_of_Header***\t", "X_Value\t" + tab.join(names) + "\tComment"]
    body = [tab.join([repr(i * dx)] + [repr(float(columns[c][i])) for c in names]) for i in range(n)]
    path.write_text("\n".join(head + body) + "\n")
    return path


def test_lvm_round_trip(tmp_path):
    rng = np.random.default_rng(5)
    cols = {"LVDT": rng.normal(size=400), "Load_Cell": rng.normal(size=400) * 10}
    src = _lvm(tmp_path / "s.lvm", cols, {"LVDT": "mm", "Load_Cell": "N"}, 0.002)
    (tmp_path / "s.lvm.toml").write_text('[conditions]\nSpecimen = "L-1"\n')
    summary = run_ingest([src], "strut", MAPS / "strut.toml", tmp_path / "out")
    assert summary["failed"] == []
    rec = read_recording(tmp_path / "out" / "s.mcap")
    assert np.array_equal(rec["displacement"].values, cols["LVDT"] * 1e-3)
    assert np.array_equal(rec["force"].values, cols["Load_Cell"])
    assert rec["force"].rate == pytest.approx(500.0, rel=1e-12)
    assert rec.conditions["specimen"] == "L-1"


def test_lvm_corrupted_value_is_named(tmp_path):
    rng = np.random.default_rng(5)
    cols = {"LVDT": rng.normal(size=50), "Load_Cell": rng.normal(size=50)}
    src = _lvm(tmp_path / "s.lvm", cols, {"LVDT": "mm", "Load_Cell": "N"}, 0.002)
    src.write_text(src.read_text().replace(repr(float(cols["Load_Cell"][20])), "1.2#Q", 1))
    with pytest.raises(RecordingError, match="s.lvm: channel 'Load_Cell': line 43 holds '1.2#Q', "
                                             "not a number"):
        read_raw(src)                                 # (lvm_read would read a NaN)


def test_lvm_without_its_column_name_line_says_what_is_missing(tmp_path):
    cols = {"LVDT": np.zeros(20), "Load_Cell": np.ones(20)}
    src = _lvm(tmp_path / "s.lvm", cols, {"LVDT": "mm", "Load_Cell": "N"}, 0.002)
    src.write_text("\n".join(line for line in src.read_text().splitlines()
                             if not line.startswith("X_Value")) + "\n")
    with pytest.raises(RecordingError, match="s.lvm: a segment without data rows: .*"
                                             "line of column names \\(X_Value"):
        read_raw(src)
    # with the line there, two empty lines at the end are what the reader trips on
    src = _lvm(tmp_path / "s.lvm", cols, {"LVDT": "mm", "Load_Cell": "N"}, 0.002)
    src.write_text(src.read_text() + "\n\n")
    with pytest.raises(RecordingError, match="s.lvm: a segment without data rows: two empty "
                                             "lines in a row"):
        read_raw(src)


def test_unknown_suffix_and_missing_file(tmp_path):
    with pytest.raises(RecordingError, match=r"x.dat: unknown raw format '.dat'"):
        read_raw(tmp_path / "x.dat")
    with pytest.raises(RecordingError, match=r"gone.tdms: cannot read"):
        read_raw(tmp_path / "gone.tdms")


def test_tdms_sha256_read_beside_the_parse_is_the_files(tmp_path):
    """The hash thread's sha256 (of a memory map of the file) is the file's, and reaches the
    archive's metadata although the archive is written while it runs."""
    raw = rig_channels("machine", n=40_000)                     # 15 channels, ~4.8 MB
    src = write_rig_tdms(tmp_path / "m.tdms", "machine", raw, segments=7)
    data = src.read_bytes()
    assert len(data) > 4 * (1 << 20) and len(data) % (1 << 20)
    got = read_raw(src)
    assert got.sha256 == hashlib.sha256(data).hexdigest() and got.size == len(data)
    for name, values in raw.items():
        assert np.array_equal(got.find(name, None)[0].values, values)   # all 7 segments, in order
    later = read_raw(src, wait_for_hash=False)                         # as the ingest reads
    assert later.source_facts() == {"source_size": len(data),
                                    "source_sha256": hashlib.sha256(data).hexdigest()}
    # the ingest writes the archive while the hash runs; the metadata has the final hash
    summary = run_ingest([src], "machine", MAPS / "machine.toml", tmp_path / "out")
    meta = read_recording(summary["ingested"][0]["output"]).metadata
    assert meta["source_sha256"] == hashlib.sha256(data).hexdigest()
    assert meta["source_size"] == len(data)


def test_tdms_cut_in_its_last_segment_is_refused_naming_the_file(tmp_path):
    """npTDMS reads a file cut inside its last segment's lead-in or metadata as a shorter
    file without a word; each cut, there or in the samples, is refused."""
    whole = write_rig_tdms(tmp_path / "whole.tdms", "strut", rig_channels("strut", n=3000),
                           segments=3).read_bytes()
    last = whole.rfind(b"TDSm")
    assert last > 0 and whole.count(b"TDSm") == 3
    src = tmp_path / "cut.tdms"
    for keep in (last + 1, last + 12, last + 27, last + 28, last + 40, last + 120,
                 (last + len(whole)) // 2, len(whole) - 1):
        src.write_bytes(whole[:keep])
        with pytest.raises(RecordingError, match="cut.tdms: truncated TDMS file"):
            read_raw(src)
        with pytest.raises(RecordingError, match="cut.tdms: truncated TDMS file"):
            read_raw(src, map_samples=True)
    src.write_bytes(whole + whole[last:last + 20])             # trailing bytes, not a lead-in
    with pytest.raises(RecordingError, match="cut.tdms: truncated TDMS file: the 20 byte"):
        read_raw(src)
    src.write_bytes(whole[:last])                              # two whole segments: a good file
    assert read_raw(src).find("LVDT", None)[0].values.size == 2000


def test_tdms_ignores_a_stale_index_file_beside_it(tmp_path):
    raw = rig_channels("strut", n=3000)
    src = write_rig_tdms(tmp_path / "s.tdms", "strut", raw)
    other = write_rig_tdms(tmp_path / "other.tdms", "strut", rig_channels("strut", n=10))
    (tmp_path / "s.tdms_index").write_bytes(other.read_bytes())   # wrong, and not an index
    got = read_raw(src)
    for name, values in raw.items():
        assert np.array_equal(got.find(name, None)[0].values, values)


def test_tdms_direct_copy_equals_nptdms_data_chunks(tmp_path, monkeypatch):
    """The plain-case fast path (copies from a memory map) gives npTDMS's values exactly."""
    raw = rig_channels("machine", n=25_000)
    raw["Fz_LF"] = raw["Fz_LF"].astype(np.float32)          # another width, same file
    src = write_rig_tdms(tmp_path / "m.tdms", "machine", raw, segments=5)
    taken = []
    real = tdms_reader._direct_channel_data
    monkeypatch.setattr(tdms_reader, "_direct_channel_data",
                        lambda *a: taken.append(1) or real(*a))
    fast = read_raw(src)
    monkeypatch.setattr(tdms_reader, "_direct_channel_data", lambda *a: None)
    slow = read_raw(src)
    with open(src, "rb") as handle, TdmsFile.open(handle) as tdms:
        assert taken and real(tdms, handle) is not None       # the fast path was the one used
    for a, b in zip(fast.channels, slow.channels):
        assert (a.group, a.name) == (b.group, b.name)
        assert a.values.dtype == b.values.dtype and np.array_equal(a.values, b.values)
    assert np.array_equal(fast.find("Fz_LF", None)[0].values, raw["Fz_LF"])


def test_tdms_with_a_timestamp_channel_falls_back_and_reads_exactly(tmp_path):
    stamps = np.datetime64("2026-03-02T09:30:00", "us") + np.arange(3000).astype("timedelta64[ms]")
    force = np.random.default_rng(2).normal(size=3000)
    src = tmp_path / "stamped.tdms"
    with TdmsWriter(src) as writer:
        for lo in (0, 1500):
            writer.write_segment([RootObject(), GroupObject("G"),
                                  ChannelObject("G", "Time", stamps[lo:lo + 1500]),
                                  ChannelObject("G", "Force", force[lo:lo + 1500])])
    with open(src, "rb") as handle, TdmsFile.open(handle) as tdms:
        assert tdms_reader._direct_channel_data(tdms, handle) is None      # timestamps need npTDMS
    got = read_raw(src)
    assert np.array_equal(got.find("Time", "G")[0].values, stamps)
    assert np.array_equal(got.find("Force", "G")[0].values, force)


def test_samples_read_right_after_short_reads(tmp_path, monkeypatch):
    """preadv may return fewer bytes than asked: the rest is read, into the right places."""
    raw = rig_channels("machine", n=9000)
    src = write_rig_tdms(tmp_path / "m.tdms", "machine", raw, segments=3)
    real = os.preadv
    calls = []

    def stingy(fd, buffers, offset):                     # at most 1000 bytes per call
        calls.append(len(buffers))
        out, room = [], 1000
        for b in buffers:
            if room <= 0:
                break
            out.append(b[:room])
            room -= len(out[-1])
        return real(fd, out, offset)
    monkeypatch.setattr(tdms_reader.os, "preadv", stingy)
    got = read_raw(src)
    assert len(calls) > 100
    for name, values in raw.items():
        assert np.array_equal(got.find(name, None)[0].values, values)


def test_a_file_cut_short_while_it_is_read_is_refused_not_a_crash(tmp_path):
    """The ingest's samples are read from the file on demand (pread), not from a memory
    map, where a file cut short kills the process with SIGBUS; the hash checks the size."""
    src = write_rig_tdms(tmp_path / "s.tdms", "strut", rig_channels("strut", n=20_000))
    raw = read_raw(src, map_samples=True)
    assert raw.mapped and raw.sha256 == hashlib.sha256(src.read_bytes()).hexdigest()
    size = src.stat().st_size
    os.truncate(src, size // 2)
    with pytest.raises(RecordingError, match="s.tdms.*changed while it was read"):
        for chan in raw.channels:
            np.asarray(chan.values)
    hasher = FileHasher(src, expected=size)
    hasher.run()
    assert "changed while it was read" in str(hasher.error) and hasher.size == size // 2
