"""Report sections filled from the summaries that later stages leave in the build folder.

Each of these stages writes into its own folder; the report reads every *.json summary
and every *.png figure there (and *.csv tables of a study). `stage_section` makes such a
section; the machine and validation sections, which draw their stages' summaries
specially, are pipeline/report/machine_section.py and validation.py.

| section      | folder(s) under <build>      | keys it draws specially                        |
|--------------|------------------------------|------------------------------------------------|
| database     | db/ (and params.db)          | db/summary.json's variants, chain.json         |
| verification | verification/, verify/       | "runs" of the convergence study                |
| loop         | loop/                        | the component and machine loops' summaries     |
| studies      | studies/, study/             | *.csv (first rows)                             |

Any other JSON content is drawn generically: scalars as name-value tables, objects of
objects and lists of objects as tables. Units: SI in the files; the tables convert
displacements to mm where a key says it is one (E_D, disp_*).
"""
from __future__ import annotations

import csv
import sqlite3
from collections.abc import Callable
from pathlib import Path
from typing import Any

from washlab.pipeline.errors import PipelineInputError
from washlab.pipeline.report.html import (
    Section, details, fmt, heading, kv, para, plain, table)
from washlab.pipeline.report.sections import (
    component_order, display, png_blocks, png_files, read_json, rel)
from washlab.pipeline.report.loop_component import component_loop_blocks, is_component_loop
from washlab.pipeline.report.loop_machine import machine_loop_blocks
from washlab.machine.database.variants import list_variants, variant_table

MAX_DEPTH = 3
MAX_TABLE_COLUMNS = 10   # a CSV wider than this and longer than wide is shown transposed
FOLDED_ROWS = 20         # a table longer than this is folded away under a summary line


def _folders(build: Path, names: tuple[str, ...]) -> list[Path]:
    return [build / n for n in names if (build / n).is_dir()]


def stage_section(key: str, title: str, names: tuple[str, ...], caption: str,
                   special: Callable[[dict, Path, Path], list[str]] | None = None,
                   recursive_figures: bool = True,
                   figures: Callable[[Path, Path, list[str]], list[Path]] | None = None,
                   order: Callable[[Path], Any] = str) -> Callable[[Path], Section]:
    """A section of every JSON summary, CSV table and PNG figure under the stage's folders.
    `figures(folder, build, blocks)`: the PNGs still to embed, given the blocks drawn (a
    special drawing may have embedded some beside its numbers). `order`: the sort key of the
    JSON files."""
    def build_section(build: Path) -> Section:
        sec = Section(key, title)
        folders = _folders(build, names)
        if not folders:
            sec.not_run = f"no {' or '.join(n + '/' for n in names)} folder in the build folder"
            return sec
        for folder in folders:
            for path in sorted(folder.rglob("*.json"), key=order):
                doc = read_json(path)
                if special is not None and isinstance(doc, dict):
                    sec.blocks += special(doc, path, build)
                else:
                    sec.blocks.append(heading(rel(path, build), 4))
                    sec.blocks += render_json(doc, "")
            for path in sorted(folder.rglob("*.csv")):
                sec.blocks += _csv_blocks(path, build)
            if figures is not None:
                sec.blocks += png_files(figures(folder, build, sec.blocks), build, caption)
            else:
                sec.blocks += png_blocks(folder, build, caption, recursive=recursive_figures)
        if not sec.blocks:
            sec.not_run = f"{', '.join(rel(f, build) + '/' for f in folders)} holds no results"
        return sec

    return build_section


def _sub(caption: str, key: str) -> str:
    return f"{caption} / {key}" if caption else str(key)


