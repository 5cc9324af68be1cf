"""Identification of component models from averaged cycles (Section 4.2).

`fit_model(component, model, cycles)` minimises Eq. (19), the mean over all experiments of
the normalised RMS force error Eq. (18), jointly over every cycle of a component, with
lmfit within the bounds of the model's parameter table (the `Problem` of `problem.py`):

1. Global start (`global_start.py`). The measured force is affine in most parameters once
   a few are fixed (see `starts.py`). For every point of a grid over those few, the
   bounded linear least squares problem is solved exactly (scipy `lsq_linear`); the best
   points are kept. For models without nonlinear parameters this is the answer already.
2. Polish (`polish.py`). lmfit's `least_squares` (trust-region reflective) from the best
   few grid points, with a finite-difference Jacobian whose columns are evaluated in one
   batched call.
3. Eq. (19), not its square. Least squares minimises sum E_j^2; re-weighting each
   experiment by 1 / E_j (iteratively re-weighted least squares, `polish.irls`) moves the
   optimum to a stationary point of sum E_j = M E_M.
4. Leave-one-experiment-out: each experiment is predicted by a fit to the others (polished
   from the full fit), giving `loo_E_M`, a measure of how well the model generalises.

Parameters: the model's table, the companions' tables (the strut spring for a damper, as
the cycles' specimen declares it) and the rig's nuisance parameters; held (`vary=False`)
parameters keep their start values. Bounds scale with the data (the tables' `Scaled`
bounds, resolved once from the cycles); a parameter that ends on one is named in the
notes (`bounds.py`). The raw lmfit results are kept on the returned `ModelFit`.
"""
from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from washlab.components.fitting.bounds import bound_hits
from washlab.components.fitting.forward import CycleData, get_component
from washlab.components.fitting.global_start import linear_starts
from washlab.components.fitting.measures import (energy_errors, force_error,
                                               mean_force_error)
from washlab.components.fitting.polish import irls, polish
from washlab.components.fitting.problem import Problem, unidentifiable
from washlab.components.params import ModelSpec, Param
from washlab.components.registry import get_model


@dataclass
class FitOptions:
    n_starts: int = 3              # grid points polished (best first)
    irls_passes: int = 3           # re-weighting passes towards Eq. (19)
    max_nfev: int = 400            # per polish pass
    loo: bool = True               # leave-one-experiment-out error
    loo_max_nfev: int = 100


@dataclass
class ModelFit:
    """The identified parameters of one model on one component, with its errors."""

    component: str
    spec: ModelSpec
    param_rows: list[tuple[str, str, Param]]      # (owner, name, row, bounds as used):
    values: dict[str, float]                      # owner "model", a companion, or "rig"
    stderr: dict[str, float | None]
    vary: dict[str, bool]
    correlations: dict[str, float]
    E_j: dict[str, float]
    E_E_j: dict[str, float]
    E_M: float
    E_E: float
    loo_E_j: dict[str, float | None]
    loo_E_M: float | None
    nfev: int
    success: bool
    message: str
    model_force: dict[str, np.ndarray]            # per cycle, the fitted model's force
    raw: list[Any] = field(default_factory=list)  # lmfit MinimizerResult of every pass
    starts: list[dict] = field(default_factory=list)   # the best grid points and their E_M
    notes: list[str] = field(default_factory=list)
    at_bound: dict[str, str] = field(default_factory=dict)   # parameter -> "lower"/"upper"
    switched_off: list[str] = field(default_factory=list)    # terms ending at their physical 0
    scales: dict[str, float] = field(default_factory=dict)   # the data scales of the bounds
    specimen: dict[str, Any] | None = None        # the declaration the forward model used


