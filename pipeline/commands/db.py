"""`washlab db`: the parameter database (machine/db*.py) from the command line.

    washlab db init
    washlab db import [data/machines/paper.toml] [--variant NAME]
    washlab db add-fit fits/strut.fit.json
    washlab db show [--variant NAME | --record ID]
    washlab db diff paper prototype
    washlab db export paper --out build/paper.toml
    washlab db variant create proto --from paper --set strut_LF.damper=31
    washlab db variant list

Every command takes --db (default build/params.db) and --json.
"""
from __future__ import annotations

from pathlib import Path

import click

from washlab.pipeline.cli import emit, json_option, stage
from washlab.machine.database.connection import init_db
from washlab.machine.database.variants import import_machine, list_variants, variant_table, diff_variants, create_variant
from washlab.machine.model.spec import PAPER_MACHINE
from washlab.machine.database.records import get_record, get_run, list_records
from washlab.machine.database import connection as dbm
from washlab.machine.database.export import export_variant
from washlab.pipeline.stages.db import add_fits



# a record's error measures as stored (fractions, metres) -> as every summary prints them
_FRACTIONS = ("E_M", "E_E", "loo_E_M")    # a component fit's Eq. (19)-(20): in %
_METRES = ("E_M_before", "E_M_after")     # the machine's E_M of a validation record: in mm


def error_text(name: str, value: float) -> str:
    """"E_M 5.54 %" for a component model's fraction, "E_M_after 8.83 mm" for a machine's."""
    if name in _FRACTIONS:
        return f"{name} {100 * value:.3g} %"
    if name in _METRES:
        return f"{name} {1e3 * value:.3g} mm"
    return f"{name} = {value:.4g}"


def db_option(fn):
    return click.option("--db", "db_path", type=click.Path(dir_okay=False, path_type=Path),
                        default=Path("build/params.db"), show_default=True,
                        help="The parameter database (SQLite).")(fn)


@click.group()
def db() -> None:
    """Parameter database: model records with provenance, machine variants."""


@db.command("init")
@db_option
@json_option
@stage
def init(db_path: Path, as_json: bool) -> None:
    """Create the database, or migrate an existing one to the current schema."""

    s = init_db(db_path)
    emit(s, as_json, lambda s: (f"{'created' if s['created'] else 'opened'} {s['db']}: schema version "
                                f"{s['schema_version']} (was {s['schema_version_before']}), "
                                f"{s['counts']['records']} records, {s['counts']['variants']} variants"))


@db.command("import")
@click.argument("machine_file", required=False, type=click.Path(dir_okay=False, path_type=Path))
@click.option("--variant", default=None, help="Variant name (default: the file's [machine] name).")
@db_option
@json_option
@stage
def import_(machine_file: Path | None, variant: str | None, db_path: Path, as_json: bool) -> None:
    """Load a machine file (default: the paper's, data/machines/paper.toml) as a variant."""

    init_db(db_path)
    s = import_machine(db_path, machine_file or PAPER_MACHINE, variant=variant)

    def text(s):
        if s["unchanged"]:
            return f"variant '{s['variant']}' already holds {s['file']}: nothing changed"
        return (f"imported {s['file']} as variant '{s['variant']}': {s['records']} records for its "
                f"slots, {s['library']} further records, run {s['run']}"
                + (f", {len(s['loop_effects'])} loop effect(s) (records {', '.join(map(str, s['loop_effects']))})"
                   if s["loop_effects"] else ""))
    emit(s, as_json, text)


