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
    for key, default in (("delimiter", ","), ("decimal", ".")):
        value = doc.get(key, default)
        if not (isinstance(value, str) and len(value) == 1):
            raise RecordingError(side, f"{key} = {value!r} must be a single character")
    if doc.get("delimiter", ",") == doc.get("decimal", "."):
        raise RecordingError(side, "delimiter and decimal mark must differ")
    return doc


def _check_lines(path: Path, text: str) -> None:
    """RecordingError for a blank line between rows (pandas would skip it, and every later
    sample would move one sample period earlier) and for a last row without the line end
    that every other row has (a file cut inside its last number reads as a shorter number;
    a whole file whose writer left the last line end out cannot be told from one, so it is
    refused too, the message saying how to mend it).
    """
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


def read_csv(path: Path, data: bytes) -> RawFile:
    """The CSV file `path`, whose bytes are `data`, with its sidecar."""
    import pandas as pd      # pandas takes half a second to import: only for CSV files

    side = read_sidecar(path)
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise RecordingError(path, f"not UTF-8 text (byte {exc.start})") from None
    _check_lines(path, text)
    first = text.split("\n", 1)[0]
    try:
        header = next(csv.reader([first], delimiter=side.get("delimiter", ",")))
    except StopIteration:
        header = []
    header = [h.strip() for h in header]
    if not header or not any(header):
        raise RecordingError(path, "no header row of channel names")
    if len(header) == 1:
        for sep, name in ((";", "';'"), ("\t", "a tab"), ("|", "'|'")):
            if sep in header[0] and sep != side.get("delimiter", ","):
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
    try:
        frame = pd.read_csv(io.StringIO(text), header=0, names=header, skipinitialspace=True,
                            sep=side.get("delimiter", ","), decimal=side.get("decimal", "."))
    except (pd.errors.ParserError, ValueError) as exc:
        raise RecordingError(path, f"malformed CSV: {str(exc).strip()[:200]}") from None
    if frame.empty:
        raise RecordingError(path, "no data rows below the header")
    units = side.get("units", {})
    strays = [k for k in units if k not in seen]
    if strays:
        misplaced = [k for k in strays if k in SIDECAR_KEYS]
        hint = (f"; {', '.join(misplaced)} belong(s) above [units] (TOML puts every key after a "
                "[table] line into that table)" if misplaced else "")
        raise RecordingError(sidecar_path(path), f"[units] names {', '.join(map(repr, strays))}, "
                                                  f"not a column of {path.name} (columns: "
                                                  f"{', '.join(header)}){hint}")
    inc = side.get("sample_rate")
    channels = []
    for name in header:
        column = frame[name]
        if not pd.api.types.is_numeric_dtype(column) or pd.api.types.is_bool_dtype(column):
            numeric = pd.to_numeric(column, errors="coerce")
            bad = int(np.flatnonzero(numeric.isna() & column.notna())[0])
            raise RecordingError(path, f"row {bad + 1} (line {bad + 2}) holds {column.iloc[bad]!r}, "
                                       "not a number", channel=name)
        unit = units.get(name)
        channels.append(RawChannel(name, column.to_numpy(dtype=np.float64), None,
                                   unit=None if unit is None else str(unit)))
    return RawFile(path, "csv", channels, {k: plain_value(v) for k, v in side.get("conditions", {}).items()},
                   time_channel=side.get("time_column"),
                   increment=None if inc is None else 1.0 / float(inc))
