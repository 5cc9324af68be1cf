"""Report sections read from the fixed-format stage outputs of a build folder.

- data inventory: <build>/recordings/<rig>/*.mcap (and simulated runs in simulations/),
  read through `washlab.rigs.archive.read` with every CRC checked;
- averaged cycles: <build>/cycles/<rig>/*.cycle.json (`washlab.rigs.signals.cycles.load_cycle`),
  plus any PNG the averaging stage left there (Fig. 10, 12);
- fits: <build>/fits/<component>.fit.json (contracts.md), Tables 2 and 3 in the paper's
  form beside the paper's values (data/paper_results.toml), parameter tables in the
  paper's units with standard errors, and any PNG in fits/ (Fig. 16-18);
- provenance: <build>/manifest.json (the run orchestrator's).

Each builder returns a `Section`; a section without input says "not run" and why. A file
that is there but unreadable, or a cycle or fit file whose content does not match its
checksum (rigs/checksums.py), is bad input: PipelineInputError naming the file.
"""
from __future__ import annotations

import json
import math
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
from mcap.reader import make_reader

from washlab.pipeline.errors import PipelineInputError
from washlab.pipeline.report.html import (
    FOLDED_WIDTH, PAGE_WIDTH, Section, details, figure, fmt, heading, kv, new_figure, para, plain, png_of,
    table)
from washlab.data import shipped
from washlab.rigs.archive import read as archive
from washlab.rigs.checksums import verify_checksum
from washlab.rigs.errors import RecordingError
from washlab.rigs.canonical import CONDITIONS
from washlab.rigs.signals.cycles import load_cycle

PAPER_RESULTS = shipped("paper_results.toml")
MAX_FIGURES = 40          # PNGs embedded per section; the rest are listed by name

# SI unit -> (the paper's display unit, factor): the report shows the paper's units
DISPLAY_UNITS: dict[str, tuple[str, float]] = {
    "m": ("mm", 1e3), "m/s": ("mm/s", 1e3), "1/m": ("1/mm", 1e-3), "1/m^2": ("1/mm^2", 1e-6),
    "N/m": ("N/mm", 1e-3), "N s/m": ("Ns/mm", 1e-3), "s/m": ("s/mm", 1e-3),
    "N/m^2": ("N/mm^2", 1e-6), "N/m^3": ("N/mm^3", 1e-9), "N/m^4": ("N/mm^4", 1e-12),
    "rad": ("deg", 180 / math.pi), "N m/rad": ("Nm/deg", math.pi / 180),
    "N m s/rad": ("Nms/deg", math.pi / 180),
}


def rel(path: Path, build: Path) -> str:
    try:
        return str(path.relative_to(build))
    except ValueError:
        return str(path)


def read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise PipelineInputError(f"{path}: not a readable JSON file ({exc})") from None


def paper_results() -> dict[str, Any]:
    return tomllib.loads(PAPER_RESULTS.read_text(encoding="utf-8"))


def png_blocks(folder: Path, build: Path, caption: str, *, collapsed: str = "",
               recursive: bool = True) -> list[str]:
    """Every PNG in `folder` (sorted; below it too if `recursive`), embedded; beyond
    MAX_FIGURES listed by name. `collapsed`: put them in a closed <details> block with
    this summary line, for many figures a reader opens on demand (embedded narrower)."""
    if not folder.is_dir():
        return []
    pngs = sorted(folder.rglob("*.png") if recursive else folder.glob("*.png"))
    return png_files(pngs, build, caption, collapsed=collapsed)


def png_files(pngs: list[Path], build: Path, caption: str, *, collapsed: str = "") -> list[str]:
    """The figures `pngs`, embedded as `png_blocks` does."""
    blocks = []
    width = FOLDED_WIDTH if collapsed else PAGE_WIDTH
    for p in pngs[:MAX_FIGURES]:
        blocks.append(figure(read_png(p), f"{caption}: {rel(p, build)}", width))
    if len(pngs) > MAX_FIGURES:
        rest = ", ".join(rel(p, build) for p in pngs[MAX_FIGURES:])
        blocks.append(para(f"{len(pngs) - MAX_FIGURES} more figures not embedded: {rest}", "note"))
    if collapsed and blocks:
        return [details(f"{collapsed} ({len(pngs)})", blocks)]
    return blocks


