"""The db stage of the chain: fit results and the paper's machine into the database.

`run_db(db_path, out_dir, fit_files=...)` creates or migrates the database, imports the
machine file as its variant (unchanged on a re-run), adds every fit file's models as
records (a fit file already added adds nothing), and writes, for the report and for
people, `out_dir/summary.json` (every variant's slots: record, model, provenance, E_M)
and `out_dir/<variant>.toml` (each complete variant as a machine file, SI).
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from washlab.machine.database.connection import init_db
from washlab.machine.database.export import export_variant
from washlab.rigs.fileio import write_text_atomic
from washlab.rigs.names import safe_name
from washlab.machine.database.records import add_fit
from washlab.machine.database.variants import import_machine, list_variants, variant_table
from washlab.machine.model.spec import PAPER_MACHINE


def run_db(db_path, out_dir, *, machine_file=PAPER_MACHINE, fit_files=(), variant: str | None = None
           ) -> dict[str, Any]:
    db_path, out_dir = Path(db_path), Path(out_dir)
    init = init_db(db_path)
    imported = import_machine(db_path, machine_file, variant=variant)
    fits = [add_fit(db_path, f) for f in fit_files]
    tables, exported = _variants(db_path, out_dir)
    summary = {"db": str(db_path), "schema_version": init["schema_version"],
               "machine_file": str(machine_file), "variant": imported["variant"],
               "imported": not imported["unchanged"],
               "fits": [{"fit": f["fit"], "run": f["run"], "added": not f["unchanged"],
                         "records": [r["id"] for r in f["records"]]} for f in fits],
               "variants": tables, "exported": exported}
    write_text_atomic(out_dir / "summary.json", json.dumps(summary, indent=1) + "\n")
    return summary


def refresh_variants(db_path, out_dir, summary: dict[str, Any]) -> dict[str, Any]:
    """`summary` (run_db's) with the variants as the database holds them now, each complete
    one exported again and summary.json rewritten: after a variant was made from the fits
    (washlab run's fitted-<hash>), which run_db, run before, could not list."""
    tables, exported = _variants(Path(db_path), Path(out_dir))
    summary = {**summary, "variants": tables, "exported": exported}
    write_text_atomic(Path(out_dir) / "summary.json", json.dumps(summary, indent=1) + "\n")
    return summary


def _variants(db_path: Path, out_dir: Path) -> tuple[dict[str, Any], list[str]]:
    """Every variant's slots (record, model, provenance, E_M) and the machine files of the
    complete ones, exported into out_dir as <variant>.toml."""
    tables, exported = {}, []
    for v in list_variants(db_path):
        t = variant_table(db_path, v["name"])
        tables[v["name"]] = {slot: None if r is None else
                             {"record": r["id"], "model": f"{r['family']}/{r['model']}",
                              "provenance": r["provenance"], "E_M": r["E_M"]}
                             for slot, r in t["slots"].items()}
        if v["empty_slots"] == 0 and v["has_geometry"]:
            file_name = f"{safe_name(v['name'], 'variant', db_path)}.toml"   # a name made before the check
            exported.append(export_variant(db_path, v["name"], out_dir / file_name)["out"])
    return tables, exported