@db.command("add-fit")
@click.argument("fit_files", nargs=-1, required=True, type=click.Path(dir_okay=False, path_type=Path))
@db_option
@json_option
@stage
def add_fit_cmd(fit_files: tuple[Path, ...], db_path: Path, as_json: bool) -> None:
    """Add the models of fit-stage results (fits/<component>.fit.json) as new records."""

    runs = add_fits(db_path, list(fit_files))
    s = {"db": str(db_path), "runs": runs,
         "records": sum(len(r["records"]) for r in runs if not r["unchanged"])}

    def text(s):
        lines = []
        for r in s["runs"]:
            again = ": already in the database, nothing added" if r["unchanged"] else ""
            lines.append(f"{r['fit']} (run {r['run']}, {r['component']}){again}:")
            for rec in r["records"]:
                em = "" if rec.get("E_M") is None else f"  {error_text('E_M', rec['E_M'])}"
                lines.append(f"  record {rec['id']:>4}  {rec['family']}/{rec['model']}  [{rec['label']}]{em}")
        return "\n".join(lines)
    emit(s, as_json, text)


@db.command("show")
@click.option("--variant", default=None, help="Show the slots of this variant.")
@click.option("--record", "record_id", type=click.IntRange(min=1), default=None,
              help="Show this record in full.")
@db_option
@json_option
@stage
def show(variant: str | None, record_id: int | None, db_path: Path, as_json: bool) -> None:
    """The database in brief, one variant's slots, or one record with its provenance."""

    if record_id is not None:
        with dbm.open_db(db_path) as conn:
            r = get_record(conn, record_id)
            s = r.summary() | {"run_detail": get_run(conn, r.run_id)}
        emit(s, as_json, _record_text)
    elif variant is not None:
        s = variant_table(db_path, variant)
        emit(s, as_json, _variant_text)
    else:
        with dbm.open_db(db_path) as conn:
            records = [{"id": r.id, "family": r.family, "model": r.model, "label": r.label,
                        "provenance": r.provenance, "E_M": r.errors.get("E_M")} for r in list_records(conn)]
            version = dbm.schema_version(conn)
        s = {"db": str(db_path), "schema_version": version, "records": records,
             "variants": list_variants(db_path)}
        emit(s, as_json, _db_text)


def _db_text(s) -> str:
    lines = [f"{s['db']}: schema version {s['schema_version']}, {len(s['records'])} records"]
    for r in s["records"]:
        em = "" if r["E_M"] is None else f"  {error_text('E_M', r['E_M'])}"
        lines.append(f"  {r['id']:>4}  {r['family']}/{r['model']:<14} {r['provenance']}{em}")
    lines.append(f"{len(s['variants'])} variants:")
    for v in s["variants"]:
        lines.append(f"  {v['name']}  (from {v['parent'] or '-'}; {v['empty_slots']} empty slots)")
    return "\n".join(lines)


def _variant_text(s) -> str:
    lines = [f"variant '{s['variant']}' (from {s['parent'] or '-'}, created {s['created']})"]
    for slot, r in s["slots"].items():
        lines.append(f"  {slot:<24} " + ("(empty)" if r is None else
                                          f"record {r['id']:>4}  {r['model']:<14} {r['provenance']}"))
    return "\n".join(lines)


def _record_text(s) -> str:
    run = s["run_detail"]
    lines = [f"record {s['id']}: {s['family']}/{s['model']} [{s['label']}]",
             f"  provenance: {s['provenance']}",
             f"  run {run['id']}: {run['kind']} {run['source']} (sha256 {run['source_sha256'][:16]}...), "
             f"created {run['created']}, washlab {run['washlab_version']}"]
    for i in run["inputs"]:
        lines.append(f"    input {i.get('path')}  sha256 {str(i.get('sha256'))[:16]}...")
    for name, p in s["params"].items():
        se = "" if p["stderr"] is None else f" +- {p['stderr']:.4g}"
        lines.append(f"  {name:<8} = {p['value']:.6g}{se} {p['unit']}")
    for k, v in s["errors"].items():
        if isinstance(v, (int, float)):
            lines.append(f"  {error_text(k, v)}")
    return "\n".join(lines)