def fit_model(component: str, model: str | ModelSpec, cycles: Sequence[CycleData], *,
              start: Mapping[str, float] | None = None, options: FitOptions | None = None,
              progress: Callable[[str], None] | None = None) -> ModelFit:
    """Identify `model` (a registry name of the component's family, or a spec) from the
    component's cycles; see the module docstring. `start` overrides table defaults (for
    varying parameters only where the model has no global start)."""
    opts = options or FitOptions()
    comp = get_component(component)
    spec = model if isinstance(model, ModelSpec) else get_model(comp.family, model)
    problem = Problem(comp, spec, cycles, start)
    notes = [problem.specimen.note] if problem.specimen and problem.specimen.note else []
    dead = unidentifiable(problem)
    for n in dead:
        problem.vary[n] = False
        notes.append(f"{n}: the cycles do not depend on it; held at {problem.values[n]:.6g}")
    candidates = linear_starts(problem)
    if start:       # an explicit start competes with the grid
        candidates.append((float(np.mean(problem.errors(problem.values))), dict(problem.values)))
        candidates.sort(key=lambda t: t[0])
    starts = [{"E_M": e, **v} for e, v in candidates[:opts.n_starts]]
    n_polish = opts.n_starts if spec.extra.get("grid") else 1
    best, raws, nfev = None, [], 0
    for e0, v0 in candidates[:n_polish]:
        problem.weights = np.ones(len(problem.cycles))
        res, v1 = polish(problem, v0, opts.max_nfev)
        raws.append(res)
        nfev += res.nfev
        e1 = float(np.mean(problem.errors(v1)))
        if best is None or e1 < best[0]:
            best = (e1, v1)
    values, more, n_more = irls(problem, best[1], opts.irls_passes, opts.max_nfev)
    raws += more
    nfev += n_more
    return _result(problem, values, raws, nfev, opts, starts, notes)


def _result(problem: Problem, values: dict[str, float], raws: list, nfev: int,
            opts: FitOptions, starts: list[dict], notes: list[str]) -> ModelFit:
    """The `ModelFit` of the final values: errors, leave-one-out errors, and the standard
    errors and correlations of the last polish pass."""
    final = raws[-1]
    forces = problem.cycle_forces(values)
    e_j = problem.errors(values)
    ee_j = energy_errors([c.z for c in problem.cycles], forces, [c.force for c in problem.cycles])
    loo_e, loo_m = _leave_one_out(problem, values, opts, notes) if opts.loo else ({}, None)
    stderr = {n: (None if final.params[n].stderr is None or not np.isfinite(final.params[n].stderr)
                  or not problem.vary[n] else float(final.params[n].stderr))
              for n in values}
    correl = {}
    var_names = [n for n in values if problem.vary[n]]
    for i, a in enumerate(var_names):
        for b in var_names[i + 1:]:
            c = (final.params[a].correl or {}).get(b)
            if c is not None and np.isfinite(c):
                correl[f"{a}|{b}"] = float(c)
    finite_ee = [x for x in ee_j if np.isfinite(x)]
    hits, off, bound_notes = bound_hits(problem.rows, problem.rules, values, problem.vary, final)
    return ModelFit(
        component=problem.component.name, spec=problem.spec, param_rows=problem.rows,
        values=values, stderr=stderr, vary=dict(problem.vary), correlations=correl,
        E_j={c.name: float(e) for c, e in zip(problem.cycles, e_j)},
        E_E_j={c.name: float(e) for c, e in zip(problem.cycles, ee_j)},
        E_M=mean_force_error(e_j), E_E=float(np.mean(finite_ee)) if finite_ee else float("nan"),
        loo_E_j=loo_e, loo_E_M=loo_m, nfev=int(nfev), success=bool(final.success),
        message=str(final.message), model_force={c.name: f for c, f in zip(problem.cycles, forces)},
        raw=raws, starts=starts, notes=notes + bound_notes, at_bound=hits,
        switched_off=off,
        scales=problem.scales(),
        specimen=problem.specimen.record() if problem.specimen else None)


def _leave_one_out(problem: Problem, values: dict[str, float], opts: FitOptions,
                   notes: list[str]) -> tuple[dict[str, float | None], float | None]:
    cycles = problem.cycles
    full_weights = problem.weights.copy()
    if len(cycles) < 3:
        notes.append("leave-one-out error needs at least 3 experiments")
        return {c.name: None for c in cycles}, None
    out: dict[str, float | None] = {}
    for j, held_out in enumerate(cycles):
        rest = cycles[:j] + cycles[j + 1:]
        sub = Problem(problem.component, problem.spec, rest, values, scales=problem.scales())
        sub.vary = dict(problem.vary)
        lost = [n for n in unidentifiable(sub)]
        if lost:
            # without this cycle a parameter has no support: no honest prediction
            out[held_out.name] = None
            continue
        # one pass with the full fit's Eq. (19) weights: the re-weighting has converged
        sub.weights = np.delete(full_weights, j)
        _, v = polish(sub, dict(values), opts.loo_max_nfev, tr_solver="lsmr")
        check = Problem(problem.component, problem.spec, [held_out], v, scales=problem.scales())
        out[held_out.name] = float(force_error(check.cycle_forces(v)[0], held_out.force))
    got = [e for e in out.values() if e is not None]
    return out, (float(np.mean(got)) if got else None)
