"""`washlab loop`: trace a residual to a missing effect, at component level (a fit) or machine level (a recording)."""
from __future__ import annotations

from pathlib import Path
from typing import Any

import click

from washlab.pipeline.cli import emit, json_option, stage
from washlab.pipeline.errors import PipelineInputError
from washlab.pipeline.stages.loop_component import run_loop_component
from washlab.pipeline.stages.loop_machine import MachineLoopRequest, MachineSource, run_loop_machine


@click.command("loop")
@click.argument("fit_file", required=False, type=click.Path(dir_okay=False, path_type=Path))
@click.option("--cycles", "cycles", multiple=True, type=click.Path(path_type=Path),
              help="Cycle files or folders (default: the fit's own inputs).")
@click.option("--model", default=None,
              help="Fitted model to start from (default: the best by E_M).")
@click.option("--out", "out_dir", required=True,
              type=click.Path(file_okay=False, path_type=Path),
              help="Output folder; the loop writes OUT/loop/component_<component>.json.")
@click.option("--no-figures", is_flag=True, help="Do not draw the residual figures.")
@click.option("--recording", "recordings", multiple=True, type=click.Path(dir_okay=False, path_type=Path),
              help="Machine level: a machine-rig recording (archive .mcap or raw file) instead of FIT_FILE. "
                   "Repeated: the first is fitted, every further run of the same machine is a check run "
                   "that an accepted effect must carry over to (an extra unbalance needs one with the "
                   "unbalance elsewhere).")
@click.option("--variant", default=None, help="Machine level: database variant to start from (with --db).")
@click.option("--db", "db_path", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Machine level: parameter database holding --variant.")
@click.option("--machine", "--machine-file", "machine_file",
              type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Machine level: a machine TOML (e.g. data/machines/paper.toml) instead of a "
                   "variant (--machine as for validate, eigen and simulate).")
@click.option("--scenario", "--scenario-file", "scenario_file",
              type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Machine level: the scenario (default: the one the recording names).")
@click.option("--step", type=click.FloatRange(min=1e-5, max=0.02), default=1e-3, show_default=True,
              help="Machine level: solver step, s.")
@click.option("--end", type=click.FloatRange(min=0.0, min_open=True), default=None,
              help="Machine level: compare the first END seconds only.")
@click.option("--max-effects", type=click.IntRange(min=1), default=1, show_default=True,
              help="Machine level: effects accepted in turn (forward selection).")
@click.option("--max-sims", type=click.IntRange(min=1), default=3, show_default=True,
              help="Machine level: simulations per machine-candidate fit.")
@click.option("--write-variant", is_flag=True,
              help="Machine level: store the augmented model as a new variant of --db derived from "
                   "--variant (exit 2 if no effect is accepted).")
@click.option("--variant-name", default=None,
              help="Machine level: name of the new variant (default: <variant>+loop:<effect>).")
@json_option
@stage
def loop(fit_file: Path | None, out_dir: Path, as_json: bool, **given: Any) -> None:
    """Analyse the residual of FIT_FILE (fits/<component>.fit.json), rank the candidate
    effects on held-out experiments, accept one only where it generalises.

    With --recording (and --variant/--db or --machine) the machine level: the
    residual of a validation run (envelopes against spin speed, orders of the raw
    residual), machine and sensor candidates, held out on the run-down."""
    recordings = given["recordings"]
    if not recordings:
        if given["write_variant"] or given["variant_name"] is not None:
            raise PipelineInputError("--write-variant and --variant-name belong to the machine level (--recording)")
        if fit_file is None:
            raise PipelineInputError("give FIT_FILE (component level) or --recording (machine level)")
        summary = run_loop_component(fit_file, out_dir, cycle_paths=list(given["cycles"]) or None,
                                     model=given["model"], plots=not given["no_figures"],
                                     progress=not as_json)
        emit(summary, as_json, _text)
        return
    if fit_file is not None:
        raise PipelineInputError("give FIT_FILE (component level) or --recording (machine level), not both")
    emit(run_loop_machine(_machine_request(given, progress=not as_json), out_dir), as_json, _machine_text)


def _machine_request(given: dict[str, Any], progress: bool) -> MachineLoopRequest:
    """The machine-level loop the options ask for: the first recording fitted, every
    further one a check run."""
    recordings = given["recordings"]
    machine = MachineSource(given["variant"], given["db_path"], given["machine_file"])
    return MachineLoopRequest(recordings[0], machine, checks=tuple(recordings[1:]),
                              scenario_file=given["scenario_file"], step=given["step"], end=given["end"],
                              max_effects=given["max_effects"], max_sims=given["max_sims"],
                              plots=not given["no_figures"], progress=progress,
                              write_variant="yes" if given["write_variant"] else "no",
                              variant_name=given["variant_name"])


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


def _mm(e: dict | None, part: str, key: str) -> str:
    return "-" if not e else f"{e[part][key] * (1e3 if key != 'E_F' else 1.0):.3g}"


def _machine_text(s: dict[str, Any]) -> str:
    b, a = s["before"], s["after"]
    lines = [f"machine-level loop on {s['variant']} against {s['recording']}: {s['status']}",
             s["message"], f"held out: {s['holdout']}"]
    for c in s.get("check_runs") or []:
        lines.append(f"check run: {Path(c['recording']).name} ({c['scenario']}, "
                     f"{c['declared_unbalance_kg']:g} kg declared)")
    lines.append(f"{'':<24}{'before':>10}{'after':>10}")
    whole = s.get("whole_run") or {}
    wb, wa = {"whole": whole.get("before")}, {"whole": whole.get("after")} if whole.get("after") else None
    for part in ("training", "held_out", "whole"):
        for key, unit in (("E_D", "mm"), ("E_F", "N"), ("E_M", "mm")):
            before, after = (wb, wa) if part == "whole" else (b, a)
            if part == "whole" and not whole.get("before"):
                continue
            lines.append(f"{key + ' ' + part.replace('_', '-') + ' (' + unit + ')':<24}"
                         f"{_mm(before, part, key):>10}{_mm(after, part, key):>10}")
    lines.append("candidates (screening gain, held-out residual gain):")
    for c in s["candidates"]:
        gain = "-" if c.get("held_out_gain") is None else f"{100 * c['held_out_gain']:+.1f} %"
        lines.append(f"  {c['label']:<36} {c['screening_gain']:+.3f} {gain:>9}  {c['reason']}")
    for e in s["accepted"]:
        for n, p in e["params"].items():
            lines.append(f"  {e['label']}: {n} = {p['value']:.4g} +- {p['stderr']:.2g} {p['unit']}")
    lines.append("signature: " + "; ".join(s["signature_before"]["features"]))
    w = s.get("variant_written")
    if w:
        lines.append(f"variant {w['variant']} (from {w['base']}) in {w['db']}"
                     + (": unchanged, written by an earlier loop" if w.get("unchanged") else
                        f": records {', '.join(str(r) for r in w['records'])}"))
    lines.append(f"summary: {s['summary_file']}")
    return "\n".join(lines)
