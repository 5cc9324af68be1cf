"""The validate stage: contour-envelope validation of a variant, and identification of xi.

`validate(variant=..., recording=..., out_dir=...)` simulates the variant under the
recording's scenario, writes <out>/validation/errors.json (E_D, E_F, E_M, per-channel
peak-to-peak, envelope_errors.save_envelope_errors) and the contour plots against spin speed
(displacements.png, Fig. 22; forces.png, Fig. 23).

With identify=True it then finds xi (Eq. 23) by repeated simulation (`identify_xi`) and
writes errors.json with "before" and "after" entries, the plots of the identified variant
(*_after.png) and identification.json (every simulation's xi, E_M and time). xi* is
stored in the database as new bushing records and a new variant
`<variant>-xi-<hash>` (washlab.machine.database.merge.fitted_variant).

The optimiser (derivative-free: no derivative of the model is asked for, only simulations;
in log-parameters within bounds): each iteration polls the 2n points x +- h e_i around the
current point x, evaluated at once on the Dask cluster. Every simulation returns its contour
residual vector (`washlab.machine.validation.envelope.residual_vector` on one fixed time grid),
so the poll is also a central-difference stencil: its Jacobian gives the Gauss-Newton model
of E_M (`washlab.machine.validation.identifiability`; E_M is a sum of contour RMS errors, so each
block is weighted by its inverse norm). Its Levenberg-Marquardt steps for the dampings
LM_DAMPING, each limited to a trust region of 2h, are evaluated together with the point
of the diagonal quadratic model (each coordinate's
parabola minimum through f(x - h e_i), f(x), f(x + h e_i), clipped to +-h). The best point
found becomes the new centre if it lowers E_M by more than MIN_GAIN; otherwise the search
has converged if the poll's Gauss-Newton step is below h_min in every parameter, and
else h halves. It stops there, at the simulation budget, or when h < h_min. The last poll around the final point gives the
Gauss-Newton covariance of the identified log-parameters (their uncertainty, reported with
xi*). Every simulation is stored at once (pipeline.cluster.resumable_map, in
<out>/validate_work/identify/), so an interrupted identification resumes where it was.
"""
from __future__ import annotations

import hashlib
import json
import math
import time
from pathlib import Path
from typing import Any

import numpy as np

from washlab.pipeline.errors import PipelineInputError
from washlab.data import shipped
from washlab.machine.validation.envelope import plot_contours, load_validation_settings, save_envelope_errors, _finite_or_none
from washlab.machine.validation.compare import _base_spec, compare, xi_of, with_xi, XI_UNITS, XI_NAMES, evaluate_point, measured, residual_grid, STRUTS
from washlab.rigs.ingest.stage import run_ingest
from washlab.rigs.fileio import write_json_atomic, sha256_file, washlab_version
from washlab.pipeline.cluster import dask_client, resumable_map
from washlab.machine.validation.identifiability import gauss_newton
from washlab.machine.database.connection import now_utc, open_db, transaction
from washlab.machine.database.records import add_record, add_run
from washlab.machine.database.variants import create_variant, list_variants

# log-parameter bounds: xi may move by at most this factor from the variant's value (both
# ways): the bushings are rubber parts of known type, not free parameters
BOUND_FACTOR = 4.0
START_STEP = math.log(1.6)      # first poll step in log-parameters: +-60 %
MIN_STEP = math.log(1.05)       # stop when the step is below +-5 %
LM_DAMPING = (0.0, 1.0, 10.0)    # Levenberg-Marquardt dampings tried after each poll
MIN_GAIN = 1e-3                 # a new centre must lower E_M by this fraction (0.1 %): smaller
                                # gains are within the solver's tolerances and only wander
WORK = "validate_work"          # <out>/validate_work/: the ingested recording, the stored simulations
                                # (outside validation/, which the report reads whole)


def _plots(contours: dict, settings, folder: Path, suffix: str, title: str) -> list[str]:

    sim, meas = contours["sim"], contours["meas"]
    disp = {c: (sim[c], meas[c]) for c in settings.displacement_channels}
    force = {c: (sim[c], meas[c]) for c in settings.force_channels}
    return [str(plot_contours(disp, folder / f"displacements{suffix}.png", title=f"{title}: P_TC (Fig. 22)",
                              scale=1e3, unit="mm")),
            str(plot_contours(force, folder / f"forces{suffix}.png", title=f"{title}: foot forces (Fig. 23)",
                              unit="N"))]


