"""Units a lab may record in, and their conversion to SI.

Every signal inside washlab is SI (m, N, rad, s, N m, m/s^2, rad/s, kg). A raw channel's
unit is looked up here; an unknown unit is refused rather than guessed.

>>> to_si(np.array([1.0]), "kip")[0]
4448.2216152605
"""
from __future__ import annotations

import math

import numpy as np

G0 = 9.80665  # standard gravity, m/s^2: accelerometers that report in g

# unit string -> (SI unit, factor, offset): si = raw * factor + offset
UNITS: dict[str, tuple[str, float, float]] = {
    # length
    "m": ("m", 1.0, 0.0),
    "mm": ("m", 1e-3, 0.0),
    "um": ("m", 1e-6, 0.0),
    "µm": ("m", 1e-6, 0.0),
    "cm": ("m", 1e-2, 0.0),
    "in": ("m", 0.0254, 0.0),
    "inch": ("m", 0.0254, 0.0),
    "mil": ("m", 0.0254e-3, 0.0),
    # force
    "N": ("N", 1.0, 0.0),
    "kN": ("N", 1e3, 0.0),
    "lbf": ("N", 4.4482216152605, 0.0),
    "kip": ("N", 4448.2216152605, 0.0),
    "kgf": ("N", G0, 0.0),
    # angle
    "rad": ("rad", 1.0, 0.0),
    "deg": ("rad", math.pi / 180.0, 0.0),
    "°": ("rad", math.pi / 180.0, 0.0),
    # torque
    "N m": ("N m", 1.0, 0.0),
    "Nm": ("N m", 1.0, 0.0),
    "N*m": ("N m", 1.0, 0.0),
    "N mm": ("N m", 1e-3, 0.0),
    "Nmm": ("N m", 1e-3, 0.0),
    "lbf in": ("N m", 0.1129848290276167, 0.0),
    "lbf*in": ("N m", 0.1129848290276167, 0.0),
    "in lbf": ("N m", 0.1129848290276167, 0.0),
    # acceleration
    "m/s^2": ("m/s^2", 1.0, 0.0),
    "m/s2": ("m/s^2", 1.0, 0.0),
    "g": ("m/s^2", G0, 0.0),
    # angular velocity
    "rad/s": ("rad/s", 1.0, 0.0),
    "rpm": ("rad/s", 2.0 * math.pi / 60.0, 0.0),
    "rev/min": ("rad/s", 2.0 * math.pi / 60.0, 0.0),
    "r/min": ("rad/s", 2.0 * math.pi / 60.0, 0.0),
    # revolutions per second (a motor controller's speed; "Hz" stays a frequency, which a
    # speed signal refuses, so that a map saying Hz for a speed is asked what it means)
    "rev/s": ("rad/s", 2.0 * math.pi, 0.0),
    "rps": ("rad/s", 2.0 * math.pi, 0.0),
    "Hz": ("Hz", 1.0, 0.0),
    # velocity
    "m/s": ("m/s", 1.0, 0.0),
    "mm/s": ("m/s", 1e-3, 0.0),
    # electrical (tachometer pulse train)
    "V": ("V", 1.0, 0.0),
    "mV": ("V", 1e-3, 0.0),
    # mass
    "kg": ("kg", 1.0, 0.0),
    "g_mass": ("kg", 1e-3, 0.0),
    # time
    "s": ("s", 1.0, 0.0),
    "ms": ("s", 1e-3, 0.0),
    # dimensionless
    "1": ("1", 1.0, 0.0),
    "": ("1", 1.0, 0.0),
}


def si_unit(unit: str) -> str:
    """The SI unit that `unit` converts to; KeyError listing the known units if unknown."""
    return _lookup(unit)[0]


def to_si(values: np.ndarray, unit: str) -> np.ndarray:
    """Convert raw `values` in `unit` to SI as float64."""
    _, factor, offset = _lookup(unit)
    out = np.asarray(values, dtype=np.float64) * factor
    return out + offset if offset else out


def from_si(values: np.ndarray, unit: str) -> np.ndarray:
    """Convert SI `values` into `unit` (the inverse of `to_si`)."""
    _, factor, offset = _lookup(unit)
    return (np.asarray(values, dtype=np.float64) - offset) / factor


def _lookup(unit: str) -> tuple[str, float, float]:
    key = unit.strip()
    try:
        return UNITS[key]
    except KeyError:
        known = ", ".join(sorted(k for k in UNITS if k))
        raise KeyError(f"unknown unit '{unit}'; known units: {known}") from None
