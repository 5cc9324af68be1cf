"""`washlab fit`: averaged cycles of one component -> identified models (Section 4.2)."""
from __future__ import annotations

from pathlib import Path
from typing import Any

import click

from washlab.pipeline.cli import emit, json_option, stage
from washlab.pipeline.stages.fit import best_text, run_fit


# A best E_M above this (the model's error beyond half the spread of the measured force)
# is pointed out in the printed summary: no law of the family describes the cycles, which
# on foreign data most often means a channel map problem (display only).
POOR_FIT = 0.5


@click.command("fit")
@click.argument("cycles", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option("--component", required=True, type=click.Choice(["strut", "foot", "bushing"]),
              help="Which rig's cycles these are.")
@click.option("--models", default="all", show_default=True,
              help="'all' or a comma-separated list of model names of the component's family.")
@click.option("--out", "out_dir", required=True,
              type=click.Path(file_okay=False, path_type=Path),
              help="Folder for <component>.fit.json and the loop figures (usually fits/).")
@click.option("--iwan-elements", type=click.IntRange(min=1, max=20), default=5,
              show_default=True, help="Jenkins elements of the Iwan model.")
@click.option("--no-loo", is_flag=True, help="Skip the leave-one-experiment-out error.")
@click.option("--no-figures", is_flag=True, help="Do not draw the loop figures.")
@json_option
@stage
def fit(cycles: tuple[Path, ...], component: str, models: str, out_dir: Path,
        iwan_elements: int, no_loo: bool, no_figures: bool, as_json: bool) -> None:
    """Fit every requested model to the CYCLES (<name>.cycle.json files or folders) of one
    component, minimising Eq. (19) over all of them; write OUT/<component>.fit.json."""

    summary = run_fit(cycles, component, models, out_dir, iwan_elements=iwan_elements,
                      loo=not no_loo, plots=not no_figures, progress=not as_json)
    emit(summary, as_json, _text)


def _pct(x: Any) -> str:
    return "-" if x is None else f"{100 * x:.1f}"


def _text(s: dict[str, Any]) -> str:
    rows = s["table"]
    width = max(10, *(len(r["model"]) for r in rows))
    head = f"{'':<34}" + "".join(f"{r['model']:>{width + 2}}" for r in rows)
    lines = [f"fitted {len(rows)} model(s) of {s['family']} to {s['n_cycles']} "
             f"{s['component']} cycle(s) -> {s['fit_file']}", head]
    for label, key in (("Force prediction, E_M (%)", "E_M"),
                       ("Energy dissipation, E_E (%)", "E_E"),
                       ("Leave-one-out, E_M (%)", "loo_E_M")):
        lines.append(f"{label:<34}" + "".join(f"{_pct(r[key]):>{width + 2}}" for r in rows))
    failed = [r["model"] for r in rows if not r["success"]]
    lines.append(f"best by E_M: {best_text(s['best'])}"
                 + (f"; solver did not report convergence for {', '.join(failed)}" if failed else ""))
    best = min((r["E_M"] for r in rows), default=None)
    if best is not None and best > POOR_FIT:
        lines.append(f"note: every model misses the measured force by more than {POOR_FIT:.0%} of its "
                     f"spread (best E_M {100 * best:.0f} %): the cycles may not be what the laws "
                     f"take; check the channel map's signs, units and zero (a foot's displacement "
                     f"is its compression from the unloaded foot, docs/raw-data.md)")
    spec = s.get("specimen")
    if spec:
        geometry = ", ".join(f"{k} {1e3 * v:g} mm" for k, v in spec.items()
                             if isinstance(v, float))
        lines.append(f"specimen: spring {spec['spring']}" + (f" ({geometry})" if geometry else "")
                     + f", declared by {spec['source']}")
    for model, hits in s.get("at_bound", {}).items():
        lines.append(f"on a bound ({model}): "
                     + ", ".join(f"{n} ({side})" for n, side in hits.items())
                     + " -- not estimates; see the notes")
    for model, names in s.get("switched_off", {}).items():
        lines.append(f"switched off ({model}): {', '.join(names)} -- ended at 0, the data need "
                     f"none of these terms")
    notes = s.get("notes", {})
    # a note every model carries (the specimen the cycles left undeclared) is said once
    common = [n for n in next(iter(notes.values()), [])
              if len(notes) == len(rows) > 1 and all(n in ns for ns in notes.values())]
    lines += [f"note (all models): {n}" for n in common]
    for model, ns in notes.items():
        lines += [f"note ({model}): {n}" for n in ns if n not in common]
    return "\n".join(lines)
