"""The lines of an LVM file as lvm_read walks them (rigs/formats/lvm.py), checked: the
header fields that must hold numbers, and the rows against their segment's header.

lvm_read reads whatever it finds: a field that is no number as NaN, a row cut short padded
with NaN, the fields of a row beyond the header's columns dropped, and a file cut short, or
with a row lost or repeated, as a shorter or longer one. `check_rows` refuses each of
these, naming the line (and the channel): every row has the fields of its segment's
column-name line (X_Value, the channels; when that line ends in Comment, a row may leave
the free-text comment field out), each a number in the file's decimal mark, LabVIEW's NaN
or Inf, or empty (a channel with fewer samples than the others, read as NaN); a segment
holds as many rows as its header's Samples says; the file ends with a line end.
`check_line_ends` refuses a character that lvm_read would end a line at, and LabVIEW never
does (it ends lines with \n or \r\n).
"""
from __future__ import annotations

import ast
import re
from collections.abc import Iterator
from pathlib import Path

from washlab.rigs.errors import RecordingError
from washlab.rigs.formats.csv import number_pattern

# header fields that lvm_read reads as numbers (literal_eval), and what each one gives
NUMBER_FIELDS = {"Channels": "the number of channels", "Samples": "the number of samples",
                 "Delta_X": "the sample interval, s", "X0": "the time of the first sample, s"}
_SKIPPED = ("***End_of_Header***", "LabVIEW Measurement")


