"""The LVM reader (lvm_read): a LabVIEW measurement text file.

Channel names, Delta_X, X0 and Y_Unit_Label of the first header; a sidecar `<file>.toml`
may add conditions as for CSV (rigs/formats/csv.py). lvm_read reads whatever it finds, so
the lines are checked against the header (rigs/formats/lvm_lines.py) before its values
are taken.
"""
from __future__ import annotations

import math
from pathlib import Path

import lvm_read
import numpy as np

from washlab.rigs.errors import RecordingError
from washlab.rigs.formats.csv import check_units, read_sidecar
from washlab.rigs.formats.lvm_lines import (check_line_ends, check_rows, header_number_problem,
                                            is_real)
from washlab.rigs.formats.raw_file import RawChannel, RawFile, plain_value


def read_lvm(path: Path, data: bytes) -> RawFile:
    """The LVM file `path`, whose bytes are `data`, with its sidecar."""
    side = read_sidecar(path)
    try:
        text = data.decode("utf-8", errors="strict")
    except UnicodeDecodeError as exc:
        raise RecordingError(path, f"not LVM text (byte {exc.start})") from None
    check_line_ends(path, text)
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
    check_rows(path, text, lvm.get("Decimal_Separator", "."),
               [list(s.get("Channel names", [])) for s in segments])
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
        if inc is not None and not is_real(inc):     # literal_eval read a string, a tuple, ...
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
    check_units(path, side.get("units", {}), [ch.name for ch in channels])
    for ch in channels:
        if ch.name in side.get("units", {}):
            ch.unit = side["units"][ch.name]
    inc = side.get("sample_rate")
    return RawFile(path, "lvm", channels, props, time_channel=side.get("time_column"),
                   increment=None if inc is None else 1.0 / float(inc))
