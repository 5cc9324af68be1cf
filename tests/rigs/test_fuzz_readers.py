"""Fuzzing the readers (issue 19, "Fuzzing in the suite"): TDMS, CSV + sidecar, LVM and
the channel map, each fed a small valid file of its format with a hypothesis-chosen damage
(a truncation at any byte, a few bytes changed anywhere, for the text formats a malformed
field, a line dropped or repeated, an extra delimiter, a byte that is not UTF-8; for the
channel map and the sidecar valid TOML that is wrong: keys missing, other types, unknown
units, zero or negative rates). Each read either raises a RecordingError naming the file,
or returns exactly what the damaged file holds, as each test's docstring defines it;
never another exception, never a hang (each read runs under a time limit).

The examples are derandomized (the same ones in every run, so CI is reproducible), 40 per
test. More, to look for defects: WASHLAB_FUZZ_EXAMPLES=300 python3 -m pytest
tests/rigs/test_fuzz_readers.py; new examples each run: WASHLAB_FUZZ_RANDOM=1 as well
(hypothesis then keeps the failing ones in .hypothesis/ and prints how to reproduce them).
The defects this fuzzing found have plain regression tests in test_fuzz_regressions.py.
"""
from __future__ import annotations

import re
import struct
import tomllib
from dataclasses import dataclass
from pathlib import Path
from unittest import mock

import numpy as np
import pytest
from fuzz_holds import (csv_holds, lvm_float, lvm_header_says, lvm_rows_hold, map_holds,
                        sidecar_holds)
from fuzzing import (FUZZ, Cut, attempt, cuts, flips, text_damages, time_limit, toml_document,
                     wrong_documents)
from hypothesis import event, given
from hypothesis import strategies as st
from labview import MAPS, rig_channels, write_rig_tdms
from test_raw_formats import CSV_MAP, SIDE, _csv, _lvm, _rows

from washlab.rigs.errors import RecordingError
from washlab.rigs.formats import tdms as tdms_reader
from washlab.rigs.formats.channel_map import load_channel_map, parse_channel_map
from washlab.rigs.formats.csv import sidecar_path
from washlab.rigs.formats.raw import read_raw
from washlab.rigs.ingest.stage import build_recording


def test_a_read_that_hangs_fails_its_example_instead_of_stalling_the_run():
    """The time limit on each read ends a hang with an AssertionError (which hypothesis
    shrinks and reports), also through a reader's own `except Exception`."""
    def hangs():
        try:
            while True:
                pass
        except Exception:
            raise RecordingError(None, "swallowed") from None

    with pytest.raises(AssertionError, match="did not end within 0.2 s: a hang"):
        with time_limit(0.2):
            hangs()


# -- TDMS ------------------------------------------------------------------------------------

@dataclass
class TdmsBase:
    path: Path
    data: bytes
    original: dict                      # what read_raw gives for the whole file
    names: list[str]                    # its channels, in order
    segments: list[tuple[int, int, int]]   # (start, data start, end) of each segment
    samples: dict[str, np.ndarray]      # channel -> byte offset of each of its samples


def _summary(raw) -> dict:
    """What a read gave, to compare: the channels (values as arrays) and the properties
    (as their repr, so that a NaN or NaT read from a damaged header equals itself)."""
    return {"properties": repr(raw.properties), "groups": repr(raw.group_properties),
            "channels": [repr((c.group, c.name, c.unit, c.increment, c.start_time,
                               c.start_offset, c.properties)) for c in raw.channels],
            "values": [np.asarray(c.values) for c in raw.channels]}


def _same(a: dict, b: dict) -> bool:
    return (a["properties"] == b["properties"] and a["groups"] == b["groups"]
            and a["channels"] == b["channels"] and len(a["values"]) == len(b["values"])
            and all(x.dtype == y.dtype and x.tobytes() == y.tobytes()
                    for x, y in zip(a["values"], b["values"])))