def render_json(doc: Any, caption: str, depth: int = 0) -> list[str]:
    """Generic drawing of a stage summary: scalars in a name-value table, objects of objects
    and lists of objects as tables, each captioned by its key (the file's name is the
    heading above, not repeated in every caption)."""
    if not isinstance(doc, dict):
        if isinstance(doc, list) and doc and all(isinstance(x, dict) for x in doc):
            return [_records_table(doc, caption)]
        return [kv({"value": summary_value(doc)}, caption)]
    blocks = []
    scalars = {k: summary_value(v) for k, v in doc.items() if not isinstance(v, (dict, list))
               or is_numbers(v) or _is_words(v)}
    if scalars:
        blocks.append(kv(scalars, caption))
    for k, v in doc.items():
        if k in scalars:
            continue
        sub = _sub(caption, k)
        if isinstance(v, dict) and v and all(isinstance(x, dict) for x in v.values()):
            if all(x and all(isinstance(y, dict) or y is None for y in x.values())
                   and any(isinstance(y, dict) for y in x.values()) for x in v.values()):
                for n, x in v.items():         # a table per entry (db variants: slot rows,
                    blocks.append(_records_table(  # an empty slot a row of its name only)
                        [{"name": m, **(y or {})} for m, y in x.items()], f"{sub} / {n}"))
            else:
                blocks.append(_records_table([{"name": n, **x} for n, x in v.items()], sub))
        elif isinstance(v, list) and v and all(isinstance(x, dict) for x in v):
            blocks.append(_records_table(v, sub))
        elif isinstance(v, dict) and depth < MAX_DEPTH:
            blocks += render_json(v, sub, depth + 1)
        else:
            blocks.append(kv({k: summary_value(v)}, caption))
    return blocks


def is_numbers(v: Any) -> bool:
    return isinstance(v, list) and all(isinstance(x, (int, float)) and not isinstance(x, bool)
                                       for x in v)


def _is_words(v: Any) -> bool:
    return isinstance(v, list) and all(isinstance(x, str) for x in v)


def summary_value(v: Any) -> Any:
    if is_numbers(v):
        if len(v) <= 8:
            return ", ".join(fmt(x) for x in v)
        return f"{len(v)} values from {fmt(min(v))} to {fmt(max(v))}"
    if isinstance(v, (dict, list)):
        return plain(v)
    return v


def _records_table(records: list[dict], caption: str) -> str:
    columns: list[str] = []
    for r in records:
        for k in r:
            if k not in columns:
                columns.append(k)
    rows = [[summary_value(r.get(c)) for c in columns] for r in records]
    if len(rows) > FOLDED_ROWS:
        return details(f"{caption} ({len(rows)} rows)", [table(columns, rows)])
    return table(columns, rows, caption)


def _number(text: str) -> Any:
    """A CSV cell as a number where it is one, so that it is shown to 4 digits."""
    try:
        return float(text) if text.strip() else text
    except ValueError:
        return text


def _csv_blocks(path: Path, build: Path, limit: int = 60) -> list[str]:
    """A CSV table: numbers to 4 digits; one wider than MAX_TABLE_COLUMNS with fewer rows
    than columns transposed (a column per row of the file), so that it fits the page;
    folded away when long."""
    try:
        with open(path, newline="", encoding="utf-8") as fh:
            rows = list(csv.reader(fh))
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise PipelineInputError(f"{path}: not a readable CSV file ({exc})") from None
    if not rows:
        return [para(f"{rel(path, build)} is empty", "note")]
    head, body = rows[0], [[_number(c) for c in r] for r in rows[1:limit + 1]]
    n = len(rows) - 1
    caption = f"{rel(path, build)} ({n} rows{', first ' + str(limit) if n > limit else ''})"
    if len(head) > MAX_TABLE_COLUMNS and len(body) < len(head):
        cols = [head[0]] + [str(r[0]) if r else "" for r in body]
        t = table(cols, [[h] + [r[i] if i < len(r) else None for r in body]
                         for i, h in enumerate(head[1:], start=1)],
                  caption + ", transposed: a column per row of the file")
    else:
        t = table(head, body, caption)
    if n > FOLDED_ROWS or len(head) > MAX_TABLE_COLUMNS:
        return [details(f"Table {rel(path, build)} ({n} rows, {len(head)} columns)", [t])]
    return [t]


# ----------------------------------------------------------------------------- database

