"""Report sections filled from the summaries that later stages leave in the build folder.

Each of these stages writes into its own folder; the report reads every *.json summary
and every *.png figure there (and *.csv tables of a study):

| section      | folder(s) under <build>      | keys it draws specially                        |
|--------------|------------------------------|------------------------------------------------|
| database     | db/ (and params.db)          | -                                              |
| machine      | machine/, eigen/             | "frequencies_hz" (list, against Appendix A),   |
|              |                              | "campbell" {"speed_rpm", "frequencies_hz"},    |
|              |                              | "equilibrium" (object)                         |
| verification | verification/, verify/       | -                                              |
| validation   | validation/                  | an errors object {"E_D", "E_F", "E_M",         |
|              |                              | "channels"} (`envelope_errors.save_envelope_   |
|              |                              | errors`), or "before"/"after" holding one each |
| loop         | loop/                        | -                                              |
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

import numpy as np

from washlab.pipeline.errors import PipelineInputError
from washlab.pipeline.report.html import Section, figure, heading, kv, new_figure, para, png_of, table
from washlab.pipeline.report.sections import paper_results, png_blocks, read_json, rel
from washlab.pipeline.report.sections import display
from washlab.pipeline.report.loop_machine import machine_loop_blocks
from washlab.pipeline.report.modes import comparison_table
from washlab.machine.database.variants import list_variants, variant_table
from washlab.machine.validation.envelope import load_validation_settings

MAX_DEPTH = 3


def _folders(build: Path, names: tuple[str, ...]) -> list[Path]:
    return [build / n for n in names if (build / n).is_dir()]


def _stage_section(key: str, title: str, names: tuple[str, ...], caption: str,
                   special: Callable[[dict, Path, Path], list[str]] | None = None,
                   recursive_figures: bool = True) -> Callable[[Path], Section]:
    def build_section(build: Path) -> Section:
        sec = Section(key, title)
        folders = _folders(build, names)
        if not folders:
            sec.not_run = f"no {' or '.join(n + '/' for n in names)} folder in the build folder"
            return sec
        for folder in folders:
            for path in sorted(folder.rglob("*.json")):
                doc = read_json(path)
                sec.blocks.append(heading(rel(path, build), 4))
                if special is not None and isinstance(doc, dict):
                    sec.blocks += special(doc, path, build)
                else:
                    sec.blocks += render_json(doc, rel(path, build))
            for path in sorted(folder.rglob("*.csv")):
                sec.blocks.append(_csv_table(path, build))
            sec.blocks += png_blocks(folder, build, caption, recursive=recursive_figures)
        if not sec.blocks:
            sec.not_run = f"{', '.join(rel(f, build) + '/' for f in folders)} holds no results"
        return sec

    return build_section


def render_json(doc: Any, caption: str, depth: int = 0) -> list[str]:
    """Generic drawing of a stage summary."""
    if not isinstance(doc, dict):
        if isinstance(doc, list) and doc and all(isinstance(x, dict) for x in doc):
            return [_records_table(doc, caption)]
        return [kv({"value": _summary(doc)}, caption)]
    blocks = []
    scalars = {k: _summary(v) for k, v in doc.items() if not isinstance(v, (dict, list))
               or _is_numbers(v)}
    if scalars:
        blocks.append(kv(scalars, caption))
    for k, v in doc.items():
        if k in scalars:
            continue
        sub = f"{caption} / {k}"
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
            blocks.append(kv({k: _summary(v)}, caption))
    return blocks


def _is_numbers(v: Any) -> bool:
    return isinstance(v, list) and all(isinstance(x, (int, float)) and not isinstance(x, bool)
                                       for x in v)


def _summary(v: Any) -> Any:
    if _is_numbers(v):
        if len(v) <= 8:
            return ", ".join(f"{x:.5g}" for x in v)
        return f"{len(v)} values from {min(v):.5g} to {max(v):.5g}"
    if isinstance(v, dict):
        return "; ".join(f"{k} = {_summary(x)}" for k, x in v.items())
    if isinstance(v, list):
        return ", ".join(str(_summary(x)) for x in v)
    return v


def _records_table(records: list[dict], caption: str) -> str:
    columns: list[str] = []
    for r in records:
        for k in r:
            if k not in columns:
                columns.append(k)
    rows = [[_summary(r.get(c)) for c in columns] for r in records]
    return table(columns, rows, caption)


def _csv_table(path: Path, build: Path, limit: int = 60) -> str:
    try:
        with open(path, newline="", encoding="utf-8") as fh:
            rows = list(csv.reader(fh))
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise PipelineInputError(f"{path}: not a readable CSV file ({exc})") from None
    if not rows:
        return para(f"{rel(path, build)} is empty", "note")
    return table(rows[0], rows[1:limit + 1],
                 f"{rel(path, build)} ({len(rows) - 1} rows{', first ' + str(limit) if len(rows) - 1 > limit else ''})")


# ----------------------------------------------------------------------------- database

_db_json = _stage_section("database", "Database variant", ("db",), "Database figure")


def database(build: Path) -> Section:
    sec = _db_json(build)
    db = build / "params.db"
    if sec.not_run and not db.is_file():
        sec.not_run = "no db/ folder and no params.db in the build folder"
    if db.is_file():
        if sec.not_run:
            sec.not_run, sec.blocks = "", []
        sec.blocks += _variant_blocks(db, build)
        sec.blocks.append(_sqlite_overview(db, build))
    return sec


MAX_VARIANTS = 3     # variants drawn slot by slot when the manifest names none


def _variant_blocks(db: Path, build: Path) -> list[str]:
    """The variants in the database, and slot by slot the one(s) the run used."""
    variants = list_variants(db)
    blocks = [table(("variant", "parent", "note", "created", "empty slots"),
                    [(v["name"], v["parent"], v["note"], v["created"], v["empty_slots"])
                     for v in variants], f"Machine variants in {rel(db, build)}")]
    names = [v["name"] for v in variants]
    used = [n for n in _variants_in_manifest(build) if n in names]
    for name in used or names[-MAX_VARIANTS:]:
        vt = variant_table(db, name)
        rows = []
        for slot, r in vt["slots"].items():
            if r is None:
                rows.append((slot, None, None, "empty", None, None, None))
                continue
            shown = []
            for p, (value, unit) in r["params"].items():
                v, u = display(value, unit)
                shown.append(f"{p} = {v:.4g} {u}".rstrip())
            rows.append((slot, r["id"], r["family"], r["model"],
                         None if r.get("E_M") is None else 100 * float(r["E_M"]),
                         r["provenance"], "; ".join(shown)))
        blocks.append(table(("slot", "record", "family", "model", "E_M [%]", "provenance",
                             "parameters (paper's units)"), rows,
                            f"Variant {name}" + (" (used by the run)" if name in used else "")))
    return blocks


def _variants_in_manifest(build: Path) -> list[str]:
    path = build / "manifest.json"
    if not path.is_file():
        return []
    doc = read_json(path)
    stages = doc.get("stages", {}) if isinstance(doc, dict) else {}
    found = []
    for s in stages.values() if isinstance(stages, dict) else []:
        v = (s.get("params") or {}).get("variant") if isinstance(s, dict) else None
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


# ----------------------------------------------------------------------------- machine

def _eigen_summary_keys(rest: dict) -> None:
    """Read the eigen stage's own summary (machine.linearise.eigen_summary: "standstill"
    modes and "speeds" rows) as the section's "frequencies_hz" and "campbell"."""
    standstill, speeds = rest.get("standstill"), rest.get("speeds")
    if isinstance(standstill, list) and "frequencies_hz" not in rest:
        rest["frequencies_hz"] = [m["f_hz"] for m in standstill if isinstance(m, dict) and "f_hz" in m]
        rest["mode_shapes"] = [m.get("shape", "") for m in standstill if isinstance(m, dict)]
        del rest["standstill"]
    if isinstance(speeds, list) and "campbell" not in rest and speeds:
        rest["campbell"] = {"speed_rpm": [r["rpm"] for r in speeds],
                            "frequencies_hz": [r["f_hz"] for r in speeds]}
        del rest["speeds"]


