"""`washlab eigen` (linearisation, Section 5.1 / Appendix A) and `washlab verify` (the
integrator convergence study of Fig. 19).

    washlab eigen --variant paper [--rpm 0,250,500,750,1000]
    washlab eigen --machine data/machines/paper.toml --json
    washlab eigen --machine data/machines/paper.toml --compare data/machines/appendix_a.toml \
        --compare fitted-1a2b3c4d5e --db build/params.db
    washlab verify --machine data/machines/paper.toml --scenario data/scenarios/ramp_1000rpm.toml \
        --out build/verify
"""
from __future__ import annotations

from pathlib import Path

import click

from washlab.pipeline.cli import emit, json_option, stage
from washlab.pipeline.errors import PipelineInputError
from washlab.pipeline.commands.machine_options import load_spec, machine_options
from washlab.machine.linear.comparison import compare_machines
from washlab.machine.linear.linearise import assumption_sensitivity, eigen_summary, housing_corners
from washlab.pipeline.figures.machine import eigen_comparison_figure, eigen_vs_speed_figure
from washlab.rigs.fileio import write_json_atomic
from washlab.machine.solve.scenarios import load_scenario
from washlab.pipeline.stages.verify import run_verify

def _rpm_list(text: str) -> list[float]:
    try:
        values = [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise PipelineInputError(f"--rpm: expected a comma-separated list of speeds, got '{text}'") from None
    if not values or any(v < 0 for v in values):
        raise PipelineInputError("--rpm: speeds must be >= 0 rpm")
    return values


@click.command()
@machine_options
@click.option("--rpm", "rpm_text", default="0,250,500,750,1000", show_default=True,
              help="Drum speeds (rpm) at which to compute the undamped frequencies.")
@click.option("--zeta", default=None, type=click.FloatRange(min=0.0, max=1.0),
              help="Modal damping ratio for the modal construction (default: the model's own).")
@click.option("--compare", "compare", multiple=True,
              help="Another machine (a machine file, or a variant of --db) to show side by side with "
                   "this one against Appendix A; repeatable.")
@click.option("--out", "out_dir", default=None, type=click.Path(file_okay=False, path_type=Path),
              help="Also write eigen.json and the Fig. 24 style plot (eigen_vs_speed.png) here, and with "
                   "--compare eigen_comparison.png.")
@json_option
@stage
def eigen(variant, db_path, machine_file, rpm_text, zeta, compare, out_dir, as_json) -> None:
    """Natural frequencies and modes at standstill and against spin speed."""

    spec = load_spec(variant, db_path, machine_file)
    others = [_other(c, db_path) for c in compare]
    s = eigen_summary(spec, _rpm_list(rpm_text), zeta=zeta)
    s["sensitivity"] = assumption_sensitivity(spec)
    corners = housing_corners(spec)
    s["housing_corners"] = None if corners is None else {"k_c": corners[0], "c_c": corners[1]}
    s["sensitivity_note"] = None if corners is None else (
        f"the feet carry the housing through flexible corners (k_c {corners[0]:.4g} N/m, c_c {corners[1]:.4g} "
        "N s/m, a machine-level loop's housing_mode); every perturbed foot keeps them in series. Appendix A "
        "is the paper's model on rigid corners, so the mismatch to it measures the corners as much as "
        "these assumptions; shown instead: the mode each assumption moves most")
    if others:
        s["comparison"] = compare_machines([spec] + others)
    if out_dir is not None:
        out_dir.mkdir(parents=True, exist_ok=True)
        write_json_atomic(out_dir / "eigen.json", s)
        s["figure"] = str(eigen_vs_speed_figure(s, out_dir / "eigen_vs_speed.png"))
        if others:
            s["comparison_figure"] = str(eigen_comparison_figure(s["comparison"], out_dir / "eigen_comparison.png"))
    emit(s, as_json, _eigen_text)


def _other(source: str, db_path: Path):
    """A --compare machine: an existing file is a machine file, anything else a variant of --db."""
    path = Path(source)
    if path.is_file():
        return load_spec(None, db_path, path)
    if path.suffix == ".toml":
        raise PipelineInputError(f"--compare: machine file {path} does not exist")
    return load_spec(source, db_path, None)


def _eigen_text(s) -> str:
    lines = [f"machine {s['machine']}: undamped natural frequencies at standstill (Hz)",
             f"{'mode':>4} {'washlab':>9} {'App. A':>8} {'ratio':>6}  shape"]
    for m in s["standstill"]:
        ref = "" if m["appendix_a_hz"] is None else f"{m['appendix_a_hz']:8.2f} {m['ratio']:6.2f}"
        lines.append(f"{m['mode']:>4} {m['f_hz']:9.2f} {ref}  {m['shape']}")
    lines.append("against spin speed (gyroscopic terms of drum, motor rotor and unbalance):")
    for sp in s["speeds"]:
        lines.append(f"  {sp['rpm']:6.0f} rpm: " + " ".join(f"{f:.2f}" for f in sp["f_hz"][:8]))
    lines.append("damped (model's own linearised damping, standstill): " + ", ".join(
        f"{d['f_hz']:.2f} Hz zeta {d['zeta']:.2f}" for d in s["damped_model"][:6]))
    r = s["rayleigh"]
    lines.append(f"Rayleigh C = {r['alpha']:.3g} M + {r['beta']:.3g} K (zeta {r['zeta_target']:.2f} at "
                 f"{r['f1_hz']:.2f} and {r['f2_hz']:.2f} Hz)")
    if s.get("comparison"):
        lines += _comparison_text(s["comparison"])
    sens = s["sensitivity"]
    base = sens[0]
    if s.get("sensitivity_note"):
        lines.append(f"mismatch to Appendix A (RMS of log f/f_A): modes 1-6 {base['rms_suspension']:.2f}, "
                     f"modes 7-12 {base['rms_housing']:.2f}; but {s['sensitivity_note']}:")
        for r in sens[1:]:
            c = r["largest_change"]
            lines.append(f"  {r['candidate']}: mode {c['mode']} ({c['shape']}) {c['from_hz']:.2f} -> "
                         f"{c['to_hz']:.2f} Hz ({c['to_hz'] / c['from_hz'] - 1:+.1%})")
        return "\n".join(lines)
    lines.append(f"mismatch to Appendix A (RMS of log f/f_A): suspension modes {base['rms_suspension']:.2f}, "
                 f"housing modes {base['rms_housing']:.2f}; what moves it (likely causes first):")
    for key, label in (("rms_suspension", "suspension 1-6"), ("rms_housing", "housing 7-12")):
        best = sorted(sens[1:], key=lambda r: r[key])[:2]
        lines.append(f"  {label}: " + "; ".join(
            f"{r['candidate']} -> {r[key]:.2f} ({r['changes']})" for r in best))
    return "\n".join(lines)


def _comparison_text(c: dict) -> list[str]:
    """The machines' standstill frequencies side by side, each with its ratio to
    Appendix A, then each mode's shape per machine."""
    width = max(14, *(len(n) for n in c["machines"]))
    head = f"{'mode':>4} {'App. A':>7} " + " ".join(f"{n:>{width}}" for n in c["machines"])
    lines = ["side by side, undamped standstill frequencies (Hz) and their ratio to Appendix A:", head]
    for i, fa in enumerate(c["appendix_a_hz"]):
        cells = [f"{r['f_hz'][i]:7.2f} ({r['ratio'][i]:.3f})" for r in c["rows"]]
        lines.append(f"{i + 1:>4} {fa:7.2f} " + " ".join(f"{x:>{width}}" for x in cells))
    lines.append(f"{'':>12} " + " ".join(f"{'max ' + format(r['max_error'], '.1%'):>{width}}" for r in c["rows"]))
    lines.append("mode shapes (largest shares of tub and housing motion):")
    for i in range(len(c["appendix_a_hz"])):
        lines.append(f"{i + 1:>4} " + " | ".join(f"{r['machine']}: {r['shapes'][i]}" for r in c["rows"]))
    return lines


@click.command()
@machine_options
@click.option("--scenario", "scenario_file", required=True, type=click.Path(dir_okay=False, path_type=Path),
              help="Scenario TOML (data/scenarios/*.toml) whose first seconds are simulated at each step.")
@click.option("--steps", "steps_text", default="8,4,2,1,0.5", show_default=True,
              help="Solver steps to compare, ms (the finest is the reference).")
@click.option("--end", "end_time", default=None, type=click.FloatRange(min=0.0, min_open=True),
              help="Simulated time, s (default: the whole scenario; the 20 s ramp takes minutes).")
@click.option("--signal", default="force_LF", show_default=True, help="Machine-rig signal to compare.")
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False, path_type=Path),
              help="Folder for convergence.json and convergence.png.")
