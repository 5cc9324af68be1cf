"""Published parameter sets (the paper's Section 4.2 and Tables 5-7), looked up by name.

The values live in `data/published/paper.toml` in the paper's units, each with its unit
written beside it; this module converts them to SI and checks each parameter against the
model's table, so a misspelt name or a unit of the wrong kind is caught on reading.

    >>> p = published("section_4_2", "haversine")
    >>> (p.model, round(p.params["v_sat"], 4), round(p.params["C"], 1))
    ('haversine', 0.0365, 67.7)
"""
from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from pathlib import Path

from washlab.components.errors import ModelInputError
from washlab.data import shipped
from washlab.components.registry import get_model

PAPER_TOML = shipped("published", "paper.toml")

# unit as written in the data file -> (SI unit as in the parameter tables, factor)
UNITS: dict[str, tuple[str, float]] = {
    "1": ("1", 1.0),
    "N": ("N", 1.0),
    "mm": ("m", 1e-3),
    "1/mm": ("1/m", 1e3),
    "mm/s": ("m/s", 1e-3),
    "s/mm": ("s/m", 1e3),
    "N/mm": ("N/m", 1e3),
    "Ns/mm": ("N s/m", 1e3),
    "N/mm^2": ("N/m^2", 1e6),
    "N/mm^3": ("N/m^3", 1e9),
    "N/mm^4": ("N/m^4", 1e12),
    "Nm/deg": ("N m/rad", 180.0 / math.pi),
    "Nms/deg": ("N m s/rad", 180.0 / math.pi),
}


@dataclass(frozen=True)
class PublishedModel:
    set_name: str
    entry: str
    family: str
    model: str
    source: str
    params: dict[str, float]       # SI


def published(set_name: str, entry: str, path: str | Path = PAPER_TOML) -> PublishedModel:
    """The entry `entry` of the published set `set_name`, in SI units."""

    path = Path(path)
    try:
        doc = tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise ModelInputError(f"{path}: cannot read published parameters: {exc}") from None
    if set_name not in doc:
        raise ModelInputError(f"{path}: no published set '{set_name}'; sets: {', '.join(doc)}")
    if entry not in doc[set_name]:
        raise ModelInputError(f"{path}: set '{set_name}' has no entry '{entry}'; entries: "
                              f"{', '.join(doc[set_name])}")
    raw = dict(doc[set_name][entry])
    family, model, source = raw.pop("family"), raw.pop("model"), raw.pop("source", "")
    spec = get_model(family, model)
    params = {}
    for name, item in raw.items():
        unit = item.get("unit")
        if unit not in UNITS:
            raise ModelInputError(f"{path}: [{set_name}.{entry}] {name}: unknown unit "
                                  f"'{unit}'; known: {', '.join(UNITS)}")
        si_unit, factor = UNITS[unit]
        expected = spec.param(name).unit
        if si_unit != expected:
            raise ModelInputError(f"{path}: [{set_name}.{entry}] {name} in '{unit}' converts "
                                  f"to '{si_unit}', but the model's unit is '{expected}'")
        params[name] = float(item["value"]) * factor
    return PublishedModel(set_name, entry, family, model, source, spec.check_values(params))


def published_entries(path: str | Path = PAPER_TOML) -> list[tuple[str, str]]:
    """All (set, entry) names in the file."""
    doc = tomllib.loads(Path(path).read_text(encoding="utf-8"))
    return [(s, e) for s, entries in doc.items() for e in entries]