def _machine_special(doc: dict, path: Path, build: Path) -> list[str]:
    blocks = []
    rest = dict(doc)
    _eigen_summary_keys(rest)
    shapes = rest.pop("mode_shapes", None)
    freqs = rest.pop("frequencies_hz", None)
    if freqs is not None:
        if not _is_numbers(freqs):
            raise PipelineInputError(f"{path}: \"frequencies_hz\" is not a list of numbers")
        ref = paper_results()["appendix_a"]["frequencies_hz"]
        ours = sorted(float(f) for f in freqs)
        n = max(len(ours), len(ref))
        rows = []
        for i in range(n):
            a = ours[i] if i < len(ours) else None
            b = ref[i] if i < len(ref) else None
            shape = shapes[i] if shapes and i < len(shapes) else ""
            rows.append((i + 1, a, None if a is None else a * 60, b,
                         None if a is None or b is None else 100 * (a - b) / b, shape))
        blocks.append(table(("mode", "washlab [Hz]", "washlab [rpm]", "Appendix A [Hz]",
                             "difference [%]", "mode shape"), rows,
                            "Natural frequencies at standstill against Appendix A"))
    comparison = rest.pop("comparison", None)
    if comparison is not None:
        blocks.append(comparison_table(comparison, path))
    campbell = rest.pop("campbell", None)
    if isinstance(campbell, dict):
        blocks.append(_campbell(campbell, path))
    equilibrium = rest.pop("equilibrium", None)
    if equilibrium is not None:
        blocks += render_json(equilibrium, "Static equilibrium")
    if rest:
        blocks += render_json(rest, rel(path, build))
    return blocks


