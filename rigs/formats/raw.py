"""Readers of the raw formats rigs write: LabVIEW TDMS, CSV with a TOML sidecar, LVM.

Each reader returns a `RawFile`: the file's channels as they are (names, values, the
unit and timing the file declares) and its properties, plus its size and sha256. Mapping
onto canonical signals is the channel map's job (washlab.rigs.ingest.stage), so the readers
know nothing about rigs. A file that cannot be read completely (truncated, corrupted,
malformed) raises RecordingError naming it; a reader never returns part of a file.

- TDMS (npTDMS): every group and channel; per channel wf_increment, wf_start_time,
  wf_start_offset and unit_string; file and group properties. npTDMS reads a truncated
  or damaged file as far as it can and only logs a warning, so warnings count as errors.
  npTDMS reads the metadata and the segment index; in the plain case LabVIEW writes
  (contiguous little-endian numbers, unscaled; rigs/formats/tdms_samples.py) the samples are then
  read straight into each channel's array, or for the ingest (`map_samples=True`) left
  in the file, read on demand; otherwise npTDMS decodes them. The sha256 is taken in a
  thread meanwhile.
- CSV: one header row of channel names, then one row per sample. The sidecar
  `<file>.toml` (e.g. run3.csv.toml) gives `sample_rate` (Hz) or `time_column`, the
  units in `[units]`, the file's properties in `[conditions]`, and for files written
  with European settings `delimiter = ";"` and `decimal = ","`.
- LVM (lvm_read): channel names, Delta_X, X0 and Y_Unit_Label of the first header; a
  sidecar `<file>.toml` may add conditions as for CSV.
"""
from __future__ import annotations

import csv
import datetime as dt
import hashlib
import io
import logging
import math
import os
import threading
import tomllib
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from washlab.rigs.errors import RecordingError
from washlab.rigs.formats.tdms_samples import FileBytes, MappedSamples, mapped_channel_data, sample_dtype, segment_runs
from washlab.rigs.ingest.timing import phase

FORMATS = {".tdms": "tdms", ".csv": "csv", ".lvm": "lvm"}
_SIDECAR_KEYS = {"sample_rate", "time_column", "units", "conditions", "delimiter", "decimal"}


@dataclass
class RawChannel:
    name: str
    values: np.ndarray | MappedSamples     # MappedSamples only from read_raw(map_samples=True)
    group: str | None = None
    unit: str | None = None                  # the unit the file declares, if any
    increment: float | None = None           # sample interval the file declares, s
    start_time: np.datetime64 | None = None  # absolute time of the first sample
    start_offset: float = 0.0                # s, added to start_time (TDMS wf_start_offset)
    properties: dict[str, Any] = field(default_factory=dict)


@dataclass
class RawFile:
    path: Path
    format: str
    channels: list[RawChannel]
    properties: dict[str, Any]                      # file-level properties
    group_properties: dict[str, dict[str, Any]] = field(default_factory=dict)
    size: int = 0
    sha256: str = ""
    time_channel: str | None = None                 # from a sidecar's time_column
    increment: float | None = None                  # file-wide sample interval (sidecar)
    hashing: Any = field(default=None, repr=False, compare=False)   # a _Hasher still running

    def close(self) -> None:
        """Wait for the hash thread, if one is still running (errors surface in source_facts)."""
        if self.hashing is not None:
            self.hashing.join()

    @property
    def mapped(self) -> bool:
        """Whether the samples were left in the file, read on demand (MappedSamples)."""
        return any(isinstance(c.values, MappedSamples) for c in self.channels)

    def source_facts(self) -> dict[str, Any]:
        """{"source_size", "source_sha256"}, once the hash of the file is done (see read_raw)."""
        if self.hashing is not None:
            hasher, self.hashing = self.hashing, None
            hasher.join()
            if hasher.error is not None:
                raise RecordingError(self.path, f"cannot read: {hasher.error.strerror or hasher.error}")
            self.size, self.sha256 = hasher.size, hasher.sha256
        return {"source_size": self.size, "source_sha256": self.sha256}

    def find(self, name: str, group: str | None) -> list[RawChannel]:
        """The channels called `name` (in `group`; groups exist only in TDMS files)."""
        if self.format != "tdms":
            group = None
        return [c for c in self.channels if c.name == name and (group is None or c.group == group)]


def sidecar_path(path: Path) -> Path:
    return path.with_name(path.name + ".toml")


