"""The CSV reader, and the TOML sidecar that CSV and LVM files may carry.

CSV: one header row of channel names, then one row per sample. The sidecar `<file>.toml`
(e.g. run3.csv.toml) gives `sample_rate` (Hz) or `time_column`, the units in `[units]`,
the file's properties in `[conditions]`, and for files written with European settings
`delimiter = ";"` and `decimal = ","`. An LVM file's sidecar (rigs/formats/lvm.py) may
add conditions, units and timing the same way.
"""
from __future__ import annotations

import csv
import io
import math
import re
from pathlib import Path
from typing import Any

import numpy as np

from washlab.rigs.errors import RecordingError
from washlab.rigs.fileio import read_toml
from washlab.rigs.formats.raw_file import RawChannel, RawFile, plain_value

SIDECAR_KEYS = {"sample_rate", "time_column", "units", "conditions", "delimiter", "decimal"}


def sidecar_path(path: Path) -> Path:
    return path.with_name(path.name + ".toml")


def read_sidecar(path: Path) -> dict[str, Any]:
    """The sidecar of the raw file `path` (its keys checked), or {} if it has none."""
    side = sidecar_path(path)
    if not side.exists():
        return {}
    doc = read_toml(side, "the sidecar is not valid TOML")
    unknown = sorted(set(doc) - SIDECAR_KEYS)
    if unknown:
        raise RecordingError(side, f"unknown key(s) {', '.join(unknown)}; allowed: "
                                   f"{', '.join(sorted(SIDECAR_KEYS))}")
    rate = doc.get("sample_rate")
    if rate is not None and (isinstance(rate, bool) or not isinstance(rate, (int, float))
                             or not math.isfinite(rate) or rate <= 0):
        raise RecordingError(side, f"sample_rate = {rate!r}: a sample rate must be a positive "
                                   "number (Hz)")
    for key in ("units", "conditions"):
        if not isinstance(doc.get(key, {}), dict):
            raise RecordingError(side, f"[{key}] must be a table")
    column = doc.get("time_column")
    if column is not None and not (isinstance(column, str) and column.strip()):
        raise RecordingError(side, f"time_column = {column!r} must be the name of a column")
    for name, unit in doc.get("units", {}).items():
        if not isinstance(unit, str):
            raise RecordingError(side, f"[units] {name} = {unit!r} must be a unit string, such "
                                       'as "mm"')
    for key, default in (("delimiter", ","), ("decimal", ".")):
        value = doc.get(key, default)
        if not (isinstance(value, str) and len(value) == 1):
            raise RecordingError(side, f"{key} = {value!r} must be a single character")
    if doc.get("decimal", ".") not in (".", ","):
        raise RecordingError(side, f"decimal = {doc['decimal']!r}: the decimal mark is '.' or ','")
    if doc.get("delimiter", ",") == doc.get("decimal", "."):
        raise RecordingError(side, "delimiter and decimal mark must differ")
    return doc


def _check_lines(path: Path, text: str) -> None:
    """RecordingError for a blank line between rows (pandas would skip it, and every later
    sample would move one sample period earlier), for a last row without the line end
    that every other row has (a file cut inside its last number reads as a shorter number;
    a whole file whose writer left the last line end out cannot be told from one, so it is
    refused too, the message saying how to mend it), and for a carriage return that ends
    no line (not before a line feed): pandas would split the row there, in two rows cut
    short, so that every later sample moves one row on.
    """
    stray = re.search(r"\r(?!\n)", text)
    if stray is not None:
        line = text.count("\n", 0, stray.start()) + 1
        raise RecordingError(path, f"line {line} holds a carriage return (\\r) that ends no line: "
                                   "the file is damaged, or its lines end in a carriage return "
                                   "alone, which washlab does not read (end them with \\n or "
                                   "\\r\\n)")
    blank = re.search(r"\n[ \t\r]*\n", text.rstrip())
    if blank is not None:
        line = text.count("\n", 0, blank.start()) + 2
        raise RecordingError(path, f"line {line} is blank, between rows: a blank line would drop "
                                   "a sample and shift every later one; remove it")
    last = text.rfind("\n")
    if last >= 0 and text[last + 1:].strip():
        raise RecordingError(path, f"the last row (line {text.count(chr(10)) + 1}) has no line "
                                   "end while every other row has one: the file looks cut inside "
                                   "its last number; if it is whole, end it with a newline")


def _header(path: Path, first: str, delimiter: str) -> list[str]:
    """The channel names of the header row `first`; RecordingError if they cannot be."""
    try:
        header = next(csv.reader([first], delimiter=delimiter), [])
    except csv.Error as exc:
        raise RecordingError(path, f"malformed header row: {exc}") from None
    header = [h.strip() for h in header]
    if not header or not any(header):
        raise RecordingError(path, "no header row of channel names")
    if len(header) == 1:
        for sep, name in ((";", "';'"), ("\t", "a tab"), ("|", "'|'")):
            if sep in header[0] and sep != delimiter:
                raise RecordingError(path, f"one column, named {header[0]!r}: the columns look "
                                           f"separated by {name}; say so in the sidecar "
                                           f"{sidecar_path(path).name} (delimiter = {sep!r}, "
                                           "above its [units] table)")
    seen = set()
    for name in header:
        if not name:
            raise RecordingError(path, "a column without a name in the header row")
        if name in seen:
            raise RecordingError(path, "duplicated column in the header row", channel=name)
        seen.add(name)
    if all(_is_number(name) for name in header):
        raise RecordingError(path, f"the first line holds numbers ({', '.join(header[:3])}"
                                   f"{', ...' if len(header) > 3 else ''}), not channel names: "
                                   "the header row of channel names is missing")
    return header


