"""The defects that fuzzing the readers found (tests/rigs/test_fuzz_readers.py), each as the
smallest failing example, in a plain test: before its fix each was read silently wrong, or
raised something other than a RecordingError."""
from __future__ import annotations

import numpy as np
import pytest
from labview import MAPS, rig_channels, write_rig_tdms
from test_raw_formats import CSV_MAP, SIDE, _csv, _lvm, _rows

from washlab.rigs.errors import RecordingError
from washlab.rigs.formats.channel_map import load_channel_map
from washlab.rigs.formats.raw import read_raw


# -- TDMS -------------------------------------------------------------------------------------

def _tdms(tmp_path) -> tuple:
    src = write_rig_tdms(tmp_path / "s.tdms", "strut", rig_channels("strut", n=300), segments=3)
    return src, bytearray(src.read_bytes())


@pytest.mark.parametrize("mapped", [False, True])
def test_a_tdms_object_path_damaged_out_of_its_form_is_refused(tmp_path, mapped):
    """A quote of /'Measurement'/'Load_Cell' in the last segment flipped: npTDMS listed no
    channel for that object and dropped its 100 samples (Load_Cell read 200 of 300)."""
    src, data = _tdms(tmp_path)
    data[data.rfind(b"Load_Cell'") + len(b"Load_Cell")] = ord("&")
    src.write_bytes(data)
    with pytest.raises(RecordingError, match=r"s.tdms: damaged TDMS file: segment 3 holds samples "
                                             r"of \"/'Measurement'/'Load_Cell&\", which is no "
                                             r"channel"):
        read_raw(src, map_samples=mapped)


@pytest.mark.parametrize("bit, part", [(1 << 3, "samples"), (1 << 1, "metadata")])
def test_a_tdms_segment_whose_toc_denies_what_it_holds_is_refused(tmp_path, bit, part):
    """The samples bit of segment 2's table of contents cleared: npTDMS skipped its samples
    (each channel read 200 of 300); the metadata bit cleared: it skipped its metadata."""
    src, data = _tdms(tmp_path)
    second = data.find(b"TDSm", 1)
    data[second + 4] &= ~bit
    src.write_bytes(data)
    with pytest.raises(RecordingError, match=rf"s.tdms: damaged TDMS file: segment 2 \(byte "
                                             rf"{second}\) holds \d+ bytes of {part}, but its "
                                             rf"table of contents says it has no {part}"):
        read_raw(src)


# -- CSV --------------------------------------------------------------------------------------

def _csv_lines(tmp_path) -> tuple:
    src = _csv(tmp_path, _rows(n=200), sidecar=SIDE)
    return src, src.read_text().split("\n")


def test_a_csv_without_its_header_line_is_refused(tmp_path):
    """The header line dropped: the first row's numbers were read as the channel names."""
    src, lines = _csv_lines(tmp_path)
    src.write_text("\n".join(lines[1:]))
    with pytest.raises(RecordingError, match=r"run.csv: the first line holds numbers \(0.0, "
                                             r".*\), not channel names: the header row of "
                                             r"channel names is missing"):
        read_raw(src)


@pytest.mark.parametrize("row, edit", [
    (50, lambda line: line.rsplit(",", 1)[0]),     # a row cut short: NaN filled in
    (1, lambda line: line + ","),                  # a field more in the first row: pandas
])                                                 # took column 1 as the index, all shifted
def test_a_csv_row_with_another_number_of_fields_is_refused(tmp_path, row, edit):
    src, lines = _csv_lines(tmp_path)
    lines[row] = edit(lines[row])
    src.write_text("\n".join(lines))
    with pytest.raises(RecordingError, match=rf"run.csv: line {row + 1} has [24] field\(s\) where "
                                             "the header row has 3 names"):
        read_raw(src)


@pytest.mark.parametrize("line", [0, 50])
def test_a_csv_carriage_return_that_ends_no_line_is_refused(tmp_path, line):
    """A digit flipped into a lone \\r: pandas split the row in two, one row more, every
    later sample one row on; in the header, csv.Error ("new-line character seen in
    unquoted field") escaped the reader."""
    src, lines = _csv_lines(tmp_path)
    lines[line] = lines[line][:3] + "\r" + lines[line][4:]
    src.write_text("\n".join(lines), newline="")
    with pytest.raises(RecordingError, match=rf"run.csv: line {line + 1} holds a carriage return"):
        read_raw(src)


def test_a_csv_header_field_too_long_for_the_csv_module_is_refused(tmp_path):
    src = tmp_path / "long.csv"
    src.write_text("x" * 200_000 + "\n1\n")
    with pytest.raises(RecordingError, match="long.csv: malformed header row: field larger"):
        read_raw(src)


# -- LVM --------------------------------------------------------------------------------------

def _lvm_file(tmp_path):
    rng = np.random.default_rng(5)
    cols = {"LVDT": rng.normal(size=300), "Load_Cell": rng.normal(size=300) * 10}
    src = _lvm(tmp_path / "s.lvm", cols, {"LVDT": "mm", "Load_Cell": "N"}, 0.002)
    return src, src.read_text()


def test_an_lvm_cut_short_is_refused(tmp_path):
    """Cut inside its first rows (the fuzzing's Cut(444)): it was read as a file of one row;
    cut at a line end, as a shorter file."""
    src, text = _lvm_file(tmp_path)
    src.write_text(text[:444])
    with pytest.raises(RecordingError, match=r"s.lvm: the last line \(line 23\) has no line end"):
        read_raw(src)
    lines = text.split("\n")
    src.write_text("\n".join(lines[:100]) + "\n")
    with pytest.raises(RecordingError, match=r"s.lvm: segment 1 holds 78 rows, but its header "
                                             r"says Samples 300 \(line 16\)"):
        read_raw(src)


