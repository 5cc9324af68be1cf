"""The effects of a machine file: its `[[loop_effect]]` entries, read and checked.

A variant written by the machine-level loop (`<base>+loop:<effect>`, records of family
"loop_effect") is exported by `washlab db export` as its base machine plus one
`[[loop_effect]]` entry per effect, in the order accepted (the format: docs/database.md,
"Loop effects in a machine file"):

- `effect`, `label`, `level`, `target`, `source` (the record's provenance), and
  `params.<name> = { value, unit, stderr }` in the effect's SI unit;
- `[loop_effect.run]`: the loop run the effect came from (kind "loop", source,
  source_sha256 = the recording's, created, washlab_version, inputs with their sha256);
- `[loop_effect.errors]`, `[loop_effect.extra]`: the record's error measures and extra
  data (the recording and its sha256, the base variant, every candidate's scores, ...);
- `nulls`: the places in errors/extra/run where the database holds null (TOML has no
  null), each a path such as ["extra", "candidate_scores", 1, "held_out_gain"].

`read_effect_entries` checks every entry (a kind of `washlab.machine.model.effects`, its
parameters present, finite, within bounds and in its unit, the level and target the kind
takes, what an extra unbalance needs) and raises MachineInputError naming the file and
the entry; `records_of` gives them as the machine's EffectRecords.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from washlab.machine.errors import MachineInputError
from washlab.machine.model import quantities
from washlab.machine.model.effects import EFFECT_KINDS, EffectRecord, checked_params, target_label
from washlab.rigs.canonical import rig

ENTRY_KEYS = ("effect", "label", "level", "target", "source", "params", "run", "errors", "extra", "nulls")
RUN_FIELDS = ("kind", "source", "source_sha256", "created", "washlab_version", "inputs")
RUN_INFO = ("id", "added", "added_by")          # the exporting database's own: shown, not imported
NULL_ROOTS = ("errors", "extra", "run")


@dataclass
class EffectEntry:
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

    def read(self) -> EffectEntry:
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
        if effect not in EFFECT_KINDS:
            self.fail(f"unknown machine-level loop effect '{effect}'; the effects are: {', '.join(EFFECT_KINDS)}")
        cand = EFFECT_KINDS[effect]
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
            params, units = checked_params(effect, params, units)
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
        return EffectEntry(effect, level, target, label, source or str(self.path), params, units, stderr,
                               doc["errors"], extra, doc["run"])

    def _target(self, effect: str, target) -> dict:
        want = EFFECT_KINDS[effect].target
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
            if name not in si:          # checked_params names every unknown and missing one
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
        """What applying an extra unbalance needs (washlab.machine.loop.apply), and the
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


def read_effect_entries(path, entries) -> list[EffectEntry]:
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


def records_of(entries: list[EffectEntry], record_ids=None) -> tuple[EffectRecord, ...]:
    """The entries as the EffectRecords the database resolves from their records."""
    ids = list(record_ids) if record_ids is not None else [None] * len(entries)
    return tuple(EffectRecord(e.effect, e.level, dict(e.target), dict(e.params), rid, e.label, e.extra)
            for e, rid in zip(entries, ids))