COMPONENTS = ("strut", "foot", "bushing")     # the paper's order (Tables 2, 3, then 7)


def component_order(path: Path) -> tuple:
    """A component's file (fits/<component>.fit.json, loop/component_<component>.json) by
    the paper's order of the components; the machine level's after them."""
    comp = path.name.split(".")[0].removeprefix("component_")
    rank = COMPONENTS.index(comp) if comp in COMPONENTS else len(COMPONENTS)
    return (path.parent.name == "machine", rank, str(path))


def read_png(path: Path) -> bytes:
    data = path.read_bytes()
    if data[:8] != b"\x89PNG\r\n\x1a\n":
        raise PipelineInputError(f"{path}: not a PNG image")
    return data


def section_of(key: str, title: str, folder: Path, pattern: str,
               missing: str) -> tuple[Section, list[Path]]:
    """An empty section and the files `pattern` in `folder` (sorted) it reports on; the
    section is not run, saying `missing`, when there are none."""
    sec, files = Section(key, title), sorted(folder.glob(pattern))
    if not files:
        sec.not_run = missing
    return sec, files


# ----------------------------------------------------------------------------- inventory

def inventory(build: Path) -> Section:
    sec = Section("inventory", "Data inventory")
    files = sorted((build / "recordings").glob("*/*.mcap")) + sorted((build / "simulations").glob("**/*.mcap"))
    if not files:
        sec.not_run = "no recordings in recordings/ (<rig>/*.mcap)"
        return sec

    rows, conditions = [], []
    for path in files:
        try:
            rec = archive.read_recording(path, signals=[])
        except RecordingError as exc:
            raise PipelineInputError(str(exc)) from None
        names, duration = _channels(path)
        meta = rec.metadata
        rows.append((rel(path, build), rec.rig, round(path.stat().st_size / 1e6, 3),
                     duration, len(names), ", ".join(names), meta.get("source_file", ""),
                     str(meta.get("source_sha256", ""))[:12]))
        if rec.conditions:
            conditions.append((rel(path, build), "; ".join(
                _condition(k, v) for k, v in sorted(rec.conditions.items()))))
    sec.blocks.append(para(f"{len(files)} archives (signals in SI, as ingested)."))
    sec.blocks.append(table(("archive", "rig", "size [MB]", "duration [s]", "signals", "names",
                             "source file", "source sha256"), rows, "Recordings"))
    if conditions:
        sec.blocks.append(details(f"Experiment conditions of the {len(conditions)} archives", [
            table(("archive", "conditions"), conditions)]))
    return sec


def _condition(name: str, value: Any) -> str:
    """`name = value unit`, in the paper's units where the condition has an SI unit."""

    unit = CONDITIONS.get(name, "")
    if isinstance(value, (int, float)) and not isinstance(value, bool) and unit not in ("", "1"):
        shown, unit = display(value, unit)
        return f"{name} = {fmt(shown)} {unit}"
    return f"{name} = {fmt(value)}"


def _channels(path: Path) -> tuple[list[str], float | None]:
    """Signal names and the longest duration, from the archive's channel metadata."""
    with open(path, "rb") as fh:
        summary = make_reader(fh, validate_crcs=True).get_summary()
    names, duration = [], None
    for c in summary.channels.values():
        m = c.metadata
        if "signal" in m and c.topic == f"/{m['signal']}":
            names.append(m["signal"])
            try:
                d = int(m["samples"]) / float(m["sample_rate"])
                duration = d if duration is None else max(duration, d)
            except (KeyError, ValueError, ZeroDivisionError):
                pass
    return sorted(names), duration


# ----------------------------------------------------------------------------- cycles