@db.command("diff")
@click.argument("variant_a")
@click.argument("variant_b")
@click.option("--all", "show_all", is_flag=True, help="Also list the slots where they agree.")
@db_option
@json_option
@stage
def diff(variant_a: str, variant_b: str, show_all: bool, db_path: Path, as_json: bool) -> None:
    """Two variants side by side, slot by slot."""

    s = diff_variants(db_path, variant_a, variant_b)

    def cell(r):
        return "(empty)" if r is None else f"{r['id']:>4} {r['model']}"

    def text(s):
        lines = [f"{'slot':<24} {s['a']:<28} {s['b']:<28}"]
        for row in s["rows"]:
            if row["same"] and not show_all:
                continue
            mark = "  " if row["same"] else "* "
            changed = (f"  ({', '.join(row['changed_params'])})" if row["changed_params"]
                       else "  (other model)" if row["other_model"] else "")
            lines.append(f"{mark}{row['slot']:<22} {cell(row['a']):<28} {cell(row['b']):<28}{changed}")
        lines.append(f"{len(s['differing_slots'])} slot(s) differ; geometry "
                     f"{'shared' if s['same_geometry'] else 'differs'}")
        return "\n".join(lines)
    emit(s, as_json, text)


@db.command("export")
@click.argument("variant")
@click.option("--out", "out_path", required=True, type=click.Path(dir_okay=False, path_type=Path),
              help="Output file (.toml or .json).")
@click.option("--format", "fmt", type=click.Choice(["toml", "json"]), default=None,
              help="Output format (default: from the file suffix).")
@db_option
@json_option
@stage
def export(variant: str, out_path: Path, fmt: str | None, db_path: Path, as_json: bool) -> None:
    """Write a variant as a machine file (TOML, SI) or as JSON with full provenance."""

    s = export_variant(db_path, variant, out_path, fmt)
    emit(s, as_json, lambda s: f"wrote variant '{s['variant']}' to {s['out']} ({s['format']}, "
                               f"{s['records']} records" + (f", {s['loop_effects']} loop effect(s)"
                                                           if s["loop_effects"] else "") + ")")


@db.group("variant")
def variant() -> None:
    """Machine variants: one record per slot."""


def _parse_sets(sets: tuple[str, ...]) -> dict[str, int]:
    out = {}
    for item in sets:
        slot, sep, rid = item.partition("=")
        if not sep or not slot or not rid.strip().isdigit():
            raise click.BadParameter(f"'{item}': expected SLOT=RECORD_ID, e.g. strut_LF.damper=12",
                                     param_hint="--set")
        if slot in out:
            raise click.BadParameter(f"slot '{slot}' set twice", param_hint="--set")
        out[slot] = int(rid)
    return out


@variant.command("create")
@click.argument("name")
@click.option("--from", "from_variant", default=None, help="Start from this variant's records and geometry.")
@click.option("--set", "sets", multiple=True, metavar="SLOT=RECORD", help="Point SLOT at record RECORD.")
@click.option("--note", default="", help="What this variant is.")
@db_option
@json_option
@stage
def variant_create(name: str, from_variant: str | None, sets: tuple[str, ...], note: str,
                   db_path: Path, as_json: bool) -> None:
    """Create variant NAME (variants never change; make a new one to change a machine)."""

    s = create_variant(db_path, name, from_variant=from_variant, sets=_parse_sets(sets), note=note)

    def text(s):
        line = (f"created variant '{s['variant']}'" + (f" from '{s['from']}'" if s["from"] else "")
                + "".join(f"\n  {k} = record {v}" for k, v in s["set"].items()))
        if s["empty_slots"]:
            line += f"\n  {len(s['empty_slots'])} empty slot(s): cannot be assembled until filled"
        return line
    emit(s, as_json, text)


@variant.command("list")
@db_option
@json_option
@stage
def variant_list(db_path: Path, as_json: bool) -> None:
    """The variants with their parents and empty slots."""

    s = {"db": str(db_path), "variants": list_variants(db_path)}
    emit(s, as_json, lambda s: "\n".join(
        [f"{len(s['variants'])} variant(s)"]
        + [f"  {v['name']:<20} from {v['parent'] or '-':<12} {v['empty_slots']} empty slots  {v['note']}"
           for v in s["variants"]]))
