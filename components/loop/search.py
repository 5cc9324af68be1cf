"""Tracing a fit's residual to a missing effect (issue 9, component level).

`run_loop(component, spec, values, vary, cycles, order)` takes a fitted base model (its
parameter values, including companions and rig terms, as the fit stage wrote them) and
its cycles, and

1. scores every candidate of `loop_effects.EFFECTS` for the family against the residual:
   the fraction of the (Eq. 18-normalised) residual the effect's force change explains
   with the base parameters held, its linear parameters solved by bounded least squares
   and its grid searched; the best grid point is the effect's first estimate;
2. fits the `max_joint` best-scoring candidates jointly with the base model's parameters
   (`AugmentedProblem`, the fitter's `polish` and Eq. 19 re-weighting), from the base fit
   plus the first estimate and, for a model with a start grid, from the base model's own
   grid start too (the base fit may sit in a minimum the missing effect shaped);
3. predicts every experiment from a fit to the others (leave-one-experiment-out, polished
   from the full fit as the fit stage does), for the base model and for each augmented one;
4. ranks them by the relative reduction of the held-out E_M less a penalty per added
   parameter, and accepts the best only when that score is positive, the held-out error
   falls in most experiments (it generalises), its shape parameters (those it is not
   affine in) stay within `max_shape_spread` when one experiment is left out (one
   mechanism, not a shape adapted to each experiment) and no effect parameter is
   collinear with the model's own linear terms (identifiable). Otherwise the residual stays unexplained and its signature
   (`loop_residual.signature`) is what the loop shows.
5. Forward selection: after an acceptance the same round runs again on the augmented
   model (the accepted effects composed with `loop_effects.compose`), against its
   held-out errors, up to `max_effects` effects.
"""
from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.optimize import lsq_linear

from washlab.components.fitting.forward import CycleData, evaluate_law, get_component
from washlab.components.fitting.measures import energy_errors, force_error
from washlab.components.fitting.fit import Problem, _irls, _linear_starts, polish
from washlab.components.loop.effects import Effect, compose, effects_for, prepare
from washlab.components.params import ModelSpec
from washlab.components.errors import ModelInputError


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


def augmented_spec(base: ModelSpec, effect: Effect) -> ModelSpec:
    """The base model's spec with the effect's parameters appended (its law stays the
    base law; `AugmentedProblem` composes the forces)."""
    extra = dict(base.extra)
    extra["linear"] = tuple(base.extra.get("linear", ())) + effect.linear
    extra["effect"] = effect.name
    extra["base_model"] = base.name
    return ModelSpec(f"{base.name}+{effect.name}", base.family,
                     f"{base.equation} + {effect.name}",
                     f"{base.description}; {effect.description}",
                     base.params + effect.params, base.law, base.stateful, extra)


class AugmentedProblem(Problem):
    """The fitter's problem with the effect composed onto the base law."""

    def __init__(self, component, base: ModelSpec, effect: Effect, cycles, start, order):
        self.base_spec, self.effect = base, effect
        super().__init__(component, augmented_spec(base, effect), cycles, start)
        order = np.asarray(order, dtype=float)
        self.aux = [prepare(g, order[g.index]) for g in self.groups]

    def forces(self, batch):
        out = []
        for g, aux in zip(self.groups, self.aux):
            def damper(gg, vals=None):
                return evaluate_law(self.base_spec, batch if vals is None else vals, gg)
            with np.errstate(over="ignore", invalid="ignore"):
                f = self.effect.apply(damper, batch, g, aux) + self.component.extra_force(batch, g)
            out.append(f)
        return out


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
    # the gain without the experiment it improves most (see _gain_without_best)
    gain_without_best: tuple[str, float] | None = None
    loo_spread: dict[str, float] = field(default_factory=dict)   # see _spread
    correlation: tuple[str, str, float] | None = None   # strongest with another parameter
    duplicate: tuple[str, float] | None = None   # an effect parameter the base's linear terms span
    accepted: bool = False
    reason: str = ""
    model_force: dict[str, np.ndarray] = field(default_factory=dict)
    round: int = 1                     # selection round (1: on the base model)
    composite: Effect | None = None    # the accepted effects so far plus this one


def current_problem(comp, base: ModelSpec, current: Effect | None, cycles, values, order):
    """The model so far: the base law, or the base law with the accepted effects."""
    if current is None:
        return Problem(comp, base, cycles, values)
    return AugmentedProblem(comp, base, current, cycles, values, order)