def is_real(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _number(text: str) -> bool:
    """Whether lvm_read's literal_eval of `text` gives a real number."""
    try:
        return is_real(ast.literal_eval(text))
    except (ValueError, TypeError, SyntaxError, MemoryError, RecursionError):
        return False


def separator(lines: list[str]) -> str:
    """The column separator, as lvm_read finds it: the Separator field of the first 22 lines."""
    return next((line.strip()[9] for line in lines[:22]
                 if line.startswith("Separator") and len(line.strip()) > 9), "\t")


def walk(lines: list[str], sep: str) -> Iterator[tuple[int, str, list[str]]]:
    """(line number, part, fields) of each line (`lines`: the text's, ends kept), as
    lvm_read reads it: the part is "file" (the file header, until the first empty line),
    "empty" (an empty line: a segment starts), "header" (a segment's header), "names" (its
    X_Value line of column names) or "row" (a row of its data, until the next empty line)."""
    in_segment = in_rows = False
    for number, line in enumerate(lines, 1):
        line = line.replace("\r", "")
        fields = line.replace("\n", "").split(sep)
        if fields[0] in _SKIPPED:
            continue
        if line in ("\n", sep + "\n"):
            in_segment, in_rows = True, False
            yield number, "empty", fields
        elif in_rows:
            yield number, "row", fields
        elif not in_segment:
            yield number, "file", fields
        elif fields[0] == "X_Value":
            in_rows = True
            yield number, "names", fields
        else:
            yield number, "header", fields


def header_number_problem(path: Path, text: str) -> RecordingError | None:
    """A RecordingError naming the first segment header field that should hold numbers
    (NUMBER_FIELDS) and holds something else: its line, its value, and the channel of
    that column; None if every one holds numbers."""
    lines = text.splitlines()
    sep, decimal = separator(lines), "."
    for number, part, fields in walk(text.splitlines(keepends=True), sep):
        if part == "file" and len(fields) == 2 and fields[0] == "Decimal_Separator":
            decimal = fields[1]
        elif part == "header" and fields[0] in NUMBER_FIELDS:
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


# what str.splitlines (and so lvm_read) ends a line at, beside \n and \r\n: in a file that
# LabVIEW wrote, each is damage, and lvm_read would split a row or a header line there
_OTHER_LINE_ENDS = re.compile("\r(?!\n)|[\x0b\x0c\x1c\x1d\x1e\x85\u2028\u2029]")


def check_line_ends(path: Path, text: str) -> None:
    """RecordingError for a character that lvm_read takes as a line end but LabVIEW never
    writes as one (a carriage return alone, a vertical tab, a form feed, ...)."""
    found = _OTHER_LINE_ENDS.search(text)
    if found is not None:
        line = text.count("\n", 0, found.start()) + 1
        raise RecordingError(path, f"line {line} holds {found[0]!r}, which the LVM reader would "
                                   "take as a line end: the file is damaged (LabVIEW ends its "
                                   "lines with \\n or \\r\\n)")


def check_rows(path: Path, text: str, decimal: str, read: list[list[str]]) -> None:
    """RecordingError for a row that is not what its segment's header says, or a file that
    does not end with a line end (see the module docstring); `decimal`: the file's mark;
    `read`: the column names lvm_read took from each segment's X_Value line (it takes only
    as many as the segment's Channels line says, so a damaged Channels line drops
    columns: refused too)."""
    if not text.endswith("\n"):
        raise RecordingError(path, f"the last line (line {text.count(chr(10)) + 1}) has no line "
                                   "end: the file looks cut inside its last row; if it is whole, "
                                   "end it with a newline")
    number = re.compile(number_pattern(decimal))           # (an empty field too)
    lines = text.splitlines(keepends=True)
    names, samples, rows, segment, channels = None, None, 0, 0, None
    widths, numbers = (), 0
    for line, part, fields in walk(lines, separator(lines)):
        if part == "row":              # first: most lines are rows (a check at C speed)
            rows += 1
            if len(fields) not in widths or not all(map(number.fullmatch, fields[:numbers])):
                _row_problem(path, line, fields, names, number)
        elif part == "empty":
            _check_count(path, segment, rows, samples)
            names, samples, rows, channels = None, None, 0, None
        elif part == "header" and fields[0] == "Samples":
            samples = _samples(fields[1:], decimal, line)
        elif part == "header" and fields[0] == "Channels":
            channels = line
        elif part == "names":
            names, segment = (fields, line), segment + 1
            _check_names(path, line, fields, read[segment - 1] if segment <= len(read) else [],
                         channels)
            numbers = len(fields) - (fields[-1] == "Comment")    # the comment is free text
            widths = (numbers, len(fields))
    _check_count(path, segment, rows, samples)


def _samples(values: list[str], decimal: str, line: int) -> tuple[int, int] | None:
    """(the largest Samples value, its line), or None if they are not all numbers."""
    try:
        counts = [float(v.replace(decimal, ".")) for v in values if v]
    except ValueError:
        return None
    return (int(max(counts)), line) if counts else None


def _check_count(path: Path, segment: int, rows: int, samples: tuple[int, int] | None) -> None:
    if samples is not None and rows != samples[0]:
        raise RecordingError(path, f"segment {segment} holds {rows} rows, but its header says "
                                   f"Samples {samples[0]} (line {samples[1]}): the file is cut "
                                   "short, or rows were lost or repeated")


def _check_names(path: Path, line: int, fields: list[str], read: list[str],
                 channels: int | None) -> None:
    def named(columns: list[str]) -> list[str]:
        return columns[:-1] if columns[-1:] == ["Comment"] else columns
    if named(list(read)) != named(fields):
        where = "no Channels line" if channels is None else f"its Channels line (line {channels})"
        raise RecordingError(path, f"line {line} names the columns {', '.join(named(fields))}, but "
                                   f"the segment header has {where} for them: the LVM reader "
                                   f"would take only {', '.join(named(list(read))) or 'none'}")


def _row_problem(path: Path, line: int, fields: list[str], names: tuple[list[str], int],
                 number: re.Pattern) -> None:
    """Raise the RecordingError for a row that has the wrong number of fields, or a field
    that is no number (`number`: the pattern of one, or of an empty field)."""
    columns, names_line = names
    comment = columns[-1] == "Comment"
    if len(fields) != len(columns) and not (comment and len(fields) == len(columns) - 1):
        raise RecordingError(path, f"line {line} has {len(fields)} fields where the column names "
                                   f"(line {names_line}) have {len(columns) - comment}: a row cut "
                                   "short, two rows run together, or a separator too many")
    for name, field in zip(columns[:len(columns) - comment], fields):
        if not number.fullmatch(field):
            raise RecordingError(path, f"line {line} holds {field!r}, not a number", channel=name)
