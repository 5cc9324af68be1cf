"""Channel maps: a lab's channel names and units onto washlab's canonical signals.

A channel map is a small TOML file (docs/raw-data.md shows the format and a foreign map
in inch and kip units):

    rig = "strut"
    group = "Measurement"            # TDMS group (optional: searched in every group)
    time = "Time"                    # optional time channel / CSV column
    sample_rate = 5000.0             # optional fallback when a file declares none (Hz)

    [signals.displacement]
    channel = "LVDT"                 # the raw channel name
    unit = "mm"                      # optional if the file carries a unit_string
    scale = 1.0                      # optional: si = to_si(raw * scale + offset, unit)
    offset = 0.0
    sensor = "LVDT"                  # free text, kept with the signal
    override_file_unit = false       # true: `unit` wins over a contradicting unit_string

    [conditions]
    excitation_amplitude = { property = "Excitation_Amplitude", unit = "mm" }
    specimen = { property = "Specimen", default = "unknown" }

Every problem (unknown rig, signal, condition or unit, a unit of the wrong quantity, two
signals on one raw channel, a required signal left unmapped, a misspelt key) raises a
RecordingError naming the map file and the entry.
"""
from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from washlab.rigs.errors import RecordingError
from washlab.rigs.fileio import check_regular_file
from washlab.rigs.canonical import CONDITIONS, RIGS
from washlab.rigs.formats.units import UNITS, si_unit, to_si

_TOP_KEYS = {"rig", "group", "time", "sample_rate", "signals", "conditions", "description"}
_SIGNAL_KEYS = {"channel", "unit", "scale", "offset", "sensor", "group", "override_file_unit"}
_CONDITION_KEYS = {"property", "unit", "default"}


