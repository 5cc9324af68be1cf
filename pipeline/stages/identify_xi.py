"""The identification of xi (Eq. 23) by repeated simulation: the optimiser behind
`washlab validate --identify` (washlab.pipeline.stages.validate.run_validate).

`run_identify_xi(spec, archive, ...)` finds the xi of a machine variant that minimises E_M
against a machine-rig recording and returns xi*, its uncertainty and every simulation.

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

import math
import time
from pathlib import Path
from typing import Any

import numpy as np

from washlab.machine.validation.compare import XI_NAMES, measured, residual_grid, xi_of
from washlab.machine.validation.envelope import load_validation_settings
from washlab.machine.validation.identifiability import gauss_newton
from washlab.pipeline.cluster import dask_client, resumable_map
from washlab.pipeline.errors import PipelineInputError
from washlab.pipeline.machines import evaluate_point

# log-parameter bounds: xi may move by at most this factor from the variant's value (both
# ways): the bushings are rubber parts of known type, not free parameters
BOUND_FACTOR = 4.0
START_STEP = math.log(1.6)      # first poll step in log-parameters: +-60 %
MIN_STEP = math.log(1.05)       # stop when the step is below +-5 %
LM_DAMPING = (0.0, 1.0, 10.0)    # Levenberg-Marquardt dampings tried after each poll
MIN_GAIN = 1e-3                 # a new centre must lower E_M by this fraction (0.1 %): smaller
                                # gains are within the solver's tolerances and only wander


def run_identify_xi(spec, archive: Path, *, db_path, variant, machine_file, scenario_file, step,
                    end, max_sims: int, workers: int, scheduler: str | None, out_dir: Path,
                    progress: bool = True, client=None) -> dict[str, Any]:
    """Find xi minimising E_M by repeated simulation (the optimiser of the module docstring)."""

    if max_sims < 1:
        raise PipelineInputError(f"--max-sims must be at least 1, got {max_sims}")
    x0 = {n: math.log(v) for n, v in xi_of(spec).items()}
    if any(not math.isfinite(v) for v in x0.values()):
        raise PipelineInputError(f"variant '{spec.name}': xi must be positive to be identified")
    settings = load_validation_settings()
    grid, n_eff = residual_grid(measured(str(archive), end, None,
                                         None if scenario_file is None else str(scenario_file))[1])
    def named(path) -> str | None:
        # a point names its files; a scheduler's workers do not share this process's folder
        return None if path is None else str(Path(path).resolve() if scheduler else path)

    context = {"db": named(db_path), "variant": variant, "machine_file": named(machine_file),
               "recording": named(archive), "scenario_file": named(scenario_file),
               "step": float(step), "end": end, "residual_grid": grid}
    search = _Search(x0, context, max_sims=max_sims, workers=workers, out_dir=out_dir,
                     progress=progress, n_eff=n_eff, combine=settings.combine,
                     n_blocks=2 * len(settings.displacement_channels + settings.force_channels))
    t_start = time.perf_counter()
    with _maybe_client(client, workers, scheduler, dask_client) as cl:
        search.run(cl)
    return search.result(time.perf_counter() - t_start, workers=workers, scheduler=scheduler)


class _Search:
    """One identification's state: the current centre x (log-parameters) with its E_M and
    residual, the poll step h, every simulation so far (history) and every poll's
    Gauss-Newton model (polls)."""

    def __init__(self, x0: dict, context: dict, *, max_sims: int, workers: int, out_dir: Path,
                 progress: bool, n_blocks: int, n_eff: int, combine: str):
        self.context, self.max_sims, self.workers = context, max_sims, workers
        self.out_dir, self.progress = out_dir, progress
        self.n_blocks, self.n_eff, self.combine = n_blocks, n_eff, combine
        self.lo = {n: v - math.log(BOUND_FACTOR) for n, v in x0.items()}
        self.hi = {n: v + math.log(BOUND_FACTOR) for n, v in x0.items()}
        self.x, self.fx, self.rx = dict(x0), math.nan, None
        self.h = START_STEP
        self.history: list[dict] = []
        self.polls: list[dict] = []
        self.iterations, self.converged = 0, False

    def run(self, client) -> None:
        """From the start, iterate until converged or out of simulations."""
        self.fx, self.rx = self.simulate([dict(self.x)], client, "start")[0]
        while len(self.history) < self.max_sims:
            self.iterations += 1
            if self.iterate(client):
                self.converged = True
                break

    def iterate(self, client) -> bool:
        """One poll and its model points; move to the best point if it gains more than
        MIN_GAIN, else look closer. True when the search has converged."""
        best_x, (best_f, best_r) = min(self.candidates(client), key=lambda c: c[1][0])
        if best_f < self.fx * (1.0 - MIN_GAIN):
            self.x, self.fx, self.rx = best_x, best_f, best_r
            return False
        # the centre stays best: converged if the Gauss-Newton model of this poll also
        # puts the minimum within h_min of it, else look closer
        if self.polls and self.polls[-1]["centre_log"] == self.x and \
                max(abs(v) for v in self.polls[-1]["gauss_newton_step_log"].values()) < MIN_STEP:
            return True
        self.h *= 0.5
        return self.h < MIN_STEP

    def candidates(self, client) -> list[tuple[dict, tuple[float, np.ndarray]]]:
        """The poll x +- h e_i and, when the whole poll ran, the points of its models
        (Levenberg-Marquardt steps, parabolas), each with its (E_M, residual)."""
        x, h = self.x, self.h
        poll = [self.clip({**x, n: x[n] + sgn * h}) for n in XI_NAMES for sgn in (1.0, -1.0)]
        f_poll = self.simulate(poll, client, "poll")
        cand = list(zip(poll, f_poll))
        if len(f_poll) == len(poll):
            g = _gauss_newton(x, self.rx, poll, [r for _, r in f_poll], self.n_blocks,
                              self.n_eff, self.combine)
            self.polls.append({"centre_log": dict(x), "h_log": h, **g})
            model = [self.clip(_limited(x, step, 2.0 * h)) for step in _lm_steps(g)]
            model.append(self.clip(_parabolas(x, self.fx, [f for f, _ in f_poll], h)))
            cand += list(zip(model, self.simulate(model, client, "model")))
        return cand

    def simulate(self, xs: list[dict], client, role: str) -> list[tuple[float, np.ndarray]]:
        """(E_M, residual) of the points xs (log-parameters), as many as the budget leaves;
        each simulation joins the history."""
        xs = xs[:max(0, self.max_sims - len(self.history))]
        points = [{**self.context, "xi": {n: _digits(math.exp(x[n])) for n in XI_NAMES}} for x in xs]
        records = resumable_map(evaluate_point, points, self.out_dir, client=client,
                                workers=self.workers, progress=self.progress,
                                description="identify xi") if points else []
        for x, r in zip(xs, records):
            res = r["result"]
            self.history.append({"xi": r["point"]["xi"], "E_M": res["E_M"], "E_D": res["E_D"],
                                 "E_F": res["E_F"], "seconds": r["seconds"],
                                 "cpu_s": res.get("sim_cpu_s"), "role": role, "log": dict(x)})
        return [(r["result"]["E_M"], np.asarray(r["result"]["residual"])) for r in records]

    def clip(self, x: dict) -> dict:
        return {n: min(self.hi[n], max(self.lo[n], v)) for n, v in x.items()}

    def result(self, wall: float, *, workers: int, scheduler: str | None) -> dict[str, Any]:
        """xi*, its E_M and uncertainty (the last poll around it), the search's course."""
        x, history, polls = self.x, self.history, self.polls
        secs = [r["seconds"] for r in history]
        cpus = [r["cpu_s"] for r in history if r["cpu_s"] is not None]
        at_x = [p for p in polls if p["centre_log"] == x]
        uncertainty = at_x[-1] if at_x else (polls[-1] if polls else None)
        # xi* as it was simulated (the points carry xi to 10 digits): E_M is a function of the
        # solver's Newton iterations too, and moves by ~1e-4 for a change in the 11th digit
        return {"xi": {n: _digits(math.exp(x[n])) for n in XI_NAMES}, "E_M": self.fx,
                "simulations": len(history), "iterations": self.iterations,
                "converged": self.converged, "final_step_log": self.h, "wall_s": wall,
                "sim_wall_s_mean": float(np.mean(secs)) if secs else 0.0,
                "sim_wall_s_total": float(np.sum(secs)),
                "sim_cpu_s_mean": float(np.mean(cpus)) if cpus else None,
                "workers": workers if not scheduler else None, "scheduler": scheduler,
                "bounds_factor": BOUND_FACTOR, "residual_grid": self.context["residual_grid"],
                "n_eff": self.n_eff,
                "uncertainty": None if uncertainty is None else {
                    "at_xi_star": bool(at_x), "sigma_log": uncertainty["sigma_log"],
                    "sigma_factor": uncertainty["sigma_factor"],
                    "correlation": uncertainty["correlation"],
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
