"""The verification stage (Fig. 19): a machine-rig signal at decreasing solver step.

`run_verify(spec, scenario, steps, out_dir, end_time=..., signal=...)` runs the integrator
convergence study of machine.verification, writes `<out_dir>/convergence.json` and the
Fig. 19-style figure, and returns the summary. `washlab verify` and `washlab run` call it.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

from washlab.pipeline.errors import PipelineInputError
from washlab.pipeline.stages.progress import count
from washlab.machine.solve.verification import convergence_study
from washlab.pipeline.figures.machine import convergence_figure
from washlab.rigs.fileio import write_json_atomic
from washlab.rigs.canonical import rig


def run_verify(spec, scenario, steps, out_dir: Path, *, end_time: float | None = None,
               signal: str = "force_LF", progress: bool = True) -> dict[str, Any]:
    """The convergence study of the module docstring; returns its summary (JSON-ready)."""
    steps = [float(h) for h in steps]
    if len(steps) < 2 or any(h <= 0 or h > 0.05 for h in steps):
        raise PipelineInputError("verify: give at least two steps between 0 and 50 ms")
    try:
        rig("machine").signal(signal)
    except KeyError as exc:
        raise PipelineInputError(str(exc).strip("'\"")) from None
    end_time = scenario.duration if end_time is None else float(end_time)
    with count(len(steps), "convergence study", "run", enabled=progress) as bar:
        study = convergence_study(spec, scenario, steps, end_time=end_time, signal=signal,
                                  progress=lambda h: bar.update(1))
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    png = convergence_figure(study, out_dir / "convergence.png")
    summary = {"machine": study["machine"], "scenario": study["scenario"], "signal": signal,
               "end_s": end_time, "figure": str(png), "converged_step_s": study["converged_step_s"],
               "runs": [{k: r[k] for k in ("step_s", "max_abs_diff", "rms_diff", "rel_max_diff", "cpu_s")}
                        for r in study["runs"]]}
    write_json_atomic(out_dir / "convergence.json", summary)
    return summary
