"""The report's validation section (validation/): per run its E_D, E_F, E_M beside the
paper's (Section 4.3), the per-channel contour errors, and that run's figures under them.

A run's errors file holds an errors object {"E_D", "E_F", "E_M", "channels"}
(`envelope_errors.save_envelope_errors`), or "before"/"after" holding one each."""
from __future__ import annotations

from pathlib import Path
from typing import Any

from washlab.machine.validation.envelope import load_validation_settings
from washlab.pipeline.errors import PipelineInputError
from washlab.pipeline.report.html import details, figure, heading, para, table
from washlab.pipeline.report.sections import read_json, read_png, rel
from washlab.pipeline.report.summaries import number_of, render_json, stage_section


def is_errors(doc: Any) -> bool:
    return isinstance(doc, dict) and all(k in doc for k in ("E_D", "E_F", "E_M"))


ERROR_ROWS = (("E_D", "E_D, displacements (Eq. 24)", 1e3, "mm"),
              ("E_F", "E_F, foot forces (Eq. 25)", 1.0, "N"),
              ("E_M", "E_M = E_D + k_d E_F (Eq. 23)", 1e3, "mm"))


def paper_validation() -> dict[str, float]:
    """The paper's E_D [mm], E_F [N], E_M [mm] (Section 4.3; data/validation.toml)."""
    paper = load_validation_settings().paper
    return {k: (None if paper.get(k) is None else float(paper[k]) * (1e3 if k == "E_D" else 1.0))
            for k, *_ in ERROR_ROWS}


def run_name(doc: dict, path: Path) -> str:
    """The validation run's name: its recording's, else its folder's."""
    rec = doc.get("recording")
    return Path(str(rec)).stem if rec else path.parent.name


def _validation_special(doc: dict, path: Path, build: Path) -> list[str]:
    """One run: its errors beside the paper's, per channel, then its own figures."""
    runs = {k: doc[k] for k in ("before", "after") if is_errors(doc.get(k))}
    if not runs and is_errors(doc):
        runs = {"washlab": doc}
    if not runs:
        return [heading(rel(path, build), 4)] + render_json(doc, "")
    paper = paper_validation()
    name = run_name(doc, path)
    blocks = [heading(f"Run {name}", 4),
              para(f"{rel(path, build)}: variant {doc.get('variant', '?')}, scenario "
                   f"{doc.get('scenario', '?')}, recording {name}.", "note")]
    cols = ["error"] + list(runs) + ["paper"]
    rows = []
    for key, label, scale, unit in ERROR_ROWS:
        vals = [number_of(r.get(key), path, key) * scale for r in runs.values()]
        rows.append([f"{label} [{unit}]"] + vals + [paper.get(key)])
    blocks.append(table(cols, rows, f"Validation errors of run {name} against the machine rig "
                                    "(paper: Section 4.3)"))
    for label, r in runs.items():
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
                            f"Per-channel contour errors, run {name}" + (f" ({label})" if len(runs) > 1 else "")
                            + f"; abscissa {r.get('abscissa', '?')}, combined by {r.get('combine', '?')}"))
    owner = next(p for p in sorted(path.parent.glob("*.json")) if is_errors(errors_of(p)))
    pngs = sorted(path.parent.glob("*.png")) if owner == path else []
    if pngs:
        blocks.append('<div class="runfig">' + "".join(
            figure(read_png(p), f"Run {name}: {p.stem} ({rel(p, build)})") for p in pngs) + "</div>")
    units = doc.get("units") if isinstance(doc.get("units"), dict) else {}
    extra = {(f"{k} [{units[k]}]" if k in units else k): v for k, v in doc.items()
             if k not in ("before", "after", "channels", "E_D", "E_F", "E_M", "E_M_mm", "units",
                          "variant", "scenario", "recording")}
    if extra:
        blocks.append(details(f"Run {name}: alignment and settings", render_json(extra, "")))
    return blocks


def _validation_figures(folder: Path, build: Path, blocks: list[str]) -> list[Path]:
    # a run's figures sit beside its errors (the PNGs next to its errors.json)
    with_errors = {p.parent for p in folder.rglob("*.json") if is_errors(errors_of(p))}
    return [p for p in sorted(folder.rglob("*.png")) if p.parent not in with_errors]


def errors_of(path: Path) -> Any:
    doc = read_json(path)
    if isinstance(doc, dict) and not is_errors(doc):
        return next((doc[k] for k in ("before", "after") if is_errors(doc.get(k))), doc)
    return doc


validation = stage_section("validation", "Validation (Fig. 22, 23; E_D, E_F, E_M)",
                            ("validation",), "Validation figure", _validation_special,
                            figures=_validation_figures)
