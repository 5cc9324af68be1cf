"""One selection round of the loop: score every candidate, fit the best, accept one or none.

`select_round` scores every candidate effect against the current model's residual
(`scoring.score_effect`), fits the `max_joint` best-scoring ones jointly with the model
(`candidate.fit_candidate`) and judges each on held-out experiments against the current
model's held-out predictions (`evidence.evidence`). A candidate is acceptable when

1. no effect parameter is collinear with the model's own linear terms (identifiable);
2. no effect parameter ends within `bound_margin` of an end of its range (the fit
   wanted more than the range allows: the message says what to widen or record);
3. the held-out E_M falls;
4. where it acts (its footprint) it removes at least `min_footprint_gain` of the held-out
   residual;
5. its held-out error falls beyond the averaged cycles' scatter (z >= 2) in at least two
   of the experiments it acts in, and those it improves so, less those it worsens so
   (z <= -2), are more than half of them (consistent: not noise, not one experiment's
   fluke, not a compensation that trades one experiment for another);
6. it does not rest on one experiment: without the experiment it improves most, the
   footprint gain over the others keeps at least `min_rest_share` of the footprint gain
   over all, and another experiment supports it;
7. its shape parameters stay within `max_shape_spread` when one experiment is left out
   (`unstable_shape`: one mechanism, not a shape adapted to each experiment), or within
   2 of their calibrated standard errors where the data leave them that loose.

The acceptable one with the largest held-out gain is accepted; every candidate's `reason`
says why it was or was not. No penalty per parameter: the held-out prediction already
charges a parameter that fits noise, and a real effect may be worth a few percent of E_M
overall (docs/loop.md, "How it decides").
"""
from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from washlab.components.loop.candidate import Candidate, LoopOptions, fit_candidate
from washlab.components.loop.evidence import evidence
from washlab.components.loop.scoring import score_effect


def select_round(component, base, current, values, vary, cycles, order, opts, effects, rnd,
                 ref, at_noise, out, progress, noise_sd=None) -> Candidate | None:
    """One selection round on the current model: score, fit the best, judge on held-out
    experiments against the current model's held-out errors and predictions
    `ref = (E_j, forces)`; the accepted one or None. Every candidate of the round is
    appended to `out`."""
    cands = []
    for i, eff in enumerate(effects, 1):
        if progress:
            progress(f"round {rnd}: scoring candidate {i} of {len(effects)}, {eff.name}")
        s, est = score_effect(component, base, eff, values, vary, cycles, order, current)
        cands.append(Candidate(eff, s, est, round=rnd))
    cands.sort(key=lambda c: -c.score)
    out += cands
    fitted = sum(not _not_fitted(c, i, opts, at_noise) for i, c in enumerate(cands))
    n = 0
    for i, c in enumerate(cands):
        skipped = _not_fitted(c, i, opts, at_noise)
        if skipped:
            c.reason = skipped
            continue
        n += 1
        if progress:
            progress(f"round {rnd}: fitting candidate {n} of {fitted}, {base.name}+{c.effect.name} "
                     f"(held out one experiment at a time)")
        fit_candidate(component, base, c, values, vary, cycles, order, opts, current)
        c.evidence = evidence(cycles, ref[1], c.loo_forces, noise_sd, c.own_force)
        c.reason = judge(c, opts, ref[0])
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


def judge(c: Candidate, opts: LoopOptions, ref_loo: Mapping[str, float]) -> str:
    """Fill in the fitted candidate's held-out gain; "candidate" if it passes every test
    of the module docstring, else the reason of the first it fails."""
    loo_ref = float(np.mean(list(ref_loo.values())))
    loo = float(np.mean(list(c.loo_E_j.values())))
    c.gain = (loo_ref - loo) / loo_ref
    c.improved_share = float(np.mean([c.loo_E_j[n] < ref_loo[n] for n in c.loo_E_j]))
    c.gain_without_best = gain_without_best(c.loo_E_j, ref_loo)
    ev = c.evidence
    if c.duplicate:
        return (f"not identifiable: the model's own linear terms already span "
                f"{c.duplicate[0]} (R^2 = {c.duplicate[1]:.6f})")
    if c.at_range_end is not None:
        return range_message(c)
    if c.gain <= 0:
        return (f"held-out E_M {100 * loo_ref:.2f} -> {100 * loo:.2f} %: no gain "
                f"({100 * c.gain:+.1f} %)")
    need = opts.min_footprint_gain
    if ev.footprint_gain < need:
        return (f"where it acts it removes {100 * ev.footprint_gain:.1f} % of the held-out "
                f"residual, below {100 * need:.0f} %: its shape is not the residual's")
    n_act, n_sup, n_harm = len(ev.acting), len(ev.supporting), len(ev.harming)
    basis = "beyond the averaged cycles' scatter" if ev.noise_known else (
        "(the cycles carry no spread over periods: noise not judged)")
    if n_sup - n_harm <= n_act / 2 or n_sup < 2:
        return (f"its held-out error falls {basis} in {n_sup} and grows in {n_harm} of the "
                f"{n_act} experiment(s) it acts in: not consistent (those it improves, less "
                f"those it worsens, must be more than half, and at least two)")
    keep = opts.min_rest_share * ev.footprint_gain
    if (ev.gain_without_best is None or ev.gain_without_best < keep
            or ev.supporting_without_best < 1):
        rest = "-" if ev.gain_without_best is None else f"{100 * ev.gain_without_best:.1f} %"
        return (f"its held-out gain rests on one experiment: {ev.best} (held-out E_M "
                f"{100 * ref_loo[ev.best]:.2f} -> {100 * c.loo_E_j[ev.best]:.2f} %); "
                f"without it the footprint gain is {rest}, below {100 * keep:.1f} % "
                f"({100 * opts.min_rest_share:.0f} % of its {100 * ev.footprint_gain:.1f} % "
                f"over all), or no other experiment supports it beyond the scatter")
    if (unstable := unstable_shape(c, opts)) is not None:
        return (f"its shape parameter {unstable[0]} moves by {100 * unstable[1]:.0f} % "
                f"when one experiment is left out (more than "
                f"{100 * opts.max_shape_spread:.0f} %): it adapts to each experiment "
                f"rather than describing one mechanism")
    return "candidate"