def _spec(db_path, variant, machine_file):
    return _base_spec(None if db_path is None else str(db_path), variant,
                      None if machine_file is None else str(machine_file))


def _archive(recording: Path, out_dir: Path, channel_map: Path | None = None) -> Path:
    """The recording as an archive: an .mcap as it is, a raw machine-rig file ingested
    (data/maps/machine.toml, or `channel_map`) into <out>/validate_work/recording/."""
    return archive_of(recording, out_dir / WORK / "recording", channel_map=channel_map)


def archive_of(recording: Path, work_dir: Path, channel_map: Path | None = None) -> Path:
    """A machine-rig recording as an archive: an .mcap as it is, a raw file ingested with
    `channel_map` (default data/maps/machine.toml, the project's own rig) into `work_dir`."""
    if not recording.exists():
        raise PipelineInputError(f"recording {recording} does not exist")
    if recording.suffix.lower() == ".mcap":
        if channel_map is not None:
            raise PipelineInputError(f"recording {recording} is an archive, already ingested: "
                                     "--map applies to raw files only")
        return recording

    maps = channel_map or shipped("maps", "machine.toml")
    s = run_ingest([recording], "machine", maps, work_dir)
    if s["failed"]:
        hint = "" if channel_map is not None else (
            " (read with the project rig's map data/maps/machine.toml; a file of another lab's "
            "layout needs its own channel map: --map FILE, see docs/raw-data.md)")
        raise PipelineInputError(f"{s['failed'][0]['error']}{hint}")
    return Path(s["ingested"][0]["output"])


def validate(*, variant: str | None, recording: Path, out_dir: Path, db_path: Path | None = None,
             machine_file: Path | None = None, scenario_file: Path | None = None,
             step: float = 1e-3, end: float | None = None, identify: bool = False,
             max_sims: int = 60, workers: int = 2, scheduler: str | None = None,
             progress: bool = True, subfolder: str | None = None,
             channel_map: Path | None = None) -> dict[str, Any]:
    """Run the validate stage; returns its summary (JSON-ready). Its files go to
    <out>/validation/, or <out>/validation/<subfolder>/ (a further recording of a run)."""

    out_dir = Path(out_dir)
    folder = out_dir / "validation" if subfolder is None else out_dir / "validation" / subfolder
    archive = _archive(Path(recording), out_dir, None if channel_map is None else Path(channel_map))
    spec = _spec(db_path, variant, machine_file)
    settings = load_validation_settings()
    t0 = time.perf_counter()
    before = compare(spec, archive, scenario_file=scenario_file, step=step, end=end)
    folder.mkdir(parents=True, exist_ok=True)      # after the checks: a refusal leaves no folder
    sim_before = time.perf_counter() - t0
    summary: dict[str, Any] = {
        "variant": spec.name, "recording": str(archive), "scenario": before["scenario"].name,
        "step_s": step, "end_s": end, "out": str(folder),
        "before": _brief(before["errors"]), "xi_before": xi_of(spec), "simulation_s": sim_before,
        "alignment": before["alignment"], "glitches": before["glitches"],
        "figures": _plots(before, settings, folder, "", f"{spec.name} vs measurement")}
    entries = {"variant": spec.name, "recording": str(archive), "scenario": before["scenario"].name,
               "alignment": before["alignment"], "glitches": before["glitches"]}
    if not identify:
        save_envelope_errors(before["errors"], folder / "errors.json", extra=entries)
        summary["errors_file"] = str(folder / "errors.json")
        return summary
    ident = identify_xi(spec, archive, db_path=db_path, variant=variant, machine_file=machine_file,
                        scenario_file=scenario_file, step=step, end=end, max_sims=max_sims,
                        workers=workers, scheduler=scheduler, out_dir=out_dir / WORK / "identify",
                        progress=progress)
    after = compare(with_xi(spec, ident["xi"], name=f"{spec.name} + xi*"), archive,
                    scenario_file=scenario_file, step=step, end=end)
    summary["figures"] += _plots(after, settings, folder, "_after", f"{spec.name} + xi* vs measurement")
    summary["after"] = _brief(after["errors"])
    summary["xi_after"] = ident["xi"]
    summary["identification"] = {k: ident[k] for k in ("simulations", "wall_s", "sim_wall_s_mean",
                                                      "sim_wall_s_total", "sim_cpu_s_mean", "iterations",
                                                      "workers", "scheduler", "converged", "uncertainty")}
    if db_path is not None and variant is not None:
        summary["stored"] = store_xi(db_path, variant, ident["xi"], archive, summary)
    doc = {"before": before["errors"].to_dict(), "after": after["errors"].to_dict(), **entries,
           "xi_before": summary["xi_before"], "xi_after": ident["xi"],
           "identification": summary["identification"]}
    _write(folder / "errors.json", doc)
    _write(folder / "identification.json", {**ident, "xi_units": _units()})
    summary["errors_file"] = str(folder / "errors.json")
    return summary


