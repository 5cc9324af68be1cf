"""A machine variant from fitted component records, completed from a base variant.

A component rig measures only some of a model's parameters: the foot rig the vertical
ones, the bushing rig the static stiffness. The fit holds the rest at the table's
defaults, which are not values anyone measured. `fitted_variant` therefore assigns, per
slot, a record whose measured (varied) parameters come from the fit and whose held
parameters come from the base variant's record of the same model (the paper's tables),
and records both origins in its provenance. Where the base record is of another model,
the fit record is used as it is.

Variants are append-only; the variant is named after what it holds
(`<prefix>-<hash of the assignments>`), so a re-run with the same fits reuses it and a
run with new fits makes a new one.
"""
from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping
from typing import Any

from washlab.machine.database.connection import now_utc, open_db, transaction
from washlab.rigs.fileio import washlab_version
from washlab.machine.database.records import add_record, add_run, get_record
from washlab.machine.database.variants import add_variant, assignments, list_variants
from washlab.machine.errors import MachineInputError


def fitted_variant(db_path, *, base: str, fitted: Mapping[str, int], prefix: str = "fitted",
                   note: str = "") -> dict[str, Any]:
    """The variant `base` with each slot of `fitted` (slot -> fit record id) replaced."""
    with open_db(db_path) as conn:
        base_ids = assignments(conn, base)
        unknown = sorted(set(fitted) - set(base_ids))
        if unknown:
            raise MachineInputError(f"unknown slot(s) {', '.join(unknown)}")
        plan = {slot: _merge_plan(get_record(conn, rid), _maybe(conn, base_ids[slot]))
                for slot, rid in fitted.items()}
    digest = hashlib.sha256(json.dumps({"base": base, "plan": plan}, sort_keys=True,
                                       default=str).encode()).hexdigest()[:10]
    name = f"{prefix}-{digest}"
    if any(v["name"] == name for v in list_variants(db_path)):
        return {"variant": name, "created": False, "slots": sorted(fitted)}

    sets: dict[str, int] = {}
    with open_db(db_path) as conn, transaction(conn):
        made: dict[str, int] = {}
        run_id = add_run(conn, kind="merge", source=f"variant {base} + fits",
                         source_sha256=digest, created=now_utc(), version=washlab_version(),
                         inputs=[{"record": rid} for rid in sorted(set(fitted.values()))])
        for slot, p in plan.items():
            key = json.dumps(p, sort_keys=True, default=str)
            if key not in made:
                made[key] = p["record"] if p["merged"] is None else add_record(
                    conn, run_id=run_id, provenance=p["provenance"], **p["merged"])
            sets[slot] = made[key]
        # in the same transaction: a run killed between the two left the merged records
        # without their variant, and the rerun stored them a second time
        add_variant(conn, name, from_variant=base, sets=sets,
                    note=note or f"{base} with fitted records in {len(sets)} slots")
    return {"variant": name, "created": True, "slots": sorted(sets), "records": sets}


def _maybe(conn, record_id):
    return None if record_id is None else get_record(conn, record_id)


def _merge_plan(fit, base) -> dict[str, Any]:
    """What to assign: the fit record itself, or a merged record (its spec and provenance)."""
    held = [n for n, p in fit.params.items() if p.vary is False]
    if base is None or base.model != fit.model or base.family != fit.family or not held:
        return {"record": fit.id, "merged": None, "provenance": fit.provenance}
    params = {n: (base.params[n].value if n in held else p.value) for n, p in fit.params.items()}
    stderr = {n: (base.params[n].stderr if n in held else p.stderr) for n, p in fit.params.items()}
    provenance = (f"record {fit.id} ({fit.provenance}) for {', '.join(n for n in params if n not in held)}; "
                  f"record {base.id} ({base.provenance}) for {', '.join(held)}, which the rig "
                  "does not measure")
    return {"record": fit.id, "provenance": provenance, "merged": {
        "family": fit.family, "model": fit.model, "params": params,
        "units": {n: p.unit for n, p in fit.params.items()}, "stderr": stderr,
        "vary": {n: p.vary for n, p in fit.params.items()}, "label": f"{fit.label}+{base.label}",
        "errors": fit.errors, "extra": {"fit_record": fit.id, "base_record": base.id}}}
