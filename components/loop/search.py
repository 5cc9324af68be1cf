"""Tracing a fit's residual to a missing effect (issue 9, component level).

`run_loop(component, spec, values, vary, cycles, order)` takes a fitted base model (its
parameter values, including companions and rig terms, as the fit stage wrote them) and
its cycles, and

1. scores every candidate of `washlab.components.loop.effects.EFFECTS` for the family
   against the residual (`washlab.components.loop.scoring.score_effect`): the fraction
   of the (Eq. 18-normalised) residual the effect's force change explains with the base
   parameters held, its linear parameters solved by bounded least squares and its grid
   searched; the best grid point is the effect's first estimate;
2. fits the `max_joint` best-scoring candidates jointly with the base model's parameters
   (`washlab.components.loop.candidate.fit_candidate`: the augmented problem of
   `washlab.components.loop.augmented`, the fitter's `polish` and Eq. 19 re-weighting),
   from the base fit plus the first estimate and, for a model with a start grid, from the
   base model's own grid start too (the base fit may sit in a minimum the missing effect
   shaped);
3. predicts every experiment from a fit to the others (leave-one-experiment-out, polished
   from the full fit as the fit stage does: `washlab.components.loop.scoring.held_out`),
   for the base model and for each augmented one;
4. judges each on the held-out predictions (`washlab.components.loop.evidence`: the
   gain where the effect acts, its support experiment by experiment against the averaged
   cycles' scatter) and accepts the acceptable one with the largest held-out gain
   (`washlab.components.loop.selection.select_round`, the rule in its docstring).
   Otherwise the residual stays unexplained and its signature
   (`washlab.components.loop.signature.signature`) is what the loop shows.
5. Forward selection: after an acceptance the same round runs again on the augmented
   model (the accepted effects composed with `washlab.components.loop.effects.compose`),
   against its held-out errors, up to `max_effects` effects. Each round's fit is joint:
   every accepted effect's parameters and the base model's are refitted together.
6. The final model (`final_model`): an effect accepted in an earlier round whose
   parameters the last joint fit puts within `drop_sigma` calibrated standard errors of
   their neutral values is refitted out (the other effects jointly with the base once
   more) and dropped where the model without it predicts the held-out experiments as
   well, so that the final model holds exactly the accepted effects and each earns its
   place held out. Its calibrated standard errors and correlations
   (`washlab.components.loop.uncertainty`) are the loop's answer.
"""
from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from washlab.components.errors import ModelInputError
from washlab.components.fitting.forward import CycleData, get_component
from washlab.components.fitting.measures import energy_errors
from washlab.components.fitting.problem import Problem
from washlab.components.loop.candidate import Candidate, LoopOptions, fit_candidate
from washlab.components.loop.effects import compose, effects_for, get_effect
from washlab.components.loop.scoring import held_out
from washlab.components.loop.selection import select_round
from washlab.components.params import ModelSpec


def run_loop(component: str, base: ModelSpec, values: Mapping[str, float],
             vary: Mapping[str, bool], cycles: Sequence[CycleData], order: Sequence[float],
             noise_E_j: Mapping[str, float] | None = None,
             options: LoopOptions | None = None, progress=None,
             noise_sd: Mapping[str, np.ndarray] | None = None) -> dict[str, Any]:
    """See the module docstring. `noise_sd`: per experiment, the standard error of the
    averaged force at each phase point (the cycle's spread over the periods over the
    square root of their number); `noise_E_j`: the E_j that noise alone leaves (derived
    from `noise_sd` if not given; a scalar E_j given alone stands for a uniform scatter).
    Returns the base errors, every candidate (scored, and fitted where it was among the
    best), the accepted ones, the final model (or None) and a status."""
    opts = options or LoopOptions()
    comp = get_component(component)
    if len(cycles) < 3:
        raise ModelInputError("the loop needs at least 3 experiments to hold one out")
    values = {k: float(v) for k, v in values.items()}
    noise_sd, noise_E_j = _noise(cycles, noise_sd, noise_E_j)
    base_prob = Problem(comp, base, cycles, values)
    base_prob.vary.update({n: bool(vary.get(n, base_prob.vary[n])) for n in values
                           if n in base_prob.vary})
    base_forces = base_prob.cycle_forces(values)
    base_E_j = base_prob.errors(values)
    base_E_E_j = energy_errors([c.z for c in cycles], base_forces, [c.force for c in cycles])
    before = {"E_j": {c.name: float(e) for c, e in zip(cycles, base_E_j)},
              "E_E_j": {c.name: float(e) for c, e in zip(cycles, base_E_E_j)},
              "model_force": {c.name: f for c, f in zip(cycles, base_forces)},
              "loo_forces": {}}
    noise = float(np.mean(list(noise_E_j.values()))) if noise_E_j else None
    at_noise = noise is not None and np.mean(base_E_j) <= opts.noise_factor * noise
    scales = base_prob.scales()

    def make_base(cs, idx, start_values):
        return Problem(comp, base_prob.spec, cs, start_values, scales=scales)
    if progress:
        progress(f"{base.name}: held-out errors, one experiment left out at a time")
    before["loo_E_j"] = held_out(base_prob, values, make_base, opts.loo_max_nfev,
                                 forces=before["loo_forces"])
    loo_base = _mean(before["loo_E_j"])
    pool = ([get_effect(n) for n in opts.effects] if opts.effects is not None
            else effects_for(comp.family))
    pool = [e for e in pool if comp.family in e.families]
    accepted: list[Candidate] = []
    cands: list[Candidate] = []
    current, cur_values = None, values
    ref = (before["loo_E_j"], before["loo_forces"])
    for rnd in range(1, opts.max_effects + 1):
        taken = {a.effect.name for a in accepted}
        cur_E = _mean(accepted[-1].E_j) if accepted else float(np.mean(base_E_j))
        floor = noise is not None and cur_E <= opts.noise_factor * noise
        best = select_round(component, base, current, cur_values, vary, cycles, order, opts,
                            [e for e in pool if e.name not in taken], rnd, ref, floor, cands,
                            progress, noise_sd)
        if best is None:
            break
        accepted.append(best)
        current, cur_values = best.composite, best.values
        ref = (best.loo_E_j, best.loo_forces)
    final, dropped = final_model(component, base, accepted, vary, cycles, order, opts, progress)
    status = ("accepted" if final else "noise floor" if at_noise else "unexplained")
    return {"base": before, "loo_base_E_M": loo_base, "candidates": cands,
            "accepted": [a for a in accepted if a not in dropped], "dropped": dropped,
            "final": final, "status": status, "noise_E_M": noise}


