"""The eigen stage of `washlab run`: the variant's modes, its equilibrium and, beside them,
the reference machines' standstill modes against Appendix A.

`run_eigen(machine_toml, out_dir, rpms)` writes `OUT/eigen.json` (machine.linear's
`eigen_summary`, the static equilibrium, and under "comparison" the run's variant, the
paper machine and the appendix-a machine side by side: `compare_machines`) and the Campbell
figure. The comparison costs one undamped linearisation per reference machine (about a
second each); the report shows it as one table with the per-mode diagnosis.
"""
from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from washlab.data import shipped
from washlab.machine.assembly.build import assemble
from washlab.machine.assembly.equilibrium import solve_equilibrium
from washlab.machine.linear.comparison import compare_machines
from washlab.machine.linear.linearise import eigen_summary
from washlab.pipeline.figures.machine import eigen_vs_speed_figure
from washlab.pipeline.machines import load_machine
from washlab.rigs.fileio import write_json_atomic

# the machines every run's variant is shown beside: the paper's as printed, and the paper's
# updated against Appendix A (docs/machine.md, "washlab update")
REFERENCE_MACHINES = (shipped("machines", "paper.toml"), shipped("machines", "appendix_a.toml"))


def run_eigen(machine_toml: Path, out_dir: Path, rpms: Sequence[float],
              references: Sequence[Path] = REFERENCE_MACHINES) -> dict:
    """Linearise the machine of `machine_toml`, write OUT/eigen.json and eigen_vs_speed.png;
    return the stage's short summary."""
    spec = load_machine(str(machine_toml))
    summary = eigen_summary(spec, list(rpms))
    eq = solve_equilibrium(assemble(spec))     # how close the preloads put it to Table 4
    summary["equilibrium"] = {k: eq[k] for k in ("max_translation_mm", "max_rotation_deg",
                                                 "foot_forces_N", "strut_forces_N") if k in eq}
    summary["comparison"] = compare_machines([spec] + [load_machine(str(p)) for p in references])
    out_dir.mkdir(parents=True, exist_ok=True)
    write_json_atomic(out_dir / "eigen.json", summary)
    eigen_vs_speed_figure(summary, out_dir / "eigen_vs_speed.png")
    return {"standstill_hz": [round(m["f_hz"], 3) for m in summary["standstill"]],
            "equilibrium_offset_mm": eq.get("max_translation_mm"),
            "max_error_vs_appendix_a": {r["machine"]: round(r["max_error"], 4)
                                        for r in summary["comparison"]["rows"]}}
