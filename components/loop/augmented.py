"""The model the loop fits: a base law with candidate effects composed onto it.

`augmented_spec` appends an effect's parameter table to the base model's; an
`AugmentedProblem` is the fitter's `Problem` (`washlab.components.fitting.problem`) whose
force is the effect applied to the base law (`Effect.apply`,
`washlab.components.loop.effects`). `current_problem` is the model so far: the base law
alone, or with the effects accepted in earlier rounds. `residual_weights`, `flat_forces`
and `campaign_order` lay forces out as the fitter's residual vector does, for the
first-order columns of the loop's scores.
"""
from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from washlab.components.fitting.forward import evaluate_law
from washlab.components.fitting.problem import Problem
from washlab.components.loop.effects import Effect, prepare
from washlab.components.params import ModelSpec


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

    def __init__(self, component, base: ModelSpec, effect: Effect, cycles, start, order,
                 scales=None):
        self.base_spec, self.effect = base, effect
        super().__init__(component, augmented_spec(base, effect), cycles, start, scales=scales)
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


def current_problem(comp, base: ModelSpec, current: Effect | None, cycles, values, order):
    """The model so far: the base law, or the base law with the accepted effects."""
    if current is None:
        return Problem(comp, base, cycles, values)
    return AugmentedProblem(comp, base, current, cycles, values, order)


def residual_weights(problem: Problem) -> np.ndarray:
    """Eq. (18) normalisation per cycle, as the fitter's residual vector uses it."""
    return np.concatenate([np.repeat(1.0 / problem.norm[i], problem.cycles[i].n)
                           for i in range(len(problem.cycles))])


def flat_forces(forces: Sequence[np.ndarray]) -> np.ndarray:
    """The forces of every cycle as one vector, in the order of `residual_weights`."""
    return np.concatenate([np.ravel(f) for f in forces])


def campaign_order(prob: Problem, forces: list[np.ndarray]) -> list[np.ndarray]:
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
