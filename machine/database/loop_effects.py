"""Machine-level loop effects in a machine file: reading them, and importing them as records.

A variant written by the machine-level loop (`<base>+loop:<effect>`, records of family
"loop_effect", washlab.machine.loop.variant) is exported by `washlab db export`
as its base machine plus one `[[loop_effect]]` entry per effect, in the order accepted
(the format: docs/database.md, "Loop effects in a machine file"):

- `effect`, `label`, `level`, `target`, `source` (the record's provenance), and
  `params.<name> = { value, unit, stderr }` in the candidate's SI unit;
- `[loop_effect.run]`: the loop run the effect came from (kind "loop", source,
  source_sha256 = the recording's, created, washlab_version, inputs with their sha256);
- `[loop_effect.errors]`, `[loop_effect.extra]`: the record's error measures and extra
  data (the recording and its sha256, the base variant, every candidate's scores, ...);
- `nulls`: the places in errors/extra/run where the database holds null (TOML has no
  null), each a path such as ["extra", "candidate_scores", 1, "held_out_gain"].

`read_loop_effects` checks every entry (a candidate of
washlab.machine.loop.candidates.CANDIDATES, its parameters present, finite, within
bounds and in its unit, the level and target the candidate takes, what an extra unbalance
needs) and raises MachineInputError naming the file and the entry. `machine_of` gives the
file's machine with its effects applied (the AugmentedSpec the database resolves for the
variant); `add_loop_effects` stores the entries as records, each under its loop run.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from washlab.machine.model import quantities
from washlab.machine.errors import MachineInputError

ENTRY_KEYS = ("effect", "label", "level", "target", "source", "params", "run", "errors", "extra", "nulls")
RUN_FIELDS = ("kind", "source", "source_sha256", "created", "washlab_version", "inputs")
RUN_INFO = ("id", "added", "added_by")          # the exporting database's own: shown, not imported
TARGET_KEYS = {"housing_mode": (), "extra_unbalance": (), "sensor_gain": ("channel",),
               "sensor_delay": ("channel",), "sensor_crosstalk": ("channel", "source")}
NULL_ROOTS = ("errors", "extra", "run")


@dataclass
class LoopEffectEntry:
    """One [[loop_effect]] of a machine file (SI), as the database stores it."""

    effect: str
    level: str
    target: dict
    label: str
    source: str
    params: dict[str, float]
    units: dict[str, str]
    stderr: dict[str, float | None]
    errors: dict = field(default_factory=dict)
    extra: dict = field(default_factory=dict)      # as stored: with label, level and target
    run: dict | None = None


# ---------------------------------------------------------------- nulls

def strip_nulls(obj: Any, path: tuple = ()) -> tuple[Any, list[list]]:
    """`obj` without its None values (dict entries and list items), and the path of each."""
    nulls: list[list] = []
    if isinstance(obj, dict):
        out = {}
        for k, v in obj.items():
            if v is None:
                nulls.append([*path, k])
            else:
                out[k], sub = strip_nulls(v, (*path, k))
                nulls += sub
        return out, nulls
    if isinstance(obj, (list, tuple)):
        out = []
        for i, v in enumerate(obj):
            if v is None:
                nulls.append([*path, i])
            else:
                item, sub = strip_nulls(v, (*path, i))
                out.append(item)
                nulls += sub
        return out, nulls
    return obj, nulls


def restore_nulls(doc: dict, nulls: list[list]) -> None:
    """Put the None values of `strip_nulls` back into `doc` (in place). Shorter paths first
    and list items in ascending order, so that every index means what it meant before."""
    def key(p):
        return len(p), [(isinstance(x, str), x) for x in p]

    for p in sorted(nulls, key=key):
        node = doc
        for step in p[:-1]:
            node = node[step]
        last = p[-1]
        if isinstance(node, list):
            if not (isinstance(last, int) and 0 <= last <= len(node)):
                raise KeyError(last)
            node.insert(last, None)
        elif isinstance(node, dict) and isinstance(last, str):
            if last in node:
                raise KeyError(last)
            node[last] = None
        else:
            raise KeyError(last)


# ---------------------------------------------------------------- reading

class _EntryReader:
    def __init__(self, path: Path, index: int, entry):
        self.path, self.entry, self.index = path, entry, index
        self.where = f"loop_effect[{index}]"

    def fail(self, msg: str):
        raise MachineInputError(f"{self.path}: {self.where}: {msg}")

    def table(self, key: str) -> dict:
        value = self.entry.get(key, {})
        if not isinstance(value, dict):
            self.fail(f"{key} must be a table")
        try:
            return json.loads(json.dumps(value))    # a plain copy
        except (TypeError, ValueError):
            self.fail(f"{key}: only strings, numbers, booleans, arrays and tables (no dates)")

    def read(self) -> LoopEffectEntry:
        from washlab.machine.database.records import checked_loop_effect
        from washlab.machine.loop.candidates import CANDIDATES, target_label

        e = self.entry
        if not isinstance(e, dict):
            self.fail("must be a table")
        unknown = sorted(set(e) - set(ENTRY_KEYS))
        if unknown:
            self.fail(f"unknown key(s) {', '.join(unknown)}; an effect takes: {', '.join(ENTRY_KEYS)}")
        effect = e.get("effect")
        if not isinstance(effect, str) or not effect:
            self.fail("lacks 'effect' (the candidate's name)")
        self.where = f"loop_effect[{self.index}] ({effect})"
        cand = CANDIDATES.get(effect)
        if cand is None:
            self.fail(f"unknown machine-level loop effect '{effect}'; the effects are: {', '.join(CANDIDATES)}")
        level = e.get("level", cand.level)
        if level != cand.level:
            self.fail(f"level '{level}': {effect} is a {cand.level}-level effect")
        target = self._target(effect, e.get("target", {}))
        label = e.get("label", target_label(effect, target))
        if not isinstance(label, str) or not label:
            self.fail("label must be a non-empty string")
        self.where = f"loop_effect[{self.index}] ({label})"
        params, units, stderr = self._params(cand)
        try:
            params, units = checked_loop_effect(effect, params, units)
        except MachineInputError as exc:
            self.fail(str(exc))
        run = self._run() if "run" in e else None
        errors, extra = self.table("errors"), self.table("extra")
        doc = {"errors": errors, "extra": extra, "run": run}
        nulls = e.get("nulls", [])
        if not isinstance(nulls, list) or not all(isinstance(p, list) and len(p) >= 2 and p[0] in NULL_ROOTS
                                                  and all(isinstance(x, (str, int)) for x in p) for p in nulls):
            self.fail(f"nulls must be a list of paths, each starting with one of {', '.join(NULL_ROOTS)}")
        try:
            restore_nulls(doc, nulls)
        except (KeyError, IndexError, TypeError):
            self.fail("nulls names a place that errors/extra/run do not have")
        own = {"label": label, "level": level, "target": dict(target)}
        other = [k for k in own if k in doc["extra"] and doc["extra"][k] != own[k]]
        if other:       # resolve reads them from the record's extra: one value each
            self.fail(f"extra.{other[0]} = {doc['extra'][other[0]]!r} differs from the effect's {other[0]} "
                      f"{own[other[0]]!r}")
        extra = {**own, **doc["extra"]}
        if effect == "extra_unbalance":
            self._unbalance(extra, params)
        source = e.get("source", "")
        if not isinstance(source, str):
            self.fail("source must be a string (the effect's provenance)")
        return LoopEffectEntry(effect, level, target, label, source or str(self.path), params, units, stderr,
                               doc["errors"], extra, doc["run"])

    def _target(self, effect: str, target) -> dict:
        from washlab.rigs.canonical import rig

        want = TARGET_KEYS[effect]
        if not isinstance(target, dict) or sorted(target) != sorted(want):
            self.fail(f"target {target!r}: {effect} takes " +
                      ("{ " + ", ".join(f'{k} = "<channel>"' for k in want) + " }" if want else "{} (the machine)"))
        channels = [s.name for s in rig("machine").signals]
        for k in want:
            if target[k] not in channels:
                self.fail(f"target.{k}: '{target[k]}' is not a machine-rig channel ({', '.join(channels)})")
        return {k: target[k] for k in want}

    def _params(self, cand) -> tuple[dict, dict, dict]:
        table = self.entry.get("params")
        if not isinstance(table, dict) or not table:
            self.fail(f"lacks params (its parameters are: {', '.join(p.name for p in cand.params)})")
        si = {p.name: p.unit for p in cand.params}
        params, units, stderr = {}, {}, {}
        for name, q in table.items():
            key = f"params.{name}"
            if not isinstance(q, dict) or sorted(set(q) - {"stderr"}) != ["unit", "value"]:
                self.fail(f"{key}: expected {{ value = ..., unit = \"...\" }} (optionally stderr)")
            if name not in si:          # checked_loop_effect names every unknown and missing one
                params[name], units[name], stderr[name] = q["value"], str(q["unit"]), None
                continue
            factor = self._factor(key, str(q["unit"]), si[name])
            params[name] = self._number(q["value"], f"{key}.value") * factor
            units[name] = si[name]
            se = q.get("stderr")
            stderr[name] = None if se is None else self._number(se, f"{key}.stderr") * factor
            if stderr[name] is not None and stderr[name] < 0:
                self.fail(f"{key}.stderr: a standard error cannot be negative")
        return params, units, stderr

    def _factor(self, key: str, given: str, si: str) -> float:
        if quantities.same_unit(given, si):
            return 1.0
        try:
            unit, factor = quantities.lookup(given)
        except KeyError:
            unit, factor = None, 1.0
        if unit is None or not quantities.same_unit(unit, si):
            self.fail(f"{key}: unit '{given}' is not a unit of '{si}' (the effect's SI unit)")
        return factor

    def _number(self, value, key: str) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(float(value)):
            self.fail(f"{key}: {value!r} is not a finite number")
        return float(value)

    def _run(self) -> dict:
        run = self.table("run")
        missing = [k for k in RUN_FIELDS if k not in run]
        unknown = sorted(set(run) - set(RUN_FIELDS) - set(RUN_INFO))
        if missing or unknown:
            self.fail("run: " + "; ".join(([f"lacks {', '.join(missing)}"] if missing else [])
                                          + ([f"unknown key(s) {', '.join(unknown)}"] if unknown else [])))
        if run["kind"] != "loop":
            self.fail(f"run.kind '{run['kind']}': a loop effect comes from a run of kind 'loop'")
        for k in RUN_FIELDS[:-1]:
            if not isinstance(run[k], str) or not run[k]:
                self.fail(f"run.{k} must be a non-empty string")
        inputs = run["inputs"]
        if not isinstance(inputs, list) or not all(isinstance(i, dict) and isinstance(i.get("path"), str)
                                                   and isinstance(i.get("sha256"), str) for i in inputs):
            self.fail("run.inputs must be a list of { path = \"...\", sha256 = \"...\" }")
        return run

    def _unbalance(self, extra: dict, params: dict) -> None:
        """What resolve needs of an extra unbalance (loop_machine_variant.augment), and the
        stored mass the same as the parameter."""
        m = extra.get("extra_mass_kg")
        if isinstance(m, bool) or not isinstance(m, (int, float)):
            self.fail("extra.extra_mass_kg: an extra unbalance needs its mass (kg) in its extra data")
        if not math.isclose(float(m), params["mass"], rel_tol=1e-9, abs_tol=1e-15):
            self.fail(f"extra.extra_mass_kg = {m} kg differs from params.mass = {params['mass']} kg")
        for k in ("extra_position_m", "axis"):
            v = extra.get(k)
            if not (isinstance(v, list) and len(v) == 3 and all(isinstance(x, (int, float))
                                                                 and not isinstance(x, bool) for x in v)):
                self.fail(f"extra.{k}: an extra unbalance needs [x, y, z] here")
        if not np.linalg.norm(extra["axis"]) > 0:
            self.fail("extra.axis: the drum axis cannot be zero")


def read_loop_effects(path, entries) -> list[LoopEffectEntry]:
    """The `[[loop_effect]]` entries of machine file `path`, checked (module docstring)."""
    path = Path(path)
    if not isinstance(entries, list):
        raise MachineInputError(f"{path}: loop_effect: must be an array of tables ([[loop_effect]])")
    out = [_EntryReader(path, i, e).read() for i, e in enumerate(entries)]
    labels = [e.label for e in out]
    twice = sorted({x for x in labels if labels.count(x) > 1})
    if twice:
        raise MachineInputError(f"{path}: loop_effect: label(s) {', '.join(twice)} given twice")
    return out


def loop_effects(entries: list[LoopEffectEntry], record_ids=None) -> list:
    """The entries as the LoopEffect objects resolve builds from the records."""
    from washlab.machine.loop.variant import LoopEffect

    ids = list(record_ids) if record_ids is not None else [None] * len(entries)
    return [LoopEffect(e.effect, e.level, dict(e.target), dict(e.params), rid, e.label, e.extra)
            for e, rid in zip(entries, ids)]


def machine_of(path, mf):
    """A read machine file's machine: its MachineSpec, with its loop effects applied (an
    AugmentedSpec, as the database resolves the variant) when it has any."""
    if not mf.loop_effects:
        return mf.spec
    missing = mf.spec.missing()
    if missing:
        raise MachineInputError(f"{path}: loop effects apply to a whole machine; machine '{mf.spec.name}' "
                                f"has no choice for {', '.join(missing)}")
    from washlab.machine.loop.variant import augment

    try:
        return augment(mf.spec, loop_effects(mf.loop_effects))
    except MachineInputError as exc:
        raise MachineInputError(f"{path}: {exc}") from None


def machine_content(spec) -> tuple:
    """What two machines must share to be the same (a flexible-corner foot by its family,
    model, parameters and source, not by its law object; effects without record ids)."""
    comps = {s: (c.family, c.model, dict(c.params), c.source) for s, c in spec.components.items()}
    effects = [(e.effect, e.level, e.target, e.params, e.label, e.extra)
               for e in getattr(spec, "loop_effects", ()) or ()]
    return (spec.bodies, spec.points, spec.assumptions, comps, effects)


# ---------------------------------------------------------------- importing

def add_loop_effects(conn, file_run_id: int, entries: list[LoopEffectEntry], path) -> list[int]:
    """Store the entries as loop_effect records (call inside a transaction); their ids.
    An entry with a run goes under a loop run of those fields (one already in the database
    is reused); one without, under the machine file's own run."""
    from washlab.machine.database.records import LOOP_EFFECT_FAMILY, add_record, add_run

    ids = []
    for e in entries:
        run_id = file_run_id if e.run is None else _loop_run(conn, e.run, add_run)
        try:
            ids.append(add_record(conn, run_id=run_id, family=LOOP_EFFECT_FAMILY, model=e.effect,
                                  params=e.params, units=e.units, stderr=e.stderr, provenance=e.source,
                                  label=e.label, errors=e.errors, extra=e.extra))
        except MachineInputError as exc:
            raise MachineInputError(f"{path}: loop effect {e.label}: {exc}") from None
    return ids


def _loop_run(conn, run: dict, add_run) -> int:
    inputs = json.dumps(run["inputs"])
    row = conn.execute("SELECT id FROM runs WHERE kind = 'loop' AND source = ? AND source_sha256 = ? AND "
                       "created = ? AND washlab_version = ? AND inputs = ? ORDER BY id",
                       (run["source"], run["source_sha256"], run["created"], run["washlab_version"],
                        inputs)).fetchone()
    if row is not None:
        return int(row[0])
    return add_run(conn, kind="loop", source=run["source"], source_sha256=run["source_sha256"],
                   created=run["created"], version=run["washlab_version"], inputs=run["inputs"])