@pytest.fixture(scope="module")
def tdms_base(tmp_path_factory) -> TdmsBase:
    """A strut TDMS file as LabVIEW writes it: 3 segments of 100 float64 samples of each
    of its 2 channels, contiguous (the plain case)."""
    path = write_rig_tdms(tmp_path_factory.mktemp("fuzz_tdms") / "base.tdms", "strut",
                          rig_channels("strut", n=300), segments=3)
    data = path.read_bytes()
    segments, at = [], 0
    while at < len(data):
        next_offset, raw_offset = struct.unpack("<QQ", data[at + 12:at + 28])
        segments.append((at, at + 28 + raw_offset, at + 28 + next_offset))
        at += 28 + next_offset
    raw = read_raw(path)
    original, names = _summary(raw), [c.name for c in raw.channels]
    samples = {name: np.concatenate([start + (k * 100 + np.arange(100)) * 8
                                     for _, start, _ in segments]) for k, name in enumerate(names)}
    base = TdmsBase(path, data, original, names, samples=samples, segments=segments)
    assert [e - s for _, s, e in segments] == [2 * 100 * 8] * 3
    for name, values in zip(names, original["values"]):
        assert np.array_equal(_decode(base, data, name), values)      # the layout is right
    return base


def _decode(base: TdmsBase, data: bytes, name: str) -> np.ndarray:
    """The float64 samples that `data` holds where the base file has channel `name`'s."""
    raw = np.frombuffer(data, np.uint8)
    return raw[base.samples[name][:, None] + np.arange(8)].copy().view("<f8").ravel()


def _tdms_reads(path: Path) -> list:
    """The file read the three ways washlab reads TDMS: samples copied straight into
    arrays, left in the file (the ingest's), and decoded by npTDMS (the fallback)."""
    def mapped():
        return _summary(read_raw(path, map_samples=True))

    def by_nptdms():
        with mock.patch.object(tdms_reader, "_direct_channel_data", return_value=None):
            return _summary(read_raw(path))
    return [attempt(lambda: _summary(read_raw(path)), path), attempt(mapped, path),
            attempt(by_nptdms, path)]


def _words(values: list[np.ndarray]) -> np.ndarray:
    """All samples read, as sorted words of their size (bytes if the sizes differ)."""
    sizes = {v.dtype.itemsize for v in values}
    word = {8: np.uint64, 4: np.uint32, 2: np.uint16}.get(sizes.pop() if len(sizes) == 1 else 1,
                                                          np.uint8)
    read = np.concatenate([np.ascontiguousarray(v).view(np.uint8) for v in values])
    return np.sort(read.view(word))


