"""Units of the machine's parameters (the paper's tables) and their conversion to SI.

The paper mixes mm, N/mm, Ns/mm, Nm/deg, Nms/deg and kg mm^2; washlab holds SI only. This
table covers parameter units (stiffnesses, damping, inertia, polynomial coefficients);
signal units of the rigs live in `washlab.rigs.formats.units`. An unknown unit is refused, never
guessed.

>>> to_si(2.9, "N/mm")
(2900.0, 'N/m')
"""
from __future__ import annotations

import math

_DEG = math.pi / 180.0

# unit as written -> (SI unit, factor): si = value * factor
PARAM_UNITS: dict[str, tuple[str, float]] = {
    "1": ("1", 1.0), "": ("1", 1.0),
    "kg": ("kg", 1.0), "g": ("kg", 1e-3),
    "kg mm^2": ("kg m^2", 1e-6), "kg m^2": ("kg m^2", 1.0),
    "mm": ("m", 1e-3), "m": ("m", 1.0),
    "deg": ("rad", _DEG), "rad": ("rad", 1.0),
    "N": ("N", 1.0), "kN": ("N", 1e3),
    "mm/s": ("m/s", 1e-3), "m/s": ("m/s", 1.0),
    "m/s^2": ("m/s^2", 1.0),
    "s/mm": ("s/m", 1e3), "s/m": ("s/m", 1.0),
    "N/mm": ("N/m", 1e3), "N/m": ("N/m", 1.0), "kN/m": ("N/m", 1e3),
    "N/mm^2": ("N/m^2", 1e6), "N/m^2": ("N/m^2", 1.0),
    "N/mm^3": ("N/m^3", 1e9), "N/m^3": ("N/m^3", 1.0),
    "N/mm^4": ("N/m^4", 1e12), "N/m^4": ("N/m^4", 1.0),
    "Ns/mm": ("N s/m", 1e3), "N s/mm": ("N s/m", 1e3), "N s/m": ("N s/m", 1.0),
    "Ns/m": ("N s/m", 1.0),
    "Nm/deg": ("N m/rad", 1.0 / _DEG), "N m/deg": ("N m/rad", 1.0 / _DEG),
    "N m/rad": ("N m/rad", 1.0),
    "Nmm/deg": ("N m/rad", 1e-3 / _DEG), "N mm/deg": ("N m/rad", 1e-3 / _DEG),
    "N mm/rad": ("N m/rad", 1e-3),
    "Nms/deg": ("N m s/rad", 1.0 / _DEG), "N m s/deg": ("N m s/rad", 1.0 / _DEG),
    "N m s/rad": ("N m s/rad", 1.0),
    "N mm s/deg": ("N m s/rad", 1e-3 / _DEG), "N mm s/rad": ("N m s/rad", 1e-3),
    "1/mm": ("1/m", 1e3), "1/m": ("1/m", 1.0),
    "1/mm^2": ("1/m^2", 1e6), "1/m^2": ("1/m^2", 1.0),
}


def to_si(value, unit: str):
    """(value in SI, SI unit) for a number or a sequence of numbers given in `unit`."""
    si, factor = lookup(unit)
    if isinstance(value, (list, tuple)):
        return tuple(float(v) * factor for v in value), si
    return float(value) * factor, si


def lookup(unit: str) -> tuple[str, float]:
    """(SI unit, factor) of `unit`; KeyError listing the known units if unknown."""
    try:
        return PARAM_UNITS[unit.strip()]
    except KeyError:
        known = ", ".join(repr(k) for k in PARAM_UNITS if k)
        raise KeyError(f"unknown unit '{unit}'; known units: {known}") from None


def same_unit(a: str, b: str) -> bool:
    """Whether two SI unit strings name the same unit ("N s/m" == "Ns/m")."""
    def norm(u: str) -> str:
        return u.replace(" ", "").replace("*", "").replace("·", "") or "1"
    return norm(a) == norm(b)
