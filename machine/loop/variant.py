"""The machine-level loop's augmented model as a database variant.

When the machine-level loop (washlab.machine.loop.search) accepts effects and a
database is given, `write_loop_variant` stores, in one transaction:

- a run of kind "loop": source "washlab loop --recording <file>", its sha256 the
  recording's, its inputs the recording and the loop's summary file;
- one record per accepted effect, family "loop_effect", model = the candidate's name
  (housing_mode, extra_unbalance, sensor_gain, sensor_delay, sensor_crosstalk): the
  candidate's parameters in SI with their standard errors (checked against the
  candidate's table: names, units, bounds); `errors` the loop's E_D/E_F/E_M before and
  after on training and held-out data; `extra` the target (channel, source channel),
  the level (machine or sensor), the scores of every candidate of that round (screening
  gain and score, held-out gain, held-out E_M gain, rank score, reason), the base
  variant, the recording and its sha256, the scenario, and for an extra unbalance the
  extra mass's absolute position (below);
- the variant `<base>+loop:<label>[+<label>...]` (or the name given): a copy of the base
  variant (the same records in every slot, the same geometry, parent = the base) with
  the effect records attached in the order the loop accepted them (table
  variant_effects, schema migration 6). The base variant is not changed; a variant
  derived from an augmented one (`db variant --from`, validate --identify) keeps its
  effects.

The variant resolves to a MachineSpec that carries the effects as records
(washlab.machine.model.effects); washlab.machine.loop.apply applies them.
"""
from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from washlab.machine.database.connection import now_utc, open_db, transaction
from washlab.machine.database.records import LOOP_EFFECT_FAMILY, add_record, add_run
from washlab.machine.database.variants import (assignments, insert_variant, resolve, variant_effects,
                                               variant_row)
from washlab.machine.errors import MachineInputError
from washlab.machine.parts.spinning import rotation_about
from washlab.rigs.fileio import sha256_file, washlab_version


def default_name(base: str, accepted: list[dict]) -> str:
    return f"{base}+loop:" + "+".join(e["label"] for e in accepted)


def _content(effects: list[tuple[str, dict, dict]]) -> list:
    return [[m, {k: target[k] for k in sorted(target)}, {k: float(f"{params[k]:.10g}") for k in sorted(params)}]
            for m, target, params in effects]


def digest(base: str, effects: list[tuple[str, dict, dict]]) -> str:
    return hashlib.sha256(json.dumps([base, _content(effects)], sort_keys=True).encode()).hexdigest()[:8]


def _effect_extra(e: dict, summary: dict, scenario, spec, base: str, recording: str, sha: str,
                  summary_file: str | None) -> dict:
    scores = [{k: c.get(k) for k in ("label", "screening_gain", "screening_score", "held_out_gain",
                                     "held_out_E_M_gain", "rank_score", "reason")}
              for c in summary.get("candidates", []) if c.get("round") == e.get("round")]
    extra = {"label": e["label"], "level": e["level"], "target": dict(e.get("target") or {}),
             "round": e.get("round"), "augments": e.get("augments", ""), "base_variant": base,
             "recording": recording, "recording_sha256": sha, "scenario": getattr(scenario, "name", ""),
             "holdout": summary.get("holdout", ""), "loop_summary": summary_file,
             "held_out_gain": e.get("held_out_gain"), "held_out_E_M_gain": e.get("held_out_E_M_gain"),
             "candidate_scores": scores}
    if e["effect"] == "extra_unbalance":
        c = np.asarray(spec.bodies["drum"].com, float)
        p = np.asarray(scenario.unbalance_position, float)
        R = np.array(rotation_about(scenario.axis, float(e["params"]["angle"]["value"])))
        extra.update({"declared_unbalance": {"mass_kg": float(scenario.unbalance_mass),
                                             "position_m": [float(x) for x in p]},
                      "axis": [float(x) for x in scenario.axis],
                      "extra_mass_kg": float(e["params"]["mass"]["value"]),
                      "extra_position_m": [float(x) for x in c + R @ (p - c)]})
        if "resultant_unbalance" in e:
            extra["resultant_unbalance"] = e["resultant_unbalance"]
    for key in ("uncertainty", "joint_refit", "sequential"):
        # how the standard errors were made; a joint refit's correlations with the other
        # effects and the values forward selection had given
        if e.get(key) is not None:
            extra[key] = e[key]
    if e["effect"] == "housing_mode" and "housing_frequencies_hz" in e:
        extra["housing_frequencies_hz"] = e["housing_frequencies_hz"]
    return extra


def check_new_variant(db_path, base: str, name: str | None) -> None:
    """Before the loop runs: the database and the base variant exist and resolve, and an
    explicitly named new variant does not exist yet (MachineInputError otherwise)."""
    if not Path(db_path).exists():
        raise MachineInputError(f"{db_path}: no parameter database here")
    with open_db(db_path) as conn:
        resolve(conn, base)
        if name is not None:
            if not name.strip():
                raise MachineInputError("--variant-name: a variant needs a non-empty name")
            try:
                variant_row(conn, name)
            except MachineInputError:
                return
            raise MachineInputError(f"{db_path}: variant '{name}' exists already; variants never change: "
                                    "give another --variant-name")


