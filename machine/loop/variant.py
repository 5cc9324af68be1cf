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

`washlab.machine.database.variants.resolve` returns a variant with effects as an
`AugmentedSpec` (a MachineSpec with `loop_effects`), the machine effects applied:

- housing_mode: every foot carries the housing through a flexible corner
  (washlab.machine.forces.corner.with_housing_corners), so simulate, validate
  and eigen all run the flexible housing;
- extra_unbalance: a point mass on the drum. Stored as the loop fitted it (mass, angle
  from the recording's declared unbalance in its direction of rotation) and as an
  absolute position (global, drum angle 0). Any scenario's unbalance becomes the
  resultant of its declared unbalance and the extra mass (`scenario_with_effects`: the
  first moment about the drum axis kept, at the declared unbalance's radius and axial
  position; on the loop's own recording this is exactly the loop's own augmented
  scenario). Table 4's unbalance body (the standstill linearisation of `washlab eigen`)
  becomes the same resultant.

Sensor effects (gain, delay, crosstalk of one channel's measuring chain) are not the
machine: they are calibration records. `washlab simulate` writes the machine's own
signals without them; `washlab validate` applies them to the simulated channels before
comparing (`recording_with_sensors`: the forward sensor model, what the rig's chain
would have shown, as the loop compares), never to the measured ones (inverting a delay
or crosstalk on noisy measured data would amplify its noise).
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np

from washlab.machine.errors import MachineInputError
from washlab.machine.model.spec import Body, MachineSpec

LEVELS = ("machine", "sensor")


@dataclass(frozen=True)
class LoopEffect:
    """One accepted effect of a variant, as resolve reads it from its record."""

    effect: str                      # candidate name (washlab.machine.loop.candidates)
    level: str                       # "machine" or "sensor"
    target: dict                     # {} or {"channel": ...} or {"channel": ..., "source": ...}
    params: dict                     # SI values
    record_id: int | None = None
    label: str = ""
    extra: dict = field(default_factory=dict)


@dataclass
class AugmentedSpec(MachineSpec):
    """A MachineSpec whose variant carries machine-level loop effects (machine effects
    already applied to bodies and components; sensor effects for the validate stage)."""

    loop_effects: tuple = ()


def effects_of(spec) -> tuple:
    return tuple(getattr(spec, "loop_effects", ()) or ())


# ---------------------------------------------------------------- applying effects

def _perp(v: np.ndarray, d: np.ndarray) -> np.ndarray:
    return v - float(v @ d) * d


def resultant_unbalance(centre, axis, mass: float, position, extras) -> tuple[float, np.ndarray]:
    """(mass, position) of one unbalance equivalent to `mass` at `position` plus the extra
    masses `extras` [(m, position)], all global at drum angle 0: the first moment about
    the drum axis (through `centre` along `axis`) kept, at the declared mass's radius and
    axial position (the form the loop fits); with no declared mass, a single extra mass
    as it is."""
    c = np.asarray(centre, float)
    d = np.asarray(axis, float) / np.linalg.norm(axis)
    u = np.asarray(position, float) - c
    moment = float(mass) * _perp(u, d)
    for m_e, r_e in extras:
        moment = moment + float(m_e) * _perp(np.asarray(r_e, float) - c, d)
    radius = float(np.linalg.norm(_perp(u, d)))
    if mass > 0.0 and radius > 0.0:
        size = float(np.linalg.norm(moment))
        if size == 0.0:
            return 0.0, np.asarray(position, float)
        return size / radius, c + float(u @ d) * d + radius * moment / size
    if len(extras) == 1:
        return float(extras[0][0]), np.asarray(extras[0][1], float)
    total = sum(float(m) for m, _ in extras)
    if total <= 0.0:
        return 0.0, np.asarray(position, float)
    first = sum(float(m) * (np.asarray(r, float) - c) for m, r in extras)
    return total, c + first / total


def _extra_masses(spec) -> list[tuple[float, np.ndarray]]:
    out = []
    for e in effects_of(spec):
        if e.effect == "extra_unbalance":
            out.append((float(e.extra["extra_mass_kg"]), np.asarray(e.extra["extra_position_m"], float)))
    return out


def augment(spec: MachineSpec, effects: list[LoopEffect]) -> AugmentedSpec:
    """`spec` with the machine effects of `effects` applied (module docstring)."""
    from washlab.machine.forces.corner import with_housing_corners

    out = AugmentedSpec(**{f.name: getattr(spec, f.name) for f in dataclasses.fields(MachineSpec)},
                        loop_effects=tuple(effects))
    for e in effects:
        if e.level not in LEVELS:
            raise MachineInputError(f"loop effect record {e.record_id}: level '{e.level}' is not one of "
                                    f"{', '.join(LEVELS)}")
        if e.effect == "housing_mode":
            out = with_housing_corners(out, e.params["k_c"], e.params["c_c"], name=out.name)
        elif e.effect == "extra_unbalance":
            for key in ("extra_mass_kg", "extra_position_m", "axis"):
                if key not in e.extra:
                    raise MachineInputError(f"loop effect record {e.record_id} (extra_unbalance) lacks "
                                            f"'{key}' in its extra data")
    extras = _extra_masses(out)
    if extras:
        ub = out.bodies["unbalance"]
        m, pos = resultant_unbalance(out.bodies["drum"].com, _axis(out), ub.mass, ub.com, extras)
        bodies = dict(out.bodies)
        bodies["unbalance"] = Body(ub.name, m, ub.inertia, tuple(float(x) for x in pos), ub.orientation,
                                   f"{ub.source} + the machine-level loop's extra unbalance")
        out = dataclasses.replace(out, bodies=bodies)
    return out


def _axis(spec) -> tuple:
    for e in effects_of(spec):
        if e.effect == "extra_unbalance":
            return tuple(e.extra["axis"])
    return (0.0, -1.0, 0.0)


def scenario_with_effects(spec, scenario):
    """The scenario's unbalance combined with the variant's extra unbalance (unchanged
    for a spec without one)."""
    extras = _extra_masses(spec)
    if not extras:
        return scenario
    m, pos = resultant_unbalance(spec.bodies["drum"].com, scenario.axis, scenario.unbalance_mass,
                                 scenario.unbalance_position, extras)
    return dataclasses.replace(scenario, unbalance_mass=float(m), unbalance_position=np.asarray(pos, float))


def signals_with_sensors(effects, t: np.ndarray, signals: dict) -> dict:
    """Simulated signals {channel: values on the grid t} seen through the sensor effects
    (the registry's own sensor models, in the order accepted)."""
    from washlab.machine.loop.candidates import CANDIDATES

    out = dict(signals)
    for e in effects:
        if e.level != "sensor":
            continue
        missing = [c for c in e.target.values() if c not in out]
        if missing:
            raise MachineInputError(f"loop effect {e.label or e.effect} (record {e.record_id}) acts on "
                                    f"{', '.join(missing)}, which the simulation lacks")
        ctx = SimpleNamespace(base=out, pair=SimpleNamespace(t=t))
        out = CANDIDATES[e.effect].apply(ctx, e.params, e.target, sim=out)
    return out


def recording_with_sensors(spec, rec):
    """A simulated Recording with the variant's sensor effects applied to its channels
    (the same Recording when there are none)."""
    effects = [e for e in effects_of(spec) if e.level == "sensor"]
    if not effects:
        return rec
    names = sorted({c for e in effects for c in e.target.values()})
    missing = [c for c in names if c not in rec.signals]
    if missing:
        raise MachineInputError(f"machine '{spec.name}': its sensor effects act on {', '.join(missing)}, "
                                "which the simulation does not write")
    rates = {rec.signals[c].rate for c in names}
    n = {rec.signals[c].values.size for c in names}
    if len(rates) != 1 or len(n) != 1:
        raise MachineInputError(f"machine '{spec.name}': the channels of its sensor effects are not on one grid")
    first = rec.signals[names[0]]
    t = first.t0 + np.arange(first.values.size) / first.rate
    new = signals_with_sensors(effects, t, {c: np.asarray(rec.signals[c].values, float) for c in names})
    signals = dict(rec.signals)
    for c in names:
        signals[c] = dataclasses.replace(rec.signals[c], values=new[c])
    return dataclasses.replace(rec, signals=signals)


# ---------------------------------------------------------------- writing the variant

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
        from washlab.machine.parts.spinning import rotation_about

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
    if e["effect"] == "housing_mode" and "housing_frequencies_hz" in e:
        extra["housing_frequencies_hz"] = e["housing_frequencies_hz"]
    return extra


def check_new_variant(db_path, base: str, name: str | None) -> None:
    """Before the loop runs: the database and the base variant exist and resolve, and an
    explicitly named new variant does not exist yet (MachineInputError otherwise)."""
    from washlab.machine.database.connection import open_db
    from washlab.machine.database.variants import _variant_row, resolve

    if not Path(db_path).exists():
        raise MachineInputError(f"{db_path}: no parameter database here")
    with open_db(db_path) as conn:
        resolve(conn, base)
        if name is not None:
            if not name.strip():
                raise MachineInputError("--variant-name: a variant needs a non-empty name")
            try:
                _variant_row(conn, name)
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
    from washlab.machine.database.connection import now_utc, open_db, transaction
    from washlab.machine.database.records import LOOP_EFFECT_FAMILY, add_record, add_run
    from washlab.machine.database.variants import _insert_variant, _variant_row, assignments, variant_effects
    from washlab.rigs.fileio import sha256_file, washlab_version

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
        base_row = _variant_row(conn, base)
        base_slots = assignments(conn, base)
        base_effects = variant_effects(conn, base)
        for candidate_name in (new_name, f"{new_name}-{digest(base, wanted)}"):
            if conn.execute("SELECT 1 FROM variants WHERE name = ?", (candidate_name,)).fetchone() is None:
                new_name = candidate_name
                break
            row = _variant_row(conn, candidate_name)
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
        vid = _insert_variant(conn, new_name, base, note, base_row["geometry_id"], base_slots,
                              effects=[r.id for r in base_effects] + ids)
    return {"db": str(db_path), "variant": new_name, "id": vid, "base": base, "unchanged": False,
            "run": run_id, "records": ids}