def cycles(build: Path) -> Section:
    sec, files = section_of("cycles", "Averaged cycles (Fig. 10, 12)", build / "cycles",
                            "*/*.cycle.json", "no averaged cycles in cycles/ (<rig>/*.cycle.json)")
    if sec.not_run:
        return sec

    by_rig: dict[str, list] = {}
    for path in files:
        try:
            by_rig.setdefault(path.parent.name, []).append(load_cycle(path))
        except RecordingError as exc:
            raise PipelineInputError(str(exc)) from None
    for rig, items in by_rig.items():
        angle = rig == "bushing"
        xu, xs = ("deg", 180 / math.pi) if angle else ("mm", 1e3)
        fu = "N m" if angle else "N"
        rows = [(c.name, c.frequency, c.amplitude * xs, c.n_periods,
                 float(np.ptp(c.force)), float(np.max(c.force_std)),
                 str(c.provenance.get("source", c.provenance.get("recording", "")))) for c in items]
        sec.blocks.append(heading(f"Rig: {rig}"))
        fname = "torque" if angle else "force"
        sec.blocks.append(table(("cycle", "frequency [Hz]", f"amplitude [{xu}]", "periods",
                                 f"{fname} p-p [{fu}]", f"max {fname} std [{fu}]", "source"),
                                rows, f"{len(items)} averaged cycles, rig {rig}"))
        xname, fname = ("angle", "torque") if angle else ("displacement", "force")
        sec.blocks.append(figure(_loops_png(items, xs, xu, f"{xname} [{xu}]", f"{fname} [{fu}]"),
                                 f"Averaged loops, rig {rig}: {fname} against {xname} "
                                 f"(band: +-1 std of the {fname} over the periods)"))
        sec.blocks += png_blocks(build / "cycles" / rig, build, "Averaging figure",
                                 collapsed=f"Averaging figures, rig {rig}")
    return sec


def _loops_png(items, xs: float, xu: str, xlabel: str, flabel: str) -> bytes:
    fig = new_figure(8.5, 4.0)
    ax = fig.subplots()
    for c in items[:30]:
        x = np.append(c.displacement, c.displacement[:1]) * xs
        f = np.append(c.force, c.force[:1])
        s = np.append(c.force_std, c.force_std[:1])
        (line,) = ax.plot(x, f, lw=0.9, label=f"{c.frequency:.3g} Hz, {c.amplitude * xs:.3g} {xu}")
        ax.fill_between(x, f - s, f + s, color=line.get_color(), alpha=0.15, lw=0)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(flabel)
    ax.grid(True, lw=0.3)
    # beside the axes, not over the loops; the curves drawn (at most 30) all get an entry
    shown = min(len(items), 30)
    fig.legend(loc="outside right upper", fontsize=6 if shown > 12 else 7,
               ncols=1 if shown <= 15 else 2, title=f"{shown} of {len(items)} cycles" if shown < len(items)
               else None, title_fontsize=6)
    return png_of(fig)


# ----------------------------------------------------------------------------- fits

def fits(build: Path) -> Section:
    sec, files = section_of("fits", "Component fits (Tables 2, 3; Fig. 16-18)", build / "fits",
                            "*.fit.json", "no fit results in fits/ (<component>.fit.json)")
    if sec.not_run:
        return sec
    paper = paper_results()
    shown: set[Path] = set()
    for path in sorted(files, key=component_order):
        doc = read_json(path)
        models = doc.get("models") if isinstance(doc, dict) else None
        if not isinstance(models, dict):
            raise PipelineInputError(f"{path}: not a fit result (no \"models\" object)")
        bad = [n for n, m in models.items() if not isinstance(m, dict)]
        if bad:
            raise PipelineInputError(f"{path}: model(s) {', '.join(bad)} are not objects")
        try:
            verify_checksum(doc, path, "washlab fit")
        except RecordingError as exc:
            raise PipelineInputError(str(exc)) from None
        comp = str(doc.get("component", path.name.split(".")[0]))
        sec.blocks.append(heading(f"Component: {comp}"))
        sec.blocks.append(para(f"{rel(path, build)}: family {doc.get('family', '?')}, created "
                               f"{doc.get('created', '?')}, washlab {doc.get('washlab_version', '?')}, "
                               f"{len(doc.get('inputs', []))} input cycles.", "note"))
        for key in ("table_2", "table_3"):
            t = paper[key]
            if any(_model_of(m, name) in t["models"] for name, m in models.items()):
                sec.blocks.append(_error_table(models, t, path))
        per_cycle = _cycle_error_table(models)
        if per_cycle:
            sec.blocks.append(per_cycle)
        params = [b for name, m in models.items() for b in _param_blocks(name, m, path)]
        sec.blocks.append(details(f"Parameters of the {comp} models, with standard errors ({len(models)})",
                                  params))
        # the component's figures beside its tables (fits/<component>.*.png)
        mine = sorted((build / "fits").glob(f"{path.name.split('.')[0]}.*.png"))
        sec.blocks += png_files(mine, build, "Fit figure")
        shown.update(mine)
    sec.blocks += png_files([p for p in sorted((build / "fits").rglob("*.png")) if p not in shown],
                            build, "Fit figure")
    return sec