@FUZZ
@given(data=st.data())
def test_a_damaged_tdms_is_refused_or_read_as_it_is(tdms_base, data):
    """A TDMS file cut short, or with 1-3 bytes changed. The three read paths (arrays, the
    ingest's samples left in the file, npTDMS) agree: all refuse, or all read the same. And:

    - cut at a byte: refused, unless the cut falls exactly at the end of a segment (not the
      first): a TDMS file holds no count of its segments, so that is a shorter valid file,
      read as the original's first segments, everything else equal;
    - bytes changed only inside samples: read, everything as in the original but those
      samples, each the float64 the changed bytes now hold (TDMS has no checksum);
    - a byte changed in a segment's lead-in or metadata: refused, or read with every sample
      byte of the file read once: none lost, none invented, none read twice (compared as
      the sorted multiset of samples). Which channel and position a sample lands in, and
      names, units and properties, follow the damaged header: a flipped name, unit or
      property value, or a flipped interleaved bit in the ToC, is a well-formed file that
      says something else, which no reader can tell without a checksum.
    """
    base, whole = tdms_base, tdms_base.data
    ends = [end for _, _, end in base.segments]
    headers = [range(s, d) for s, d, _ in base.segments]
    lead_ins = [range(s, s + 28) for s, _, _ in base.segments]
    tocs = [range(s + 4, s + 8) for s, _, _ in base.segments]
    sample_bytes = [range(d, e) for _, d, e in base.segments]
    damage = data.draw(st.one_of(cuts(whole, ends + [s + 28 for s, _, _ in base.segments]),
                                 flips(whole, headers + lead_ins + tocs),
                                 flips(whole, sample_bytes),
                                 flips(whole, [range(len(whole))])), label="damage")
    damaged = damage.apply(whole)
    path = base.path.with_name("damaged.tdms")
    path.write_bytes(damaged)
    reads = _tdms_reads(path)
    ok = [r[0] for r in reads]
    event(f"{type(damage).__name__}: {'read' if ok[0] else 'refused'}")
    assert ok in ([True] * 3, [False] * 3), f"the read paths disagree: {reads}"
    for _, got in reads[1:]:
        assert not ok[0] or _same(got, reads[0][1]), "the read paths read different values"
    got = reads[0][1]
    if isinstance(damage, Cut):
        if damage.keep in ends[:-1]:
            k = ends.index(damage.keep) + 1
            expect = {**base.original, "values": [v[:100 * k] for v in base.original["values"]]}
            assert ok[0] and _same(got, expect), f"a cut after segment {k} of 3: {got}"
        else:
            assert not ok[0], f"a cut at byte {damage.keep} of {len(whole)} was read: {got}"
        return
    in_samples = all(any(at in r for r in sample_bytes) for at in damage.positions)
    if in_samples:
        expect = {**base.original, "values": [_decode(base, damaged, n) for n in base.names]}
        assert ok[0] and _same(got, expect), "changed samples were not read as they are"
    elif ok[0]:
        held = [_decode(base, damaged, n) for n in base.names]
        assert all(v.dtype.kind in "iuf" for v in got["values"]), got["channels"]
        assert np.array_equal(_words(got["values"]), _words(held)), \
            f"samples lost, invented or read twice: {[v.size for v in got['values']]} read"


# -- CSV --------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def csv_base(tmp_path_factory) -> Path:
    """200 rows of three columns, with the sidecar of test_raw_formats (rate, conditions)."""
    return _csv(tmp_path_factory.mktemp("fuzz_csv"), _rows(n=200), sidecar=SIDE)


@FUZZ
@given(data=st.data())
def test_a_damaged_csv_is_refused_or_read_as_it_is(csv_base, data):
    """A CSV file (its sidecar whole) cut, with bytes changed, a field replaced, a line
    dropped or repeated, a delimiter inserted, or a byte that is not UTF-8: read exactly as
    `csv_holds` says the damaged file holds, or refused (naming a column that holds a cell
    that is not a number, where that is the problem).

    Allowed, since no reader can tell: a digit changed into another (1.25 read as 1.35), a
    name changed into another, and a file cut right after a row's line end, or with a row
    dropped or repeated: CSV declares no row count, so that is a well-formed CSV of
    other rows (with a time_column the ingest finds the gap; with a sample_rate nothing can).
    """
    whole = csv_base.read_bytes()
    damage = data.draw(text_damages(whole, b","), label="damage")
    damaged = damage.apply(whole)
    path = csv_base.with_name("damaged.csv")
    path.write_bytes(damaged)
    sidecar_path(path).write_bytes(sidecar_path(csv_base).read_bytes())
    ok, got = attempt(lambda: read_raw(path), path)
    event(f"{type(damage).__name__}: {'read' if ok else 'refused'}")
    holds = csv_holds(damaged)
    if not isinstance(holds, tuple):
        assert not ok, f"read {[(c.name, c.values.size) for c in got.channels]}; should be refused"
        if holds:
            assert got.channel in holds, f"{got} should name one of the columns {holds}"
        return
    names, rows = holds
    assert ok, f"refused ({got}), but the file holds {rows.shape[0]} good rows"
    assert [c.name for c in got.channels] == names
    table = np.column_stack([c.values for c in got.channels])
    assert table.shape == rows.shape and np.array_equal(table, rows, equal_nan=True)


