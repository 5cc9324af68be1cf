"""Another lab's strut rig for the virtual lab: its channel names, units, signs, sampling
rate, sensor ranges and noise, raw format and what its rig can do (`[strut.lab]` of a
campaign). washlab reads such files through a channel map of that lab (and a CSV file's
sidecar); nothing in them is washlab's own layout.

    [strut.lab]
    format = "csv"                 # "tdms" (default) or "csv" with a TOML sidecar
    rate = 1000.0                  # Hz
    group = "Daten"                # TDMS group (tdms only)
    max_amplitude_mm = 20.0        # half stroke the rig can do
    max_frequency_hz = 5.0
    [strut.lab.displacement]       # channel, unit, sign (+1: compression positive) and the
    channel = "Stroke"             # chain's full_scale, noise, resolution, offset, drift
    unit = "inch"                  # (SI: m or N), model, serial
    sign = -1.0
    full_scale = 0.05
    noise = 5e-6
    [strut.lab.force]
    channel = "Load"
    unit = "kip"
    full_scale = 5e4
    noise = 5.0
"""
from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from washlab.rigs.errors import RecordingError
from washlab.rigs.formats import units
from washlab.rigs.virtual.sensors import Sensor

LAB_KEYS = {"format", "rate", "group", "max_amplitude_mm", "max_frequency_hz",
            "displacement", "force"}
SENSOR_KEYS = {"channel", "unit", "sign", "full_scale", "noise", "resolution", "offset",
               "drift", "model", "serial"}
SI = {"displacement": "m", "force": "N"}


@dataclass(frozen=True)
class Layout:
    format: str                        # "tdms" or "csv"
    rate: float                        # Hz
    group: str
    sensors: dict[str, Sensor]         # displacement, force
    signs: dict[str, float]            # raw = sign x measured
    limits: dict[str, tuple[float, float]]

    def manifest(self) -> dict[str, Any]:
        return {"format": self.format, "rate": self.rate, "group": self.group,
                "signs": dict(self.signs), "limits": {k: list(v) for k, v in self.limits.items()},
                "sensors": {k: asdict(s) for k, s in self.sensors.items()}}


def layout(table: dict, path: Path, defaults: dict[str, Sensor], rate: float, group: str,
           limits: dict[str, tuple[float, float]]) -> Layout:
    """The lab layout of a `[strut.lab]` table; every key checked, the file named on error."""
    unknown = sorted(set(table) - LAB_KEYS)
    if unknown:
        raise RecordingError(path, f"[strut.lab]: unknown key(s) {', '.join(unknown)}; "
                             f"valid: {', '.join(sorted(LAB_KEYS))}")
    fmt = str(table.get("format", "tdms"))
    if fmt not in ("tdms", "csv"):
        raise RecordingError(path, f"[strut.lab] format = {fmt!r}: 'tdms' or 'csv'")
    rate = _positive(table.get("rate", rate), "rate", path)
    sensors, signs = {}, {}
    for signal, default in defaults.items():
        spec = dict(table.get(signal, {}))
        bad = sorted(set(spec) - SENSOR_KEYS)
        if bad:
            raise RecordingError(path, f"[strut.lab.{signal}]: unknown key(s) {', '.join(bad)}; "
                                 f"valid: {', '.join(sorted(SENSOR_KEYS))}")
        sign = float(spec.pop("sign", 1.0))
        if sign not in (1.0, -1.0):
            raise RecordingError(path, f"[strut.lab.{signal}] sign = {sign}: +1 or -1")
        unit = str(spec.get("unit", default.unit))
        try:
            si = units.si_unit(unit)
        except KeyError:
            si = None
        if si != SI[signal]:
            raise RecordingError(path, f"[strut.lab.{signal}] unit {unit!r} is not a unit of "
                                 f"{SI[signal]}")
        fields = {**asdict(default), **spec, "unit": unit}
        try:
            sensors[signal] = Sensor(**fields)
        except TypeError as exc:
            raise RecordingError(path, f"[strut.lab.{signal}]: {exc}") from None
        if not sensors[signal].full_scale > 0:
            raise RecordingError(path, f"[strut.lab.{signal}] full_scale must be positive")
        signs[signal] = sign
    lim = dict(limits)
    for key, name in (("max_amplitude_mm", "amplitude_mm"), ("max_frequency_hz", "frequency_hz")):
        if key in table:
            lim[name] = (0.0, _positive(table[key], key, path))
    return Layout(fmt, rate, str(table.get("group", group)), sensors, signs, lim)


def _positive(value, key: str, path: Path) -> float:
    try:
        x = float(value)
    except (TypeError, ValueError):
        x = float("nan")
    if not x > 0:
        raise RecordingError(path, f"[strut.lab] {key} = {value!r} must be a positive number")
    return x