def _db_special(doc: dict, path: Path, build: Path) -> list[str]:
    """db/chain.json and db/summary.json in words and short tables; any other file generically."""
    if path.name == "chain.json" and "variant" in doc:
        slots = doc.get("fitted_slots") or []
        return [para(f"The run assembled variant {doc['variant']}: variant {doc.get('base_variant', '?')} "
                     f"with fitted records in {len(slots)} slots ({', '.join(map(str, slots))})"
                     f"{'' if doc.get('created', True) else '; made by an earlier run'}.")]
    if path.name == "summary.json" and isinstance(doc.get("fits"), list):
        blocks = [para(f"Parameter database {Path(str(doc.get('db', 'params.db'))).name} (schema "
                       f"{doc.get('schema_version', '?')}); the paper's machine "
                       f"{'imported' if doc.get('imported') else 'already there'} as variant "
                       f"{doc.get('variant', '?')}.", "note")]
        rows = [(Path(str(f.get("fit", "?"))).name, f.get("run"), len(f.get("records") or []),
                 "yes" if f.get("added") else "no (already there)")
                for f in doc["fits"] if isinstance(f, dict)]
        if rows:
            blocks.append(table(("fit file", "run", "records", "added"), rows, "Fits stored in the database"))
        if doc.get("exported"):
            blocks.append(para("Exported as machine files: " + ", ".join(
                rel(Path(str(e)), build) for e in doc["exported"]) + ".", "note"))
        return blocks
    return [heading(rel(path, build), 4)] + render_json(doc, "")


_db_json = stage_section("database", "Database variant", ("db",), "Database figure", _db_special)


def database(build: Path) -> Section:
    sec = _db_json(build)
    db = build / "params.db"
    if sec.not_run and not db.is_file():
        sec.not_run = "no db/ folder and no params.db in the build folder"
    if db.is_file():
        if sec.not_run:
            sec.not_run, sec.blocks = "", []
        sec.blocks += _variant_blocks(db, build)
        sec.blocks.append(details("Tables of the database and their rows", [_sqlite_overview(db, build)]))
    return sec


MAX_VARIANTS = 3     # variants drawn slot by slot when the run names none


def _variant_blocks(db: Path, build: Path) -> list[str]:
    """The variants in the database, and slot by slot the one(s) the run used, the slots
    that share a record on one row."""
    variants = list_variants(db)
    blocks = [table(("variant", "parent", "note", "created", "empty slots"),
                    [(v["name"], v["parent"], v["note"], v["created"], v["empty_slots"])
                     for v in variants], f"Machine variants in {rel(db, build)}")]
    names = [v["name"] for v in variants]
    used = [n for n in _variants_in_manifest(build) if n in names]
    for name in used or names[-MAX_VARIANTS:]:
        vt = variant_table(db, name)
        groups: dict[Any, list[str]] = {}
        for slot, r in vt["slots"].items():
            groups.setdefault(None if r is None else r["id"], []).append(slot)
        rows = []
        for rid, slots in groups.items():
            r = vt["slots"][slots[0]]
            if r is None:
                rows.append((", ".join(slots), None, "empty", None, None, None))
                continue
            shown = []
            for p, (value, unit) in r["params"].items():
                v, u = display(value, unit)
                shown.append(f"{p} = {fmt(v)} {u}".rstrip())
            rows.append((", ".join(slots), r["id"], r["model"],
                         None if r.get("E_M") is None else 100 * float(r["E_M"]),
                         r["provenance"], "; ".join(shown)))
        label = f"Variant {name}" + (" (used by the run)" if name in used else "")
        blocks.append(details(f"{label}: {len(vt['slots'])} slots, {len(rows)} records", [table(
            ("slots", "record", "model", "E_M [%]", "provenance", "parameters (paper's units)"),
            rows, label)]))
    return blocks


def _variants_in_manifest(build: Path) -> list[str]:
    """The variants the run used: the manifest's stage parameters, and db/chain.json's."""
    found = []
    path = build / "manifest.json"
    if path.is_file():
        doc = read_json(path)
        stages = doc.get("stages", {}) if isinstance(doc, dict) else {}
        for s in stages.values() if isinstance(stages, dict) else []:
            v = (s.get("params") or {}).get("variant") if isinstance(s, dict) else None
            if isinstance(v, str) and v not in found:
                found.append(v)
    chain = build / "db" / "chain.json"
    if chain.is_file():
        v = read_json(chain)
        v = v.get("variant") if isinstance(v, dict) else None
        if isinstance(v, str) and v not in found:
            found.append(v)
    return found


