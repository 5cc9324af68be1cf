"""Test helpers for tests/rigs/test_fuzz_readers.py (not a test module): what a damaged
file holds, as the readers must read it, worked out on its own from the file's text or
TOML, each rule one of the reader's, said in the docstrings below."""
from __future__ import annotations

import csv
import math
import re

import numpy as np

from washlab.rigs.canonical import CONDITIONS
from washlab.rigs.formats.csv import SIDECAR_KEYS
from washlab.rigs.formats.raw_file import plain_value


# -- CSV ---------------------------------------------------------------------------------------

# what pandas reads as NaN (its default na_values), and as infinite
NA_TEXTS = {"", "#N/A", "#N/A N/A", "#NA", "-1.#IND", "-1.#QNAN", "-NaN", "-nan", "1.#IND",
            "1.#QNAN", "<NA>", "N/A", "NA", "NULL", "NaN", "None", "n/a", "nan", "null"}
NUMBER = re.compile(r"[-+]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][-+]?[0-9]+)?")
INFINITE = re.compile(r"([-+]?)(?i:inf|infinity)")


def _csv_number(field: str) -> float | None:
    """The value of a CSV cell as the reader must read it, or None if it is no number."""
    field = field.strip(" \t")
    if field in NA_TEXTS:
        return math.nan
    if NUMBER.fullmatch(field):
        return float(field)
    infinite = INFINITE.fullmatch(field)
    return None if infinite is None else float(infinite[1] + "inf")


def _open_quote(line: str) -> bool:
    try:
        next(csv.reader([line], skipinitialspace=True, strict=True))
    except csv.Error as exc:
        return "unexpected end of data" in str(exc)
    return False


def csv_holds(data: bytes) -> tuple[list[str], np.ndarray] | set[str] | None:
    """What a CSV file (comma, decimal point) holds: (names, rows) if it is a CSV washlab
    reads; else the columns holding a cell that is not a number (the error must name one
    of them), or None for any other refusal. The rules, each the reader's:

    UTF-8 text; lines end with a line feed (or CR LF): a carriage return elsewhere ends no
    line and is refused; no blank line between rows (blank lines after the last one are
    ignored), the last row ends with its line end; the first line is the header: names
    (spaces around them dropped) that are not empty, not repeated, not all numbers (then
    the header line is missing); a quoted field ends on its line (no number holds a line
    end); every row has as many fields (csv quoting) as the header has names, each a
    number (ASCII digits; leading and trailing spaces dropped), one of pandas' NaN texts or
    an empty cell (NaN), or an infinity; at least one row.
    """
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError:
        return None
    if re.search(r"\r(?!\n)", text) or "\n" not in text:
        return None
    lines = [line[:-1] if line.endswith("\r") else line for line in text.split("\n")]
    if lines[-1].strip():
        return None                                   # the last row has no line end
    while lines and not lines[-1].strip(" \t\r"):
        lines.pop()
    if any(not line.strip(" \t\r") for line in lines):
        return None                                   # a blank line between rows
    if any(_open_quote(line) for line in lines):
        return None                                   # a quoted field runs past its line
    split = [next(csv.reader([line], skipinitialspace=True)) for line in lines]
    names = [n.strip() for n in split[0]]
    if (len(lines) < 2 or not all(names) or len(set(names)) < len(names)
            or all(_csv_number(n) is not None for n in names)):
        return None
    if any(len(fields) != len(names) for fields in split[1:]):
        return None
    cells = [[_csv_number(f) for f in fields] for fields in split[1:]]
    bad = {names[j] for row in cells for j, v in enumerate(row) if v is None}
    return bad if bad else (names, np.array(cells, dtype=float))


# -- LVM ---------------------------------------------------------------------------------------

LVM_NUMBER = re.compile(NUMBER.pattern + "|[-+]?(?i:nan|inf|infinity)")


def lvm_rows_hold(lines: list[str], rows_from: int, samples: int | None) -> np.ndarray | None:
    """The rows of an LVM segment (tab-separated, decimal point) from line `rows_from` on,
    as the reader must read them, or None if it must refuse them. The rules, each the
    reader's: every row has the fields of the column-name line (X_Value, the channels) or
    one more (a comment, when that line ends in Comment); each field but the comment is a
    number, NaN or Inf (LabVIEW's texts), or empty (NaN: a channel with fewer samples);
    as many rows as the header's Samples; one empty line may end the file."""
    rows = lines[rows_from:]
    if rows and rows[-1] in ("", "\t"):
        rows = rows[:-1]
    if samples is not None and len(rows) != samples:
        return None
    out = []
    for row in rows:
        fields = row.split("\t")
        if len(fields) not in (3, 4) or not all(f == "" or LVM_NUMBER.fullmatch(f)
                                                for f in fields[:3]):
            return None
        out.append([float(f) if f else math.nan for f in fields[:3]])
    return np.array(out, dtype=float).reshape(-1, 3)