def _units():
    return XI_UNITS


def _write(path: Path, doc: dict) -> None:
    write_json_atomic(path, _finite_or_none(doc), sort_keys=True)


def _brief(e) -> dict[str, Any]:
    return {"E_D": e.E_D, "E_F": e.E_F, "E_M": e.E_M, "E_D_mm": e.E_D * 1e3, "E_M_mm": e.E_M * 1e3,
            "peak_to_peak_error": {c: ce.peak_to_peak_error for c, ce in e.channels.items()},
            "peak_to_peak_relative": {c: ce.peak_to_peak_relative for c, ce in e.channels.items()}}


def identify_xi(spec, archive: Path, *, db_path, variant, machine_file, scenario_file, step, end,
                max_sims: int, workers: int, scheduler: str | None, out_dir: Path,
                progress: bool = True, client=None) -> dict[str, Any]:
    """Find xi minimising E_M by repeated simulation (the optimiser of the module docstring)."""

    if max_sims < 1:
        raise PipelineInputError(f"--max-sims must be at least 1, got {max_sims}")
    x0 = {n: math.log(v) for n, v in xi_of(spec).items()}
    if any(not math.isfinite(v) for v in x0.values()):
        raise PipelineInputError(f"variant '{spec.name}': xi must be positive to be identified")
    lo = {n: v - math.log(BOUND_FACTOR) for n, v in x0.items()}
    hi = {n: v + math.log(BOUND_FACTOR) for n, v in x0.items()}
    settings = load_validation_settings()
    grid, n_eff = residual_grid(measured(str(archive), end, None,
                                         None if scenario_file is None else str(scenario_file))[1])
    n_blocks = 2 * len(settings.displacement_channels + settings.force_channels)
    context = {"db": None if db_path is None else str(db_path), "variant": variant,
               "machine_file": None if machine_file is None else str(machine_file),
               "recording": str(archive), "scenario_file": None if scenario_file is None else str(scenario_file),
               "step": float(step), "end": end, "residual_grid": grid}
    history: list[dict] = []
    polls: list[dict] = []
    t_start = time.perf_counter()

    def run(xs: list[dict], cl, role: str) -> list[tuple[float, np.ndarray]]:
        xs = xs[:max(0, max_sims - len(history))]
        points = [{**context, "xi": {n: _digits(math.exp(x[n])) for n in XI_NAMES}} for x in xs]
        records = resumable_map(evaluate_point, points, out_dir, client=cl, workers=workers,
                                progress=progress, description="identify xi") if points else []
        for x, r in zip(xs, records):
            res = r["result"]
            history.append({"xi": r["point"]["xi"], "E_M": res["E_M"], "E_D": res["E_D"], "E_F": res["E_F"],
                            "seconds": r["seconds"], "cpu_s": res.get("sim_cpu_s"), "role": role,
                            "log": dict(x)})
        return [(r["result"]["E_M"], np.asarray(r["result"]["residual"])) for r in records]

    def clip(x):
        return {n: min(hi[n], max(lo[n], v)) for n, v in x.items()}

    iterations, converged = 0, False
    with _maybe_client(client, workers, scheduler, dask_client) as cl:
        x, (fx, rx) = dict(x0), run([dict(x0)], cl, "start")[0]
        h = START_STEP
        while len(history) < max_sims:
            iterations += 1
            poll = [clip({**x, n: x[n] + sgn * h}) for n in XI_NAMES for sgn in (1.0, -1.0)]
            f_poll = run(poll, cl, "poll")
            cand = list(zip(poll, f_poll))
            if len(f_poll) == len(poll):
                g = _gauss_newton(x, rx, poll, [r for _, r in f_poll], n_blocks, n_eff, settings.combine)
                polls.append({"centre_log": dict(x), "h_log": h, **g})
                model = [clip(_limited(x, step, 2.0 * h)) for step in _lm_steps(g)]
                model.append(clip(_parabolas(x, fx, [f for f, _ in f_poll], h)))
                cand += list(zip(model, run(model, cl, "model")))
            best_x, (best_f, best_r) = min(cand, key=lambda c: c[1][0])
            if best_f < fx * (1.0 - MIN_GAIN):
                x, fx, rx = best_x, best_f, best_r
                continue
            # the centre stays best: converged if the Gauss-Newton model of this poll also
            # puts the minimum within h_min of it, else look closer
            if polls and polls[-1]["centre_log"] == x and \
                    max(abs(v) for v in polls[-1]["gauss_newton_step_log"].values()) < MIN_STEP:
                converged = True
                break
            h *= 0.5
            if h < MIN_STEP:
                converged = True
                break
    wall = time.perf_counter() - t_start
    secs = [r["seconds"] for r in history]
    cpus = [r["cpu_s"] for r in history if r["cpu_s"] is not None]
    at_x = [p for p in polls if p["centre_log"] == x]
    uncertainty = at_x[-1] if at_x else (polls[-1] if polls else None)
    # xi* as it was simulated (the points carry xi to 10 digits): E_M is a function of the
    # solver's Newton iterations too, and moves by ~1e-4 for a change in the 11th digit
    return {"xi": {n: _digits(math.exp(x[n])) for n in XI_NAMES}, "E_M": fx, "simulations": len(history),
            "iterations": iterations, "converged": converged, "final_step_log": h, "wall_s": wall,
            "sim_wall_s_mean": float(np.mean(secs)) if secs else 0.0,
            "sim_wall_s_total": float(np.sum(secs)),
            "sim_cpu_s_mean": float(np.mean(cpus)) if cpus else None,
            "workers": workers if not scheduler else None, "scheduler": scheduler,
            "bounds_factor": BOUND_FACTOR, "residual_grid": grid, "n_eff": n_eff,
            "uncertainty": None if uncertainty is None else {
                "at_xi_star": bool(at_x), "sigma_log": uncertainty["sigma_log"],
                "sigma_factor": uncertainty["sigma_factor"], "correlation": uncertainty["correlation"],
                "condition": uncertainty["condition"], "h_log": uncertainty["h_log"]},
            "polls": polls, "history": history}