# -- LVM --------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def lvm_base(tmp_path_factory) -> Path:
    """An LVM file as LabVIEW writes it: 300 rows of two channels (test_raw_formats' _lvm)."""
    rng = np.random.default_rng(5)
    cols = {"LVDT": rng.normal(size=300), "Load_Cell": rng.normal(size=300) * 10}
    return _lvm(tmp_path_factory.mktemp("fuzz_lvm") / "base.lvm", cols,
                {"LVDT": "mm", "Load_Cell": "N"}, 0.002)


@FUZZ
@given(data=st.data())
def test_a_damaged_lvm_is_refused_or_read_as_it_is(lvm_base, data):
    """An LVM file cut, with bytes changed, a field replaced, a line dropped or repeated, a
    tab inserted, or a byte that is not UTF-8.

    - damage below the column-name line (X_Value ...): the rows read exactly as
      `lvm_rows_hold` says, or refused where it says so. The header gives the row count
      (Samples), so a truncation anywhere, a row dropped or repeated, is always refused;
    - a line end other than LF and CR LF (a lone CR, a vertical tab, a form feed, ...,
      where lvm_read would split a line): refused;
    - damage in the header too: refused, or read with the rows as `lvm_rows_hold` says
      (counted against the damaged Samples) and names, units and sample intervals as the
      damaged header lines give them (a digit of Delta_X or a letter of a name changed
      cannot be told: the file says so).
    """
    whole = lvm_base.read_bytes()
    damage = data.draw(text_damages(whole, b"\t"), label="damage")
    damaged = damage.apply(whole)
    path = lvm_base.with_name("damaged.lvm")
    path.write_bytes(damaged)
    ok, got = attempt(lambda: read_raw(path), path)
    event(f"{type(damage).__name__}: {'read' if ok else 'refused'}")
    original = whole.decode().split("\n")
    first_row = next(i for i, line in enumerate(original) if line.startswith("X_Value")) + 1
    header_end = sum(len(line) + 1 for line in original[:first_row])
    try:
        text = damaged.decode("utf-8")
    except UnicodeDecodeError:
        assert not ok, "text that is not UTF-8 was read"
        return
    if re.search("\r(?!\n)|[\x0b\x0c\x1c\x1d\x1e\x85\u2028\u2029]", text):
        assert not ok, "read a file with a line end LabVIEW never writes (lvm_read splits there)"
        return
    lines = [line.removesuffix("\r") for line in text.split("\n")]
    lines = lines[:-1] if lines[-1] == "" else lines
    header_intact = damaged[:header_end] == whole[:header_end]
    start = next((i + 1 for i, line in enumerate(lines) if line.split("\t")[0] == "X_Value"), None)
    if start is None:
        assert not ok, "read without a line of column names"
        return
    says = lvm_header_says(lines[:start])
    rows = lvm_rows_hold(lines, start, says["samples"]) if text.endswith("\n") else None
    if rows is None:
        assert not ok, f"rows read that the file does not hold whole: {got.channels}"
        return
    assert ok or not header_intact, f"refused ({got}), but the file holds its rows whole"
    if ok:
        assert [c.name for c in got.channels] == says["names"]
        assert [c.unit for c in got.channels] == says["units"]
        assert [c.increment for c in got.channels] == [
            None if d is None else lvm_float(d) for d in says["increments"]]
        table = np.column_stack([c.values for c in got.channels])
        assert np.array_equal(table, rows[:, 1:], equal_nan=True)


# -- channel maps ----------------------------------------------------------------------------

MAP_TEXTS = {**{p.stem: p.read_text() for p in sorted(MAPS.glob("*.toml"))}, "csv": CSV_MAP}


