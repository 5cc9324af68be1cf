"""`washlab loop`: trace a fit's residual to a missing effect (issue 9, component level)."""
from __future__ import annotations

from pathlib import Path
from typing import Any

import click

from washlab.pipeline.cli import emit, json_option, stage


@click.command("loop")
@click.argument("fit_file", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--cycles", "cycles", multiple=True, type=click.Path(path_type=Path),
              help="Cycle files or folders (default: the fit's own inputs).")
@click.option("--model", default=None,
              help="Fitted model to start from (default: the best by E_M).")
@click.option("--out", "out_dir", required=True,
              type=click.Path(file_okay=False, path_type=Path),
              help="Output folder; the loop writes OUT/loop/component_<component>.json.")
@click.option("--no-figures", is_flag=True, help="Do not draw the residual figures.")
@json_option
@stage
def loop(fit_file: Path, cycles: tuple[Path, ...], model: str | None, out_dir: Path,
         no_figures: bool, as_json: bool) -> None:
    """Analyse the residual of FIT_FILE (fits/<component>.fit.json), rank the candidate
    effects on held-out experiments, accept one only where it generalises."""
    from washlab.pipeline.loop_stage import run_loop_component

    summary = run_loop_component(fit_file, out_dir, cycle_paths=list(cycles) or None,
                                 model=model, plots=not no_figures)
    emit(summary, as_json, _text)


def _pct(x: Any) -> str:
    return "-" if x is None else f"{100 * x:.2f}"


def _text(s: dict[str, Any]) -> str:
    b, a = s["before"], s["after"] or {}
    lines = [f"loop on {s['component']} model {s['model']} ({s['fit_file']}): {s['status']}",
             s["message"],
             f"{'':<22}{'before':>10}{'after':>10}",
             f"{'E_M training (%)':<22}{_pct(b['E_M']):>10}{_pct(a.get('E_M')):>10}",
             f"{'E_M held out (%)':<22}{_pct(b['held_out_E_M']):>10}"
             f"{_pct(a.get('held_out_E_M')):>10}",
             f"{'E_E training (%)':<22}{_pct(b['E_E']):>10}{_pct(a.get('E_E')):>10}",
             "candidates (signature score, held-out gain): "]
    for c in s["candidates"]:
        gain = "-" if c.get("held_out_gain") is None else f"{100 * c['held_out_gain']:+.1f} %"
        lines.append(f"  [{c['round']}] {c['effect']:<18} {c['signature_score']:.3f}  {gain:>9}  "
                     f"{c['reason']}")
    for name, params in s.get("accepted_params", {}).items():
        for n, p in params.items():
            err = "" if p["stderr"] is None else f" +- {p['stderr']:.3g}"
            lines.append(f"  {name}: {n} = {p['value']:.4g}{err} {p['unit']}")
    lines.append("signature: " + "; ".join(s["signature"]["features"]))
    lines.append(f"summary: {s['summary_file']}")
    return "\n".join(lines)
