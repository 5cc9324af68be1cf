"""Machine files: a machine's bodies, points, assumptions, components and effects in TOML.

`load_machine_toml(path)` reads a machine file such as data/machines/paper.toml (values in
any unit of `washlab.machine.model.quantities`, each written beside its value) and returns a
`MachineSpec` in SI; `read_machine_file` also gives its slot records, library records and
[[loop_effect]] entries, as `washlab db import` stores them.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from washlab.machine.errors import MachineInputError
from washlab.machine.model.toml_input import read_input_toml
from washlab.machine.model import quantities
from washlab.machine.model.effect_entries import EffectEntry, read_effect_entries, records_of
from washlab.rigs.names import safe_name
from washlab.machine.model.spec import (BODY_NAMES, SLOT_FAMILIES, STRUTS, Assumption, Body, ComponentChoice,
                                        MachineSpec, axis_angles, check_body_params, checked_component)


@dataclass
class RecordEntry:
    """A component model as a machine file gives it (SI), for the database."""

    family: str
    model: str
    params: dict[str, float]
    units: dict[str, str]
    stderr: dict[str, float | None]
    source: str
    note: str = ""
    errors: dict[str, Any] = field(default_factory=dict)
    slots: tuple[str, ...] = ()


@dataclass
class MachineFile:
    """A machine file read in full: the machine, its slot records, and library records."""

    spec: MachineSpec
    slot_records: list[RecordEntry]
    library: list[RecordEntry]
    # [[loop_effect]]: effects a machine-level loop added (washlab.machine.model.effect_entries)
    loop_effects: list[EffectEntry] = field(default_factory=list)


def load_machine_toml(path, *, complete: bool = True) -> MachineSpec:
    """Read a machine TOML file (e.g. data/machines/paper.toml) into a MachineSpec in SI.
    With `complete` (the default) a machine lacking any slot or body is refused, as the
    database refuses to assemble a variant with an empty slot. A file with
    [[loop_effect]] entries gives the machine with those effects as records (`effects`),
    as the database resolves a loop's variant; they apply to a whole machine only."""
    mf = read_machine_file(path)
    missing = mf.spec.missing()
    if complete and missing:
        raise MachineInputError(f"{path}: machine '{mf.spec.name}' cannot be assembled: no choice for "
                                f"{', '.join(missing)}")
    return mf.spec


def read_machine_file(path) -> MachineFile:
    path = Path(path)
    doc = read_input_toml(path, "machine file")
    return _Reader(path, doc).read()