def _digits(v: float) -> float:
    """A parameter value as the simulation points carry it (10 significant digits)."""
    return float(f"{v:.10g}")


def _gauss_newton(x, rx, poll, r_poll, n_blocks, n_eff, combine) -> dict:
    """The Gauss-Newton model of one poll (washlab.machine.validation.identifiability) around x: its
    step, the covariance of the log-parameters, the correlations. The poll points must be
    x +- h e_i in XI_NAMES order; a point clipped at a bound falls back to a one-sided
    difference (the residual at x stands in for the clipped side)."""

    plus, minus, spans = [], [], []
    for i, n in enumerate(XI_NAMES):
        rp, rm = r_poll[2 * i], r_poll[2 * i + 1]
        dp, dm = poll[2 * i][n] - x[n], x[n] - poll[2 * i + 1][n]
        if dp <= 0 and dm <= 0:
            raise PipelineInputError(f"{n}: its bounds leave no room for a difference")
        if dp <= 0:                         # at the upper bound: the lower side only
            rp = rx
        elif dm <= 0:
            rm = rx
        plus.append(rp)
        minus.append(rm)
        spans.append(max(dp, 0.0) + max(dm, 0.0))
    # gauss_newton takes one h (columns (plus - minus) / 2h): scale each column to it
    h = float(np.median(spans)) / 2.0
    plus = [rx + (p - rx) * (2.0 * h / d) for p, d in zip(plus, spans)]
    minus = [rx + (m - rx) * (2.0 * h / d) for m, d in zip(minus, spans)]
    return gauss_newton(XI_NAMES, rx, plus, minus, h, n_blocks=n_blocks, n_eff=n_eff, combine=combine)