@pytest.mark.parametrize("edit, match", [
    (lambda ls: ls[:50] + ls[51:], "segment 1 holds 299 rows"),                   # a row dropped
    (lambda ls: ls[:50] + [ls[50]] + ls[50:], "segment 1 holds 301 rows"),         # or repeated
    (lambda ls: ls[:50] + [ls[50] + "\t1.5\t2.5"] + ls[51:], "line 51 has 5 fields where the "
                                                            r"column names \(line 22\) have 3"),
    (lambda ls: ls[:50] + [ls[50].rsplit("\t", 1)[0]] + ls[51:], "line 51 has 2 fields"),  # NaN
    (lambda ls: ls[:50] + [ls[50].replace(".", "._", 1)] + ls[51:], r"channel 'X_Value': line 51 "
                                                                    r"holds '[0-9.]*_"),  # 1.2_45
    (lambda ls: ls[:50] + [ls[50].replace("\t", "\x0c", 1)] + ls[51:], r"line 51 holds '\\x0c', "
                                                                       "which the LVM reader "
                                                                       "would take as a line end"),
    (lambda ls: [("\t" + line if line.startswith("Channels") else line) for line in ls],
     r"line 22 names the columns X_Value, LVDT, Load_Cell, but the segment header has no "
     r"Channels line for them: the LVM reader would take only X_Value"),      # no channels read
])
def test_lvm_rows_that_are_not_what_the_header_says_are_refused(tmp_path, edit, match):
    src, text = _lvm_file(tmp_path)
    src.write_text("\n".join(edit(text.split("\n"))))
    with pytest.raises(RecordingError, match="s.lvm: .*" + match):
        read_raw(src)


def test_an_lvm_sidecar_unit_for_no_channel_is_refused(tmp_path):
    """The sidecar's [conditions] line dropped, its Specimen became a unit of no channel."""
    src, _ = _lvm_file(tmp_path)
    (tmp_path / "s.lvm.toml").write_text('[units]\nLVDT = "mm"\nSpecimen = "L-1"\n')
    with pytest.raises(RecordingError, match=r"s.lvm.toml: \[units\] names 'Specimen', not a "
                                             r"column of s.lvm \(columns: LVDT, Load_Cell\)"):
        read_raw(src)


# -- sidecars and channel maps: valid TOML, wrong values ----------------------------------------

@pytest.mark.parametrize("sidecar, match", [
    ('sample_rate = 250.0\n[units]\nStroke = false\n', r"\[units\] Stroke = False must be a unit "
                                                       "string"),
    ("time_column = 5\n", "time_column = 5 must be the name of a column"),
    ("sample_rate = 250.0\r[units]\n", "the sidecar is not valid TOML"),   # read_text made \r \n
    ('sample_rate = 250.0\ndecimal = " "\n', r"decimal = ' ': the decimal mark is '.' or ','"),
])
def test_a_csv_sidecar_with_a_wrong_value_is_refused(tmp_path, sidecar, match):
    src = _csv(tmp_path, _rows(n=20))
    (tmp_path / "run.csv.toml").write_bytes(sidecar.encode())
    with pytest.raises(RecordingError, match="run.csv.toml: " + match):
        read_raw(src)


def test_a_csv_whose_numbers_do_not_have_the_sidecars_decimal_mark_is_refused(tmp_path):
    """A sidecar saying decimal = "," (and delimiter = ";") beside a file written with
    decimal points: pandas left every cell text, all of them numbers to pd.to_numeric, and
    the search for the bad cell raised IndexError."""
    src = tmp_path / "eu.csv"
    src.write_text("a;b\n0.5;1.25\n1.5;2.5\n")
    (tmp_path / "eu.csv.toml").write_text('sample_rate = 1.0\ndelimiter = ";"\ndecimal = ","\n')
    with pytest.raises(RecordingError, match=r"eu.csv: channel 'a': row 1 \(line 2\) holds '0.5', "
                                             "not a number with the decimal mark ',' of the sidecar"):
        read_raw(src)


@pytest.mark.parametrize("edit, match", [
    (lambda t: t.replace('rig = "strut"', "rig = []"), r"rig = \[\] is not one of"),  # TypeError
    (lambda t: t.replace('channel = "Stroke"', 'channel = "Stroke"\nsensor = false'),
     r"channel 'Stroke': \[signals.displacement\]: sensor = False must be a text"),  # "False"
    (lambda t: 'sample_rate = true\n' + t, r"sample_rate = True must be a positive number"),
    (lambda t: t.replace('\nunit = "mm"', '\runit = "mm"'),                 # read_text made \r \n
     "the channel map is not valid TOML"),
    (lambda t: t.replace('unit = "Hz" }', 'unit = "Hz", default = true }'),   # read as 1.0 Hz
     r"\[conditions\] excitation_frequency: default = True must be a finite number \(in Hz\)"),
    (lambda t: t.replace('{ property = "specimen" }', '{ property = "specimen", default = 5 }'),
     r"\[conditions\] specimen: default = 5 must be a text, in quotes"),
])
def test_a_channel_map_with_a_wrong_value_is_refused(tmp_path, edit, match):
    path = tmp_path / "map.toml"
    path.write_bytes(edit(CSV_MAP).encode())
    with pytest.raises(RecordingError, match="map.toml: " + match):
        load_channel_map(path)


def test_the_shipped_maps_still_load():
    for path in sorted(MAPS.glob("*.toml")):
        assert load_channel_map(path).signals
