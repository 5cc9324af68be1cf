"""The registry of machine-level candidate effects (`CANDIDATES`).

Each candidate states the signature it leaves in the residual, its parameters (a
`components.params.Param` table: SI unit, bounds), how it augments the model, and two
functions:

- `fit(ctx, target, mask)`: its parameters fitted to the residual on the samples `mask`
  through its surrogate (exact for a sensor candidate; for a machine candidate a
  prediction made from the base simulation without simulating again), and the signals
  the surrogate predicts; at the training mask this is the first estimate;
- `apply(ctx, params, target)`: the augmented model. A sensor candidate changes the
  simulated signals (the sensor model), a machine candidate returns the machine and the
  scenario to simulate (`washlab.machine.loop.search` fits those by simulation:
  `fit_by = "least_squares"`, Levenberg-Marquardt on the simulations started from the
  surrogate's estimate, washlab.machine.loop.simfit).

`targets(ctx)` lists what a candidate can act on: every channel for a gain or a delay,
every pair of channels of one kind (displacement, force) for crosstalk, the machine as a
whole for the others. `ctx` is a `washlab.machine.loop.context.Context`.

Candidates:
- housing_mode: the housing carried by flexible corners in series with its feet
  (washlab.machine.forces.corner; Section 4.3's suspected cause of the foot-force
  resonance near 800 rpm);
- extra_unbalance: a second mass in the declared unbalance's plane and at its radius
  (mass, angle from the declared one in the direction of rotation); a misplaced
  unbalance is the same thing (moving a mass = adding one);
- sensor_gain, sensor_delay, sensor_crosstalk: errors of one channel's measuring chain.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from washlab.components.params import Param, lookup
from washlab.machine.loop import housing as hm
from washlab.machine.loop import sensors as sn
from washlab.machine.loop import unbalance as ub
from washlab.machine.model.effects import EFFECT_KINDS, EffectKind


@dataclass(frozen=True)
class MachineCandidate:
    """An effect kind (washlab.machine.model.effects: name, level, parameters, description)
    with what the loop needs to search for it and apply it."""

    kind: EffectKind
    targets: Callable
    fit: Callable
    apply: Callable
    internal: Callable = None            # params -> internal coordinates (space mapping)
    external: Callable = None            # internal -> params
    # (ctx, params, simulated signals, mask) -> internal coordinates of the next estimate,
    # from the surrogate linearised about that simulation (None: read back through `fit`)
    local_update: Callable = None
    predict: Callable = None             # (ctx, params, target) -> signals, through the surrogate
    # how the loop fits it by simulation: "space_mapping" (the surrogate corrected by a few
    # simulations) or "least_squares" (Levenberg-Marquardt on the simulations themselves,
    # washlab.machine.loop.lsq, started from the surrogate's estimate)
    fit_by: str = "space_mapping"
    # (ctx of the run fitted, ctx of another run of the machine, params) -> the same
    # physical effect's params in the other run (washlab.machine.loop.checks);
    # None: the params as they are
    transfer: Callable = None
    # (ctx) -> (lower, upper) box of the internal coordinates for a least-squares fit
    # (None: the parameters' own bounds mapped through `internal`)
    bounds: Callable = None
    # counted in shares of the declared unbalance: carried only to runs with a test mass,
    # and told apart from model error only by a second run whose declared unbalance differs
    scales_with_declared_unbalance: bool = False
    # (band refit {"low", "high"}, params) -> (spread between the halves, departure from
    # the null effect, description); None: parameter by parameter (objections.band_spread)
    band_measure: Callable = None
    # (ctx, params) -> what the search reports of a fit beside its parameters (the fitted
    # housing's modes); and of an accepted effect
    fit_info: Callable = None
    effect_info: Callable = None
    # start the least-squares fit from the surrogate's estimate moved by the surrogate's
    # own bias there (the estimate's simulation read back through the surrogate)
    readback_start: bool = False

    @property
    def name(self) -> str:
        return self.kind.name

    @property
    def level(self) -> str:
        return self.kind.level

    @property
    def params(self) -> tuple[Param, ...]:
        return self.kind.params

    @property
    def signature(self) -> str:
        return self.kind.signature

    @property
    def augments(self) -> str:
        return self.kind.augments

    @property
    def n_params(self) -> int:
        return len(self.params)

    def to_internal(self, ctx, params) -> np.ndarray:
        if self.internal is not None:
            return self.internal(ctx, params)
        return np.array([params[p.name] for p in self.params], float)

    def to_external(self, ctx, x) -> dict:
        if self.external is not None:
            return self.external(ctx, x)
        return {p.name: float(v) for p, v in zip(self.params, x)}

    def surrogate(self, ctx, params, target) -> dict:
        return (self.predict or self.apply)(ctx, params, target)

    def table(self) -> list[dict]:
        return [{"name": p.name, "unit": p.unit, "lower": p.lower, "upper": p.upper, "doc": p.doc}
                for p in self.params]


# -- the registry -------------------------------------------------------------------------

CANDIDATES: dict[str, MachineCandidate] = {c.name: c for c in (
    MachineCandidate(
        EFFECT_KINDS["housing_mode"], lambda ctx: [{}], hm.candidate_fit, hm.candidate_apply, hm.candidate_internal,
        hm.candidate_external, predict=lambda ctx, params, target: hm.candidate_surrogate(ctx, params),
        fit_by="least_squares", fit_info=hm.candidate_fit_info, effect_info=hm.candidate_effect_info,
        readback_start=True),
    MachineCandidate(
        EFFECT_KINDS["extra_unbalance"], ub.targets, ub.fit, ub.apply, ub.internal, ub.external,
        ub.local, predict=lambda ctx, params, target: ub.surrogate(ctx, ub.order1_factor(params, ctx.scenario.unbalance_mass)),
        fit_by="least_squares", bounds=ub.bounds, transfer=ub.transfer,
        scales_with_declared_unbalance=True, band_measure=ub.band_measure, effect_info=ub.effect_info),
    MachineCandidate(EFFECT_KINDS["sensor_gain"], sn.channels, sn.gain_fit, sn.gain_apply),
    MachineCandidate(EFFECT_KINDS["sensor_delay"], sn.channels, sn.delay_fit, sn.delay_apply),
    MachineCandidate(EFFECT_KINDS["sensor_crosstalk"], sn.pairs, sn.xtalk_fit, sn.xtalk_apply),
)}


def get_candidate(name: str) -> MachineCandidate:
    return lookup(CANDIDATES, name, "machine-level candidate", "candidates")