@dataclass(frozen=True)
class SignalMapping:
    """How one canonical signal is found in a raw file and converted to SI."""

    signal: str
    channel: str
    unit: str | None = None          # None: take the file's unit_string
    scale: float = 1.0
    offset: float = 0.0
    sensor: str = ""
    group: str | None = None         # overrides the map's group for this channel
    override_file_unit: bool = False # the map's unit wins over a contradicting unit_string

    def to_si(self, raw: np.ndarray, file_unit: str | None, *, path: Path | None = None,
              expected_unit: str | None = None, in_place: bool = False) -> tuple[np.ndarray, str]:
        """(SI values as float64, the raw unit used). RecordingError on a unit problem.

        si = to_si(raw * scale + offset, unit), step by step as written (identity steps
        skipped), so the values are exactly those of that formula. An identity conversion
        (scale 1, offset 0, an SI unit) of float64 samples returns `raw` itself, not a
        copy. `raw` is never modified unless `in_place` is given: the caller hands `raw`
        over (a float64 array nobody else holds), and it is converted where it lies
        rather than into a new array.
        """
        unit = self.resolve_unit(file_unit, path=path, expected_unit=expected_unit)
        _, factor, shift = UNITS[unit.strip()]
        values = np.asarray(raw, dtype=np.float64)
        # a new array (from another dtype) is ours to overwrite; the caller's only if handed over
        fresh = not (isinstance(raw, np.ndarray) and np.may_share_memory(values, raw))
        writable = fresh or (in_place and values.flags.writeable)
        for ufunc, operand, identity in ((np.multiply, self.scale, 1.0), (np.add, self.offset, 0.0),
                                         (np.multiply, factor, 1.0), (np.add, shift, 0.0)):
            if operand != identity:
                values = ufunc(values, operand, out=values if writable else None)
                writable = True
        return values, unit

    def resolve_unit(self, file_unit: str | None, *, path: Path | None = None,
                     expected_unit: str | None = None) -> str:
        """The raw unit of the channel: the map's, else the file's; checked against SI.

        Where both give one, they must agree (or the map's scale convert between them), and
        a file unit washlab does not know is refused as well rather than passed over: it
        may be the truth about a channel the map has wrong. override_file_unit = true
        takes the map's unit in either case.
        """
        file_unit = (file_unit or "").strip() or None
        if self.unit is None and file_unit is None:
            raise RecordingError(path, "no unit: the channel map gives none and the file "
                                       "carries no unit_string", channel=self.channel)
        unit = self.unit if self.unit is not None else file_unit
        if (self.unit is not None and file_unit is not None and file_unit not in UNITS
                and not self.override_file_unit):
            raise RecordingError(path, f"the file says unit '{file_unit}', which washlab does not "
                                       f"know, and the channel map says '{self.unit}': washlab "
                                       "cannot tell whether they agree; fix the file's unit, or "
                                       "set override_file_unit = true in the map to take the "
                                       f"map's '{self.unit}'", channel=self.channel)
        if unit.strip() not in UNITS:
            raise RecordingError(path, f"unknown unit '{unit}' (known: "
                                       f"{', '.join(sorted(k for k in UNITS if k))})",
                                 channel=self.channel)
        if expected_unit is not None and si_unit(unit) != expected_unit:
            hint = ("; a speed in revolutions per second is 'rev/s' (Hz is kept for frequencies)"
                    if si_unit(unit) == "Hz" and expected_unit == "rad/s" else "")
            raise RecordingError(path, f"unit '{unit}' is a {si_unit(unit)} unit, but signal "
                                       f"'{self.signal}' is in {expected_unit}{hint}",
                                 channel=self.channel)
        if (self.unit is not None and file_unit is not None and file_unit in UNITS
                and not self.override_file_unit and si_unit(file_unit) == si_unit(unit)
                and UNITS[file_unit] != UNITS[unit.strip()] and not self._converts(file_unit, unit)):
            scaled = "" if self.scale == 1.0 and self.offset == 0.0 else (
                f" (the map's unit is that of raw x scale + offset; scale {self.scale:g} does not "
                f"convert '{file_unit}' to '{unit}', which takes "
                f"{UNITS[file_unit][1] / UNITS[unit.strip()][1]:g})")
            raise RecordingError(path, f"the file says unit '{file_unit}' but the channel map "
                                       f"says '{unit}'{scaled}; fix one of them (or set "
                                       "override_file_unit = true in the map)", channel=self.channel)
        return unit

    def _converts(self, file_unit: str, unit: str) -> bool:
        """Whether the map's scale is a conversion from the file's unit to the map's: nearer
        (by ratio) to their factor than to 1. A scale near 1 (a sign flip, a calibration of a
        few per cent) leaves the file's unit as it is, so a map unit of another size would
        read the samples that many times too large or small."""
        ratio = UNITS[file_unit][1] / UNITS[unit.strip()][1]
        size = abs(self.scale)
        return abs(math.log(size / ratio)) < abs(math.log(size))


@dataclass(frozen=True)
class ConditionMapping:
    """Where one experiment condition comes from: a file property, with a unit."""

    condition: str
    property: str | None
    unit: str | None = None
    default: Any = None


@dataclass(frozen=True)
class ChannelMap:
    rig: str
    signals: dict[str, SignalMapping]
    conditions: dict[str, ConditionMapping] = field(default_factory=dict)
    group: str | None = None
    time: str | None = None
    sample_rate: float | None = None
    text: str = ""
    path: Path | None = None

    def condition_values(self, properties: dict[str, Any], *, path: Path | None = None
                         ) -> dict[str, Any]:
        """The experiment conditions, in SI, from a file's properties (missing ones left out)."""
        out: dict[str, Any] = {}
        for name, cmap in self.conditions.items():
            value = properties.get(cmap.property) if cmap.property else None
            if value is None:
                value = cmap.default
            if value is None:
                continue
            if CONDITIONS[name] == "":
                out[name] = str(value)
                continue
            try:
                number = float(value)
            except (TypeError, ValueError):
                raise RecordingError(path, f"condition '{name}' (property '{cmap.property}') is "
                                           f"'{value}', not a number") from None
            if not math.isfinite(number):
                raise RecordingError(path, f"condition '{name}' (property '{cmap.property}') is "
                                           f"{value}")
            out[name] = float(to_si(np.array([number]), cmap.unit or CONDITIONS[name])[0])
        return out


