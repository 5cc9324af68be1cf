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
4. ranks them by the relative reduction of the held-out E_M less a penalty per added
   parameter, and accepts the best only when that score is positive, the held-out error
   falls in most experiments (it generalises), its shape parameters (those it is not
   affine in) stay within `max_shape_spread` when one experiment is left out (one
   mechanism, not a shape adapted to each experiment) and no effect parameter is
   collinear with the model's own linear terms (identifiable)
   (`washlab.components.loop.selection.select_round`). Otherwise the residual stays
   unexplained and its signature (`washlab.components.loop.signature.signature`) is what
   the loop shows.
5. Forward selection: after an acceptance the same round runs again on the augmented
   model (the accepted effects composed with `washlab.components.loop.effects.compose`),
   against its held-out errors, up to `max_effects` effects; an effect accepted earlier
   that the final joint fit no longer supports is dropped.
"""
from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from washlab.components.errors import ModelInputError
from washlab.components.fitting.forward import CycleData, get_component
from washlab.components.fitting.measures import energy_errors
from washlab.components.fitting.problem import Problem
from washlab.components.loop.candidate import Candidate, LoopOptions
from washlab.components.loop.effects import effects_for
from washlab.components.loop.scoring import held_out
from washlab.components.loop.selection import select_round
from washlab.components.params import ModelSpec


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
        best = select_round(component, base, current, cur_values, vary, cycles, order, opts,
                            [e for e in effects_for(comp.family) if e.name not in taken], rnd,
                            cur_loo, floor, cands, progress)
        if best is None:
            break
        accepted.append(best)
        current, cur_values, cur_loo = best.composite, best.values, best.loo_E_j
    accepted, dropped = _drop_unsupported(accepted)
    status = ("accepted" if accepted else "noise floor" if at_noise else "unexplained")
    return {"base": before, "loo_base_E_M": loo_base, "candidates": cands, "accepted": accepted,
            "dropped": dropped, "status": status, "noise_E_M": noise}


def _drop_unsupported(accepted: list[Candidate]) -> tuple[list[Candidate], list[Candidate]]:
    """(the accepted effects the final joint fit still supports, those it does not): an
    effect accepted in an earlier round is dropped when none of its parameters (its
    linear ones, where it has any) is beyond 2 standard errors of zero in the last fit."""
    dropped = []
    if len(accepted) > 1:
        final = accepted[-1]
        for a in accepted[:-1]:
            if not any(_significant(final, n) for n in a.effect.param_names
                       if n in a.effect.linear or not a.effect.linear):
                a.accepted = False
                a.reason += (f"; dropped: its parameters are within 2 standard errors of zero "
                             f"in the final joint fit (round {final.round})")
                dropped.append(a)
        accepted = [a for a in accepted if a not in dropped]
    return accepted, dropped


def _significant(c: Candidate, name: str) -> bool:
    err = c.stderr.get(name)
    return err is not None and abs(c.values[name]) > 2.0 * err
