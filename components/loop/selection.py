"""One selection round of the loop: score every candidate, fit the best, accept one or none.

`select_round` scores every candidate effect against the current model's residual
(`scoring.score_effect`), fits the `max_joint` best-scoring ones jointly with the model
(`candidate.fit_candidate`) and ranks them by the relative reduction of the held-out
E_M less a penalty per added parameter. A candidate is acceptable only when that score is
positive, no effect parameter is collinear with the model's own linear terms
(identifiable), its shape parameters stay within `max_shape_spread` when one experiment
is left out (`unstable_shape`: one mechanism, not a shape adapted to each experiment), its
gain survives leaving out the experiment it improves most (`gain_without_best`) and the
held-out error falls in most experiments (it generalises). The best acceptable one is
accepted; every candidate's `reason` says why it was or was not.
"""
from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from washlab.components.loop.candidate import Candidate, LoopOptions, fit_candidate
from washlab.components.loop.scoring import score_effect


def select_round(component, base, current, values, vary, cycles, order, opts, effects, rnd,
                 ref_loo, at_noise, out, progress) -> Candidate | None:
    """One selection round on the current model: score, fit the best, rank on held-out
    experiments against the current model's held-out errors `ref_loo`; the accepted one
    or None. Every candidate of the round is appended to `out`."""
    cands = []
    for eff in effects:
        if progress:
            progress(f"round {rnd}: score {eff.name}")
        s, est = score_effect(component, base, eff, values, vary, cycles, order, current)
        cands.append(Candidate(eff, s, est, round=rnd))
    cands.sort(key=lambda c: -c.score)
    out += cands
    for i, c in enumerate(cands):
        skipped = _not_fitted(c, i, opts, at_noise)
        if skipped:
            c.reason = skipped
            continue
        if progress:
            progress(f"round {rnd}: fit {base.name}+{c.effect.name}")
        fit_candidate(component, base, c, values, vary, cycles, order, opts, current)
        c.reason = _judge(c, opts, ref_loo)
    return _accept_best(cands, rnd)


def _not_fitted(c: Candidate, i: int, opts: LoopOptions, at_noise: bool) -> str:
    """Why the candidate at rank `i` of the signature scores is not fitted ("" if it is)."""
    if at_noise:
        return "not fitted: the residual is at the noise floor"
    if c.score < opts.min_score:
        return f"not fitted: signature score {c.score:.3f} below {opts.min_score}"
    if i >= opts.max_joint:
        return f"not fitted: {opts.max_joint} candidates with higher signature scores"
    return ""


def _judge(c: Candidate, opts: LoopOptions, ref_loo: Mapping[str, float]) -> str:
    """Fill in the fitted candidate's held-out gain and rank score; "candidate" if it
    passes every test of the module docstring, else the reason of the first it fails."""
    loo_ref = float(np.mean(list(ref_loo.values())))
    loo = float(np.mean(list(c.loo_E_j.values())))
    k = sum(1 for p in c.effect.params if p.vary)
    c.gain = (loo_ref - loo) / loo_ref
    c.rank_score = c.gain - opts.min_gain_per_param * k
    c.improved_share = float(np.mean([c.loo_E_j[n] < ref_loo[n] for n in c.loo_E_j]))
    c.gain_without_best = gain_without_best(c.loo_E_j, ref_loo)
    if c.duplicate:
        return (f"not identifiable: the model's own linear terms already span "
                f"{c.duplicate[0]} (R^2 = {c.duplicate[1]:.6f})")
    if c.rank_score <= 0:
        return (f"held-out E_M {100 * loo_ref:.2f} -> {100 * loo:.2f} %: a gain of "
                f"{100 * c.gain:.1f} %, below {100 * opts.min_gain_per_param * k:.0f} % "
                f"for {k} parameter(s)")
    if (unstable := unstable_shape(c, opts)) is not None:
        return (f"its shape parameter {unstable[0]} moves by {100 * unstable[1]:.0f} % "
                f"when one experiment is left out (more than "
                f"{100 * opts.max_shape_spread:.0f} %): it adapts to each experiment "
                f"rather than describing one mechanism")
    if (c.gain_without_best is not None
            and c.gain_without_best[1] - opts.min_gain_per_param * k <= 0):
        name, rest = c.gain_without_best
        return (f"its held-out gain rests on one experiment: {name} (held-out E_M "
                f"{100 * ref_loo[name]:.2f} -> {100 * c.loo_E_j[name]:.2f} %); without it "
                f"the gain is {100 * rest:.1f} %, below {100 * opts.min_gain_per_param * k:.0f} % "
                f"for {k} parameter(s)")
    if c.improved_share <= 0.5:
        return (f"held-out error falls in only {100 * c.improved_share:.0f} % of the "
                f"experiments: does not generalise")
    return "candidate"


def _accept_best(cands: list[Candidate], rnd: int) -> Candidate | None:
    """Accept the acceptable candidate with the best rank score; say why the others rank
    below it."""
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


def unstable_shape(c: Candidate, opts: LoopOptions) -> tuple[str, float] | None:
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


def gain_without_best(loo: Mapping[str, float], ref: Mapping[str, float]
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
