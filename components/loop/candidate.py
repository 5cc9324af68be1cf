"""A candidate effect of the loop and its joint fit with the base model.

`fit_candidate` fits the base model's parameters and the effect's together
(`AugmentedProblem`, the fitter's `polish` and Eq. 19 re-weighting `irls`), from the base
fit plus the effect's first estimate and, for a model with a start grid, from the base
model's own grid start too (the base fit may sit in a minimum the missing effect shaped).
It records what the selection (`washlab.components.loop.selection`) judges the candidate
by: errors, held-out errors, standard errors and the strongest correlation, how far each
effect parameter moves when one experiment is left out (`loo_spread`), and whether the
base's own linear terms already span an effect parameter (`duplicate_parameter`).
`LoopOptions` holds the loop's thresholds and fit budgets.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from washlab.components.fitting.forward import get_component
from washlab.components.fitting.global_start import grid_starts
from washlab.components.fitting.measures import energy_errors
from washlab.components.fitting.polish import irls, polish
from washlab.components.fitting.problem import Problem
from washlab.components.loop.augmented import (AugmentedProblem, campaign_order, flat_forces,
                                               residual_weights)
from washlab.components.loop.effects import Effect, compose
from washlab.components.loop.scoring import held_out
from washlab.components.params import ModelSpec


@dataclass
class LoopOptions:
    min_gain_per_param: float = 0.05   # relative held-out E_M reduction each parameter must buy
    min_score: float = 0.02            # signature score below which a candidate is not fitted
    max_effects: int = 2               # selection rounds (effects accepted at most)
    max_joint: int = 2                 # candidates fitted jointly (best signature scores)
    grid_starts: int = 1               # base-model grid starts polished beside the estimate
    max_shape_spread: float = 0.25     # leave-one-out change allowed of a shape parameter
    max_nfev: int = 300
    irls_passes: int = 2
    loo_max_nfev: int = 60
    noise_factor: float = 1.5          # residual within this factor of the noise: at the floor


@dataclass
class Candidate:
    effect: Effect
    score: float                       # signature score (share of the residual explained)
    estimate: dict[str, float]         # first estimate from the residual
    fitted: bool = False
    values: dict[str, float] = field(default_factory=dict)
    stderr: dict[str, float | None] = field(default_factory=dict)
    E_j: dict[str, float] = field(default_factory=dict)
    E_E_j: dict[str, float] = field(default_factory=dict)
    loo_E_j: dict[str, float] = field(default_factory=dict)
    gain: float | None = None          # relative reduction of the held-out E_M
    rank_score: float | None = None    # gain less the parameter penalty
    improved_share: float | None = None
    # the gain without the experiment it improves most (see selection.gain_without_best)
    gain_without_best: tuple[str, float] | None = None
    loo_spread: dict[str, float] = field(default_factory=dict)   # see _spread
    correlation: tuple[str, str, float] | None = None   # strongest with another parameter
    duplicate: tuple[str, float] | None = None   # an effect parameter the base's linear terms span
    accepted: bool = False
    reason: str = ""
    model_force: dict[str, np.ndarray] = field(default_factory=dict)
    round: int = 1                     # selection round (1: on the base model)
    composite: Effect | None = None    # the accepted effects so far plus this one


def fit_candidate(component: str, base: ModelSpec, cand: Candidate, values, vary, cycles,
                  order, opts: LoopOptions, current: Effect | None = None) -> None:
    """Fit `cand`'s effect (composed onto `current`, the effects accepted so far) jointly
    with the base model from its fit `values`; fills in the candidate's fitted fields."""
    comp = get_component(component)
    start = dict(cand.estimate)
    start.update(values)
    effect = compose(current, cand.effect)
    cand.composite = effect
    prob = AugmentedProblem(comp, base, effect, cycles, start, order)
    prob.vary.update({n: bool(vary.get(n, prob.vary[n])) for n in values})
    res, v = polish(prob, start, opts.max_nfev)
    if base.extra.get("grid"):
        # the base fit may sit in a minimum shaped by the missing effect (a foot's Maxwell
        # branch mimicking an inertia's negative stiffness): the base model's own start
        # grid, with every linear parameter (the effect's too) solved, competes
        e_v = float(np.mean(prob.errors(v)))
        for _, g0 in grid_starts(prob)[:opts.grid_starts]:
            res_g, v_g = polish(prob, g0, opts.max_nfev)
            e_g = float(np.mean(prob.errors(v_g)))
            if e_g < e_v:
                res, v, e_v = res_g, v_g, e_g
    v, raws, _ = irls(prob, v, opts.irls_passes, opts.max_nfev)
    final = raws[-1] if raws else res
    cand.values = v
    cand.stderr = {n: (float(final.params[n].stderr) if final.params[n].stderr is not None
                       and np.isfinite(final.params[n].stderr) else None)
                   for n in effect.param_names}
    own = set(cand.effect.param_names)
    worst = None
    for a in own:
        for b, c in (final.params[a].correl or {}).items():
            if b != a and np.isfinite(c) and (worst is None or abs(c) > abs(worst[2])):
                worst = (a, b, float(c))
    cand.correlation = worst
    cand.duplicate = duplicate_parameter(prob, v, cand.effect, vary)
    forces = prob.cycle_forces(v)
    cand.model_force = {c.name: f for c, f in zip(prob.cycles, forces)}
    cand.E_j = {c.name: float(e) for c, e in zip(prob.cycles, prob.errors(v))}
    cand.E_E_j = {c.name: float(e) for c, e in zip(prob.cycles, energy_errors(
        [c.z for c in prob.cycles], forces, [c.force for c in prob.cycles]))}

    def make(cs, idx, start_values):
        p = AugmentedProblem(comp, base, effect, cs, start_values,
                             np.asarray(order, dtype=float)[idx])
        return p
    loo_values: dict[str, dict] = {}
    cand.loo_E_j = held_out(prob, v, make, opts.loo_max_nfev, loo_values)
    cand.loo_spread = {n: _spread([lv[n] for lv in loo_values.values()], v[n])
                       for n in cand.effect.param_names}
    cand.fitted = True


