"""The specimen as declared: which companion a rig's forward model carries, and its geometry.

The strut rig measures a damper together with whatever else sits in the specimen: the
paper's strut has its spring inside (Section 4.2), another lab's friction damper may have
none. What a specimen holds is not read from the data: the recording declares it, as
experiment conditions (docs/raw-data.md, "Declaring the specimen"):

    spring                   "none", or the companion model (strut_spring)
    spring_unloaded_length   m, the spring's unloaded length z0 (Eq. 2)
    spring_length_mid        m, the spring's length at the rig's mid position (z = 0)

They come from the raw file's properties (a sidecar's [conditions]) or the channel map's
[conditions] (a `default` there declares it for every file of a lab), and reach the
fitter on each cycle's `conditions`. Every cycle of a fit must declare the same specimen.
A cycle that declares nothing is taken to come from the project's own strut rig, whose
specimen data/fit/rigs.toml declares (the paper's strut, Table 5; the fit notes so).

    >>> comp, specimen = declared(COMPONENTS["strut"], [])
    >>> specimen.spring, specimen.held
    ('strut_spring', {'z0': 0.11, 'spring_length_mid': 0.072})
"""
from __future__ import annotations

import math
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from washlab.components.errors import ModelInputError
# COMPONENTS: for the module's example
from washlab.components.fitting.forward import COMPONENTS, Component, CycleData  # noqa: F401
from washlab.components.registry import get_model
from washlab.data import shipped

PROJECT_RIGS_TOML = shipped("fit", "rigs.toml")
SPRING, UNLOADED, MID = "spring", "spring_unloaded_length", "spring_length_mid"
DECLARATION = (SPRING, UNLOADED, MID)
NO_SPRING = "none"
HOW = "declare it as conditions (docs/raw-data.md, 'Declaring the specimen')"


@dataclass(frozen=True)
class Specimen:
    """What the forward model carries besides the identified law, and from where."""

    spring: str | None                  # the companion model; None: declared without one
    held: dict[str, float] = field(default_factory=dict)   # held values it sets (SI)
    source: str = ""                    # the cycles, or the project rig file
    note: str = ""                      # what the fit should say about it (fallback)

    def record(self) -> dict[str, Any]:
        """For fit.json: the declaration as the fit used it."""
        return {"spring": self.spring or NO_SPRING, **self.held, "source": self.source}


def declared(component: Component, cycles: Sequence[CycleData],
             project: Path = PROJECT_RIGS_TOML) -> tuple[Component, Specimen | None]:
    """The component's forward model for the specimen the cycles declare, and that
    declaration (None for a rig without companions, which takes no declaration)."""
    base = component.original or component
    decl, source, fallback = _declaration(base, cycles, project)
    if not base.companion_length:
        return base, None
    family, default_model = base.companions[0]
    spring = str(decl.get(SPRING, default_model)).strip()
    if spring.lower() == NO_SPRING:
        lengths = [k for k in (UNLOADED, MID) if k in decl]
        if lengths:
            raise ModelInputError(f"{source}: the specimen is declared without a spring "
                                  f"(spring = none) but with {', '.join(lengths)}")
        rig = tuple(p for p in base.rig_params if p.name != base.companion_length)
        comp = replace(base, companions=(), rig_params=rig, companion_length="",
                       companion_free_length="", original=base)
        return comp, Specimen(None, {}, source, _note(source, None, {}) if fallback else "")
    try:
        spec = get_model(family, spring)
    except ModelInputError as exc:
        raise ModelInputError(f"{source}: condition spring = {spring!r}: {exc}; or 'none' "
                              f"for a specimen without a spring") from None
    missing = [k for k in (UNLOADED, MID) if k not in decl]
    if missing:
        raise ModelInputError(f"{source}: a specimen with a spring ({spec.name}) needs its "
                              f"geometry; not declared: {', '.join(missing)}; {HOW}")
    held = {base.companion_free_length: _length(decl[UNLOADED], UNLOADED, source),
            base.companion_length: _length(decl[MID], MID, source)}
    comp = replace(base, companions=((family, spec.name),), original=base)
    return comp, Specimen(spec.name, held, source,
                          _note(source, spec.name, held) if fallback else "")


