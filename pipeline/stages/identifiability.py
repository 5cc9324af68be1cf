"""How well a machine-rig run determines xi (Eq. 23), around a given xi.

    python -m washlab.pipeline.stages.identifiability --recording RUN.tdms --machine data/machines/paper.toml \
        --xi XI.json --out build/identifiability [--h 0.18] [--workers 2] [--window 8]

Runs 1 + 12 simulations of the whole recording (xi, and xi with each log-parameter moved by
+-h) on a Dask LocalCluster, each returning its contour residual vector on one fixed time
grid, and writes OUT/identifiability.json: the sensitivities, the Gauss-Newton covariance
and step of `washlab.machine.validation.identifiability` for the whole run and for the first WINDOW
seconds (the same simulations, the residual rows before WINDOW), and the E_D/E_F/E_M of
each simulation. XI is a JSON object {name: SI value} (xi_of a variant by default). This is
a diagnostic: the identification (`washlab validate --identify`) does not use it. Simulations
are stored as they finish (OUT/points/), so an interrupted run resumes.
"""
from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np
from washlab.machine.validation.envelope import load_validation_settings
from washlab.machine.validation.identifiability import gauss_newton
from washlab.machine.validation.compare import XI_NAMES, measured, xi_of
from washlab.pipeline.machines import evaluate_point, load_machine
from washlab.pipeline.cluster import resumable_map
from washlab.pipeline.stages.validate import DEFAULT_STEP, validation_archive, write_result

GRID_DT = 2e-3      # s: spacing of the residual grid (finer than any contour's point spacing)


def run_identifiability(*, recording: Path, machine_file: Path, xi: dict[str, float] | None, out_dir: Path,
                        h: float = math.log(1.2), workers: int = 2, windows: tuple[float, ...] = (8.0,),
                        step: float = DEFAULT_STEP, progress: bool = True) -> dict:

    out_dir = Path(out_dir)
    archive = validation_archive(Path(recording), out_dir)
    settings = load_validation_settings()
    spec = load_machine(str(machine_file))
    centre = dict(xi) if xi is not None else xi_of(spec)
    rec, meas = measured(str(archive))
    t_lo = max(max(m.upper.t[0], m.lower.t[0]) for m in meas.values()) + 0.5
    t_hi = min(min(m.upper.t[-1], m.lower.t[-1]) for m in meas.values()) - 0.1
    n = int(round((t_hi - t_lo) / GRID_DT)) + 1
    grid = np.linspace(t_lo, t_hi, n)
    base = {"machine_file": str(machine_file), "recording": str(archive), "step": float(step),
            "end": None, "residual_grid": [float(t_lo), float(t_hi), n]}
    xs = [dict(centre)]
    for name in XI_NAMES:
        for sgn in (1.0, -1.0):
            xs.append({**centre, name: centre[name] * math.exp(sgn * h)})
    points = [{**base, "xi": {k: float(f"{v:.10g}") for k, v in x.items()}} for x in xs]
    records = resumable_map(evaluate_point, points, out_dir, workers=workers, progress=progress,
                            description="identifiability")
    res = [np.asarray(r["result"]["residual"]) for r in records]
    channels = settings.displacement_channels + settings.force_channels
    n_blocks = 2 * len(channels)
    out = {"centre": centre, "h_log": h, "grid": base["residual_grid"], "windows": {},
           "simulations": [{"xi": r["point"]["xi"], **{k: r["result"][k] for k in
                            ("E_D", "E_F", "E_M", "sim_wall_s", "sim_cpu_s")}} for r in records]}
    for label, t_end in [("whole", None)] + [(f"first_{w:g}s", w) for w in windows]:
        keep = grid <= t_end if t_end is not None else np.ones(grid.size, bool)
        # independent residuals: the measured contour points inside the window, every block
        n_eff = sum(int(np.count_nonzero((c.t >= t_lo) & (c.t <= (t_end or t_hi))))
                    for m in meas.values() for c in (m.upper, m.lower))
        mask = np.tile(keep, n_blocks)
        out["windows"][label] = {
            combine: gauss_newton(XI_NAMES, res[0], res[1::2], res[2::2], h, n_blocks=n_blocks,
                                  n_eff=n_eff, combine=combine, mask=mask)
            for combine in ("sum", "rms")}
    write_result(out_dir / "identifiability.json", out)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--recording", type=Path, required=True)
    ap.add_argument("--machine", type=Path, required=True)
    ap.add_argument("--xi", type=Path, default=None, help="JSON {name: SI value}; default: the machine's")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--h", type=float, default=math.log(1.2), help="finite-difference step, log-parameters")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--window", type=float, action="append", default=None)
    a = ap.parse_args()
    xi = json.loads(a.xi.read_text()) if a.xi else None
    out = run_identifiability(recording=a.recording, machine_file=a.machine, xi=xi, out_dir=a.out,
                              h=a.h, workers=a.workers, windows=tuple(a.window or (8.0,)))
    for label, w in out["windows"].items():
        g = w["sum"]
        print(label, "sigma factor", {k: round(v, 3) for k, v in g["sigma_factor"].items()},
              "GN factor", {k: round(v, 3) for k, v in g["gauss_newton_factor"].items()})


if __name__ == "__main__":
    main()
