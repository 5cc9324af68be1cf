"""The eigen stage of `washlab run`: the variant's modes, its equilibrium and, beside them,
the reference machines' standstill modes against Appendix A.

`run_eigen(machine_toml, out_dir, rpms)` writes `OUT/eigen.json` (machine.linear's
`eigen_summary`, the static equilibrium, and under "comparison" the run's variant, the
paper machine and the appendix-a machine side by side: `compare_machines`) and the Campbell
figure. The comparison costs one undamped linearisation per reference machine (about a
second each); the report shows it as one table with the per-mode diagnosis.

Under "diagnosis" it writes what `washlab eigen` prints as "mismatch to Appendix A ...
what moves it": the RMS log-mismatch of the suspension modes (1-6) and the housing modes
(7-12), and the candidate changes of `assumption_sensitivity` that reduce each most (about
three seconds: six more linearisations), so that the report can show it.
"""
from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from washlab.data import shipped
from washlab.machine.assembly.build import assemble
from washlab.machine.assembly.equilibrium import solve_equilibrium
from washlab.machine.linear.comparison import compare_machines
from washlab.machine.linear.linearise import assumption_sensitivity, eigen_summary, housing_corners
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
    summary["diagnosis"] = appendix_a_diagnosis(assumption_sensitivity(spec), housing_corners(spec))
    out_dir.mkdir(parents=True, exist_ok=True)
    write_json_atomic(out_dir / "eigen.json", summary)
    eigen_vs_speed_figure(summary, out_dir / "eigen_vs_speed.png")
    return {"standstill_hz": [round(m["f_hz"], 3) for m in summary["standstill"]],
            "equilibrium_offset_mm": eq.get("max_translation_mm"),
            "max_error_vs_appendix_a": {r["machine"]: round(r["max_error"], 4)
                                        for r in summary["comparison"]["rows"]}}


MODE_GROUPS = (("rms_suspension", "suspension modes 1-6"), ("rms_housing", "housing modes 7-12"))


def appendix_a_diagnosis(sensitivity: list[dict], corners: tuple[float, float] | None,
                         per_group: int = 2) -> dict:
    """The mismatch to Appendix A and what moves it, from `assumption_sensitivity` rows
    (the first: the machine as assumed): per mode group its RMS of log f/f_A and the
    `per_group` candidates that leave it smallest, likely causes first. With flexible
    housing corners the mismatch measures the corners as much as the assumptions
    (Appendix A is the paper's model on rigid corners): then each candidate's largest
    change of one mode instead."""
    base = sensitivity[0]
    out = {"rms_suspension": base["rms_suspension"], "rms_housing": base["rms_housing"],
           "housing_corners": None if corners is None else {"k_c": corners[0], "c_c": corners[1]}}
    if corners is not None:
        out["largest_changes"] = [{"candidate": r["candidate"], "changes": r["changes"],
                                   **r["largest_change"]} for r in sensitivity[1:]]
        return out
    out["what_moves_it"] = [{"modes": label, "candidate": r["candidate"], "changes": r["changes"],
                             "rms_before": base[key], "rms_after": r[key]}
                            for key, label in MODE_GROUPS
                            for r in sorted(sensitivity[1:], key=lambda r: r[key])[:per_group]]
    return out