def load_channel_map(path: str | Path, *, rig: str | None = None) -> ChannelMap:
    """Read and check a channel map TOML file (`rig`: the rig it must be for)."""
    path = Path(path)
    if path.exists():                     # (a missing map: the error below says so)
        check_regular_file(path)          # a FIFO would make the read wait forever
    try:        # the bytes as they are: read_text would make a lone \r (not TOML) a line end
        text = path.read_bytes().decode("utf-8")
    except OSError as exc:
        raise RecordingError(path, f"cannot read the channel map: {exc.strerror or exc}") from None
    except UnicodeDecodeError:
        raise RecordingError(path, "the channel map is not UTF-8 text") from None
    return parse_channel_map(text, path=path, rig=rig)


def parse_channel_map(text: str, *, path: str | Path | None = None,
                      rig: str | None = None) -> ChannelMap:
    """Check a channel map given as TOML text; see the module docstring for the format."""
    path = None if path is None else Path(path)
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise RecordingError(path, f"the channel map is not valid TOML: {exc}") from None
    _no_unknown_keys(doc, _TOP_KEYS, "the channel map", path)
    rig_name = doc.get("rig")
    if not isinstance(rig_name, str) or rig_name not in RIGS:
        raise RecordingError(path, f"rig = {rig_name!r} is not one of {', '.join(RIGS)}")
    if rig is not None and rig_name != rig:
        raise RecordingError(path, f"this channel map is for the {rig_name} rig, not {rig}")
    spec = RIGS[rig_name]
    group = _optional_str(doc, "group", "the channel map", path)
    time = _optional_str(doc, "time", "the channel map", path)
    sample_rate = doc.get("sample_rate")
    if sample_rate is not None and (isinstance(sample_rate, bool) or not (      # true is no rate
            isinstance(sample_rate, (int, float)) and math.isfinite(sample_rate)
            and sample_rate > 0)):
        raise RecordingError(path, f"sample_rate = {sample_rate!r} must be a positive number (Hz)")
    tables = doc.get("signals")
    if not isinstance(tables, dict) or not tables:
        raise RecordingError(path, "the channel map has no [signals.<name>] tables")
    signals = {name: _signal(name, entry, spec, path) for name, entry in tables.items()}
    missing = [s for s in spec.required if s not in signals]
    if missing:
        raise RecordingError(path, f"required {rig_name} signals not mapped: {', '.join(missing)}")
    seen: dict[tuple[str | None, str], str] = {}
    for name, m in signals.items():
        key = (m.group or group, m.channel)
        if key in seen:
            raise RecordingError(path, f"mapped twice, to signals '{seen[key]}' and '{name}'",
                                 channel=m.channel)
        seen[key] = name
    if time is not None and any(m.channel == time for m in signals.values()):
        raise RecordingError(path, "the time channel is also mapped as a signal", channel=time)
    raw_conditions = doc.get("conditions", {})
    if not isinstance(raw_conditions, dict):
        raise RecordingError(path, "[conditions] must be a table")
    conditions = {name: _condition(name, entry, path) for name, entry in raw_conditions.items()}
    return ChannelMap(rig_name, signals, conditions, group, time,
                      None if sample_rate is None else float(sample_rate), text, path)


def _no_unknown_keys(table: dict, allowed: set[str], where: str, path: Path | None) -> None:
    unknown = sorted(set(table) - allowed)
    if unknown:
        raise RecordingError(path, f"{where}: unknown key(s) {', '.join(unknown)}; "
                                   f"allowed: {', '.join(sorted(allowed))}")


def _optional_str(table: dict, key: str, where: str, path: Path | None) -> str | None:
    value = table.get(key)
    if value is not None and not (isinstance(value, str) and value.strip()):
        raise RecordingError(path, f"{where}: {key} must be a non-empty string")
    return value


