"""Test helpers for tests/rigs/test_fuzz_readers.py (not a test module): the hypothesis
settings, a time limit on each read, the damages done to a file's bytes, and a small TOML
writer for the channel maps and sidecars that are valid TOML but wrong.

WASHLAB_FUZZ_EXAMPLES (default 40) sets the examples per test; the runs are derandomized
(the same examples each run, no example database) unless WASHLAB_FUZZ_RANDOM=1, which
draws new examples each run and keeps failing ones in .hypothesis/.
"""
from __future__ import annotations

import datetime as dt
import json
import math
import os
import re
import signal
from contextlib import contextmanager
from dataclasses import dataclass

from hypothesis import HealthCheck, settings
from hypothesis import strategies as st

from washlab.rigs.errors import RecordingError

EXAMPLES = int(os.environ.get("WASHLAB_FUZZ_EXAMPLES", "40"))
RANDOM = os.environ.get("WASHLAB_FUZZ_RANDOM", "") not in ("", "0")
FUZZ = settings(max_examples=EXAMPLES, deadline=None, derandomize=not RANDOM,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
                print_blob=RANDOM)
READ_LIMIT = 20.0        # s per read: a few-kB file takes milliseconds, even on a loaded machine


class _TimedOut(BaseException):
    """Raised by the alarm: a BaseException, so no reader's `except Exception` turns it into
    a RecordingError on its way out."""


@contextmanager
def time_limit(seconds: float = READ_LIMIT):
    """An AssertionError (a failed example, which hypothesis shrinks) when the code inside
    runs longer than `seconds`: a hang fails the test instead of stalling CI. (SIGALRM
    interrupts Python code; the files are a few kB, so C code has nothing to hang on.)"""
    if not hasattr(signal, "setitimer"):
        yield
        return

    def alarm(signum, frame):
        raise _TimedOut

    previous = signal.signal(signal.SIGALRM, alarm)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    except _TimedOut:
        raise AssertionError(f"the read did not end within {seconds} s: a hang") from None
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


def attempt(read, *names):
    """(True, what `read()` returned) or (False, the RecordingError it raised), within the
    time limit; any other exception propagates and fails the example. A RecordingError
    must name the file: its path is one of `names` (the raw file, its sidecar, the map)."""
    try:
        with time_limit():
            return True, read()
    except RecordingError as exc:
        assert exc.path in names, f"the error names {exc.path}, not one of {names}: {exc}"
        return False, exc


# -- damages --------------------------------------------------------------------------------

@dataclass(frozen=True)
class Cut:
    """The file truncated: its first `keep` bytes."""
    keep: int

    def apply(self, data: bytes) -> bytes:
        return data[:self.keep]


@dataclass(frozen=True)
class Flips:
    """Bytes overwritten: ((position, new byte), ...), each new byte differing from the old."""
    changes: tuple[tuple[int, int], ...]

    def apply(self, data: bytes) -> bytes:
        out = bytearray(data)
        for at, value in self.changes:
            out[at] = value
        return bytes(out)

    @property
    def positions(self) -> set[int]:
        return {at for at, _ in self.changes}


@dataclass(frozen=True)
class Replace:
    """The bytes [start, end) replaced by `text` (a field, a line, an inserted delimiter)."""
    start: int
    end: int
    text: bytes

    def apply(self, data: bytes) -> bytes:
        return data[:self.start] + self.text + data[self.end:]


def cuts(data: bytes, marks: list[int]) -> st.SearchStrategy[Cut]:
    """A cut anywhere, or at a few bytes around a place where a cut is most telling
    (`marks`: segment or line ends)."""
    near = st.builds(lambda m, d: min(max(m + d, 0), len(data) - 1), st.sampled_from(marks),
                     st.integers(-2, 2))
    return st.builds(Cut, st.one_of(st.integers(0, len(data) - 1), near))


def flips(data: bytes, regions: list[range], max_flips: int = 3) -> st.SearchStrategy[Flips]:
    """1 to `max_flips` bytes changed, each at a position in one of `regions` (drawn region
    first, so a small region is hit as often as a large one), each to a new value."""
    position = st.sampled_from(regions).flatmap(lambda r: st.integers(r.start, r.stop - 1))
    change = st.tuples(position, st.integers(1, 255)).map(
        lambda pv: (pv[0], data[pv[0]] ^ pv[1]))               # XOR: never the old value
    return st.lists(change, min_size=1, max_size=max_flips).map(     # one change per position
        lambda cs: Flips(tuple(sorted(dict(cs).items()))))


NOT_UTF8 = [b"\xff", b"\xfe", b"\x80", b"\xc3", b"\xe2\x82", b"\xed\xa0\x80", b"\xc0\xaf"]


# -- TOML written from a document (valid TOML whose content may be wrong) --------------------

_BARE = re.compile(r"[A-Za-z0-9_-]+")


def toml_key(key: str) -> str:
    return key if _BARE.fullmatch(key) else toml_string(key)


def toml_string(text: str) -> str:
    # json escapes quotes, backslashes and control characters as TOML does (\uXXXX), but
    # leaves DEL, which TOML forbids in a basic string
    return json.dumps(text, ensure_ascii=False).replace("\x7f", "\\u007f")


def toml_value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        return ("inf" if value > 0 else "-inf") if math.isinf(value) else repr(value)
    if isinstance(value, str):
        return toml_string(value)
    if isinstance(value, (dt.datetime, dt.date, dt.time)):
        return value.isoformat()
    if isinstance(value, list):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{ " + ", ".join(f"{toml_key(k)} = {toml_value(v)}" for k, v in value.items()) + " }"
    raise TypeError(f"no TOML for {value!r}")


