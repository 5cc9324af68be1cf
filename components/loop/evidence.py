"""The evidence an effect must give on held-out experiments before the loop accepts it.

A real effect can be worth a few percent of E_M over a campaign and much more where it
shows (a damper's backlash: each slow test's error cut by 8-19 %, the fast ones dominated
by ringing after the reversals; issue 24). A penalty per parameter on the overall gain
refuses it; a rule that takes any gain takes noise. The loop therefore judges where and
how often an effect helps, against the scatter the averaging leaves:

- **footprint**, per experiment: the phase points where the effect's own force (the
  fitted model's force less the same with the effect switched off, normalised by the
  experiment's force spread, as Eq. 18) is at least `FOOTPRINT_FRACTION` of its largest
  magnitude *in that experiment*. The effect *acts in* an experiment where its own force
  is beyond that experiment's scatter: the z it would give there if it were exactly what
  the model misses (`reach`, below) is at least `Z_SUPPORT`. So a mass acts in every test
  fast enough for its force to show, not only in the one test where it is largest. Cycles
  without a spread leave the scatter unknown; then an experiment acts where its own peak
  is at least `FOOTPRINT_FRACTION` of the largest over all experiments.
  `footprint_gain` is the share of the held-out residual on the footprint that the effect
  removes, per acting experiment (`footprint_gain_j`), averaged with each experiment
  weighted by the effect's own mean-square force there: where the effect is large its
  shape is tested, and an experiment where it is small beside a larger miss of another
  kind does not dilute the test.
- **significance against the scatter**: with r0, r1 the held-out residuals of the model
  without and with the effect, r0 - r1 = D is the change of the prediction, made by fits
  that did not see the experiment, so it is independent of that experiment's noise. The
  improvement sum(r0^2 - r1^2) then has the noise standard deviation
  2 sqrt(sum sigma_i^2 D_i^2), sigma_i the standard error of the averaged force at each
  phase point (the cycle file's spread over the periods / sqrt(periods)); `z` is the
  improvement in those units. Phase points are taken as independent (the averaging
  interpolates raw samples that lie far apart at the strut and bushing rigs' rates).
  The same measure with the effect's own force E in place of D, `reach` =
  sum E_i^2 / (2 sqrt(sum sigma_i^2 E_i^2)), is the z the experiment would give if E were
  exactly what the model misses: below `Z_SUPPORT` the experiment could not support the
  effect even then, so it is not one the effect acts in.
- **consistency**: the experiments the effect acts in where z >= `Z_SUPPORT` support it;
  those with z <= -`Z_SUPPORT` it harms.

`selection.py` turns this into the acceptance rule (docs/loop.md, "How it decides").
"""
from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from washlab.components.fitting.forward import CycleData

# the effect's footprint in an experiment: where its own force is at least this share of
# its largest magnitude in that experiment; a quarter keeps the flanks of a peaked change (a play's gap, a
# breakaway's decay) and most of a sinusoidal one (84 % of the cycle of an inertia)
FOOTPRINT_FRACTION = 0.25
# an experiment's held-out improvement counts as support from 2 noise standard
# deviations: one-sided 2.3 % by chance, so most of 3 or more experiments supporting a fit
# to noise alone has a chance below 2e-4
Z_SUPPORT = 2.0


@dataclass
class Evidence:
    footprint_gain: float                      # share of the held-out residual removed there
    acting: list[str]                          # experiments where it is beyond the scatter
    supporting: list[str]                      # ... whose held-out error falls beyond the noise
    harming: list[str]                         # ... whose held-out error grows beyond it
    z: dict[str, float | None] = field(default_factory=dict)   # improvement / its noise sd
    footprint_share: dict[str, float] = field(default_factory=dict)   # of each cycle's points
    footprint_gain_j: dict[str, float] = field(default_factory=dict)  # per acting experiment
    best: str | None = None                    # the experiment it improves most
    gain_without_best: float | None = None     # footprint gain over the other experiments
    supporting_without_best: int = 0
    noise_known: bool = True                   # False: no spread in the cycles, z not computed
    reach: dict[str, float | None] = field(default_factory=dict)  # z if the effect were the miss

    def as_dict(self) -> dict:
        return {"footprint_gain": self.footprint_gain, "acting": self.acting,
                "supporting": self.supporting, "harming": self.harming, "z": self.z,
                "footprint_share": self.footprint_share,
                "footprint_gain_per_experiment": self.footprint_gain_j, "most_improved": self.best,
                "footprint_gain_without_most_improved": self.gain_without_best,
                "supporting_without_most_improved": self.supporting_without_best,
                "noise_known": self.noise_known, "reach": self.reach}