def damaged_toml(data, text: str) -> bytes:
    """`text` (a TOML file) damaged as bytes (`text_damages`), or rewritten as a TOML document
    with wrong types, values or keys (`wrong_documents`): Hypothesis draws which."""
    whole = text.encode()
    if data.draw(st.booleans(), label="as text"):
        return data.draw(text_damages(whole, b"="), label="damage").apply(whole)
    return toml_document(data.draw(wrong_documents(tomllib.loads(text)), label="document")).encode()


@FUZZ
@given(name=st.sampled_from(sorted(MAP_TEXTS)), data=st.data())
def test_a_damaged_or_wrong_channel_map_is_refused_or_read_as_it_is(tmp_path_factory, name,
                                                                      data):
    """A channel map (every shipped one, and test_raw_formats' CSV map) cut, with bytes
    changed or not UTF-8, or rewritten as valid TOML with keys deleted, values of other
    types or values (unknown units and rigs, zero or negative rates, booleans for numbers),
    unknown keys added. Refused (a RecordingError naming the map), or read as exactly what
    the TOML says (`map_holds`). A map cut at a line end that is still a valid map is
    allowed: TOML has no end marker, so it is a shorter map, checked like any other."""
    damaged = damaged_toml(data, MAP_TEXTS[name])
    path = tmp_path_factory.getbasetemp() / f"fuzz_map_{name}.toml"
    path.write_bytes(damaged)
    ok, got = attempt(lambda: load_channel_map(path), path)
    event("read" if ok else "refused")
    try:
        doc = tomllib.loads(damaged.decode("utf-8"))
    except (UnicodeDecodeError, tomllib.TOMLDecodeError):
        assert not ok, "a map that is not valid TOML was read"
        return
    if ok:
        map_holds(got, doc)


# -- sidecars --------------------------------------------------------------------------------

SIDECARS = {"csv": 'sample_rate = 250.0\n[units]\nStroke = "mm"\n[conditions]\nfrequency = 2.0\n'
                   'specimen = "S-1"\n',
            "lvm": 'sample_rate = 500.0\n[units]\nLVDT = "mm"\n[conditions]\nSpecimen = "L-1"\n'}


@pytest.fixture(scope="module")
def sidecar_bases(csv_base, lvm_base) -> dict[str, tuple[Path, object]]:
    return {"csv": (csv_base, parse_channel_map(CSV_MAP)),
            "lvm": (lvm_base, load_channel_map(MAPS / "strut.toml"))}


@FUZZ
@given(kind=st.sampled_from(["csv", "lvm"]), data=st.data())
def test_a_damaged_or_wrong_sidecar_is_refused_or_read_as_it_is(sidecar_bases, kind, data):
    """A CSV's or LVM's sidecar cut, with bytes changed, or rewritten as valid TOML that is
    wrong (keys deleted, other types and values: unknown units, zero, negative or boolean
    rates, unknown keys). read_raw refuses it (naming the sidecar), or reads what it says
    (`sidecar_holds`), the file's samples as without it; then the ingest's build of the
    recording with the file's channel map refuses or builds it, with no other exception."""
    source, cmap = sidecar_bases[kind]
    damaged = damaged_toml(data, SIDECARS[kind])
    path = source.with_name(f"sided.{kind}")
    path.write_bytes(source.read_bytes())
    sidecar_path(path).write_bytes(damaged)
    ok, got = attempt(lambda: read_raw(path), path, sidecar_path(path))
    event(f"{kind}: {'read' if ok else 'refused'}")
    try:
        doc = tomllib.loads(damaged.decode("utf-8"))
    except (UnicodeDecodeError, tomllib.TOMLDecodeError):
        assert not ok and got.path == sidecar_path(path), "a sidecar that is not TOML was read"
        return
    if not ok:
        return
    sidecar_holds(got, doc)
    if doc.get("delimiter", ",") == "," and doc.get("decimal", ".") == ".":
        plain = read_raw(source)
        for a, b in zip(got.channels, plain.channels):
            assert a.name == b.name and np.array_equal(a.values, b.values)
    attempt(lambda: build_recording(got, cmap), path, sidecar_path(path))   # or raises