def number_pattern(decimal: str) -> str:
    """A regular expression of a number as a text file holds one, with the decimal mark
    `decimal`: ASCII digits (Python's float() takes others, and underscores), an exponent,
    or NaN or Inf as LabVIEW and pandas write them; an empty field (no value) as well."""
    d = re.escape(decimal)
    return (rf"[-+]?(?:[0-9]+(?:{d}[0-9]*)?|{d}[0-9]+)(?:[eE][-+]?[0-9]+)?"
            r"|[-+]?(?i:nan|inf|infinity)|")


def _first_bad_cell(column, decimal: str) -> int:
    """The index of the first cell of a column that pandas did not read as numbers: the
    first that is no number with the file's decimal mark (pandas leaves the NaN it reads
    for an empty cell or "NA" as NaN, "nan" here), else the first cell."""
    good = column.astype(str).str.strip().str.fullmatch(number_pattern(decimal))
    bad = np.flatnonzero(~good.to_numpy(dtype=bool))
    return int(bad[0]) if bad.size else 0


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _check_fields(path: Path, text: str, delimiter: str, names: int, rows: int) -> None:
    """RecordingError for a row with another number of fields than the header has names.

    pandas fills a row with fields missing with NaN (the row cut short, or two rows run
    together by a damaged line end, each then short), and reads a first row with a field
    more as the index, every column then holding its neighbour's samples. Counted at C
    speed as the delimiters of all rows; the row is looked for only where the count is
    off, or a quoted field may hold a delimiter.
    """
    start, end = text.find("\n") + 1, len(text)       # the rows, without copying them
    while end > start and text[end - 1].isspace():
        end -= 1
    first = text.find("\n", start, end)
    if (start and text.find('"', start, end) < 0
            and text.count(delimiter, start, end if first < 0 else first) == names - 1
            and text.count(delimiter, start, end) == rows * (names - 1)):
        return
    for number, line in enumerate(text[start:end].split("\n"), 2):
        try:
            fields = len(next(csv.reader([line], delimiter=delimiter), []))
        except csv.Error:
            continue                          # pandas' parse has passed it: a quoted field
        if fields != names:
            raise RecordingError(path, f"line {number} has {fields} field(s) where the header row "
                                       f"has {names} names: a row cut short, two rows run "
                                       "together, or a delimiter too many")


def check_units(path: Path, units: dict[str, Any], names: list[str]) -> None:
    """RecordingError naming the sidecar of `path` if its [units] name a column that the
    file (whose columns are `names`) does not have."""
    strays = [k for k in units if k not in names]
    if strays:
        misplaced = [k for k in strays if k in SIDECAR_KEYS]
        hint = (f"; {', '.join(misplaced)} belong(s) above [units] (TOML puts every key after a "
                "[table] line into that table)" if misplaced else "")
        raise RecordingError(sidecar_path(path), f"[units] names {', '.join(map(repr, strays))}, "
                                                  f"not a column of {path.name} (columns: "
                                                  f"{', '.join(names)}){hint}")


def read_csv(path: Path, data: bytes) -> RawFile:
    """The CSV file `path`, whose bytes are `data`, with its sidecar."""
    import pandas as pd      # pandas takes half a second to import: only for CSV files

    side = read_sidecar(path)
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise RecordingError(path, f"not UTF-8 text (byte {exc.start})") from None
    _check_lines(path, text)
    header = _header(path, text.split("\n", 1)[0], side.get("delimiter", ","))
    try:
        frame = pd.read_csv(io.StringIO(text), header=0, names=header, skipinitialspace=True,
                            sep=side.get("delimiter", ","), decimal=side.get("decimal", "."))
    except (pd.errors.ParserError, ValueError) as exc:
        raise RecordingError(path, f"malformed CSV: {str(exc).strip()[:200]}") from None
    if frame.empty:
        raise RecordingError(path, "no data rows below the header")
    _check_fields(path, text, side.get("delimiter", ","), len(header), len(frame))
    units = side.get("units", {})
    check_units(path, units, header)
    inc = side.get("sample_rate")
    channels = []
    for name in header:
        column = frame[name]
        if not pd.api.types.is_numeric_dtype(column) or pd.api.types.is_bool_dtype(column):
            decimal = side.get("decimal", ".")
            bad = _first_bad_cell(column, decimal)
            mark = "" if decimal == "." else f" with the decimal mark {decimal!r} of the sidecar"
            raise RecordingError(path, f"row {bad + 1} (line {bad + 2}) holds {column.iloc[bad]!r}, "
                                       f"not a number{mark}", channel=name)
        channels.append(RawChannel(name, column.to_numpy(dtype=np.float64), None,
                                   unit=units.get(name)))
    return RawFile(path, "csv", channels, {k: plain_value(v) for k, v in side.get("conditions", {}).items()},
                   time_channel=side.get("time_column"),
                   increment=None if inc is None else 1.0 / float(inc))