class _Reader:
    TOP = {"machine", "bodies", "strut_parts", "points", "component", "record", "assumptions", "loop_effect"}

    def __init__(self, path: Path, doc: dict):
        self.path, self.doc = path, doc
        self.assumptions: dict[str, Assumption] = {}
        self._seen_slots: set[str] = set()

    def fail(self, key: str, msg: str):
        raise MachineInputError(f"{self.path}: {key}: {msg}")

    def read(self) -> MachineFile:
        unknown = sorted(set(self.doc) - self.TOP)
        if unknown:
            self.fail(unknown[0], f"unknown section; the sections are: {', '.join(sorted(self.TOP))}")
        machine = self._table(self.doc, "machine", required=True)
        name = machine.get("name")
        if not isinstance(name, str) or not name:
            self.fail("machine.name", "a non-empty string is required")
        safe_name(name, "machine", self.path)     # it names the simulation <machine>__<scenario>.mcap
        for aname, entry in self._table(self.doc, "assumptions").items():
            self.assumptions[aname] = self._assumption(aname, entry)
        bodies = {bname: self._body(bname, entry, f"bodies.{bname}")
                  for bname, entry in self._table(self.doc, "bodies").items()}
        points = self._points(self._table(self.doc, "points", required=True))
        for bname, body in self._strut_parts(self._table(self.doc, "strut_parts"), points).items():
            if bname in bodies:
                self.fail(f"bodies.{bname}", "given both explicitly and through [strut_parts]")
            bodies[bname] = body
        slot_records = [self._record(e, f"component[{i}]", slots=True)
                        for i, e in enumerate(self._array(self.doc, "component"))]
        library = [self._record(e, f"record[{i}]", slots=False)
                   for i, e in enumerate(self._array(self.doc, "record"))]
        components: dict[str, ComponentChoice] = {}
        for entry in slot_records:
            for slot in entry.slots:
                components[slot] = ComponentChoice(entry.family, entry.model, dict(entry.params), entry.source)
        ordered_bodies = {b: bodies[b] for b in BODY_NAMES if b in bodies}
        ordered_components = {s: components[s] for s in SLOT_FAMILIES if s in components}
        entries = read_effect_entries(self.path, self.doc["loop_effect"]) if "loop_effect" in self.doc else []
        spec = MachineSpec(name, ordered_bodies, points, self.assumptions, ordered_components,
                           str(machine.get("source", "")), effects=records_of(entries))
        if entries and spec.missing():
            self.fail("loop_effect", f"loop effects apply to a whole machine; machine '{name}' has no "
                      f"choice for {', '.join(spec.missing())}")
        return MachineFile(spec, slot_records, library, entries)

    # -- helpers for structure
    def _table(self, parent: dict, key: str, required: bool = False, where: str = "") -> dict:
        value = parent.get(key)
        full = f"{where}.{key}" if where else key
        if value is None:
            if required:
                self.fail(full, "missing")
            return {}
        if not isinstance(value, dict):
            self.fail(full, "must be a table")
        return value

    def _array(self, parent: dict, key: str) -> list[dict]:
        value = parent.get(key, [])
        if not isinstance(value, list) or not all(isinstance(e, dict) for e in value):
            self.fail(key, "must be an array of tables ([[...]])")
        return value

    def _number(self, value, key: str) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            self.fail(key, f"expected a number, got {value!r}")
        if not math.isfinite(float(value)):
            self.fail(key, f"non-finite value {value!r}")
        return float(value)

    def _scalar_assumption(self, name: str, key: str) -> float:
        a = self.assumptions.get(name)
        if a is None:
            self.fail(key, f"names the assumption '{name}', which [assumptions] does not define")
        if not isinstance(a.value, float):
            self.fail(key, f"assumption '{name}' is not a single number")
        return a.value

    def _quantity(self, q, key: str, length: int | None = None):
        """(SI value, SI unit) of { value = ..., unit = "..." } or { assumption = "name" }."""
        if not isinstance(q, dict):
            self.fail(key, "expected { value = ..., unit = \"...\" }")
        if "assumption" in q:
            a = self.assumptions.get(q["assumption"])
            if a is None:
                self.fail(key, f"names the assumption '{q['assumption']}', which [assumptions] does not define")
            return a.value, a.unit
        extra = sorted(set(q) - {"value", "unit", "stderr"})
        if extra or "value" not in q or "unit" not in q:
            self.fail(key, "expected exactly { value = ..., unit = \"...\" } (optionally stderr)")
        try:
            si_unit, factor = quantities.lookup(str(q["unit"]))
        except KeyError as exc:
            self.fail(key, str(exc.args[0]))
        value = q["value"]
        if length is not None:
            if not isinstance(value, list) or len(value) != length:
                self.fail(key, f"expected {length} numbers, got {value!r}")
            return tuple(self._number(v, key) * factor for v in value), si_unit
        return self._number(value, key) * factor, si_unit

    def _assumption(self, name: str, entry) -> Assumption:
        key = f"assumptions.{name}"
        if not isinstance(entry, dict):
            self.fail(key, "must be a table")
        extra = sorted(set(entry) - {"value", "unit", "note", "source", "printed"})
        if extra:
            self.fail(key, f"unknown key(s) {', '.join(extra)}")
        for k in ("value", "unit", "note"):
            if k not in entry:
                self.fail(key, f"lacks '{k}' (every assumption needs a value, its unit and a note)")
        if not str(entry["note"]).strip():
            self.fail(f"{key}.note", "an assumption needs a note saying why")
        value, unit = entry["value"], str(entry["unit"])
        if isinstance(value, str):
            si_value, si_unit = value, ""
        else:
            try:
                si_unit, factor = quantities.lookup(unit)
            except KeyError as exc:
                self.fail(f"{key}.unit", str(exc.args[0]))
            if isinstance(value, list):
                si_value = tuple(self._number(v, f"{key}.value") * factor for v in value)
            else:
                si_value = self._number(value, f"{key}.value") * factor
        return Assumption(name, si_value, si_unit, str(entry["note"]), str(entry.get("source", "assumption")))

    def _body(self, name: str, entry, key: str) -> Body:
        if name not in BODY_NAMES:
            self.fail(key, f"unknown body; the bodies are: {', '.join(BODY_NAMES)}")
        if not isinstance(entry, dict):
            self.fail(key, "must be a table")
        extra = sorted(set(entry) - {"mass", "inertia", "com", "orientation", "source"})
        if extra:
            self.fail(key, f"unknown key(s) {', '.join(extra)}")
        for k in ("mass", "inertia", "com", "orientation"):
            if k not in entry:
                self.fail(key, f"lacks '{k}'")
        mass = self._expect(entry["mass"], f"{key}.mass", "kg")
        inertia = self._expect(entry["inertia"], f"{key}.inertia", "kg m^2", 3)
        com = self._expect(entry["com"], f"{key}.com", "m", 3)
        orientation = self._expect(entry["orientation"], f"{key}.orientation", "rad", 3)
        body = Body(name, mass, inertia, com, orientation, str(entry.get("source", "")))
        try:
            check_body_params(name, body.params())
        except MachineInputError as exc:
            self.fail(key, str(exc))
        return body

    def _expect(self, q, key: str, si: str, length: int | None = None):
        value, unit = self._quantity(q, key, length)
        if not quantities.same_unit(unit, si):
            self.fail(key, f"unit converts to '{unit}', expected a unit of '{si}'")
        return value

    def _points(self, table: dict) -> dict[str, tuple[float, float, float]]:
        try:
            _, factor = quantities.lookup(str(table.get("unit", "")))
        except KeyError as exc:
            self.fail("points.unit", str(exc.args[0]))
        if quantities.lookup(str(table.get("unit", "")))[0] != "m":
            self.fail("points.unit", "must be a length unit (mm or m)")
        points = {}
        for name, coords in table.items():
            if name in ("unit", "source"):
                continue
            key = f"points.{name}"
            if not isinstance(coords, list) or len(coords) != 3:
                self.fail(key, f"expected [x, y, z], got {coords!r}")
            xyz = []
            for axis, c in zip("xyz", coords):
                if isinstance(c, str):  # the coordinate is a named assumption (already SI)
                    xyz.append(self._scalar_assumption(c, f"{key}.{axis}"))
                else:
                    xyz.append(self._number(c, f"{key}.{axis}") * factor)
            points[name] = tuple(xyz)
        return points

    def _strut_parts(self, table: dict, points: dict) -> dict[str, Body]:
        """Four pistons and cylinders from Table 4's one of each (assumptions
        strut_table4_reference, strut_parts_by_symmetry, strut_orientation)."""
        if not table:
            return {}
        extra = sorted(set(table) - {"piston", "cylinder"})
        if extra:
            self.fail(f"strut_parts.{extra[0]}", "unknown part; the parts are piston and cylinder")
        ref = self.assumptions.get("strut_table4_reference")
        if ref is None or ref.value not in STRUTS:
            self.fail("strut_parts", "needs [assumptions.strut_table4_reference] naming the strut "
                      f"({', '.join(STRUTS)}) whose parts Table 4 gives")

        def strut_line(s: str):
            for end in ("P", "Q"):
                if f"{end}_{s}" not in points:
                    self.fail("points", f"lacks {end}_{s}, needed to place the strut parts")
            p, q = np.array(points[f"P_{s}"]), np.array(points[f"Q_{s}"])
            return p, q - p

        p_ref, d_ref = strut_line(ref.value)
        out = {}
        for part, entry in table.items():
            template = self._body(f"{part}_{ref.value}", entry, f"strut_parts.{part}")
            fraction = float((np.array(template.com) - p_ref) @ d_ref / (d_ref @ d_ref))
            if not 0.0 < fraction < 1.0:
                self.fail(f"strut_parts.{part}.com", f"not between P_{ref.value} and Q_{ref.value}")
            for s in STRUTS:
                p, d = strut_line(s)
                com = tuple(float(v) for v in p + fraction * d)
                out[f"{part}_{s}"] = Body(f"{part}_{s}", template.mass, template.inertia, com,
                                          axis_angles(d), f"{template.source}; placed by "
                                          "assumptions strut_parts_by_symmetry, strut_orientation")
        return out

    def _record(self, entry: dict, key: str, slots: bool) -> RecordEntry:
        allowed = {"family", "model", "source", "note", "params", "errors"} | ({"slots"} if slots else set())
        extra = sorted(set(entry) - allowed)
        if extra:
            self.fail(key, f"unknown key(s) {', '.join(extra)}")
        for k in ("family", "model", "params") + (("slots",) if slots else ()):
            if k not in entry:
                self.fail(key, f"lacks '{k}'")
        family, model = str(entry["family"]), str(entry["model"])
        where = f"{key} ({family}/{model})"
        slot_names: tuple[str, ...] = ()
        if slots:
            raw = entry["slots"]
            if not isinstance(raw, list) or not raw:
                self.fail(f"{where}.slots", "a non-empty list of slot names is required")
            for slot in raw:
                if slot not in SLOT_FAMILIES:
                    self.fail(f"{where}.slots", f"unknown slot '{slot}'; the slots are: {', '.join(SLOT_FAMILIES)}")
                if SLOT_FAMILIES[slot] != family:
                    self.fail(f"{where}.slots", f"slot '{slot}' takes family '{SLOT_FAMILIES[slot]}', not '{family}'")
                if slot in self._seen_slots:
                    self.fail(f"{where}.slots", f"slot '{slot}' is given twice")
                self._seen_slots.add(slot)
            slot_names = tuple(raw)
        params_table = entry["params"]
        if not isinstance(params_table, dict):
            self.fail(f"{where}.params", "must be a table")
        params, units, stderr = {}, {}, {}
        for pname, q in params_table.items():
            value, unit = self._quantity(q, f"{where}.params.{pname}")
            if not isinstance(value, float):
                self.fail(f"{where}.params.{pname}", "expected a single number")
            params[pname], units[pname] = value, unit
            se = q.get("stderr") if isinstance(q, dict) else None
            stderr[pname] = None if se is None else self._number(se, f"{where}.params.{pname}.stderr") \
                * quantities.lookup(str(q["unit"]))[1]
        errors = entry.get("errors", {})
        if not isinstance(errors, dict):
            self.fail(f"{where}.errors", "must be a table")
        try:
            params, units = checked_component(family, model, params, units)
        except MachineInputError as exc:
            self.fail(where, str(exc))
        return RecordEntry(family, model, params, units, stderr, str(entry.get("source", "")),
                           str(entry.get("note", "")), dict(errors), slot_names)
