"""Writing a variant out: TOML in the machine-file schema (SI units, readable again by
`load_machine_toml` and `washlab db import`), or JSON with every record's full provenance.
Both are written atomically (temporary file in the same folder, then `os.replace`).
"""
from __future__ import annotations

import json
import math
import re
from pathlib import Path
from typing import Any

from washlab.machine.database.connection import open_db
from washlab.machine.model.effect_entries import RUN_FIELDS, RUN_INFO, strip_nulls
from washlab.machine.database.records import get_record, get_run
from washlab.machine.database.variants import assignments, resolve, variant_effects
from washlab.machine.errors import MachineInputError
from washlab.machine.model.spec import SLOT_FAMILIES, Body, MachineSpec
from washlab.rigs.fileio import write_text_atomic

FORMATS = ("toml", "json")
_BARE_KEY = re.compile(r"^[A-Za-z0-9_-]+$")


def export_variant(db_path, name: str, out_path, fmt: str | None = None) -> dict[str, Any]:
    """Write variant `name` to `out_path` as TOML or JSON (from the suffix unless `fmt`)."""
    out_path = Path(out_path)
    fmt = (fmt or out_path.suffix.lstrip(".")).lower()
    if fmt not in FORMATS:
        raise MachineInputError(f"{out_path}: unknown export format '{fmt}'; use one of: {', '.join(FORMATS)}")
    with open_db(db_path) as conn:
        spec = resolve(conn, name)
        chosen = assignments(conn, name)
        records = {rid: get_record(conn, rid) for rid in dict.fromkeys(chosen.values())}
        effects = variant_effects(conn, name)
        runs = {r.run_id: get_run(conn, r.run_id) for r in [*records.values(), *effects]}
    if fmt == "toml":
        text = machine_toml(spec, chosen, records, effects, runs)
    else:
        text = json.dumps({"variant": name, "machine": spec_dict(spec),
                           "slots": chosen,
                           "records": {str(k): r.summary() for k, r in records.items()},
                           "loop_effects": [r.summary() for r in effects],
                           "runs": {str(k): v for k, v in runs.items()}},
                          indent=1, sort_keys=False, allow_nan=False) + "\n"
    write_text_atomic(out_path, text)
    return {"db": str(db_path), "variant": name, "out": str(out_path), "format": fmt,
            "records": len(records), "loop_effects": len(effects), "bytes": len(text.encode("utf-8"))}



def spec_dict(spec: MachineSpec) -> dict[str, Any]:
    """A MachineSpec as plain JSON-ready data (SI)."""
    return {
        "name": spec.name, "source": spec.source,
        "bodies": {n: {"mass": b.mass, "inertia": list(b.inertia), "com": list(b.com),
                       "orientation": list(b.orientation), "source": b.source} for n, b in spec.bodies.items()},
        "points": {n: list(p) for n, p in spec.points.items()},
        "assumptions": {n: {"value": list(a.value) if isinstance(a.value, tuple) else a.value,
                            "unit": a.unit, "note": a.note, "source": a.source}
                        for n, a in spec.assumptions.items()},
        "components": {s: {"family": c.family, "model": c.model, "params": c.params, "source": c.source}
                       for s, c in spec.components.items()},
    }


# ---------------------------------------------------------------- a small TOML writer

def _key(k: str) -> str:
    return k if _BARE_KEY.match(k) else json.dumps(k)