def read_raw(path: str | Path, *, wait_for_hash: bool = True,
             map_samples: bool = False) -> RawFile:
    """Read one raw file of any supported format (chosen by its suffix).

    The sha256 of a TDMS file is taken in a thread beside the parse. With
    wait_for_hash=False that thread may still run when the file is returned: `size` and
    `sha256` are then filled in by `RawFile.source_facts()`, so the hash can go on beside
    whatever comes next (the ingest writes the archive meanwhile).

    map_samples: in a plain-case TDMS file (rigs/formats/tdms_samples.py) the channels' values are
    `MappedSamples`, left in the file and read on demand (pread) rather than copied into
    arrays; `np.asarray` of one reads it, the ingest streams it. A file that changes
    while it is read gives a RecordingError (a sample read short, or the hash of another
    size). Other files are read as without it.
    """
    path = Path(path)
    kind = FORMATS.get(path.suffix.lower())
    if kind is None:
        raise RecordingError(path, f"unknown raw format '{path.suffix}'; washlab reads "
                                   f"{', '.join(FORMATS)}")
    if kind == "tdms":
        raw = _read_tdms(path, map_samples)
        if wait_for_hash:
            raw.source_facts()
        return raw
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise RecordingError(path, f"cannot read: {exc.strerror or exc}") from None
    raw = {"csv": _read_csv, "lvm": _read_lvm}[kind](path, data)
    raw.size, raw.sha256 = len(data), hashlib.sha256(data).hexdigest()
    return raw


class _Hasher(threading.Thread):
    """The sha256 and size of a file, read in a thread beside the parsing of the same file.

    hashlib and file reads release the GIL, so on a second core the hash costs the parse
    little time. The file is read in blocks into one reused buffer (not memory-mapped: a
    file cut short under a map kills the process with SIGBUS). `expected`: the size the
    reader found when it opened the file; another size read means the file changed while
    it was read.
    """
    BLOCK = 1 << 20

    def __init__(self, path: Path, expected: int | None = None) -> None:
        super().__init__(daemon=True)
        self._path, self._expected = path, expected
        self.sha256, self.size, self.error = "", 0, None

    def run(self) -> None:
        with phase("read.sha256"):
            self._hash()

    def _hash(self) -> None:
        try:
            digest, buffer = hashlib.sha256(), bytearray(self.BLOCK)
            view = memoryview(buffer)
            with open(self._path, "rb") as handle:
                while n := handle.readinto(buffer):
                    digest.update(view[:n])
                    self.size += n
            self.sha256 = digest.hexdigest()
        except OSError as exc:
            self.error = exc
            return
        if self._expected is not None and self.size != self._expected:
            self.error = OSError(f"the file changed while it was read ({self._expected} bytes when "
                                 f"opened, {self.size} hashed)")


# ---------------------------------------------------------------------------- TDMS

class _Collect(logging.Handler):
    def __init__(self) -> None:
        super().__init__(logging.WARNING)
        self.messages: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        text = record.getMessage().split(", will attempt")[0].split(". Will attempt")[0]
        self.messages.append(text.split(", retrying")[0][:200])


@contextmanager
def _nptdms_warnings():
    """Collect npTDMS's warnings (and keep them off the console) while reading."""
    from nptdms.log import log_manager

    collect = _Collect()
    loggers = [logging.getLogger("nptdms"), *log_manager.loggers.values()]
    for log in loggers:
        log.addHandler(collect)
        log.removeHandler(log_manager.console_handler)
    try:
        yield collect.messages
    finally:
        for log in loggers:
            log.removeHandler(collect)
            if log is not loggers[0]:
                log.addHandler(log_manager.console_handler)


def _plain(value: Any) -> Any:
    """A property value as a plain Python value (numbers, strings, ISO times)."""
    if isinstance(value, np.datetime64):
        return str(value.astype("datetime64[us]")) + "Z"
    if isinstance(value, (dt.datetime, dt.date)):
        return value.isoformat()
    if isinstance(value, np.generic):
        return value.item()
    return value


def _short_channels(groups) -> str:
    """Channels with fewer samples than the longest one of their group."""
    short = []
    for group, members in groups:
        longest = max((v.size for _, v in members), default=0)
        short += [f"{group.name}/{c.name}" for c, v in members if v.size < longest]
    return ", ".join(short)


