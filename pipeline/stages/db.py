"""The db stage of `washlab run`: the machine file and the run's fits into params.db, and
the variant the later stages use exported as db/machine.toml.

`run_db(db_path, out_dir, machine_file=..., fit_files=..., base_variant=..., strut_damper=...,
foot=...)` loads the machine file as its variant and the fits as records
(washlab.machine.database.stage.run_db, which writes <out>/summary.json), makes from the
base variant the variant `fitted-<hash>` with the chosen fitted records in its slots
(washlab.machine.database.merge.fitted_variant), exports the chosen variant to
<out>/machine.toml and writes <out>/chain.json (which variant the run uses).

Every fit file is checked against its checksum (rigs/checksums.py) before anything goes
into the database (`check_fit_file`; `add_fits` is `washlab db add-fit`): a fit edited by
hand or damaged is refused naming the file, one written before checksums is added with a
warning.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

from washlab.machine.database import stage as database_stage
from washlab.machine.database.connection import open_db
from washlab.machine.database.export import export_variant
from washlab.machine.database.merge import fitted_variant
from washlab.machine.database.records import add_fit, get_record, read_fit_json
from washlab.pipeline.errors import PipelineInputError
from washlab.rigs.checksums import verify_checksum
from washlab.rigs.fileio import write_json_atomic

STRUTS = ("LF", "LB", "RF", "RB")


def run_db(db_path: Path, out_dir: Path, *, machine_file: Path, fit_files: list[Path],
           base_variant: str, strut_damper: str, foot: str) -> dict[str, Any]:
    """Fill the database and choose the run's variant (see module); returns chain.json's
    content. strut_damper, foot: the model (or record label) for those slots, or "best"."""
    params = {"base_variant": base_variant, "strut_damper": strut_damper, "foot": foot}
    for fit_file in fit_files:
        check_fit_file(fit_file)
    summary = database_stage.run_db(db_path, out_dir, machine_file=machine_file,
                                    fit_files=fit_files)
    slots = fitted_slots(summary["fits"], db_path, params)
    chosen = base_variant
    made = None
    if slots:
        made = fitted_variant(db_path, base=base_variant, fitted=slots)
        chosen = made["variant"]
        database_stage.refresh_variants(db_path, out_dir, summary)   # db/ lists and exports it too
    export_variant(db_path, chosen, out_dir / "machine.toml")
    info = {"variant": chosen, "base_variant": base_variant,
            "fitted_slots": sorted(slots), "created": bool(made and made["created"])}
    write_json_atomic(out_dir / "chain.json", info)
    return info


def check_fit_file(path: Path) -> dict[str, Any]:
    """The fit document at `path`, its structure (the database's reader) and then its
    checksum checked: a ChecksumMismatch (exit 2) naming the file if it was edited."""
    doc = read_fit_json(path)
    verify_checksum(doc, path, "washlab fit")
    return doc


def add_fits(db_path: Path, fit_files: list[Path]) -> list[dict[str, Any]]:
    """`washlab db add-fit`: each fit file checked (all before any is added), then added
    as records; the database's summary of each."""
    for fit_file in fit_files:
        check_fit_file(fit_file)
    return [add_fit(db_path, f) for f in fit_files]


def fitted_slots(fit_summaries: list[dict], db_path: Path, params: dict) -> dict[str, int]:
    """slot -> record id: the chosen strut damper and its spring, the chosen foot, bushings."""

    slots: dict[str, int] = {}
    for entry in fit_summaries:
        with open_db(db_path) as conn:
            records = [get_record(conn, rid) for rid in entry["records"]]
        main = [r for r in records if "companion_of" not in r.extra]
        if not main:
            continue
        fill = SLOTS_OF_FAMILY.get(main[0].family)
        if fill is not None:
            slots.update(fill(main, records, params))
    return slots


def _damper_slots(main: list, records: list, params: dict) -> dict[str, int]:
    """The chosen strut damper and the spring fitted with it, in all four struts."""
    damper = _choose(main, params["strut_damper"], "strut damper")
    # a specimen declared without a spring was fitted without one: the struts keep theirs
    spring = next((r for r in records if r.extra.get("companion_of") == damper.id), None)
    slots: dict[str, int] = {}
    for s in STRUTS:
        slots[f"strut_{s}.damper"] = damper.id
        if spring is not None:
            slots[f"strut_{s}.spring"] = spring.id
    return slots


def _foot_slots(main: list, records: list, params: dict) -> dict[str, int]:
    """The chosen foot model under all four feet."""
    foot = _choose(main, params["foot"], "foot")
    return {f"foot_{s}": foot.id for s in STRUTS}


def _bushing_slots(main: list, records: list, params: dict) -> dict[str, int]:
    """Each bushing type's fit (bushing_upper, bushing_lower) in all four struts."""
    slots: dict[str, int] = {}
    for r in main:
        where = r.label.removeprefix("bushing_")     # bushing_upper / bushing_lower
        if where in ("upper", "lower"):
            slots.update({f"strut_{s}.bushing_{where}": r.id for s in STRUTS})
    return slots


# the slots a fit of each family fills (a family not here fills none)
SLOTS_OF_FAMILY = {"strut_damper": _damper_slots, "foot": _foot_slots, "bushing": _bushing_slots}


def _choose(records, wanted: str, what: str):
    if wanted == "best":
        return min(records, key=lambda r: r.errors.get("E_M", float("inf")))
    for r in records:
        if r.label == wanted or r.model == wanted:
            return r
    raise PipelineInputError(f"pipeline file: [db] {what} model '{wanted}' was not fitted; "
                             f"fitted: {', '.join(r.label for r in records)}")
