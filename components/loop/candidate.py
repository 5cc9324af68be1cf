"""A candidate effect of the loop and its joint fit with the base model.

`fit_candidate` fits the base model's parameters and the effect's together
(`AugmentedProblem`, the fitter's `polish` and Eq. 19 re-weighting `irls`), from the base
fit plus the effect's first estimate and, for a model with a start grid, from the base
model's own grid start too (the base fit may sit in a minimum the missing effect shaped).
It records what the selection (`washlab.components.loop.selection`) judges the candidate
by: errors, held-out errors and the held-out predictions themselves, calibrated standard
errors and correlations (`washlab.components.loop.uncertainty`), how far each effect
parameter moves when one experiment is left out (`loo_spread`), and whether the base's
own linear terms already span an effect parameter (`duplicate_parameter`).
`LoopOptions` holds the loop's thresholds and fit budgets.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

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
from washlab.components.loop.uncertainty import Uncertainty, calibrated_errors, profile
from washlab.components.params import ModelSpec


@dataclass
class LoopOptions:
    # the held-out residual an effect must remove where it acts (its footprint,
    # washlab.components.loop.evidence): a fifth. A term of another shape removes r^2 of
    # the residual there, r its correlation with it: a fifth needs r >= 0.45. Measured
    # (docs/notes/loop-component.md): real effects 24-100 % (a moving mass under a larger
    # friction miss 17-33 %), a friction bump at one position taken for a breakaway
    # 12-16 %, a fixture's ringing or a contact compliance taken for rate dependence 1-10 %
    min_footprint_gain: float = 0.2
    # "rests on one experiment": without the experiment it improves most, the footprint
    # gain over the others must keep this share of the gain over all. A half: more than
    # half of the evidence from one experiment is that experiment's, not the campaign's.
    # Not the footprint threshold again: an effect that grows with the excitation (a mass,
    # f^2 a) legitimately shows less in the gentler experiments it acts in (measured,
    # docs/notes/loop-component.md: a fixture mass in the 3 fastest of 10 strut tests keeps
    # 15-36 % of its 23-47 % footprint gain without the fastest, i.e. 66-77 % of it)
    min_rest_share: float = 0.5
    min_score: float = 0.02            # signature score below which a candidate is not fitted
    max_effects: int = 2               # selection rounds (effects accepted at most)
    max_joint: int = 2                 # candidates fitted jointly (best signature scores)
    grid_starts: int = 1               # base-model grid starts polished beside the estimate
    max_shape_spread: float = 0.25     # leave-one-out change allowed of a shape parameter
    # a fitted effect parameter this close to an end of its range (share of the range; of
    # its log for a positive one) is not identified: the fit wanted more than the range
    # allows (as the machine-level loop's bound_margin)
    bound_margin: float = 0.01
    # an effect accepted in an earlier round is dropped when the final joint fit puts its
    # parameters within this many calibrated standard errors of their neutral values
    drop_sigma: float = 2.0
    max_nfev: int = 300
    irls_passes: int = 2
    loo_max_nfev: int = 60
    noise_factor: float = 1.5          # residual within this factor of the noise: at the floor
    effects: tuple[str, ...] | None = None   # candidates to try (None: every one of the family)


@dataclass
class Candidate:
    effect: Effect
    score: float                       # signature score (share of the residual explained)
    estimate: dict[str, float]         # first estimate from the residual
    fitted: bool = False
    values: dict[str, float] = field(default_factory=dict)
    stderr: dict[str, float | None] = field(default_factory=dict)   # calibrated
    E_j: dict[str, float] = field(default_factory=dict)
    E_E_j: dict[str, float] = field(default_factory=dict)
    loo_E_j: dict[str, float] = field(default_factory=dict)
    loo_forces: dict[str, np.ndarray] = field(default_factory=dict)   # held-out predictions
    loo_values: dict[str, dict[str, float]] = field(default_factory=dict)
    gain: float | None = None          # relative reduction of the held-out E_M
    improved_share: float | None = None
    # the E_M gain without the experiment it improves most (see selection.gain_without_best)
    gain_without_best: tuple[str, float] | None = None
    evidence: Any = None               # washlab.components.loop.evidence.Evidence
    loo_spread: dict[str, float] = field(default_factory=dict)   # see _spread
    correlation: tuple[str, str, float] | None = None   # strongest with another parameter
    uncertainty: Uncertainty | None = None
    duplicate: tuple[str, float] | None = None   # an effect parameter the base's linear terms span
    at_range_end: tuple[str, str, bool] | None = None  # see range_end
    bounds: dict[str, tuple[float, float]] = field(default_factory=dict)   # of the fit's rows
    accepted: bool = False
    reason: str = ""
    model_force: dict[str, np.ndarray] = field(default_factory=dict)
    own_force: dict[str, np.ndarray] | None = None   # the effect's own part of model_force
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
    shapes = [n for n in effect.param_names if n not in effect.linear]
    # shape parameters the force moves by steps only are searched, not polished
    stepwise = stepwise_parameters(prob, start, shapes)
    prob.vary.update({n: False for n in stepwise})
    _, v = polish(prob, start, opts.max_nfev)
    if base.extra.get("grid"):
        # the base fit may sit in a minimum shaped by the missing effect (a foot's Maxwell
        # branch mimicking an inertia's negative stiffness): the base model's own start
        # grid, with every linear parameter (the effect's too) solved, competes
        e_v = float(np.mean(prob.errors(v)))
        for _, g0 in grid_starts(prob)[:opts.grid_starts]:
            _, v_g = polish(prob, g0, opts.max_nfev)
            e_g = float(np.mean(prob.errors(v_g)))
            if e_g < e_v:
                v, e_v = v_g, e_g
    v = _polished_shape(prob, v, shapes, opts.max_nfev)
    v, _, _ = irls(prob, v, opts.irls_passes, opts.max_nfev)
    v = _polished_shape(prob, v, shapes, opts.max_nfev, NEAR_SEARCH)
    cand.values = v
    cand.duplicate = duplicate_parameter(prob, v, cand.effect, vary)
    forces = prob.cycle_forces(v)
    cand.model_force = {c.name: f for c, f in zip(prob.cycles, forces)}
    off = switched_off(cand.effect)
    if off:
        cand.own_force = {c.name: f - f0 for c, f, f0 in
                          zip(prob.cycles, forces, prob.cycle_forces({**v, **off}))}
    cand.E_j = {c.name: float(e) for c, e in zip(prob.cycles, prob.errors(v))}
    cand.E_E_j = {c.name: float(e) for c, e in zip(prob.cycles, energy_errors(
        [c.z for c in prob.cycles], forces, [c.force for c in prob.cycles]))}
    scales = prob.scales()

    def make(cs, idx, start_values):
        return AugmentedProblem(comp, base, effect, cs, start_values,
                                np.asarray(order, dtype=float)[idx], scales=scales)
    cand.loo_values, cand.loo_forces = {}, {}
    cand.loo_E_j = held_out(prob, v, make, opts.loo_max_nfev, cand.loo_values, cand.loo_forces,
                            refine=(lambda sub, x: refine_shape(sub, x, stepwise,
                                                                *NEAR_SEARCH))
                            if stepwise else None)
    cand.loo_spread = {n: _spread([lv[n] for lv in cand.loo_values.values()], v[n])
                       for n in cand.effect.param_names}
    prob.vary.update({n: True for n in stepwise})
    describe_uncertainty(cand, prob, v, effect, stepwise)
    cand.bounds = {n: (float(p.lower), float(p.upper)) for _, n, p in prob.rows}
    cand.at_range_end = range_end(effect, cand.effect, v, cand.bounds, opts.bound_margin)
    cand.fitted = True


# a shape parameter's search (refine_shape): trial values within this factor either side
# of the current one, on this many points (log-spaced, 1.8 % apart: a play's profile is a
# staircase whose deepest step can be 3 % wide, where every experiment's grid points
# switch together), then once more between the neighbours of the best (0.05 %). After the
# Eq. 19 passes, and in a held-out fit (started from the full fit), once within 8 % on 21
# points (0.8 %)
SHAPE_WINDOW, SHAPE_POINTS = 3.0, 121
NEAR_SEARCH = (1.08, 21, 1)


def refine_shape(prob: Problem, values, names, window: float = SHAPE_WINDOW,
                 points: int = SHAPE_POINTS, stages: int = 2) -> dict[str, float]:
    """`values` with each shape parameter in `names` moved to the best of a batched 1-D
    search, the linear parameters solved afresh at each trial value (`uncertainty.profile`)
    and the others held. A play ahead of a rate law (the Bingham and Coulomb laws see only
    the rate, which the play masks at grid points) changes the force only where a grid
    point changes side: a gradient fit sees no slope and leaves it at its start, so the
    loop searches it."""
    v = dict(values)
    bounds = {n: (float(p.lower), float(p.upper)) for _, n, p in prob.rows}
    current = float(np.sum(prob.residuals(prob.batch_of([v])) ** 2))
    for n in names:
        if not v[n] > 0:
            continue
        lo, hi = bounds[n]
        width = window
        for _ in range(stages):
            x = v[n]
            trials = np.geomspace(max(x / width, lo, 1e-300), min(x * width, hi), points)
            ss, fits = profile(prob, v, n, trials)
            k = _plateau_middle(ss)
            if ss[k] <= current * (1.0 + 1e-12):      # lower, or the middle of its plateau
                v, current = fits[k], float(ss[k])
            width = width ** (2.0 / (points - 1))
    return v


def switched_off(effect: Effect) -> dict[str, float]:
    """The values that switch the effect off (its linear parameters at 0 and its declared
    neutral values); empty if it declares none, as an effect that vanishes only in a
    limit."""
    return {**{n: 0.0 for n in effect.linear}, **dict(effect.neutral)}


def stepwise_parameters(prob: Problem, values, names) -> list[str]:
    """The parameters of `names` whose force does not change at all under a polish's
    finite-difference step (1.5e-8 of the value): a gradient fit cannot move them, and
    trying costs it its whole budget on a force that jumps at grid points."""
    names = [n for n in names if values[n] > 0]
    if not names:
        return []
    batch = [dict(values)] + [dict(values, **{n: values[n] * (1.0 + 1.5e-8)}) for n in names]
    r = prob.residuals(prob.batch_of(batch))
    return [n for k, n in enumerate(names) if np.array_equal(r[k + 1], r[0])]


def _plateau_middle(ss: np.ndarray) -> int:
    """The index of the least of `ss`, or where it is a plateau (a run of equal least
    values: a play between two grid points' switches), the middle of that run: any value
    on it fits alike, and the middle is the farthest from both ends."""
    k = int(np.argmin(ss))
    tie = ss <= ss[k] * (1.0 + 1e-12) + 1e-300
    a = b = k
    while a > 0 and tie[a - 1]:
        a -= 1
    while b < ss.size - 1 and tie[b + 1]:
        b += 1
    return (a + b) // 2


def _polished_shape(prob: Problem, values, names, max_nfev: int, search=()) -> dict[str, float]:
    """The shape search (`search`: window, points, stages), then a polish of every
    parameter from there where it moved."""
    v = refine_shape(prob, values, names, *search)
    if any(v[n] != values[n] for n in names):
        res, v2 = polish(prob, v, max_nfev)
        if np.sum(prob.residuals(prob.batch_of([v2])) ** 2) <= np.sum(
                prob.residuals(prob.batch_of([v])) ** 2):
            v = v2
    return v


def describe_uncertainty(cand: Candidate, prob: Problem, values, effect: Effect,
                         stepwise=()) -> None:
    """The candidate's calibrated standard errors (`uncertainty.calibrated_errors`, from
    the fit's last Eq. 19 weights and its held-out fits) and the strongest correlation of
    one of its own parameters with another."""
    unc = calibrated_errors(prob, values, cand.loo_values, stepwise)
    cand.uncertainty = unc
    cand.stderr = {n: unc.stderr.get(n) for n in effect.param_names}
    own = set(cand.effect.param_names)
    worst = None
    for (a, b), c in unc.correlation.items():
        if (a in own or b in own) and (worst is None or abs(c) > abs(worst[2])):
            worst = (a, b, c) if a in own else (b, a, c)
    cand.correlation = worst


# a neutral end of a range (a play, a mass, a coefficient of 0: the effect switched off)
# counts only where the fit pinned the value to it (this share of the range): near it the
# effect is merely small, which its standard error and the evidence judge
PINNED = 1e-6


def range_end(effect: Effect, own: Effect, values, bounds, margin: float
              ) -> tuple[str, str, bool] | None:
    """(parameter, "lower" or "upper", whether that end switches the effect off) of the
    first effect parameter within `margin` of an end of its range (of its log where the
    range is positive) that is a limit, or pinned to an end that is its neutral value;
    None if there is none. The composite `effect`'s parameters of earlier rounds count
    only at a limit (an earlier effect going to zero is the drop rule's, not this
    candidate's fault)."""
    mine = set(own.param_names)
    for p in effect.params:
        lo, hi = bounds[p.name]
        v = float(values[p.name])
        if not (np.isfinite(lo) and np.isfinite(hi)) or hi <= lo:
            continue
        neutral = effect.neutral.get(p.name, 0.0 if p.name in effect.linear else None)
        ends = {"lower": lo, "upper": hi}
        if lo > 0 and v > 0:
            v, lo, hi = np.log(v), np.log(lo), np.log(hi)
        for side, near in (("lower", v - lo), ("upper", hi - v)):
            off = neutral is not None and float(neutral) == ends[side]
            if near <= (PINNED if off else margin) * (hi - lo) and (p.name in mine or not off):
                return p.name, side, off
    return None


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
