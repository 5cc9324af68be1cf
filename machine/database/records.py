"""Model records in the parameter database: adding them (checked against the registry),
reading them back, and the two sources they come from: a machine file (the paper's
tables) and the fit stage's results (`fits/<component>.fit.json`, contracts.md).

A record holds one model's SI parameters with units and standard errors, its error
measures and its provenance: the run it came from (the fit file and its sha256, the fit's
inputs with their sha256, the washlab version and time), or "paper, Table N".
"""
from __future__ import annotations

import json
import math
import sqlite3
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from washlab.machine.database.connection import now_utc, transaction
from washlab.machine.database.integrity import insert_checked, next_id, read_checked
from washlab.machine.errors import MachineInputError
from washlab.machine.model.effects import checked_params
from washlab.machine.model.spec import BODY_PARAMS, check_body_params, checked_component
from washlab.rigs.fileio import sha256_file, washlab_version
from washlab.machine.database.connection import open_db


@dataclass(frozen=True)
class Param:
    name: str
    value: float
    unit: str
    stderr: float | None = None
    vary: bool | None = None


@dataclass
class Record:
    id: int
    run_id: int
    family: str
    model: str
    label: str
    provenance: str
    params: dict[str, Param]
    errors: dict[str, Any] = field(default_factory=dict)
    extra: dict[str, Any] = field(default_factory=dict)
    created: str = ""

    def values(self) -> dict[str, float]:
        return {n: p.value for n, p in self.params.items()}

    def summary(self) -> dict[str, Any]:
        return {"id": self.id, "family": self.family, "model": self.model, "label": self.label,
                "provenance": self.provenance, "run": self.run_id, "created": self.created,
                "params": {n: {"value": p.value, "unit": p.unit, "stderr": p.stderr, "vary": p.vary}
                           for n, p in self.params.items()},
                "errors": self.errors, "extra": self.extra}



def add_run(conn: sqlite3.Connection, *, kind: str, source: str, source_sha256: str,
            created: str, version: str, inputs: list | None = None) -> int:
    """A run: where a batch of records came from. Call inside a transaction."""
    return insert_checked(conn, "runs", {
        "id": next_id(conn, "runs"), "kind": kind, "source": source, "source_sha256": source_sha256,
        "created": created, "washlab_version": version, "inputs": json.dumps(inputs or []),
        "added": now_utc(), "added_by": washlab_version()}, {})


def add_record(conn: sqlite3.Connection, *, run_id: int, family: str, model: str,
               params: Mapping[str, float], units: Mapping[str, str] | None = None,
               stderr: Mapping[str, float | None] | None = None,
               vary: Mapping[str, bool | None] | None = None, provenance: str,
               label: str = "", errors: Mapping[str, Any] | None = None,
               extra: Mapping[str, Any] | None = None) -> int:
    """Validate and insert one record (call inside a transaction); its id.

    A component record must name a registered model and give exactly its parameters, in
    its units; a body record (family "body", model = the body's name) the parameters of
    BODY_PARAMS; a machine-level loop effect (family "loop_effect", model = an effect kind
    of washlab.machine.model.effects) exactly that kind's parameters, in its units and
    within its bounds. Anything else is refused with MachineInputError.
    """
    where = f"record {family}/{model}" + (f" ({label})" if label else "")
    if not provenance:
        raise MachineInputError(f"{where}: a record needs its provenance")
    try:
        if family == LOOP_EFFECT_FAMILY:
            values, si_units = checked_params(model, params, units)
        elif family == "body":
            values, si_units = check_body_params(model, params), dict(BODY_PARAMS)
            if units:
                wrong = [k for k, u in units.items() if k in si_units and u != si_units[k]]
                if wrong:
                    raise MachineInputError(f"parameter(s) {', '.join(wrong)} not in SI units")
        else:
            values, si_units = checked_component(family, model, params, units)
    except MachineInputError as exc:
        raise MachineInputError(f"{where}: refused: {exc}") from None
    stderr, vary = dict(stderr or {}), dict(vary or {})
    for name, se in stderr.items():
        if se is not None and not (isinstance(se, (int, float)) and math.isfinite(se) and se >= 0):
            raise MachineInputError(f"{where}: refused: standard error of {name} must be a "
                                    f"non-negative number or null, got {se!r}")
    record_id = next_id(conn, "records")
    row = {"id": record_id, "run_id": run_id, "family": family, "model": model, "label": label,
           "provenance": provenance, "errors": _dumps(errors or {}, where),
           "extra": _dumps(extra or {}, where), "created": now_utc()}
    params_rows = [{"position": i, "name": name, "value": value, "unit": si_units.get(name, ""),
                    "stderr": stderr.get(name), "vary": None if vary.get(name) is None else int(bool(vary[name]))}
                   for i, (name, value) in enumerate(values.items())]
    insert_checked(conn, "records", row, {"record_params": params_rows})
    return record_id


