"""The LVM reader (lvm_read): a LabVIEW measurement text file.

Channel names, Delta_X, X0 and Y_Unit_Label of the first header; a sidecar `<file>.toml`
may add conditions as for CSV (rigs/formats/csv.py).
"""
from __future__ import annotations

import ast
import math
from pathlib import Path

import lvm_read
import numpy as np

from washlab.rigs.errors import RecordingError
from washlab.rigs.formats.csv import read_sidecar
from washlab.rigs.formats.raw_file import RawChannel, RawFile, plain_value


def read_lvm(path: Path, data: bytes) -> RawFile:
    """The LVM file `path`, whose bytes are `data`, with its sidecar."""
    side = read_sidecar(path)
    try:
        text = data.decode("utf-8", errors="strict")
    except UnicodeDecodeError as exc:
        raise RecordingError(path, f"not LVM text (byte {exc.start})") from None
    try:
        lvm = lvm_read.read_str(text)
    except KeyError as exc:
        if exc.args == ("data",):
            cause = ("below a segment's ***End_of_Header*** LabVIEW writes the line of column "
                     "names (X_Value, then the channels), then the rows"
                     if "\nX_Value" not in text else
                     "two empty lines in a row (at the end of the file too) start a segment "
                     "without rows for the LVM reader; remove them")
            raise RecordingError(path, f"a segment without data rows: {cause}") from None
        raise RecordingError(path, f"damaged or not an LVM file (KeyError: {exc})") from None
    except Exception as exc:
        # most often a header number that is none (lvm_read's literal_eval says "malformed
        # node or string ... <ast.Name object>"): name the field, line and channel instead
        problem = header_number_problem(path, text)
        if problem is not None:
            raise problem from None
        raise RecordingError(path, f"damaged or not an LVM file ({type(exc).__name__}: "
                                   f"{str(exc)[:200]})") from None
    segments = [lvm[i] for i in range(lvm.get("Segments", 0))]
    if not segments or "data" not in segments[0]:
        raise RecordingError(path, "no data segment in the LVM file")
    seg = segments[0]
    names = list(seg["Channel names"])
    table = np.atleast_2d(np.concatenate([s["data"] for s in segments], axis=0)
                          if len(segments) > 1 else seg["data"])
    if any(list(s.get("Channel names", [])) != names for s in segments[1:]):
        raise RecordingError(path, "the LVM segments do not share one set of channels")
    deltas, units = seg.get("Delta_X", []), seg.get("Y_Unit_Label", [])
    channels, k = [], 0
    for col, name in enumerate(names):
        if name in ("X_Value", "Comment"):
            continue
        if col >= table.shape[1]:
            raise RecordingError(path, "no data column", channel=name)
        inc = deltas[k] if k < len(deltas) else None
        if inc is not None and not _real(inc):     # literal_eval read a string, a tuple, ...
            raise header_number_problem(path, text) or RecordingError(
                path, f"Delta_X holds {inc!r}, not a number (the sample interval, s)", channel=name)
        unit = units[k] if k < len(units) else None
        if name in [c.name for c in channels]:
            raise RecordingError(path, "duplicated channel name in the LVM header", channel=name)
        channels.append(RawChannel(name, table[:, col].copy(), None,
                                   unit=(unit or None),
                                   increment=None if inc is None or (isinstance(inc, float) and math.isnan(inc))
                                   else float(inc)))
        k += 1
    props = {k: v for k, v in lvm.items() if isinstance(k, str) and isinstance(v, str)}
    props.update({k: plain_value(v) for k, v in side.get("conditions", {}).items()})
    for ch in channels:
        if ch.name in side.get("units", {}):
            ch.unit = str(side["units"][ch.name])
    inc = side.get("sample_rate")
    return RawFile(path, "lvm", channels, props, time_channel=side.get("time_column"),
                   increment=None if inc is None else 1.0 / float(inc))


# header fields that lvm_read reads as numbers (literal_eval), and what each one gives
NUMBER_FIELDS = {"Channels": "the number of channels", "Samples": "the number of samples",
                 "Delta_X": "the sample interval, s", "X0": "the time of the first sample, s"}


def _real(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _number(text: str) -> bool:
    """Whether lvm_read's literal_eval of `text` gives a real number."""
    try:
        return _real(ast.literal_eval(text))
    except (ValueError, TypeError, SyntaxError, MemoryError, RecursionError):
        return False


def header_number_problem(path: Path, text: str) -> RecordingError | None:
    """A RecordingError naming the first segment header field that should hold numbers
    (NUMBER_FIELDS) and holds something else: its line, its value, and the channel of
    that column; None if every one holds numbers. Walks the lines as lvm_read does: the
    file header until the first empty line, then per segment its header lines until the
    X_Value line of channel names, then the rows (skipped) until the next empty line."""
    lines = text.splitlines()
    sep = next((line.strip()[9] for line in lines[:22]
                if line.startswith("Separator") and len(line.strip()) > 9), "\t")
    decimal, in_segment, in_rows = ".", False, False
    for number, line in enumerate(lines, 1):
        fields = line.split(sep)
        if line in ("", sep):                      # an empty line starts a segment
            in_segment, in_rows = True, False
        elif in_rows or fields[0] in ("***End_of_Header***", "LabVIEW Measurement"):
            continue
        elif not in_segment:
            if len(fields) == 2 and fields[0] == "Decimal_Separator":
                decimal = fields[1]
        elif fields[0] == "X_Value":
            in_rows = True
        elif fields[0] in NUMBER_FIELDS:
            values = fields[1:2] if fields[0] == "Channels" else fields[1:]
            for k, value in enumerate(values):
                if (value or fields[0] == "Channels") and not _number(value.replace(decimal, ".")):
                    return RecordingError(
                        path, f"line {number}: the header field {fields[0]} holds {value!r} "
                              f"where a number ({NUMBER_FIELDS[fields[0]]}) is expected",
                        channel=None if fields[0] == "Channels" else _column(lines, number, sep, k))
    return None


def _column(lines: list[str], number: int, sep: str, k: int) -> str | None:
    """The name of channel `k` in the X_Value line below line `number` (1-based), if any."""
    for line in lines[number:]:
        fields = line.split(sep)
        if fields[0] == "X_Value":
            names = [f for f in fields[1:] if f and f not in ("X_Value", "Comment")]
            return names[k] if k < len(names) else None
    return None
