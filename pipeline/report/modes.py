"""The report's side-by-side table of standstill modes: the run's variant, the paper
machine and the appendix-a machine beside Appendix A (the eigen stage's "comparison",
washlab.machine.linear.comparison), with each mode's diagnosis: its frequency ratio to
Appendix A per machine and its shape (largest shares of tub and housing motion).
"""
from __future__ import annotations

from pathlib import Path

from washlab.pipeline.errors import PipelineInputError
from washlab.pipeline.report.html import table


def comparison_columns(comparison: dict) -> list[str]:
    """Column heads: mode, Appendix A, per machine its frequency and ratio, the shapes."""
    cols = ["mode", "Appendix A [Hz]"]
    for name in comparison["machines"]:
        cols += [f"{name} [Hz]", f"{name} f/f_A"]
    return cols + ["mode shape per machine"]


def comparison_rows(comparison: dict) -> list[tuple]:
    """One row per Appendix A mode, then one with each machine's largest error (%)."""
    rows = []
    for i, fa in enumerate(comparison["appendix_a_hz"]):
        cells: list = [i + 1, fa]
        for r in comparison["rows"]:
            cells += [r["f_hz"][i], r["ratio"][i]]
        shapes = " | ".join(f"{r['machine']}: {r['shapes'][i]}" for r in comparison["rows"])
        rows.append(tuple(cells + [shapes]))
    last: list = ["largest error [%]", None]
    for r in comparison["rows"]:
        last += [None, 100.0 * r["max_error"]]
    rows.append(tuple(last + [""]))
    return rows


def comparison_table(comparison: object, path: Path) -> str:
    """The HTML table of `comparison` (eigen.json's "comparison")."""
    try:
        cols = comparison_columns(comparison)
        rows = comparison_rows(comparison)
    except (KeyError, IndexError, TypeError) as exc:
        raise PipelineInputError(f"{path}: \"comparison\" needs machines, appendix_a_hz and "
                                 f"rows with f_hz, ratio, shapes, max_error ({exc!r})") from None
    return table(cols, rows, "Standstill modes side by side: the run's variant, the paper "
                             "machine and the appendix-a machine against Appendix A")