LOOP_EFFECT_FAMILY = "loop_effect"


def _dumps(obj: Any, where: str) -> str:
    try:
        return json.dumps(obj, sort_keys=True, allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise MachineInputError(f"{where}: refused: not JSON-representable: {exc}") from None


def get_record(conn: sqlite3.Connection, record_id: int) -> Record:
    """Record `record_id`, its values checked against their checksum
    (washlab.machine.database.integrity): MachineInputError if they do not match."""
    stored = read_checked(conn, "records", int(record_id))
    if stored is None:
        raise MachineInputError(f"no record with id {record_id}")
    row, children = stored
    params = {r["name"]: Param(r["name"], float(r["value"]), r["unit"], r["stderr"],
                               None if r["vary"] is None else bool(r["vary"]))
              for r in children["record_params"]}
    return Record(int(row["id"]), int(row["run_id"]), row["family"], row["model"], row["label"],
                  row["provenance"], params, json.loads(row["errors"]), json.loads(row["extra"]),
                  row["created"])


def list_records(conn: sqlite3.Connection, family: str | None = None) -> list[Record]:
    sql, args = "SELECT id FROM records", ()
    if family:
        sql, args = sql + " WHERE family = ?", (family,)
    return [get_record(conn, r[0]) for r in conn.execute(sql + " ORDER BY id", args)]


def get_run(conn: sqlite3.Connection, run_id: int) -> dict[str, Any]:
    """Run `run_id` (its checksum verified) as a dict, its inputs parsed."""
    stored = read_checked(conn, "runs", int(run_id))
    if stored is None:
        raise MachineInputError(f"no run with id {run_id}")
    out = {k: v for k, v in dict(stored[0]).items() if k != "checksum"}
    out["inputs"] = json.loads(out["inputs"])
    return out


# ---------------------------------------------------------------- the fit stage's results

def read_fit_json(path) -> dict[str, Any]:
    path = Path(path)
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise MachineInputError(f"{path}: no such fit file") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise MachineInputError(f"{path}: not valid JSON: {exc}") from None

    def need(obj, key, kind, where):
        if not isinstance(obj, dict) or key not in obj or not isinstance(obj[key], kind):
            raise MachineInputError(f"{path}: {where}{key}: missing or not a {kind.__name__}")
        return obj[key]

    for key, kind in (("component", str), ("family", str), ("created", str),
                      ("washlab_version", str), ("inputs", list), ("models", dict)):
        need(doc, key, kind, "")
    for i, item in enumerate(doc["inputs"]):
        need(item, "path", str, f"inputs[{i}].")
        need(item, "sha256", str, f"inputs[{i}].")
    if not doc["models"]:
        raise MachineInputError(f"{path}: models: no models in the fit file")
    for name, m in doc["models"].items():
        where = f"models.{name}."
        need(m, "model", str, where)
        need(m, "family", str, where)
        need(m, "params", dict, where)
        for cname, c in (m.get("companions") or {}).items():
            need(c, "model", str, f"{where}companions.{cname}.")
            need(c, "family", str, f"{where}companions.{cname}.")
            need(c, "params", dict, f"{where}companions.{cname}.")
    return doc


def _fit_params(path: Path, where: str, params: dict) -> tuple[dict, dict, dict, dict]:
    values, units, stderr, vary = {}, {}, {}, {}
    for pname, p in params.items():
        if not isinstance(p, dict) or "value" not in p:
            raise MachineInputError(f"{path}: {where}.params.{pname}: expected "
                                    "{\"value\": ..., \"unit\": ..., \"stderr\": ..., \"vary\": ...}")
        value = p["value"]
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise MachineInputError(f"{path}: {where}.params.{pname}: value {value!r} is not a finite number")
        values[pname] = float(value)
        if "unit" in p:
            units[pname] = str(p["unit"])
        stderr[pname] = p.get("stderr")
        vary[pname] = p.get("vary")
    return values, units, stderr, vary


def add_fit(db_path, fit_path) -> dict[str, Any]:
    """Add every model of a fit file (and the models fitted with it, such as the strut
    spring) as records, in one transaction; the summary lists the new record ids. A fit
    file already added (same sha256) adds nothing and names the records it gave."""

    fit_path = Path(fit_path)
    doc = read_fit_json(fit_path)
    sha = sha256_file(fit_path)
    added = []
    with open_db(db_path) as conn, transaction(conn):
        seen = conn.execute("SELECT id FROM runs WHERE kind = 'fit' AND source_sha256 = ? ORDER BY id",
                            (sha,)).fetchone()
        if seen is not None:  # the same results again: keep one copy of the history
            records = [{"id": r.id, "label": r.label, "family": r.family, "model": r.model,
                        "E_M": r.errors.get("E_M")} for r in _run_records(conn, seen[0])]
            return {"db": str(db_path), "fit": str(fit_path), "sha256": sha, "run": seen[0],
                    "component": doc["component"], "records": records, "unchanged": True}
        run_id = add_run(conn, kind="fit", source=str(fit_path), source_sha256=sha,
                         created=doc["created"], version=doc["washlab_version"], inputs=doc["inputs"])
        for name, m in doc["models"].items():
            where = f"models.{name}"
            values, units, stderr, vary = _fit_params(fit_path, where, m["params"])
            extra = {k: m[k] for k in ("equation", "correlations", "nfev", "success", "message",
                                       "rig_params") if k in m}
            extra["component"] = doc["component"]
            try:
                rid = add_record(conn, run_id=run_id, family=m["family"], model=m["model"],
                                 params=values, units=units, stderr=stderr, vary=vary,
                                 provenance=f"fit {fit_path.name} ({doc['component']}, {name}), run {run_id}",
                                 label=name, errors=m.get("errors") or {}, extra=extra)
            except MachineInputError as exc:
                raise MachineInputError(f"{fit_path}: {where}: {exc}") from None
            added.append({"id": rid, "label": name, "family": m["family"], "model": m["model"],
                          "E_M": (m.get("errors") or {}).get("E_M"), "success": m.get("success")})
            for cname, c in (m.get("companions") or {}).items():
                cwhere = f"{where}.companions.{cname}"
                cvalues, cunits, cstderr, cvary = _fit_params(fit_path, cwhere, c["params"])
                try:
                    cid = add_record(conn, run_id=run_id, family=c["family"], model=c["model"],
                                     params=cvalues, units=cunits, stderr=cstderr, vary=cvary,
                                     provenance=f"fit {fit_path.name} ({doc['component']}, {name}, "
                                                f"fitted with it), run {run_id}",
                                     label=f"{name}/{cname}", errors={},
                                     extra={"companion_of": rid, "component": doc["component"]})
                except MachineInputError as exc:
                    raise MachineInputError(f"{fit_path}: {cwhere}: {exc}") from None
                added.append({"id": cid, "label": f"{name}/{cname}", "family": c["family"],
                              "model": c["model"], "E_M": None, "companion_of": rid})
    return {"db": str(db_path), "fit": str(fit_path), "sha256": sha, "run": run_id,
            "component": doc["component"], "records": added, "unchanged": False}


def _run_records(conn: sqlite3.Connection, run_id: int) -> list[Record]:
    return [get_record(conn, r[0]) for r in
            conn.execute("SELECT id FROM records WHERE run_id = ? ORDER BY id", (run_id,))]
