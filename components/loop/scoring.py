"""The two measures the loop judges an effect by.

- `score_effect`: before any fit, the share of the (Eq. 18-normalised) residual the
  effect's force change explains to first order, with the base parameters held at their
  fit, its linear parameters (and the base's) solved by bounded least squares and its
  grid searched; the best grid point is the effect's first estimate.
- `held_out`: after a fit, each experiment's E_j predicted by a fit to the others
  (leave-one-experiment-out, polished from the full fit as the fit stage does).
"""
from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence

import numpy as np

from washlab.components.fitting.forward import CycleData, get_component
from washlab.components.fitting.global_start import bounded_lsq
from washlab.components.fitting.measures import force_error
from washlab.components.fitting.polish import polish
from washlab.components.fitting.problem import Problem
from washlab.components.loop.augmented import (AugmentedProblem, campaign_order, current_problem,
                                               flat_forces, residual_weights)
from washlab.components.loop.effects import Effect, compose
from washlab.components.params import ModelSpec


def score_effect(component: str, base: ModelSpec, effect: Effect, values: Mapping[str, float],
                 vary: Mapping[str, bool], cycles: Sequence[CycleData],
                 order: Sequence[float], current: Effect | None = None) -> tuple[float, dict]:
    """Share of the normalised residual the effect explains to first order, and the
    effect parameters that explain it best (the first estimate).

    The base model has absorbed what it can of the effect, so the base model's linear
    parameters (and the rig's) are re-solved together with the effect's: the score is
    the share explained with the effect less the share the base's linear parameters
    explain alone (near zero at the base's optimum)."""
    comp = get_component(component)
    prob = AugmentedProblem(comp, base, compose(current, effect), cycles, values, order)
    w = residual_weights(prob)
    measured = flat_forces([c.force for c in prob.cycles])
    start = dict(prob.values)
    start.update({p.name: p.default for p in effect.params})
    start.update(values)
    base_prob = current_problem(comp, base, current, cycles, values, order)
    base_force = flat_forces(base_prob.cycle_forces(values))
    r = (measured - base_force) * w
    total = float(r @ r)
    if total <= 0:
        return 0.0, {p.name: p.default for p in effect.params}
    bounds = {n: (p.lower, p.upper) for _, n, p in prob.rows}
    base_lin = [n for n in prob.linear if n not in effect.linear and vary.get(n, prob.vary[n])]
    lin = base_lin + list(effect.linear)
    best = (0.0, {p.name: p.default for p in effect.params})
    floor = None
    for gp in effect.grid(prob.scales()) + [None]:
        v0 = dict(start)
        if gp is None:                       # the base's linear parameters alone
            names = base_lin
            v0 = dict(values)
        else:
            v0.update(gp)
            names = lin
        for n in effect.linear:
            if n in v0:
                v0[n] = 0.0
        steps = [max(abs(v0[n]), 1e-3) for n in names]
        batch = [v0]
        for n, h in zip(names, steps):
            v = dict(v0)
            v[n] = v0[n] + h
            batch.append(v)
        src = base_prob if gp is None else prob
        if gp is None:
            v0 = {n: x for n, x in v0.items() if n in base_prob.values}
        cols = np.stack([flat_forces(f)
                         for f in campaign_order(src, src.forces(src.batch_of(batch)))])
        delta0 = (cols[0] - base_force) * w
        A = ((cols[1:] - cols[0]) * w).T / np.array(steps)
        lo = np.array([bounds[n][0] - v0[n] for n in names])
        hi = np.array([bounds[n][1] - v0[n] for n in names])
        theta = bounded_lsq(A, r - delta0, lo, hi)
        pred = delta0 + A @ theta
        if not np.all(np.isfinite(pred)):
            continue
        explained = 1.0 - float((r - pred) @ (r - pred)) / total
        if gp is None:
            floor = explained
        elif explained > best[0]:
            est = {p.name: p.default for p in effect.params}
            est.update(gp)
            est.update({n: float(v0[n] + t) for n, t in zip(names, theta) if n in effect.linear})
            best = (explained, est)
    return float(np.clip(best[0] - (floor or 0.0), 0.0, 1.0)), best[1]


def held_out(problem: Problem, values: Mapping[str, float],
             make: Callable[[list[CycleData], list[int], Mapping[str, float]], Problem],
             max_nfev: int, fitted: dict | None = None,
             forces: dict | None = None, refine=None) -> dict[str, float]:
    """E_j of each experiment predicted by a fit to the others, polished from `values`
    with the full fit's Eq. (19) weights (as the fit stage's leave-one-out). `make(cycles,
    their indices, start values)` builds the problem on a subset of the cycles. `fitted`,
    if given, receives each of those fits' values by the name of the experiment left out;
    `forces` the force each predicts for it. `refine(sub-problem, values)`, if given,
    follows each polish (the loop's search of shape parameters a gradient cannot move)."""
    e = problem.errors(values)
    weights = np.mean(e) / np.maximum(e, 1e-9 * np.mean(e) + 1e-300)
    out = {}
    for j, cyc in enumerate(problem.cycles):
        rest = [i for i in range(len(problem.cycles)) if i != j]
        sub = make([problem.cycles[i] for i in rest], rest, values)
        sub.vary = dict(problem.vary)
        sub.weights = weights[rest]
        _, v = polish(sub, dict(values), max_nfev, tr_solver="lsmr")
        if refine is not None:
            v = refine(sub, v)
        if fitted is not None:
            fitted[cyc.name] = v
        check = make([cyc], [j], v)
        predicted = check.cycle_forces(v)[0]
        if forces is not None:
            forces[cyc.name] = predicted
        out[cyc.name] = float(force_error(predicted, cyc.force))
    return out