def _noise(cycles, noise_sd, noise_E_j):
    """(per-point standard errors, per-experiment noise E_j), each from the other where
    only one is given; (None, None) where neither is."""
    if noise_sd is not None:
        noise_sd = {c.name: np.broadcast_to(np.asarray(noise_sd[c.name], dtype=float),
                                            c.force.shape) for c in cycles}
        if noise_E_j is None:
            noise_E_j = {c.name: float(np.sqrt(np.mean(noise_sd[c.name] ** 2)) / np.std(c.force))
                         for c in cycles}
    elif noise_E_j is not None:
        noise_sd = {c.name: np.full(c.n, float(noise_E_j[c.name]) * np.std(c.force))
                    for c in cycles}
    return noise_sd, noise_E_j


def final_model(component, base, accepted: list[Candidate], vary, cycles, order,
                opts: LoopOptions, progress=None) -> tuple[Candidate | None, list[Candidate]]:
    """(the final model, the effects dropped from it). The last round's joint fit holds
    every accepted effect. An effect of an earlier round that the joint fit may not need
    (none of its parameters, its linear ones where it has any, beyond `drop_sigma`
    calibrated standard errors of its neutral value) is put to the held-out test: the
    other effects are refitted jointly with the base without it (all their parameters and
    the base's free), and it is dropped only where that model predicts the held-out
    experiments as well as the one with it or better. A marginal standard error alone
    does not drop an effect: a linear parameter that trades with the effect's shape (a
    bristle force with its speed and travel) can be loose while the effect's force is
    well determined. So the model holds exactly the effects the report calls accepted,
    and each of them still earns its place held out."""
    if not accepted:
        return None, []
    model, kept, dropped = accepted[-1], list(accepted), []
    for a in accepted[:-1]:
        if _supported(model, a, opts.drop_sigma):
            continue
        rest = [k for k in kept if k is not a]
        if progress:
            progress("refit " + "+".join(k.effect.name for k in rest) + f" without {a.effect.name}")
        without = _refit(component, base, rest, model.values, set(a.effect.param_names), vary,
                         cycles, order, opts)
        loo_with, loo_without = _mean(model.loo_E_j), _mean(without.loo_E_j)
        test = (f"its parameters are within {opts.drop_sigma:g} standard errors of their "
                f"neutral values in the joint fit, and without it the held-out E_M is "
                f"{100 * loo_without:.2f} % against {100 * loo_with:.2f} % with it")
        if loo_without <= loo_with:
            a.accepted = False
            a.reason += f"; dropped: {test}"
            dropped.append(a)
            kept, model = rest, without
        else:
            a.reason += f"; kept: {test}"
    return model, dropped


def _refit(component, base, effects: list[Candidate], values, gone: set[str], vary, cycles,
           order, opts: LoopOptions) -> Candidate:
    """The joint fit (with held-out errors) of `effects`, composed in their order, with the
    base model, from `values` less the parameters `gone`."""
    current = None
    for e in effects[:-1]:
        current = compose(current, e.effect)
    start = {n: x for n, x in values.items() if n not in gone}
    last = effects[-1]
    own = set(last.effect.param_names)
    final = Candidate(last.effect, last.score, {n: start[n] for n in own}, round=last.round)
    fit_candidate(component, base, final, {n: x for n, x in start.items() if n not in own},
                  vary, cycles, order, opts, current)
    final.accepted = True
    final.reason = "the final model: " + " + ".join(e.effect.name for e in effects)
    return final


def _mean(errors: Mapping[str, float]) -> float:
    return float(np.mean(list(errors.values())))


def _supported(c: Candidate, a: Candidate, sigmas: float) -> bool:
    """Whether the joint fit `c` still supports the earlier effect `a`: one of its
    parameters (its linear ones, where it has any) beyond `sigmas` standard errors of its
    neutral value."""
    eff = a.effect
    for n in eff.param_names:
        if eff.linear and n not in eff.linear:
            continue
        err = c.stderr.get(n)
        neutral = float(eff.neutral.get(n, 0.0))
        if err is not None and abs(c.values[n] - neutral) > sigmas * err:
            return True
    return False