def toml_document(doc: dict) -> str:
    """`doc` as TOML: its top-level keys one per line, every table inline (valid TOML)."""
    return "".join(f"{toml_key(k)} = {toml_value(v)}\n" for k, v in doc.items())


_SCALARS = st.one_of(
    st.booleans(), st.integers(-2**63, 2**63 - 1), st.sampled_from([0, -1, 1, 0.0, -250.0, 1e-300]),
    st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=8),
    st.sampled_from(["", " ", "mm", "N", "kip", "furlong", "Hz", "rpm", "g", "LVDT", "Stroke",
                     "strut", "foot", "Measurement"]),
    st.datetimes(min_value=dt.datetime(1900, 1, 1), max_value=dt.datetime(2100, 1, 1)),
    st.dates(min_value=dt.date(1900, 1, 1), max_value=dt.date(2100, 1, 1)))
TOML_VALUES = st.one_of(_SCALARS, st.lists(_SCALARS, max_size=3),
                        st.dictionaries(st.sampled_from(["a", "unit", "channel", "property"]),
                                        _SCALARS, max_size=2))


def paths(doc: dict, prefix: tuple = ()) -> list[tuple]:
    """Every key path in `doc` (tables included), depth first."""
    out = []
    for key, value in doc.items():
        out.append(prefix + (key,))
        if isinstance(value, dict):
            out += paths(value, prefix + (key,))
    return out


def tables(doc: dict, prefix: tuple = ()) -> list[tuple]:
    """The path of every table in `doc`, the document itself first."""
    out = [prefix]
    for key, value in doc.items():
        if isinstance(value, dict):
            out += tables(value, prefix + (key,))
    return out


def at(doc: dict, path: tuple) -> dict:
    for key in path:
        doc = doc[key]
    return doc


# keys of channel maps and sidecars (and a stray one), to add where they may not belong
KEYS = ["rig", "group", "time", "sample_rate", "signals", "conditions", "channel", "unit", "scale",
        "offset", "sensor", "override_file_unit", "property", "default", "units", "time_column",
        "delimiter", "decimal", "Stroke", "LVDT", "specimen", "preload", "extra"]


@st.composite
def wrong_documents(draw, doc: dict) -> dict:
    """`doc` (a parsed TOML document) with one to three wrong edits: a key deleted, a value
    given another value or type, a new (unknown or misplaced) key."""
    doc = json.loads(json.dumps(doc, default=str))      # a deep copy (the bases hold no dates)
    for _ in range(draw(st.integers(1, 3))):
        kind = draw(st.sampled_from(["delete", "set", "add"]))
        keys = paths(doc)
        if kind in ("delete", "set") and keys:
            path = draw(st.sampled_from(keys))
            table = at(doc, path[:-1])
            if kind == "delete":
                del table[path[-1]]
            else:
                table[path[-1]] = draw(TOML_VALUES)
        else:
            table = at(doc, draw(st.sampled_from(tables(doc))))
            known = st.sampled_from(KEYS)                                 # mostly a known key
            key = draw(st.one_of(known, known, known, st.text(min_size=1, max_size=6)))
            table[key] = draw(TOML_VALUES)
    return doc


# -- damages of a text file ------------------------------------------------------------------

FIELDS = st.one_of(st.sampled_from(["abc", "1.2.3", "1e", "--1", "0x1F", "1_000", "NaN", "NA",
                                    "", " ", "inf", "-Infinity", "True", '"1.5"', '"', "1;5",
                                    " 2.5 ", "1e400", "٣", "\u00a01"]),
                   st.floats(allow_nan=False).map(repr), st.text(max_size=6))


def _line_spans(data: bytes) -> list[tuple[int, int]]:
    """(start, end) of each line's bytes, its line feed excluded."""
    spans, start = [], 0
    for line in data.split(b"\n")[:-1]:
        spans.append((start, start + len(line)))
        start += len(line) + 1
    return spans


@st.composite
def text_damages(draw, data: bytes, delimiter: bytes):
    """A damage of a text file: a cut, bytes changed, a field replaced, a line dropped or
    repeated, a delimiter inserted, a byte that is not UTF-8."""
    spans = [(start, end) for start, end in _line_spans(data) if end > start]
    kind = draw(st.sampled_from(["cut", "flip", "field", "drop", "repeat", "delimiter", "utf8"]))
    if kind == "cut":
        return draw(cuts(data, [end + 1 for _, end in spans]))
    if kind == "flip":
        ends = [range(end, end + 1) for _, end in spans[:5]] + [range(spans[-1][1], len(data))]
        return draw(flips(data, [range(len(data)), range(*spans[0])] + ends))
    if kind == "field":
        start, end = draw(st.sampled_from(spans))
        fields = [m.span() for m in re.finditer(rb"[^" + re.escape(delimiter) + rb"]+",
                                                data[start:end])] or [(0, end - start)]
        lo, hi = draw(st.sampled_from(fields))
        return Replace(start + lo, start + hi, draw(FIELDS).encode())
    start, end = draw(st.sampled_from(spans))
    if kind == "drop":
        return Replace(start, end + 1, b"")
    if kind == "repeat":
        return Replace(start, start, data[start:end + 1])
    at = draw(st.integers(0, len(data)))
    if kind == "delimiter":
        return Replace(at, at, delimiter)
    bad = draw(st.sampled_from(NOT_UTF8))
    return Replace(at, min(at + draw(st.integers(0, 1)), len(data)), bad)     # put in or over