def _sqlite_overview(path: Path, build: Path) -> str:
    try:
        con = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
        try:
            names = [r[0] for r in con.execute(
                "SELECT name FROM sqlite_master WHERE type = 'table' ORDER BY name")]
            rows = [(n, con.execute(f'SELECT COUNT(*) FROM "{n.replace(chr(34), "")}"').fetchone()[0])
                    for n in names]
        finally:
            con.close()
    except sqlite3.Error as exc:
        raise PipelineInputError(f"{path}: not a readable parameter database ({exc})") from None
    return table(("table", "rows"), rows, f"Parameter database {rel(path, build)}")


def number_of(v: Any, path: Path, key: str) -> float:
    try:
        return float(v)
    except (TypeError, ValueError):
        raise PipelineInputError(f"{path}: {key} is not a number ({v!r})") from None



def _verification_special(doc: dict, path: Path, build: Path) -> list[str]:
    """The convergence study (pipeline/stages/verify.py): a sentence and a table per step."""
    runs = doc.get("runs")
    if not (isinstance(runs, list) and runs and all(isinstance(r, dict) and "step_s" in r for r in runs)):
        return [heading(rel(path, build), 4)] + render_json(doc, "")
    unit = "mm" if str(doc.get("signal", "")).startswith("disp") else "N"
    scale = 1e3 if unit == "mm" else 1.0
    conv = doc.get("converged_step_s")
    blocks = [heading(rel(path, build), 4),
              para(f"{doc.get('signal', '?')} of {doc.get('machine', '?')} over the first "
                   f"{fmt(doc.get('end_s'))} s of {doc.get('scenario', '?')}, at each solver step against "
                   "the finest: " + (f"converged (within 1 %) from a step of {fmt(1e3 * float(conv))} ms."
                                     if isinstance(conv, (int, float)) else "no coarser step is within 1 %."))]
    rows = [(None if r.get("step_s") is None else 1e3 * number_of(r["step_s"], path, "step_s"),
             None if r.get("max_abs_diff") is None else scale * number_of(r["max_abs_diff"], path, "max_abs_diff"),
             None if r.get("rms_diff") is None else scale * number_of(r["rms_diff"], path, "rms_diff"),
             None if r.get("rel_max_diff") is None else 100 * number_of(r["rel_max_diff"], path, "rel_max_diff"),
             r.get("cpu_s")) for r in runs]
    blocks.append(table(("step [ms]", f"largest difference [{unit}]", f"RMS difference [{unit}]",
                         "largest difference [% of range]", "CPU [s]"), rows,
                        "Against the finest step (Fig. 19)"))
    return blocks


verification = stage_section("verification", "Verification (Fig. 19)",
                              ("verification", "verify"), "Verification figure", _verification_special)


def _loop_special(doc: dict, path: Path, build: Path) -> list[str]:
    """The machine-level loop's summary drawn by pipeline/report/loop_machine.py (its figures
    with it, before beside after), a component's by loop_component.py; anything else
    generically."""
    if doc.get("level") == "machine" and path.name == "machine_loop.json":
        return [heading("Machine level")] + machine_loop_blocks(doc, path, build)
    if is_component_loop(doc):
        return component_loop_blocks(doc, path, build)
    if path.name.endswith(".model.json"):
        return []           # an augmented model: named with its component's loop above
    return [heading(rel(path, build), 4)] + render_json(doc, "")


def _loop_figures(folder: Path, build: Path, blocks: list[str]) -> list[Path]:
    # a component's figures (loop/<component>.*.png) are drawn with its loop summary, the
    # machine level's (loop/machine/) with its own
    comps = {p.stem.removeprefix("component_") for p in folder.glob("component_*.json")}
    return [p for p in sorted(folder.glob("*.png")) if p.name.split(".")[0] not in comps]


loop = stage_section("loop", "Loop: residual, missing effect, before and after", ("loop",),
                      "Loop figure", _loop_special, figures=_loop_figures, order=component_order)

studies = stage_section("studies", "Parameter studies", ("studies", "study"), "Study figure")