def _read_tdms(path: Path, map_samples: bool = False) -> RawFile:
    """A TDMS file, its sha256 beside it: the samples read straight into arrays or left
    in the file (the plain case, see `read_raw`), else streamed chunk by chunk
    (npTDMS `data_chunks`), each channel's chunks joined once into its array.
    """
    try:
        handle = open(path, "rb")
    except OSError as exc:
        raise RecordingError(path, f"cannot read: {exc.strerror or exc}") from None
    data = FileBytes(path) if map_samples and hasattr(os, "preadv") else None
    hasher = _Hasher(path, None if data is None else data.size)
    hasher.start()
    try:
        with handle:
            tdms, groups = _parse_tdms(path, handle, data)
    except BaseException:
        hasher.join()
        raise
    channels = []
    for group, members in groups:
        for chan, values in members:
            props = dict(chan.properties)
            inc = props.get("wf_increment")
            start = props.get("wf_start_time")
            channels.append(RawChannel(
                chan.name, values, group.name,
                unit=props.get("unit_string"),
                increment=None if inc is None else float(inc),
                start_time=None if start is None else np.datetime64(start, "ns"),
                start_offset=float(props.get("wf_start_offset", 0.0) or 0.0),
                properties={k: _plain(v) for k, v in props.items()}))
    return RawFile(path, "tdms", channels, {k: _plain(v) for k, v in tdms.properties.items()},
                   {g.name: {k: _plain(v) for k, v in g.properties.items()} for g, _ in groups},
                   hashing=hasher)


def _direct_channel_data(tdms, handle) -> dict[str, np.ndarray] | None:
    """Every channel's samples read straight from the file into its array, or None.

    In the plain case (see rigs/formats/tdms_samples.py) the samples need no decoding: one
    `preadv` per data chunk reads the channels' runs of samples into their arrays, so the
    samples are copied once, page cache to array (measured: a third less time than copying
    them from a memory map). Anything else, or an npTDMS whose internals differ, gives None
    and the caller reads the file through npTDMS's public `data_chunks` (same values, more
    copies).
    """
    found = segment_runs(tdms)
    if found is None:
        return None
    channels, counts, runs = found
    size = os.fstat(handle.fileno()).st_size
    if not hasattr(os, "preadv") or any(start + length > size for start, length, _ in runs):
        return None                           # (no preadv on Windows: npTDMS reads it)
    out = {path: np.empty(counts[path], dtype=sample_dtype(chan)) for path, chan in channels.items()}
    views = {path: memoryview(values).cast("B") for path, values in out.items()}
    for start, length, parts in runs:
        buffers = [views[path][first * out[path].itemsize:(first + n) * out[path].itemsize]
                   for path, first, n in parts]
        if _read_into(handle.fileno(), buffers, start) != length:
            return None                       # the file is shorter than its index says
    return out


def _read_into(fd: int, buffers: list[memoryview], offset: int) -> int:
    """Fill `buffers` in turn from the file's bytes at `offset` (preadv, repeated after a
    short read); the number of bytes read, less than asked only at the end of the file."""
    done, at = 0, 0
    while at < len(buffers):
        batch = buffers[at:at + _IOV_BATCH]
        n = os.preadv(fd, batch, offset + done)
        if n == 0:
            return done
        done += n
        for buffer in batch:                  # skip the buffers filled; trim a part-filled one
            if n >= len(buffer):
                n -= len(buffer)
                at += 1
            else:
                buffers[at] = buffer[n:]
                break
    return done


_IOV_BATCH = 512                              # buffers per preadv (the limit is 1024 on Linux)


class _Filling:
    """One channel's array, filled chunk by chunk; sized from the metadata up front, so
    each chunk is copied once and its buffer freed for the next one."""

    def __init__(self, channel) -> None:
        self._data = np.empty(len(channel), dtype=channel.dtype)
        self._filled = 0

    def append(self, chunk: np.ndarray) -> None:
        end = self._filled + chunk.size
        if end > self._data.size or chunk.dtype != self._data.dtype:   # metadata was wrong
            self._data = np.concatenate([self._data[:self._filled], chunk])
        else:
            self._data[self._filled:end] = chunk
        self._filled = end

    def values(self) -> np.ndarray:
        return self._data[:self._filled]