def _gain(s0: Mapping[str, float], s1: Mapping[str, float], weight: Mapping[str, float],
          names) -> float:
    """The footprint gain over `names`: each experiment's share of its footprint residual
    removed, weighted by the effect's own mean-square force there (0 for no names)."""
    total = sum(weight[n] for n in names)
    if total <= 0:
        return 0.0
    return float(sum(weight[n] * (1.0 - s1[n] / s0[n] if s0[n] > 0 else 0.0)
                     for n in names) / total)


def _footprints(cycles, mark, sd, known):
    """(per experiment the footprint mask, the effect's mean-square force on it, its
    reach), `mark` the effect's own force over the force spread, `sd` the standard error
    over the spread; reach is None where the scatter is unknown."""
    masks, weight, reach = {}, {}, {}
    for c in cycles:
        e = mark[c.name]
        peak = float(np.max(np.abs(e)))
        masks[c.name] = (np.abs(e) >= FOOTPRINT_FRACTION * peak if peak > 0
                         else np.zeros(e.size, bool))
        weight[c.name] = float(np.sum(e[masks[c.name]] ** 2)) / c.n
        noise = 2.0 * float(np.sqrt(np.sum(sd[c.name] ** 2 * e ** 2))) if known else 0.0
        reach[c.name] = (float(np.sum(e ** 2)) / noise if noise > 0 else 0.0) if known else None
    return masks, weight, reach


def evidence(cycles: Sequence[CycleData], ref: Mapping[str, np.ndarray],
             cand: Mapping[str, np.ndarray], noise_sd: Mapping[str, np.ndarray] | None,
             own: Mapping[str, np.ndarray] | None = None) -> Evidence:
    """The evidence of the candidate's held-out predictions `cand` against the current
    model's `ref` (per experiment, the force predicted by a fit to the others);
    `noise_sd`: per experiment, the standard error of the averaged force at each phase
    point (None, or zeros: unknown). `own`: the effect's own force in the fit (its model
    force less the same with the effect switched off), which marks the footprint where
    given; else the change of the held-out prediction marks it (it also carries the base
    parameters' shifts, which spread over every experiment)."""
    spread = {c.name: float(np.std(c.force)) for c in cycles}
    delta = {c.name: (cand[c.name] - ref[c.name]) / spread[c.name] for c in cycles}
    mark = delta if own is None else {c.name: own[c.name] / spread[c.name] for c in cycles}
    known = noise_sd is not None and all(np.any(np.asarray(noise_sd.get(c.name, 0.0)) > 0)
                                         for c in cycles)
    sd = ({c.name: np.broadcast_to(np.asarray(noise_sd[c.name], dtype=float), c.force.shape)
           / spread[c.name] for c in cycles} if known else {})
    masks, weight, reach = _footprints(cycles, mark, sd, known)
    s0, s1, z = {}, {}, {}
    for c in cycles:
        r0 = (c.force - ref[c.name]) / spread[c.name]
        r1 = (c.force - cand[c.name]) / spread[c.name]
        m = masks[c.name]
        s0[c.name] = float(np.sum(r0[m] ** 2)) / c.n     # each experiment weighs as in E_M
        s1[c.name] = float(np.sum(r1[m] ** 2)) / c.n
        improvement = float(np.sum(r0 ** 2 - r1 ** 2))
        if known:
            noise = 2.0 * float(np.sqrt(np.sum(sd[c.name] ** 2 * delta[c.name] ** 2)))
            # no change of the prediction (D = 0 throughout): no improvement, no evidence
            z[c.name] = improvement / noise if noise > 0 else 0.0
        else:
            z[c.name] = None
    if known:
        acting = [c.name for c in cycles if reach[c.name] >= Z_SUPPORT]
    else:
        top = max(float(np.max(np.abs(mark[c.name]))) for c in cycles)
        acting = [c.name for c in cycles
                  if top > 0 and np.max(np.abs(mark[c.name])) >= FOOTPRINT_FRACTION * top]

    def support(names):
        return [n for n in names if (z[n] >= Z_SUPPORT if known else s1[n] < s0[n])]
    supporting = support(acting)
    harming = [n for n in acting if (z[n] <= -Z_SUPPORT if known else False)]
    ev = Evidence(_gain(s0, s1, weight, acting), acting, supporting, harming,
                  {n: (None if v is None else float(v)) for n, v in z.items()},
                  {c.name: float(np.mean(masks[c.name])) for c in cycles},
                  {n: _gain(s0, s1, weight, [n]) for n in acting}, noise_known=known,
                  reach=reach)
    if acting:
        ev.best = max(acting, key=lambda n: weight[n] * ev.footprint_gain_j[n])
        rest = [n for n in acting if n != ev.best]
        ev.gain_without_best = _gain(s0, s1, weight, rest) if rest else None
        ev.supporting_without_best = len([n for n in supporting if n != ev.best])
    return ev