def write_loop_variant(db_path, *, base: str, summary: dict, scenario, spec, recording,
                       name: str | None = None, on_clash: str = "refuse",
                       summary_file: str | None = None) -> dict[str, Any]:
    """Store the loop's accepted effects as records and the augmented variant (module
    docstring), in one transaction. `summary`: the loop's JSON-ready result (its
    "accepted", "candidates", "before", "holdout"); `scenario`: the recording's scenario
    (the declared unbalance); `spec`: the base variant's MachineSpec.

    A variant of that name made by an earlier loop with the same base and the same
    effects (same parameters to 10 digits) is reused ("unchanged"). Otherwise an existing
    name is refused (on_clash="refuse") or suffixed with the effects' digest
    (on_clash="digest", for `washlab run`, whose reruns must not fail on a changed fit)."""
    accepted = summary.get("accepted") or []
    if not accepted:
        raise MachineInputError(f"the machine-level loop accepted no effect ({summary.get('status')}): "
                                "there is no augmented model to store as a variant")
    recording = Path(recording)
    sha = sha256_file(recording)
    wanted = [(e["effect"], dict(e.get("target") or {}), {k: float(p["value"]) for k, p in e["params"].items()})
              for e in accepted]
    new_name = name or default_name(base, accepted)
    inputs = [{"path": str(recording), "sha256": sha}]
    if summary_file and Path(summary_file).exists():
        inputs.append({"path": str(summary_file), "sha256": sha256_file(summary_file)})
    with open_db(db_path) as conn, transaction(conn):
        base_row = variant_row(conn, base)
        base_slots = assignments(conn, base)
        base_effects = variant_effects(conn, base)
        for candidate_name in (new_name, f"{new_name}-{digest(base, wanted)}"):
            if conn.execute("SELECT 1 FROM variants WHERE name = ?", (candidate_name,)).fetchone() is None:
                new_name = candidate_name
                break
            row = variant_row(conn, candidate_name)
            have = [(r.model, r.extra.get("target", {}), r.values())
                    for r in variant_effects(conn, candidate_name)[len(base_effects):]]
            same = (row["parent"] == base and assignments(conn, candidate_name) == base_slots
                    and _content(have) == _content(wanted)
                    and [r.id for r in variant_effects(conn, candidate_name)[:len(base_effects)]]
                    == [r.id for r in base_effects])
            if same:
                return {"db": str(db_path), "variant": candidate_name, "base": base, "unchanged": True,
                        "records": [r.id for r in variant_effects(conn, candidate_name)[len(base_effects):]]}
            if on_clash != "digest":
                raise MachineInputError(f"{db_path}: variant '{candidate_name}' exists already with other "
                                        "effects or another base; variants never change: give another "
                                        "--variant-name")
        else:
            raise MachineInputError(f"{db_path}: variants '{new_name}' and its digest form exist already "
                                    "with other content; give another --variant-name")
        run_id = add_run(conn, kind="loop", source=f"washlab loop --recording {recording}",
                         source_sha256=sha, created=now_utc(), version=washlab_version(), inputs=inputs)
        ids = []
        for e in accepted:
            params = {k: float(p["value"]) for k, p in e["params"].items()}
            stderr = {k: (None if p.get("stderr") is None or not math.isfinite(float(p["stderr"]))
                          else float(p["stderr"])) for k, p in e["params"].items()}
            units = {k: p["unit"] for k, p in e["params"].items() if "unit" in p}
            errors = {"before": summary.get("before"), "after": e.get("errors_after")}
            try:
                rid = add_record(conn, run_id=run_id, family=LOOP_EFFECT_FAMILY, model=e["effect"],
                                 params=params, units=units, stderr=stderr,
                                 provenance=f"washlab loop (machine level) on {recording.name} "
                                            f"(sha256 {sha[:12]}), base variant {base}, run {run_id}",
                                 label=e["label"], errors=errors,
                                 extra=_effect_extra(e, summary, scenario, spec, base, str(recording), sha,
                                                     summary_file))
            except MachineInputError as exc:
                raise MachineInputError(f"{db_path}: loop effect {e['label']}: {exc}") from None
            ids.append(rid)
        note = (f"machine-level loop on {recording.name} (sha256 {sha[:12]}): "
                + ", ".join(e["label"] for e in accepted) + f" added to {base}")
        vid = insert_variant(conn, new_name, base, note, base_row["geometry_id"], base_slots,
                              effects=[r.id for r in base_effects] + ids)
    return {"db": str(db_path), "variant": new_name, "id": vid, "base": base, "unchanged": False,
            "run": run_id, "records": ids}