def _parse_tdms(path: Path, handle, data: FileBytes | None = None):
    """(TdmsFile with its metadata, [(group, [(channel, values)])]); RecordingError if damaged.

    npTDMS is given the open file rather than its path, so that it reads the file itself
    and never a `.tdms_index` lying beside it (which may be stale).
    """
    from nptdms import TdmsFile

    with _nptdms_warnings() as problems:
        try:
            with TdmsFile.open(handle) as tdms:
                with phase("read.samples"):
                    direct = (_direct_channel_data(tdms, handle) if data is None
                              else mapped_channel_data(tdms, data))
                if direct is not None:
                    groups = [(g, [(c, direct[c.path]) for c in g.channels()]) for g in tdms.groups()]
                else:
                    arrays = {(g.name, c.name): _Filling(c) for g in tdms.groups()
                              for c in g.channels()}
                    for chunk in tdms.data_chunks():
                        for group in chunk.groups():
                            for chan in group.channels():
                                arrays[group.name, chan.name].append(chan[:])
                    groups = [(g, [(c, arrays[g.name, c.name].values()) for c in g.channels()])
                              for g in tdms.groups()]
        except Exception as exc:
            raise RecordingError(path, f"damaged or not a TDMS file ({type(exc).__name__}: "
                                       f"{str(exc)[:200]})") from None
    if problems:
        short = _short_channels(groups)
        raise RecordingError(path, "truncated or damaged TDMS file"
                                   f"{f' (cut short: {short})' if short else ''}; npTDMS: {problems[0]}")
    return tdms, groups


# ---------------------------------------------------------------------------- sidecar

def _sidecar(path: Path) -> dict[str, Any]:
    side = sidecar_path(path)
    if not side.exists():
        return {}
    try:
        doc = tomllib.loads(side.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise RecordingError(side, f"the sidecar is not valid TOML: {exc}") from None
    unknown = sorted(set(doc) - _SIDECAR_KEYS)
    if unknown:
        raise RecordingError(side, f"unknown key(s) {', '.join(unknown)}; allowed: "
                                   f"{', '.join(sorted(_SIDECAR_KEYS))}")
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


# ---------------------------------------------------------------------------- CSV

def _read_csv(path: Path, data: bytes) -> RawFile:
    import pandas as pd

    side = _sidecar(path)
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise RecordingError(path, f"not UTF-8 text (byte {exc.start})") from None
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
        misplaced = [k for k in strays if k in _SIDECAR_KEYS]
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
    return RawFile(path, "csv", channels, {k: _plain(v) for k, v in side.get("conditions", {}).items()},
                   time_channel=side.get("time_column"),
                   increment=None if inc is None else 1.0 / float(inc))


# ---------------------------------------------------------------------------- LVM

def _read_lvm(path: Path, data: bytes) -> RawFile:
    import lvm_read

    side = _sidecar(path)
    try:
        lvm = lvm_read.read_str(data.decode("utf-8", errors="strict"))
    except UnicodeDecodeError as exc:
        raise RecordingError(path, f"not LVM text (byte {exc.start})") from None
    except KeyError as exc:
        if exc.args == ("data",):
            text = data.decode("utf-8", errors="replace")
            cause = ("below a segment's ***End_of_Header*** LabVIEW writes the line of column "
                     "names (X_Value, then the channels), then the rows"
                     if "\nX_Value" not in text else
                     "two empty lines in a row (at the end of the file too) start a segment "
                     "without rows for the LVM reader; remove them")
            raise RecordingError(path, f"a segment without data rows: {cause}") from None
        raise RecordingError(path, f"damaged or not an LVM file (KeyError: {exc})") from None
    except Exception as exc:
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
        unit = units[k] if k < len(units) else None
        if name in [c.name for c in channels]:
            raise RecordingError(path, "duplicated channel name in the LVM header", channel=name)
        channels.append(RawChannel(name, table[:, col].copy(), None,
                                   unit=(unit or None),
                                   increment=None if inc is None or (isinstance(inc, float) and math.isnan(inc))
                                   else float(inc)))
        k += 1
    props = {k: v for k, v in lvm.items() if isinstance(k, str) and isinstance(v, str)}
    props.update({k: _plain(v) for k, v in side.get("conditions", {}).items()})
    for ch in channels:
        if ch.name in side.get("units", {}):
            ch.unit = str(side["units"][ch.name])
    inc = side.get("sample_rate")
    return RawFile(path, "lvm", channels, props, time_channel=side.get("time_column"),
                   increment=None if inc is None else 1.0 / float(inc))