@json_option
@stage
def verify(variant, db_path, machine_file, scenario_file, steps_text, end_time, signal, out_dir,
           as_json) -> None:
    """Integrator convergence study as in Fig 19: a foot force at decreasing step size."""

    try:
        steps = [float(x) * 1e-3 for x in steps_text.split(",") if x.strip()]
    except ValueError:
        raise PipelineInputError(f"--steps: expected a comma-separated list in ms, got '{steps_text}'") from None
    summary = run_verify(load_spec(variant, db_path, machine_file), load_scenario(scenario_file),
                         steps, out_dir, end_time=end_time, signal=signal, progress=not as_json)
    emit(summary, as_json, lambda s: "\n".join(
        [f"convergence of {s['signal']} ({s['scenario']}, {s['end_s']:g} s) against the finest step:"]
        + [f"  step {r['step_s'] * 1e3:5.2f} ms: max diff {r['max_abs_diff']:.3g} "
           f"({r['rel_max_diff']:.2%} of range), rms {r['rms_diff']:.3g}, {r['cpu_s']:.1f} s CPU"
           for r in s["runs"]]
        + [f"converged (within 1 %) from step {s['converged_step_s'] * 1e3:g} ms" if s["converged_step_s"]
           else "no coarser step is within 1 % of the finest", f"figure: {s['figure']}"]))
