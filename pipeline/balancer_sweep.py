"""Section 5.2 balancer study: the scenario figure (Fig. 32a-c) and the C_B sweep (Fig. 32d).

The simulations run on the suspended-tub test carrier (machine/balancer_rig.py), not on the
full machine; the sweep goes through `pipeline.cluster.resumable_map` (Dask), one stored
result per C_B value, so an interrupted sweep continues where it stopped.
"""
from __future__ import annotations

import functools
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from .cluster import resumable_map

DATA = Path(__file__).resolve().parent.parent / "data"
DEFAULT_FILES = {
    "balancer": DATA / "balancer.toml",
    "carrier": DATA / "carriers" / "suspended_tub.toml",
    "scenario": DATA / "scenarios" / "balancer.toml",
}


def _specs(files: dict[str, str | Path] | None = None):
    from washlab.machine.balancer import load_balancer_toml
    from washlab.machine.balancer_rig import load_carrier_toml, load_scenario_toml

    f = {**DEFAULT_FILES, **(files or {})}
    return (load_balancer_toml(f["balancer"]), load_carrier_toml(f["carrier"]),
            load_scenario_toml(f["scenario"]))


def sweep_values(scenario) -> np.ndarray:
    """C_B values of the scenario's [sweep] table, SI (N m s/rad)."""
    s = scenario.sweep
    return np.linspace(float(s.get("c_b_first", 1.0)), float(s.get("c_b_last", 200.0)),
                       int(s.get("points", 300)))


def balancer_point(point: dict[str, Any], *, files: dict[str, str] | None = None) -> dict[str, Any]:
    """One sweep point: simulate with C_B = point["c_b"] [N m s/rad]; plain-JSON results.

    pp_*: peak-to-peak of the rotating system's CoM over the whole run (Fig. 32d), m;
    pp_hold_*: over the last 2 s at top speed, m; balls_vs_unbalance_deg: angle of each
    plane's ball mass centre from the unbalance at the end (180 = opposite).
    """
    from washlab.machine.balancer_rig import peak_to_peak, run_balancer_case

    balancer, carrier, scenario = _specs(files)
    run = run_balancer_case(carrier, scenario, balancer, c_b=float(point["c_b"]))
    pp = peak_to_peak(run)
    hold = peak_to_peak(run, start=run.time[-1] - 2.0)
    balls = np.exp(1j * run.ball_angles[-1]).sum(axis=1)
    rel = np.degrees(np.angle(balls * np.exp(-1j * run.unbalance_angle[-1]))) % 360.0
    return {"c_b": float(point["c_b"]), "pp_x": pp[0], "pp_y": pp[1], "pp_z": pp[2],
            "pp_hold_x": hold[0], "pp_hold_y": hold[1], "pp_hold_z": hold[2],
            "balls_vs_unbalance_deg": rel.tolist(), "sim_seconds": float(run.time[-1]),
            "solver_seconds": run.wall_time}


def run_balancer_sweep(out_dir: str | Path, *, c_b_values=None, workers: int = 2,
                       scheduler: str | None = None, client=None, progress: bool = True,
                       files: dict[str, str] | None = None, robust_from: float = 80.0) -> dict[str, Any]:
    """Sweep C_B; robust_from: the C_B [N m s/rad] splitting the sensitivity summary (the
    paper's "C_B > 80"). Writes out_dir/points/*.json, out_dir/balancer_sweep.csv and the Fig. 32d
    plot out_dir/balancer_sweep.png. Returns a summary."""
    import pandas as pd

    out_dir = Path(out_dir)
    _, _, scenario = _specs(files)
    values = sweep_values(scenario) if c_b_values is None else np.asarray(c_b_values, float)
    points = [{"c_b": round(float(v), 10)} for v in values]
    fn = functools.partial(balancer_point, files={k: str(v) for k, v in (files or {}).items()})
    records = resumable_map(fn, points, out_dir, client=client, workers=workers,
                            scheduler=scheduler, progress=progress, description="C_B sweep")
    rows = [{k: v for k, v in r["result"].items() if k != "balls_vs_unbalance_deg"} | {"seconds": r["seconds"]}
            for r in records]
    table = pd.DataFrame(rows).sort_values("c_b")
    _write_csv(table, out_dir / "balancer_sweep.csv")
    plot_sweep(table, out_dir / "balancer_sweep.png")
    return {"points": len(points), "table": str(out_dir / "balancer_sweep.csv"),
            "figure": str(out_dir / "balancer_sweep.png"), **sweep_findings(table, robust_from)}