def lvm_header_says(lines: list[str]) -> dict:
    """Names, units, sample intervals and the row count (Samples) as the header lines (to
    the column-name line; maybe damaged) give them: the first line of each field."""
    found = {}
    for line in lines:
        key, _, rest = line.partition("\t")
        found.setdefault(key, rest.split("\t"))
    names = [n for n in found["X_Value"] if n != "Comment"]
    units = [u or None for u in found.get("Y_Unit_Label", [])[:len(names)]]
    deltas = [d or None for d in found.get("Delta_X", [])[:len(names)]]     # text, as written
    samples = [int(s) for s in found.get("Samples", []) if s.isdigit()]
    return {"names": names, "units": units + [None] * (len(names) - len(units)),
            "increments": deltas + [None] * (len(names) - len(deltas)),
            "samples": max(samples, default=None)}


def lvm_float(text: str) -> float:
    assert NUMBER.fullmatch(text), f"Delta_X {text!r} is no number, yet the file was read"
    return float(text)


# -- channel maps and sidecars -------------------------------------------------------------------

def real(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def map_holds(cmap, doc: dict) -> None:
    """Assert that a channel map read from `doc` (its TOML) says exactly what `doc` says,
    each value of the type its key takes: strings where names and units go, real numbers
    (never booleans) for rates, scales and offsets, a boolean for override_file_unit. A
    number is taken as the float64 nearest to it, as every number in washlab (an integer
    scale beyond 2**53 cannot be held exactly, and no scale is that large)."""
    def text(value, optional=True):
        return (optional and value is None) or (isinstance(value, str) and value.strip() != "")

    assert isinstance(doc.get("rig"), str) and cmap.rig == doc["rig"]
    for key in ("group", "time"):
        assert text(doc.get(key)) and getattr(cmap, key) == doc.get(key), key
    rate = doc.get("sample_rate")
    assert (rate is None and cmap.sample_rate is None) or (
        real(rate) and math.isfinite(rate) and rate > 0 and cmap.sample_rate == float(rate)), rate
    assert isinstance(doc["signals"], dict) and set(cmap.signals) == set(doc["signals"])
    for name, entry in doc["signals"].items():
        m = cmap.signals[name]
        assert text(entry["channel"], optional=False) and m.channel == entry["channel"]
        assert text(entry.get("unit")) and m.unit == entry.get("unit")
        assert text(entry.get("group")) and m.group == entry.get("group")
        for key, default in (("scale", 1.0), ("offset", 0.0)):
            value = entry.get(key, default)
            assert real(value) and math.isfinite(value) and getattr(m, key) == float(value), key
        assert m.scale != 0
        assert isinstance(entry.get("sensor", ""), str) and m.sensor == entry.get("sensor", "")
        assert m.override_file_unit is entry.get("override_file_unit", False)
    conditions = doc.get("conditions", {})
    assert isinstance(conditions, dict) and set(cmap.conditions) == set(conditions)
    for name, entry in conditions.items():
        c = cmap.conditions[name]
        assert text(entry.get("property")) and c.property == entry.get("property")
        assert text(entry.get("unit")) and c.unit == entry.get("unit")
        default = entry.get("default")
        if CONDITIONS[name] == "":
            assert default is None or isinstance(default, str), (name, default)
        else:
            assert default is None or (real(default) and math.isfinite(default)), (name, default)
        assert c.default == default


def sidecar_holds(raw, doc: dict) -> None:
    """Assert that a raw file read with the sidecar `doc` carries exactly what it says:
    sample_rate a positive finite real (the file's increment its inverse, in float64),
    time_column a name, each [units] entry a unit string of a column, [conditions] the
    properties."""
    assert set(doc) <= SIDECAR_KEYS
    rate = doc.get("sample_rate")
    assert (rate is None and raw.increment is None) or (
        real(rate) and math.isfinite(rate) and rate > 0
        and raw.increment == 1.0 / float(rate)), rate
    column = doc.get("time_column")
    assert column is None or (isinstance(column, str) and column.strip()), column
    assert raw.time_channel == column
    units = doc.get("units", {})
    assert isinstance(units, dict) and set(units) <= {c.name for c in raw.channels}
    for chan in raw.channels:
        if chan.name in units:
            assert isinstance(units[chan.name], str) and chan.unit == units[chan.name]
    conditions = doc.get("conditions", {})
    assert isinstance(conditions, dict)
    assert (repr({k: raw.properties[k] for k in conditions})         # (repr: nan == nan)
            == repr({k: plain_value(v) for k, v in conditions.items()}))
    for key, default in (("delimiter", ","), ("decimal", ".")):
        value = doc.get(key, default)
        assert isinstance(value, str) and len(value) == 1, key