def range_message(c: Candidate) -> str:
    """Why a parameter at an end of its range refuses the candidate, and what to do."""
    name, side, off = c.at_range_end
    lo, hi = c.bounds[name]
    unit = next((p.unit for p in c.composite.params if p.name == name), "")
    head = (f"{name} = {c.values[name]:.4g} {unit} at the {side} end of its range "
            f"[{lo:.4g}, {hi:.4g}] {unit}")
    if off:
        return f"{head}: the effect is switched off, nothing to explain with it"
    if side == "upper":
        record = ("strokes well beyond it (a travel near the stroke cannot be told from the "
                  "motion itself)" if unit == "m" else
                  "a wider range of frequencies and strokes, where its shape parts from the "
                  "base law's")
        return (f"{head}: the fit wants more than the candidate allows; it is not identified. "
                f"Widen the range of {name} if the specimen can have that much, or record "
                f"{record}; check first that the base fit is not on a bound itself (fit.json "
                f"notes): a capped base model leaves its own miss for an effect to carry")
    return (f"{head}: smaller than the range allows; it is not identified. Widen the "
            f"range of {name} downwards, or record finer (more phase points or a higher "
            f"sample rate) so that the cycles resolve it")


def _accept_best(cands: list[Candidate], rnd: int) -> Candidate | None:
    """Accept the acceptable candidate with the largest held-out gain; say why the others
    rank below it."""
    ok = [c for c in cands if c.reason == "candidate"]
    best = max(ok, key=lambda c: c.gain) if ok else None
    for c in ok:
        if c is best:
            c.accepted = True
            c.reason = (f"accepted (round {rnd}): removes {100 * c.evidence.footprint_gain:.0f} % "
                        f"of the held-out residual where it acts, supported in "
                        f"{len(c.evidence.supporting)} of {len(c.evidence.acting)} experiments; "
                        f"the largest held-out gain")
        else:
            c.reason = (f"acceptable, but its held-out gain is below {best.effect.name}'s "
                        f"({100 * c.gain:.1f} % < {100 * best.gain:.1f} %)")
    return best


def unstable_shape(c: Candidate, opts: LoopOptions) -> tuple[str, float] | None:
    """The effect's shape parameter (one it is not affine in: a play, a decay distance, an
    exponent) that moves most when one experiment is left out, if beyond the allowed
    spread. A mechanism's shape is the same in every experiment; an effect that mimics
    something else (a dead zone standing in for a progressive stiffness) needs a shape
    that follows the experiments' amplitudes. Linear (amplitude) parameters are not
    checked: leaving out an end of a drift series legitimately moves its slope. Nor is a
    shape parameter the data leave undetermined within its own uncertainty: one whose
    calibrated standard error is beyond its value (a contact stiffness far above what the
    cycles resolve: any stiffer contact closes the gap the same way) moves freely when an
    experiment is left out, without the effect's force following the experiments; its
    spread counts only beyond 2 standard errors (relative to its value)."""
    worst = None
    for n, x in c.loo_spread.items():
        if n in c.effect.linear or not np.isfinite(x):
            continue
        allowed = max(opts.max_shape_spread, _relative_interval(c, n))
        if x > allowed and (worst is None or x > worst[1]):
            worst = (n, x)
    return worst


def _relative_interval(c: Candidate, name: str) -> float:
    """2 calibrated standard errors of the candidate's parameter over its value where the
    standard error is beyond the value (the data leave it undetermined), else 0 (also
    where either is not known). A parameter known to better than its own size keeps the
    plain spread rule: on a clean 20 kN damper a breakaway distance of 36 +- 22 um that
    moved 44 % with one test left out stood for the model-form error after reversals."""
    se, v = c.stderr.get(name), c.values.get(name)
    if se is None or v is None or not np.isfinite(se) or v == 0 or abs(se) <= abs(v):
        return 0.0
    return 2.0 * float(se) / abs(float(v))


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