def _campbell(doc: dict, path: Path) -> str:
    try:
        speed = np.asarray(doc["speed_rpm"], dtype=float)
        freq = np.asarray(doc["frequencies_hz"], dtype=float)
        if freq.ndim != 2 or freq.shape[0] != speed.size:
            raise ValueError(f"frequencies_hz has shape {freq.shape}, speed_rpm {speed.shape}")
    except (KeyError, TypeError, ValueError) as exc:
        raise PipelineInputError(f"{path}: \"campbell\" needs speed_rpm (n) and "
                                 f"frequencies_hz (n x modes) ({exc})") from None
    fig = new_figure(7.0, 4.0)
    ax = fig.subplots()
    ax.plot(speed, freq * 60.0, lw=1.0)
    top = max(float(np.nanmax(freq * 60.0)), float(speed.max()))
    ax.plot([0, speed.max()], [0, speed.max()], "k--", lw=0.8, label="1x spin speed")
    ax.set_xlabel("spin speed [rpm]")
    ax.set_ylabel("natural frequency [rpm]")
    ax.set_ylim(0, 1.05 * top)
    ax.grid(True, lw=0.3)
    ax.legend(fontsize=8)
    return figure(png_of(fig), "Campbell diagram (Fig. 24): natural frequencies against spin speed")


machine = _stage_section("machine", "The machine: equilibrium, frequencies, Campbell diagram",
                         ("machine", "eigen"), "Machine figure", _machine_special)

verification = _stage_section("verification", "Verification (Fig. 19)",
                              ("verification", "verify"), "Verification figure")

def _loop_special(doc: dict, path: Path, build: Path) -> list[str]:
    """The machine-level loop's summary drawn by pipeline/report/loop_machine.py (its figures
    with it, before beside after); everything else generically."""
    if doc.get("level") == "machine" and path.name == "machine_loop.json":
        return machine_loop_blocks(doc, path, build)
    return render_json(doc, rel(path, build))


# the component-level figures lie in loop/, the machine level's in loop/machine/ (drawn
# with its summary)
loop = _stage_section("loop", "Loop: residual, missing effect, before and after", ("loop",),
                      "Loop figure", _loop_special, recursive_figures=False)

studies = _stage_section("studies", "Parameter studies", ("studies", "study"), "Study figure")


# ----------------------------------------------------------------------------- validation

def _is_errors(doc: Any) -> bool:
    return isinstance(doc, dict) and all(k in doc for k in ("E_D", "E_F", "E_M"))


def _validation_special(doc: dict, path: Path, build: Path) -> list[str]:

    runs = {k: doc[k] for k in ("before", "after") if _is_errors(doc.get(k))}
    if not runs and _is_errors(doc):
        runs = {"washlab": doc}
    if not runs:
        return render_json(doc, rel(path, build))
    paper = load_validation_settings().paper
    cols = ["error"] + list(runs) + ["paper"]
    rows = []
    for key, label, scale, unit in (("E_D", "E_D, displacements (Eq. 24)", 1e3, "mm"),
                                    ("E_F", "E_F, foot forces (Eq. 25)", 1.0, "N"),
                                    ("E_M", "E_M = E_D + k_d E_F (Eq. 23)", 1e3, "mm")):
        vals = [_num(r.get(key), path, key) * scale for r in runs.values()]
        ref = paper.get(key)
        if ref is not None and key == "E_D":
            ref *= 1e3
        rows.append([f"{label} [{unit}]"] + vals + [ref])
    blocks = [table(cols, rows, "Validation errors against the machine-rig run (paper: "
                                "Section 4.3)")]
    for name, r in runs.items():
        channels = r.get("channels") or {}
        if not isinstance(channels, dict):
            raise PipelineInputError(f"{path}: \"channels\" is not an object")
        crow = []
        for ch, e in channels.items():
            scale, unit = (1e3, "mm") if str(ch).startswith("disp") else (1.0, "N")
            crow.append((ch, unit, *(None if e.get(k) is None else float(e[k]) * scale
                                     for k in ("rms_upper", "rms_lower", "peak_to_peak_sim",
                                               "peak_to_peak_meas")),
                         None if e.get("peak_to_peak_relative") is None
                         else 100 * float(e["peak_to_peak_relative"])))
        blocks.append(table(("channel", "unit", "RMS upper", "RMS lower", "p-p simulated",
                             "p-p measured", "p-p error [%]"), crow,
                            f"Per-channel contour errors ({name}; abscissa "
                            f"{r.get('abscissa', '?')}, combined by {r.get('combine', '?')})"))
    units = doc.get("units") if isinstance(doc.get("units"), dict) else {}
    extra = {(f"{k} [{units[k]}]" if k in units else k): v for k, v in doc.items()
             if k not in ("before", "after", "channels", "E_D", "E_F", "E_M", "E_M_mm", "units")}
    if extra:
        blocks += render_json(extra, rel(path, build))
    return blocks


def _num(v: Any, path: Path, key: str) -> float:
    try:
        return float(v)
    except (TypeError, ValueError):
        raise PipelineInputError(f"{path}: {key} is not a number ({v!r})") from None


validation = _stage_section("validation", "Validation (Fig. 22, 23; E_D, E_F, E_M)",
                            ("validation",), "Validation figure", _validation_special)