def duplicate_parameter(prob: Problem, values, effect: Effect, vary, tol: float = 1e-6):
    """An effect parameter (of the linear ones) whose force column lies in the span of the
    base model's and rig's linear columns (R^2 > 1 - tol): the base already has the term."""
    own = set(effect.param_names)
    base_lin = [n for n in prob.linear if n not in own and vary.get(n, prob.vary[n])]
    names = base_lin + [n for n in effect.linear]
    if not effect.linear:
        return None
    steps = [max(abs(values[n]), 1e-3) for n in names]
    batch = [dict(values)]
    for n, h in zip(names, steps):
        v = dict(values)
        v[n] = values[n] + h
        batch.append(v)
    cols = np.stack([flat_forces(f)
                     for f in campaign_order(prob, prob.forces(prob.batch_of(batch)))])
    A = ((cols[1:] - cols[0]) * residual_weights(prob)).T / np.array(steps)
    B = A[:, :len(base_lin)]
    for k, n in enumerate(effect.linear):
        y = A[:, len(base_lin) + k]
        if not np.any(y):
            continue
        coef, *_ = np.linalg.lstsq(B, y, rcond=None) if B.shape[1] else (np.zeros(0),)
        res = y - B @ coef
        r2 = 1.0 - float(res @ res) / float(y @ y)
        if r2 > 1.0 - tol:
            return n, r2
    return None


def _spread(loo: Sequence[float], full: float) -> float:
    """How far an effect parameter moves when one experiment is left out: the largest
    change over the leave-one-out fits, relative to the full fit's value."""
    return float(max(abs(x - full) for x in loo) / max(abs(full), 1e-300))
