"""The report stage: one self-contained HTML file from a build folder.

    run_report(build_dir, out_path=None) -> summary

reads what the earlier stages wrote under `build_dir`

    (all of the below)             the summary: how good the model is, what it misses
    recordings/<rig>/*.mcap        data inventory
    cycles/<rig>/*.cycle.json      averaged cycles (Fig. 10, 12)
    fits/<component>.fit.json      fits: Tables 2 and 3 beside the paper's values
    db/, params.db                 the database variant
    machine/ (eigen/)              equilibrium, frequencies vs Appendix A, Campbell diagram
    verification/                  Fig. 19
    validation/                    Fig. 22-23, E_D, E_F, E_M
    loop/, studies/                the loop and parameter studies
    manifest.json                  provenance

and writes `<build_dir>/report.html` (or `out_path`) atomically. The file embeds its
figures as base64 PNG (a 256-colour palette; narrower when folded away) and its CSS
inline and refers to nothing outside itself, so it can be mailed as it is. Every string
that comes from data is escaped. A section whose input is absent says "not run: ..."
instead of disappearing. The report holds no clock time of its
own: the same build folder gives the same file.
"""
from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

from washlab.pipeline.report import sections as rs
from washlab.pipeline.report import summaries as st
from washlab.pipeline.report.machine_section import machine
from washlab.pipeline.report.validation import validation
from washlab.pipeline.report import verdict
from washlab.pipeline.errors import PipelineInputError
from washlab.pipeline.report.html import Section, page
from washlab.rigs.fileio import write_text_atomic

TITLE = "washlab report"

# section key -> builder: the summary first, then in the order of the data flow
SECTIONS: dict[str, Callable[[Path], Section]] = {
    "summary": verdict.summary,
    "inventory": rs.inventory,
    "cycles": rs.cycles,
    "fits": rs.fits,
    "database": st.database,
    "machine": machine,
    "verification": st.verification,
    "validation": validation,
    "loop": st.loop,
    "studies": st.studies,
    "provenance": rs.provenance,
}


def build_report(build_dir: str | Path) -> tuple[str, list[Section]]:
    """The report's HTML text and its sections."""
    build = Path(build_dir)
    if not build.is_dir():
        raise PipelineInputError(f"{build}: no such build folder")
    sections = [fn(build) for fn in SECTIONS.values()]
    ran = sum(not s.not_run for s in sections)
    subtitle = (f"Build folder {build.name or build}: {ran} of {len(sections)} sections have "
                f"results. Values in the paper's units (mm, N, Ns/mm, deg); computed in SI.")
    return page(TITLE, subtitle, sections), sections



def run_report(build_dir: str | Path, out_path: str | Path | None = None) -> dict[str, Any]:
    """Build the report of `build_dir` and write it; returns the stage summary."""
    build = Path(build_dir)
    out = Path(out_path) if out_path is not None else build / "report.html"
    text, sections = build_report(build)
    write_text_atomic(out, text)
    return {
        "report": str(out),
        "bytes": len(text.encode("utf-8")),
        "figures": text.count("<img "),
        "sections": {s.key: s.status for s in sections},
        "sections_run": sum(not s.not_run for s in sections),
        "sections_total": len(sections),
    }