def _model_of(entry: Any, name: str) -> str:
    return str(entry.get("model", name)) if isinstance(entry, dict) else name


def _errors(entry: dict, path: Path, name: str) -> dict:
    errors = entry.get("errors", {})
    if not isinstance(errors, dict):
        raise PipelineInputError(f"{path}: model {name}: \"errors\" is not an object")
    return errors


def _pct(v: Any) -> float | None:
    return None if v is None else 100.0 * float(v)


def _error_table(models: dict, paper_table: dict, path: Path) -> str:
    """Tables 2 and 3 in the paper's form: E_M, E_E (%) beside the paper's values."""
    rows = []
    by_model = {_model_of(m, n): (n, m) for n, m in models.items()}
    for model, label, em, ee in zip(paper_table["models"], paper_table["labels"],
                                    paper_table["E_M"], paper_table["E_E"]):
        if model in by_model:
            name, m = by_model[model]
            e = _errors(m, path, name)
            rows.append((label, _pct(e.get("E_M")), em, _pct(e.get("E_E")), ee,
                         _pct(e.get("loo_E_M")), m.get("success")))
        else:
            rows.append((label, None, em, None, ee, None, "not fitted"))
    return table(("model", "E_M [%] washlab", "E_M [%] paper", "E_E [%] washlab",
                  "E_E [%] paper", "leave-one-out E_M [%]", "fit converged"), rows,
                 paper_table["caption"] + " (washlab beside the paper)")


def _cycle_error_table(models: dict) -> str:
    """E_j per cycle and model; empty text when the fits give none."""
    names = list(models)
    cycles_ = sorted({c for m in models.values() if isinstance(m, dict)
                      for c in (m.get("errors", {}) or {}).get("E_j", {}) or {}})
    rows = [[c] + [_pct(((models[n].get("errors", {}) or {}).get("E_j", {}) or {}).get(c))
                   for n in names] for c in cycles_]
    if not rows:
        return ""
    return table(["cycle"] + [f"E_j [%] {n}" for n in names], rows,
                 "Force error per cycle (Eq. 18)")


def display(value: float | None, unit: str) -> tuple[float | None, str]:
    """A value in SI as the paper shows it."""
    shown, factor = DISPLAY_UNITS.get(unit, (unit, 1.0))
    return (None if value is None else float(value) * factor), shown


def _param_rows(params: Any, path: Path, name: str, off: frozenset = frozenset()) -> list[tuple]:
    if not isinstance(params, dict):
        raise PipelineInputError(f"{path}: model {name}: \"params\" is not an object")
    rows = []
    for p, spec in params.items():
        if not isinstance(spec, dict) or "value" not in spec:
            raise PipelineInputError(f"{path}: model {name}: parameter {p} has no value")
        unit = str(spec.get("unit", ""))
        value, shown = display(spec["value"], unit)
        stderr, _ = display(spec.get("stderr"), unit)
        relative = (100 * abs(stderr / value) if stderr is not None and value not in (None, 0)
                    else None)
        rows.append((p, value, shown, stderr, relative, spec.get("vary", True),
                     spec.get("at_bound") or ("switched off (0)" if p in off else "")))
    return rows