def _declaration(base: Component, cycles: Sequence[CycleData],
                 project: Path) -> tuple[dict[str, Any], str, bool]:
    """(the declaration every cycle makes (the same one) or the project rig's, where it
    came from, whether it is the project rig's fallback)."""
    per = [(c.name, {k: c.conditions[k] for k in DECLARATION if k in c.conditions})
           for c in cycles]
    declaring = [(n, d) for n, d in per if d]
    if declaring and not base.companion_length:
        name, d = declaring[0]
        raise ModelInputError(f"cycle '{name}': declares {', '.join(d)}, but the {base.name} "
                              f"rig's forward model has no spring")
    if declaring:
        first_name, first = per[0]
        for name, d in per[1:]:
            if not _same(d, first):
                raise ModelInputError(
                    f"cycles '{first_name}' and '{name}' declare different specimens "
                    f"({_show(first)} against {_show(d)}): a fit is of one specimen; {HOW} "
                    f"in every file, or once as a default in the channel map")
        return first, (f"cycle '{first_name}'" if len(per) == 1
                       else f"the cycles' conditions ({first_name}, ...)"), False
    if not base.companion_length:
        return {}, "", False
    return project_specimen(base.name, project), _rel(project), True


def project_specimen(rig: str, path: Path = PROJECT_RIGS_TOML) -> dict[str, Any]:
    """The project rig's declaration of `rig` from data/fit/rigs.toml, as conditions (SI)."""
    try:
        doc = tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise ModelInputError(f"{path}: cannot read the project rig's specimen: {exc}") from None
    section = doc.get(rig)
    if not isinstance(section, dict) or not section:
        raise ModelInputError(f"the cycles declare no specimen and {path} has no [{rig}] "
                              f"for the project's own rig; {HOW}")
    unknown = sorted(set(section) - set(DECLARATION))
    if unknown:
        raise ModelInputError(f"{path}: [{rig}] has unknown key(s) {', '.join(unknown)}; "
                              f"known: {', '.join(DECLARATION)}")
    out: dict[str, Any] = {}
    for key, entry in section.items():
        if key == SPRING:
            out[key] = str(entry)
            continue
        if not isinstance(entry, dict) or entry.get("unit") != "m" or "value" not in entry:
            raise ModelInputError(f"{path}: [{rig}] {key} must be {{ value = ..., unit = \"m\" }}")
        out[key] = entry["value"]
    return out


def _length(value: Any, key: str, source: str) -> float:
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ModelInputError(f"{source}: {key} = {value!r} is not a length in m") from None
    if not (math.isfinite(x) and x > 0):
        raise ModelInputError(f"{source}: {key} = {value!r} must be a positive length in m")
    return x


def _same(a: dict[str, Any], b: dict[str, Any]) -> bool:
    if set(a) != set(b):
        return False
    for k in a:
        x, y = a[k], b[k]
        if isinstance(x, (int, float)) and isinstance(y, (int, float)):
            if not math.isclose(float(x), float(y), rel_tol=1e-9, abs_tol=0.0):
                return False
        elif str(x).strip().lower() != str(y).strip().lower():
            return False
    return True


def _show(d: dict[str, Any]) -> str:
    return ", ".join(f"{k} = {v!r}" for k, v in d.items()) or "nothing"


def _rel(path: Path) -> str:
    parts = path.parts
    return "/".join(parts[-3:]) if len(parts) >= 3 else str(path)


def _note(source: str, spring: str | None, held: dict[str, float]) -> str:
    """The note of a fit that assumed the project's rig: a foreign lab that forgot to
    declare its specimen should see what was imposed on it."""
    what = ("no spring" if spring is None else
            f"{spring} with " + ", ".join(f"{k} = {1e3 * v:g} mm" for k, v in held.items()))
    return (f"specimen: the cycles declare none, so the project's own rig is assumed "
            f"({source}: {what}); a specimen of another rig must be declared "
            f"(docs/raw-data.md, 'Declaring the specimen')")