def _lm_steps(g: dict) -> list[dict]:
    """The Levenberg-Marquardt steps -(H + lambda diag H)^-1 grad of a poll's Gauss-Newton
    model for each lambda of LM_DAMPING (0: the Gauss-Newton step; large: towards steepest
    descent, shorter), evaluated side by side: the model is linear in the log-parameters
    and E_M is not, so which damping gets furthest is found by simulation."""

    H, grad = np.asarray(g["hessian"]), np.asarray(g["gradient"])
    out = []
    for lam in LM_DAMPING:
        step = -np.linalg.lstsq(H + lam * np.diag(np.diag(H)), grad, rcond=None)[0]
        out.append(dict(zip(XI_NAMES, step.tolist())))
    return out


def _limited(x: dict, step: dict, radius: float) -> dict:
    """x + step, the step scaled down so no component exceeds `radius` (a trust region)."""
    big = max(abs(v) for v in step.values())
    f = min(1.0, radius / big) if big > 0 else 0.0
    return {n: x[n] + f * step[n] for n in x}


def _parabolas(x: dict, fx: float, f_poll: list[float], h: float) -> dict:
    """Each coordinate's parabola minimum through f(x - h e_i), f(x), f(x + h e_i), clipped
    to +-h (downhill by h where the parabola opens downwards)."""

    model = dict(x)
    for i, n in enumerate(XI_NAMES):
        fp, fm = f_poll[2 * i], f_poll[2 * i + 1]
        curv = fp - 2.0 * fx + fm
        d = 0.5 * h * (fm - fp) / curv if curv > 0 else (h if fp < fm else -h)
        model[n] = x[n] + float(np.clip(d, -h, h))
    return model


class _maybe_client:
    """The given Dask client, or one made for the identification (closed afterwards)."""

    def __init__(self, client, workers, scheduler, factory):
        self.client, self.cm = client, None
        if client is None and (workers > 0 or scheduler):
            self.cm = factory(workers, scheduler)

    def __enter__(self):
        return self.cm.__enter__() if self.cm is not None else self.client

    def __exit__(self, *exc):
        return self.cm.__exit__(*exc) if self.cm is not None else False


def store_xi(db_path: Path, variant: str, xi: dict[str, float], archive: Path, summary: dict) -> dict:
    """xi* as two bushing records (lower, upper; held parameters from the variant) in one
    run, and the variant `<variant>-xi-<hash>` with them in all eight bushing slots."""

    spec = with_xi(_spec(db_path, variant, None), xi)
    digest = hashlib.sha256(json.dumps({"variant": variant, "xi": xi}, sort_keys=True).encode()).hexdigest()[:10]
    name = f"{variant}-xi-{digest}"
    if any(v["name"] == name for v in list_variants(db_path)):
        return {"variant": name, "created": False}
    before, after = summary["before"]["E_M"], summary["after"]["E_M"]
    with open_db(db_path) as conn, transaction(conn):
        run_id = add_run(conn, kind="validation", source=f"washlab validate --identify on {archive}",
                         source_sha256=sha256_file(archive), created=now_utc(),
                         version=washlab_version(), inputs=[{"variant": variant, "recording": str(archive)}])
        ids = {}
        for kind in ("lower", "upper"):
            c = spec.components[f"strut_LF.bushing_{kind}"]
            varied = {p for p in ("C_x", "C_y", "K_x", "K_y") if f"{p}_{kind}" in xi}
            ids[kind] = add_record(
                conn, run_id=run_id, family="bushing", model="bushing", params=c.params,
                vary={p: p in varied for p in c.params}, label=f"{kind} bushing, xi* (Eq. 23)",
                provenance=(f"identified by validation (Eq. 23) against {archive.name}: "
                            f"{', '.join(sorted(varied))}; the rest from variant {variant}"),
                errors={"E_M_before": before, "E_M_after": after})
    sets = {f"strut_{s}.bushing_{kind}": ids[kind] for s in STRUTS for kind in ("lower", "upper")}
    create_variant(db_path, name, from_variant=variant, sets=sets,
                   note=f"{variant} with xi* identified against {archive.name} "
                        f"(E_M {before * 1e3:.3g} -> {after * 1e3:.3g} mm)")
    return {"variant": name, "created": True, "records": ids}