def _signal(name: str, entry: Any, spec, path: Path | None) -> SignalMapping:
    where = f"[signals.{name}]"
    try:
        expected = spec.signal(name).unit
    except KeyError as exc:
        raise RecordingError(path, f"{where}: {str(exc).strip(chr(34) + chr(39))}") from None
    if not isinstance(entry, dict):
        raise RecordingError(path, f"{where} must be a table")
    _no_unknown_keys(entry, _SIGNAL_KEYS, where, path)
    channel = _optional_str(entry, "channel", where, path)
    if channel is None:
        raise RecordingError(path, f"{where}: no channel name")
    unit = entry.get("unit")
    if unit is not None:
        if not isinstance(unit, str) or unit.strip() not in UNITS:
            raise RecordingError(path, f"{where}: unknown unit {unit!r} (known: "
                                       f"{', '.join(sorted(k for k in UNITS if k))})", channel=channel)
        if si_unit(unit) != expected:
            raise RecordingError(path, f"{where}: unit '{unit}' is a {si_unit(unit)} unit, but "
                                       f"'{name}' is in {expected}", channel=channel)
    numbers = {}
    for key, default in (("scale", 1.0), ("offset", 0.0)):
        value = entry.get(key, default)
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise RecordingError(path, f"{where}: {key} = {value!r} must be a finite number",
                                 channel=channel)
        numbers[key] = float(value)
    if numbers["scale"] == 0.0:
        raise RecordingError(path, f"{where}: scale must not be zero", channel=channel)
    sensor = entry.get("sensor", "")
    if not isinstance(sensor, str):
        raise RecordingError(path, f"{where}: sensor = {sensor!r} must be a text (the sensor's "
                                   "description)", channel=channel)
    override = entry.get("override_file_unit", False)
    if not isinstance(override, bool):
        raise RecordingError(path, f"{where}: override_file_unit must be true or false", channel=channel)
    if override and unit is None:
        raise RecordingError(path, f"{where}: override_file_unit needs a unit", channel=channel)
    return SignalMapping(name, channel, unit, numbers["scale"], numbers["offset"], sensor,
                         _optional_str(entry, "group", where, path), override)


def _condition(name: str, entry: Any, path: Path | None) -> ConditionMapping:
    where = f"[conditions] {name}"
    if name not in CONDITIONS:
        raise RecordingError(path, f"{where}: unknown condition; known: {', '.join(CONDITIONS)}")
    if not isinstance(entry, dict):
        raise RecordingError(path, f"{where} must be an inline table such as "
                                   "{ property = \"Name\", unit = \"mm\" }")
    _no_unknown_keys(entry, _CONDITION_KEYS, where, path)
    prop = _optional_str(entry, "property", where, path)
    if prop is None and "default" not in entry:
        raise RecordingError(path, f"{where}: give a property, a default, or both")
    unit = entry.get("unit")
    if unit is not None:
        if CONDITIONS[name] == "":
            raise RecordingError(path, f"{where}: a text condition takes no unit")
        if not isinstance(unit, str) or unit.strip() not in UNITS:
            raise RecordingError(path, f"{where}: unknown unit {unit!r}")
        if si_unit(unit) != CONDITIONS[name]:
            raise RecordingError(path, f"{where}: unit '{unit}' is a {si_unit(unit)} unit, but "
                                       f"'{name}' is in {CONDITIONS[name]}")
    default = entry.get("default")
    if default is not None and CONDITIONS[name] == "" and not isinstance(default, str):
        raise RecordingError(path, f"{where}: default = {default!r} must be a text, in quotes "
                                   "(a text condition)")
    if default is not None and CONDITIONS[name] != "" and (
            isinstance(default, bool) or not isinstance(default, (int, float))
            or not math.isfinite(default)):
        raise RecordingError(path, f"{where}: default = {default!r} must be a finite number "
                                   f"(in {unit or CONDITIONS[name]})")
    return ConditionMapping(name, prop, unit, default)
