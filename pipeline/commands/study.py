"""`washlab study SPEC.toml`: a parameter study (or the Section 5.2 balancer sweep).

    washlab study data/studies/fig26_bushing_eigen.toml
    washlab study data/studies/fig27_bushing_objectives.toml --out build/studies/fig27 --workers 2
    washlab study SPEC.toml --scheduler tcp://host:8786 --json

The format of SPEC.toml is in docs/study.md. Started again after an interruption, a study
computes only the points it has not stored yet.
"""
from __future__ import annotations

from pathlib import Path

import click

from washlab.pipeline.cli import emit, json_option, stage
from washlab.pipeline.study.run import run_study


@click.command()
@click.argument("spec", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--out", "out_dir", default=None, type=click.Path(file_okay=False, path_type=Path),
              help="Folder for the table, figures and summary (default: build/studies/<name>).")
@click.option("--work", "work_dir", default=None, type=click.Path(file_okay=False, path_type=Path),
              help="Folder of the stored points (default: <out>/work).")
@click.option("--workers", default=2, show_default=True, type=click.IntRange(min=0),
              help="Dask workers of the local cluster (0: run in this process, without Dask).")
@click.option("--scheduler", default=None,
              help="Address of a running Dask scheduler (tcp://host:8786) to run the points on "
                   "instead of a local cluster (README.md, 'A real Dask cluster').")
@json_option
@stage
def study(spec, out_dir, work_dir, workers, scheduler, as_json) -> None:
    """Run a parameter study: responses of a machine variant against its parameters."""

    summary = run_study(spec, out_dir, work_dir=work_dir, workers=workers, scheduler=scheduler,
                        progress=not as_json)
    emit(summary, as_json, _text)


def _text(s: dict) -> str:
    if s.get("kind") != "parameters":
        return "\n".join(f"{k}: {v}" for k, v in s.items() if not isinstance(v, (dict, list)))
    lines = [f"study {s['study']} ({s['design']}): {s['points']} points, {s['computed']} computed, "
             f"{s['reused']} reused from earlier runs, {s['wall_s']:.1f} s"]
    for p in s["parameters"]:
        n = len(p["targets"].split(", "))
        together = f" ({n} values set together)" if n > 1 else ""
        lines.append(f"  {p['label']}{together} [{p['unit'] or '-'}]: "
                     f"base {p['base']:.4g}, {len(p['values'])} values from {min(p['values']):.4g} "
                     f"to {max(p['values']):.4g}")
    for e in s["effects"]:
        if e["min"] is None:
            lines.append(f"  {e['response']} vs {e['parameter']}: undefined at every point")
            continue
        rel = "" if e["relative_range"] is None else f" ({e['relative_range']:.1%} of base)"
        base = "undefined" if e["at_base"] is None else f"{e['at_base']:.4g}"
        gaps = f", undefined at {e['undefined_points']} point(s)" if e["undefined_points"] else ""
        lines.append(f"  {e['response']} vs {e['parameter']}: {e['min']:.4g} .. {e['max']:.4g}, "
                     f"base {base}{rel}{gaps}")
    lines.append(f"  table: {s['table']}" + (f" (and {s['parquet']})" if s.get("parquet") else ""))
    lines += [f"  figure: {f}" for f in s["figures"]]
    return "\n".join(lines)