def residual_weights(problem: Problem) -> np.ndarray:
    """Eq. (18) normalisation per cycle, as the fitter's residual vector uses it."""
    return np.concatenate([np.repeat(1.0 / problem.norm[i], problem.cycles[i].n)
                           for i in range(len(problem.cycles))])


def _flat(forces: Sequence[np.ndarray]) -> np.ndarray:
    return np.concatenate([np.ravel(f) for f in forces])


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
    measured = _flat([c.force for c in prob.cycles])
    start = dict(prob.values)
    start.update({p.name: p.default for p in effect.params})
    start.update(values)
    base_prob = current_problem(comp, base, current, cycles, values, order)
    base_force = _flat(base_prob.cycle_forces(values))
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
        cols = np.stack([_flat(f) for f in _campaign_order(src, src.forces(src.batch_of(batch)))])
        delta0 = (cols[0] - base_force) * w
        A = ((cols[1:] - cols[0]) * w).T / np.array(steps)
        lo = np.array([bounds[n][0] - v0[n] for n in names])
        hi = np.array([bounds[n][1] - v0[n] for n in names])
        theta = _bounded_lsq(A, r - delta0, lo, hi)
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


def _bounded_lsq(A: np.ndarray, b: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    if A.shape[1] == 0:
        return np.zeros(0)
    norm = np.linalg.norm(A, axis=0)
    live = norm > 0
    theta = np.zeros(A.shape[1])
    if np.any(live):
        sol = lsq_linear(A[:, live] / norm[live], b, bounds=(lo[live] * norm[live],
                                                               hi[live] * norm[live]))
        theta[live] = sol.x / norm[live]
    return theta


def _campaign_order(prob: Problem, forces: list[np.ndarray]) -> list[np.ndarray]:
    """Per batch entry, the forces of every cycle in campaign order, from group forces."""
    B = forces[0].shape[0]
    out = []
    for b in range(B):
        per = [None] * len(prob.cycles)
        for g, f in zip(prob.groups, forces):
            for k, i in enumerate(g.index):
                per[i] = f[b, k]
        out.append(per)
    return out


def held_out(problem: Problem, values: Mapping[str, float], make,
             max_nfev: int, fitted: dict | None = None) -> dict[str, float]:
    """E_j of each experiment predicted by a fit to the others, polished from `values`
    with the full fit's Eq. (19) weights (as the fit stage's leave-one-out). `fitted`, if
    given, receives each of those fits' values by the name of the experiment left out."""
    e = problem.errors(values)
    weights = np.mean(e) / np.maximum(e, 1e-9 * np.mean(e) + 1e-300)
    out = {}
    for j, cyc in enumerate(problem.cycles):
        rest = [i for i in range(len(problem.cycles)) if i != j]
        sub = make([problem.cycles[i] for i in rest], rest, values)
        sub.vary = dict(problem.vary)
        sub.weights = weights[rest]
        _, v = polish(sub, dict(values), max_nfev, tr_solver="lsmr")
        if fitted is not None:
            fitted[cyc.name] = v
        check = make([cyc], [j], v)
        out[cyc.name] = float(force_error(check.cycle_forces(v)[0], cyc.force))
    return out


def fit_candidate(component: str, base: ModelSpec, cand: Candidate, values, vary, cycles,
                  order, opts: LoopOptions, current: Effect | None = None) -> None:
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
        for _, g0 in _linear_starts(prob)[:opts.grid_starts]:
            res_g, v_g = polish(prob, g0, opts.max_nfev)
            e_g = float(np.mean(prob.errors(v_g)))
            if e_g < e_v:
                res, v, e_v = res_g, v_g, e_g
    v, raws, _ = _irls(prob, v, opts.irls_passes, opts.max_nfev)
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
    cand.duplicate = _duplicate(prob, v, cand.effect, vary)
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


def run_loop(component: str, base: ModelSpec, values: Mapping[str, float],
             vary: Mapping[str, bool], cycles: Sequence[CycleData], order: Sequence[float],
             noise_E_j: Mapping[str, float] | None = None,
             options: LoopOptions | None = None, progress=None) -> dict[str, Any]:
    """See the module docstring. Returns the base errors, every candidate (scored, and
    fitted where it was among the best), the accepted one (or None) and a status."""
    opts = options or LoopOptions()
    comp = get_component(component)
    values = {k: float(v) for k, v in values.items()}
    base_prob = Problem(comp, base, cycles, values)
    base_prob.vary.update({n: bool(vary.get(n, base_prob.vary[n])) for n in values
                           if n in base_prob.vary})
    base_forces = base_prob.cycle_forces(values)
    base_E_j = base_prob.errors(values)
    base_E_E_j = energy_errors([c.z for c in cycles], base_forces, [c.force for c in cycles])
    before = {"E_j": {c.name: float(e) for c, e in zip(cycles, base_E_j)},
            "E_E_j": {c.name: float(e) for c, e in zip(cycles, base_E_E_j)},
            "model_force": {c.name: f for c, f in zip(cycles, base_forces)}}
    noise = float(np.mean(list(noise_E_j.values()))) if noise_E_j else None
    at_noise = noise is not None and np.mean(base_E_j) <= opts.noise_factor * noise

    if len(cycles) < 3:
        raise ModelInputError("the loop needs at least 3 experiments to hold one out")

    def make_base(cs, idx, start_values):
        return Problem(comp, base_prob.spec, cs, start_values)
    before["loo_E_j"] = held_out(base_prob, values, make_base, opts.loo_max_nfev)
    loo_base = float(np.mean(list(before["loo_E_j"].values())))
    accepted: list[Candidate] = []
    cands: list[Candidate] = []
    current, cur_values, cur_loo = None, values, before["loo_E_j"]
    for rnd in range(1, opts.max_effects + 1):
        taken = {a.effect.name for a in accepted}
        cur_E = (np.mean(list(accepted[-1].E_j.values())) if accepted else np.mean(base_E_j))
        floor = noise is not None and cur_E <= opts.noise_factor * noise
        best = _round(component, base, current, cur_values, vary, cycles, order, opts,
                      [e for e in effects_for(comp.family) if e.name not in taken], rnd,
                      cur_loo, floor, cands, progress)
        if best is None:
            break
        accepted.append(best)
        current, cur_values, cur_loo = best.composite, best.values, best.loo_E_j
    dropped = []
    if len(accepted) > 1:
        # an effect accepted earlier that the final joint fit no longer supports
        final = accepted[-1]
        for a in accepted[:-1]:
            if not any(_significant(final, n) for n in a.effect.param_names
                       if n in a.effect.linear or not a.effect.linear):
                a.accepted = False
                a.reason += (f"; dropped: its parameters are within 2 standard errors of zero "
                             f"in the final joint fit (round {final.round})")
                dropped.append(a)
        accepted = [a for a in accepted if a not in dropped]
    status = ("accepted" if accepted else "noise floor" if at_noise else "unexplained")
    return {"base": before, "loo_base_E_M": loo_base, "candidates": cands, "accepted": accepted,
            "dropped": dropped, "status": status, "noise_E_M": noise}


def _duplicate(prob: Problem, values, effect: Effect, vary, tol: float = 1e-6):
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
    cols = np.stack([_flat(f) for f in _campaign_order(prob, prob.forces(prob.batch_of(batch)))])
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


def _unstable(c: Candidate, opts: LoopOptions) -> tuple[str, float] | None:
    """The effect's shape parameter (one it is not affine in: a play, a decay distance, an
    exponent) that moves most when one experiment is left out, if beyond the allowed
    spread. A mechanism's shape is the same in every experiment; an effect that mimics
    something else (a dead zone standing in for a progressive stiffness) needs a shape
    that follows the experiments' amplitudes. Linear (amplitude) parameters are not
    checked: leaving out an end of a drift series legitimately moves its slope."""
    worst = None
    for n, x in c.loo_spread.items():
        if n in c.effect.linear or not np.isfinite(x):
            continue
        if worst is None or x > worst[1]:
            worst = (n, x)
    return worst if worst is not None and worst[1] > opts.max_shape_spread else None


def _gain_without_best(loo: Mapping[str, float], ref: Mapping[str, float]
                       ) -> tuple[str, float] | None:
    """(the experiment whose held-out error the effect lowers most, the relative gain of
    the mean held-out E_M over the other experiments), or None for fewer than 3.

    A mechanism the model lacks acts in every experiment that excites it, so its gain
    survives leaving out any one of them. A gain carried by one experiment is most often
    that experiment's extrapolation: the only one at the highest frequency or amplitude,
    which the base model predicts worst when it is held out, and which any term growing
    with frequency or amplitude improves, whatever the mechanism."""
    if len(loo) < 3:
        return None
    best = max(loo, key=lambda n: ref[n] - loo[n])
    rest = [n for n in loo if n != best]
    before = float(np.mean([ref[n] for n in rest]))
    after = float(np.mean([loo[n] for n in rest]))
    return best, (before - after) / before if before > 0 else 0.0


def _significant(c: Candidate, name: str) -> bool:
    err = c.stderr.get(name)
    return err is not None and abs(c.values[name]) > 2.0 * err


def _round(component, base, current, values, vary, cycles, order, opts, effects, rnd,
           ref_loo, at_noise, out, progress) -> Candidate | None:
    """One selection round on the current model: score, fit the best, rank on held-out
    experiments against the current model's held-out errors; the accepted one or None."""
    loo_ref = float(np.mean(list(ref_loo.values())))
    cands = []
    for eff in effects:
        if progress:
            progress(f"round {rnd}: score {eff.name}")
        s, est = score_effect(component, base, eff, values, vary, cycles, order, current)
        cands.append(Candidate(eff, s, est, round=rnd))
    cands.sort(key=lambda c: -c.score)
    out += cands
    for i, c in enumerate(cands):
        if at_noise:
            c.reason = "not fitted: the residual is at the noise floor"
            continue
        if c.score < opts.min_score or i >= opts.max_joint:
            c.reason = (f"not fitted: signature score {c.score:.3f} below {opts.min_score}"
                        if c.score < opts.min_score else
                        f"not fitted: {opts.max_joint} candidates with higher signature scores")
            continue
        if progress:
            progress(f"round {rnd}: fit {base.name}+{c.effect.name}")
        fit_candidate(component, base, c, values, vary, cycles, order, opts, current)
        loo = float(np.mean(list(c.loo_E_j.values())))
        k = sum(1 for p in c.effect.params if p.vary)
        c.gain = (loo_ref - loo) / loo_ref
        c.rank_score = c.gain - opts.min_gain_per_param * k
        c.improved_share = float(np.mean([c.loo_E_j[n] < ref_loo[n] for n in c.loo_E_j]))
        c.gain_without_best = _gain_without_best(c.loo_E_j, ref_loo)
        if c.duplicate:
            c.reason = (f"not identifiable: the model's own linear terms already span "
                        f"{c.duplicate[0]} (R^2 = {c.duplicate[1]:.6f})")
        elif c.rank_score <= 0:
            c.reason = (f"held-out E_M {100 * loo_ref:.2f} -> {100 * loo:.2f} %: a gain of "
                        f"{100 * c.gain:.1f} %, below {100 * opts.min_gain_per_param * k:.0f} % "
                        f"for {k} parameter(s)")
        elif (unstable := _unstable(c, opts)) is not None:
            c.reason = (f"its shape parameter {unstable[0]} moves by {100 * unstable[1]:.0f} % "
                        f"when one experiment is left out (more than "
                        f"{100 * opts.max_shape_spread:.0f} %): it adapts to each experiment "
                        f"rather than describing one mechanism")
        elif (c.gain_without_best is not None
              and c.gain_without_best[1] - opts.min_gain_per_param * k <= 0):
            name, rest = c.gain_without_best
            c.reason = (f"its held-out gain rests on one experiment: {name} (held-out E_M "
                        f"{100 * ref_loo[name]:.2f} -> {100 * c.loo_E_j[name]:.2f} %); without it "
                        f"the gain is {100 * rest:.1f} %, below {100 * opts.min_gain_per_param * k:.0f} % "
                        f"for {k} parameter(s)")
        elif c.improved_share <= 0.5:
            c.reason = (f"held-out error falls in only {100 * c.improved_share:.0f} % of the "
                        f"experiments: does not generalise")
        else:
            c.reason = "candidate"
    ok = [c for c in cands if c.reason == "candidate"]
    best = max(ok, key=lambda c: c.rank_score) if ok else None
    for c in ok:
        if c is best:
            c.accepted = True
            c.reason = f"accepted (round {rnd}): best held-out gain after the penalty"
        else:
            c.reason = (f"generalises, but ranks below {best.effect.name} "
                        f"(score {c.rank_score:.3f} < {best.rank_score:.3f})")
    return best