def _value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, dict):
        items = [f"{_key(k)} = {_value(x)}" for k, x in v.items() if x is not None]
        return "{ " + ", ".join(items) + " }" if items else "{}"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def machine_toml(spec: MachineSpec, chosen: dict[str, int | None], records: dict,
                 effects=(), runs=None) -> str:
    """The machine-file text of a resolved variant (SI units throughout): its records and
    geometry, and its loop effects (records of family loop_effect, with their runs) as
    [[loop_effect]] entries (washlab.machine.model.effect_entries). The bodies are the records'
    own: an extra unbalance is the effect's, not folded into the unbalance body."""
    out = ["# washlab machine file, exported from the parameter database (SI units).",
           f"# variant: {spec.name}", "",
           "[machine]", f"name = {_value(spec.name)}", f"source = {_value(spec.source)}", ""]
    units = dict(mass="kg", inertia="kg m^2", com="m", orientation="rad")
    bodies = {n: Body.from_params(n, records[chosen[n]].values(), records[chosen[n]].provenance)
              for n in spec.bodies}
    for name, b in bodies.items():
        out += [f"[bodies.{_key(name)}]", f"source = {_value(b.source)}"]
        for attr, unit in units.items():
            out.append(f"{attr} = {_value({'value': getattr(b, attr), 'unit': unit})}")
        out.append("")
    out += ["[points]", f"source = {_value(spec.source)}", 'unit = "m"']
    out += [f"{_key(n)} = {_value(list(p))}" for n, p in spec.points.items()]
    out.append("")
    # slots sharing one record are written as one entry, as the paper's tables group them
    by_record: dict[int, list[str]] = {}
    for slot in SLOT_FAMILIES:
        by_record.setdefault(chosen[slot], []).append(slot)
    for rid, slots in by_record.items():
        r = records[rid]
        out += ["[[component]]", f"slots = {_value(slots)}", f"family = {_value(r.family)}",
                f"model = {_value(r.model)}", f"source = {_value(r.provenance)}"]
        if r.extra.get("note"):
            out.append(f"note = {_value(r.extra['note'])}")
        errors = {k: v for k, v in r.errors.items() if isinstance(v, (int, float, str)) and not isinstance(v, bool)}
        if errors:
            out.append(f"errors = {_value(errors)}")
        for pname, p in r.params.items():
            q = {"value": p.value, "unit": p.unit, "stderr": p.stderr}
            out.append(f"params.{_key(pname)} = {_value(q)}")
        out.append("")
    for name, a in spec.assumptions.items():
        value = list(a.value) if isinstance(a.value, tuple) else a.value
        out += [f"[assumptions.{_key(name)}]", f"source = {_value(a.source)}", f"value = {_value(value)}",
                f"unit = {_value(a.unit)}", f"note = {_value(a.note)}", ""]
    for r in effects:
        out += loop_effect_toml(r, (runs or {}).get(r.run_id))
    return "\n".join(out)


def loop_effect_toml(r, run: dict | None) -> list[str]:
    """One loop_effect record as a [[loop_effect]] entry (the format of
    washlab.machine.model.effect_entries): the effect, its parameters with units and standard
    errors, its provenance, its loop run, its errors and extra data; the nulls listed."""
    level, target = r.extra.get("level", ""), r.extra.get("target") or {}
    extra = {k: v for k, v in r.extra.items()
             if (k, v) not in (("label", r.label), ("level", level), ("target", target))}
    doc = {"errors": r.errors, "extra": extra}
    if run is not None and run.get("kind") == "loop":
        doc["run"] = {k: run[k] for k in (*RUN_INFO, *RUN_FIELDS) if k in run}
    doc, nulls = strip_nulls(doc)           # paths start with NULL_ROOTS
    out = ["[[loop_effect]]", f"effect = {_value(r.model)}", f"label = {_value(r.label)}",
           f"level = {_value(level)}", f"target = {_value(target)}", f"source = {_value(r.provenance)}"]
    for pname, p in r.params.items():
        out.append(f"params.{_key(pname)} = {_value({'value': p.value, 'unit': p.unit, 'stderr': p.stderr})}")
    if nulls:
        out.append(f"nulls = {_value(nulls)}")
    out.append("")
    for key in ("run", "errors", "extra"):
        if key in doc:
            out += _section(f"loop_effect.{key}", doc[key])
    return out


def _is_table_array(v) -> bool:
    return isinstance(v, list) and bool(v) and all(isinstance(x, dict) for x in v)


def _section(header: str, table: dict, array: bool = False) -> list[str]:
    """`table` as a TOML section: its plain keys, then its sub-tables and arrays of tables
    as sections of their own (readable, where one inline table would run on for a page)."""
    nested, plain = [], []
    for k, v in table.items():
        if (isinstance(v, dict) and v) or _is_table_array(v):
            nested.append((k, v))
        else:
            plain.append(f"{_key(k)} = {_value(v)}")
    # a table of tables only needs no header of its own (TOML defines it implicitly)
    out = [f"[[{header}]]"] + plain + [""] if array else ([f"[{header}]"] + plain + [""] if plain else [])
    for k, v in nested:
        if isinstance(v, dict):
            out += _section(f"{header}.{_key(k)}", v)
        else:
            for item in v:
                out += _section(f"{header}.{_key(k)}", item, array=True)
    return out