def _param_blocks(name: str, m: Any, path: Path) -> list[str]:
    if not isinstance(m, dict):
        raise PipelineInputError(f"{path}: model {name} is not an object")
    cols = ("parameter", "value", "unit", "std error", "std error [%]", "fitted", "on a bound")
    # a value on a bound is no estimate (docs/fitting.md, "Bounds"); internal coordinates
    # of the fit (the Iwan slips) have no row of their own, so the caption names them
    hits = m.get("at_bound") or {}
    listed = {p for part in [m.get("params"), m.get("rig_params")]
              + [(c or {}).get("params") for c in (m.get("companions") or {}).values()]
              if isinstance(part, dict) for p in part}
    internal = [f"{n} ({side})" for n, side in hits.items() if n not in listed]
    off = frozenset(m.get("switched_off") or ())
    blocks = [table(cols, _param_rows(m.get("params", {}), path, name, off),
                    f"{name}: {m.get('model', name)} {m.get('equation', '')}, "
                    f"{m.get('nfev', '?')} evaluations, {m.get('message', '')}"
                    + (f"; on a bound: {', '.join(internal)}" if internal else ""))]
    for comp, c in (m.get("companions") or {}).items():
        blocks.append(table(cols, _param_rows((c or {}).get("params", {}), path, f"{name}/{comp}",
                                              off),
                            f"{name}: fitted jointly, {comp}"))
    if m.get("rig_params"):
        blocks.append(table(cols, _param_rows(m["rig_params"], path, f"{name}/rig"),
                            f"{name}: rig parameters (not part of the component)"))
    strong = [(k, float(v)) for k, v in (m.get("correlations") or {}).items()
              if isinstance(v, (int, float)) and abs(v) >= 0.9]
    if strong:
        blocks.append(table(("parameters", "correlation"), strong,
                            f"{name}: strongly correlated parameters (|r| >= 0.9)"))
    return blocks


# ----------------------------------------------------------------------------- provenance

def provenance(build: Path) -> Section:
    sec = Section("provenance", "Provenance")
    path = build / "manifest.json"
    if not path.is_file():
        sec.not_run = "no run manifest (manifest.json)"
        return sec
    doc = read_json(path)
    if not isinstance(doc, dict):
        raise PipelineInputError(f"{path}: not a run manifest (not a JSON object)")
    sec.blocks.append(kv({k: doc.get(k) for k in ("started", "finished") if k in doc},
                         f"Run ({rel(path, build)})"))
    if isinstance(doc.get("versions"), dict):
        sec.blocks.append(kv(doc["versions"], "Versions"))
    if doc.get("seeds"):
        sec.blocks.append(kv(doc["seeds"], "Seeds"))
    left_out = doc.get("left_out")
    if isinstance(left_out, list) and left_out:
        sec.blocks.append(table(("what this run left out, and why",), [(str(x),) for x in left_out],
                                "Left out"))
    stages = doc.get("stages") or {}
    if isinstance(stages, dict) and stages:
        sec.blocks.append(table(
            ("stage", "seconds", "finished", "key", "code", "inputs", "outputs", "parameters"),
            [(n, s.get("seconds"), s.get("finished"), str(s.get("key", ""))[:12],
              str(s.get("code_hash", ""))[:12], len(s.get("inputs") or {}),
              len(s.get("outputs") or {}), plain(dict(sorted((s.get("params") or {}).items())))[:300])
             for n, s in stages.items() if isinstance(s, dict)], "Stages"))
        files = [(n, rel(Path(p), build), str(h)[:16]) for n, s in stages.items() if isinstance(s, dict)
                 for p, h in sorted((s.get("inputs") or {}).items())]
        sec.blocks.append(details(f"Inputs of every stage and their sha256 ({len(files)})", [
            table(("stage", "input", "sha256 (first 16 hex digits)"), files)]))
    return sec