def sweep_findings(table, robust_from: float = 80.0) -> dict[str, Any]:
    """Local maxima of pp per direction, and the mean sensitivity |d pp / d C_B| [m per
    N m s/rad] below and above `robust_from`."""
    out: dict[str, Any] = {}
    c = table["c_b"].to_numpy()
    for axis in "xyz":
        pp = table[f"pp_{axis}"].to_numpy()
        interior = np.flatnonzero((pp[1:-1] > pp[:-2]) & (pp[1:-1] > pp[2:])) + 1
        slope = np.abs(np.gradient(pp, c)) if len(c) > 2 else np.zeros_like(pp)
        out[f"local_maxima_{axis}"] = [float(c[i]) for i in interior]
        out[f"pp_{axis}_range_m"] = [float(pp.min()), float(pp.max())]
        for name, sel in (("below", c < robust_from), ("above", c >= robust_from)):
            out[f"mean_abs_slope_{axis}_{name}"] = float(slope[sel].mean()) if sel.any() else None
    out["robust_from"] = robust_from
    return out


def _write_csv(table, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    os.close(fd)
    table.to_csv(tmp, index=False)
    os.replace(tmp, path)


def _save(fig, path: Path) -> None:
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=path.suffix, dir=path.parent)
    os.close(fd)
    fig.savefig(tmp, dpi=120)
    os.replace(tmp, path)


def plot_sweep(table, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    for axis in "xyz":
        ax.plot(table["c_b"], 1e3 * table[f"pp_{axis}"], label=axis)
    ax.set_xlabel("C_B [N m s/rad] (paper: 'Nms/rad')")
    ax.set_ylabel("peak-to-peak of rotating-system CoM [mm]")
    ax.set_title("Fig. 32d: C_B sweep (suspended-tub test carrier)")
    ax.legend()
    ax.grid(True, alpha=0.3)
    fig.tight_layout()
    _save(fig, path)
    plt.close(fig)


def run_scenario_figure(out_path: str | Path, *, c_b_values=(1.0, 100.0),
                        files: dict[str, str] | None = None) -> dict[str, Any]:
    """Fig. 32a-c: CoM of the rotating system in x, y, z without and with balancers."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from washlab.machine.balancer_rig import peak_to_peak, run_balancer_case

    balancer, carrier, scenario = _specs(files)
    runs = {"no balancer": run_balancer_case(carrier, scenario, None)}
    for c_b in c_b_values:
        runs[f"C_B = {c_b:g} N m s/rad"] = run_balancer_case(carrier, scenario, balancer, c_b=c_b)
    fig, axes = plt.subplots(3, 1, figsize=(8, 8), sharex=True)
    for label, run in runs.items():
        for k, ax in enumerate(axes):
            ax.plot(run.time, 1e3 * (run.com[:, k] - run.com_reference[k]), lw=0.6, label=label)
    for ax, name in zip(axes, "xyz"):
        ax.set_ylabel(f"{name} [mm]")
        ax.grid(True, alpha=0.3)
    axes[0].legend(loc="upper left", fontsize=8)
    axes[0].set_title("Fig. 32a-c: CoM of drum + unbalance + balls (suspended-tub test carrier)")
    axes[-1].set_xlabel("time [s]")
    fig.tight_layout()
    out_path = Path(out_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    _save(fig, out_path)
    plt.close(fig)
    return {"figure": str(out_path),
            "peak_to_peak_mm": {k: (1e3 * peak_to_peak(r)).round(2).tolist() for k, r in runs.items()},
            "peak_to_peak_hold_mm": {k: (1e3 * peak_to_peak(r, start=r.time[-1] - 2.0)).round(2).tolist()
                                     for k, r in runs.items()}}
