"""What the machine-level loop works with: its options, the model it compares, a candidate's context.

`LoopMachineOptions` holds every threshold and budget of the search with the reason for
its value; `Model` is the machine, scenario and accepted sensor effects a round compares;
`Context` is what a candidate's fit and apply see (washlab.machine.loop.candidates).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from types import SimpleNamespace

import numpy as np

from washlab.machine.loop import residual as lr
from washlab.machine.loop.candidates import CANDIDATES
from washlab.machine.loop.housing import HousingSurrogate


@dataclass(frozen=True)
class LoopMachineOptions:
    """The thresholds and budgets of the machine-level loop (washlab.machine.loop.search)."""


    penalty: float = 0.05          # per parameter, on the relative held-out gain (as the component loop)
    # effects accepted in turn (forward selection). 1: a second round on the effect runs of
    # tests/machine/test_loop_machine_effects.py accepted what the first effect's fit had left
    # (after the housing corners a 0.05 kg unbalance, +13 % held out; after the extra
    # unbalance a gain of 1.08 on one load cell, +17 %), so it is opt-in
    max_effects: int = 1
    max_sims: int = 3              # simulations per machine candidate fit (space mapping)
    # least-squares fits by simulation (fit_by = "least_squares": the housing corners and
    # the extra unbalance), washlab.machine.loop.simfit: the simulation budget, the stopping
    # step and the finite-difference step in internal coordinates (log k_c, log c_c)
    lsq_max_sims: int = 16
    lsq_xtol: float = 2e-3
    lsq_h: float = 0.03
    # the shortcuts of issue 18 (washlab.machine.loop.simfit): a start read back through
    # the surrogate, the candidate's own sensitivities for the first Jacobian, and the
    # finite-difference columns simulated side by side in `workers` processes. False: the
    # search as before (benchmarks/loop_machine_speed.py runs it as its baseline)
    fast: bool = True
    # forked processes for simulations that do not depend on each other (a Jacobian's
    # columns): the 2 cores of the machines washlab is tried on; 1 runs them in turn
    workers: int = 2
    # the accepted effect's standard errors with the held-out scatter: p finite-difference
    # whole runs about its result (washlab.machine.loop.uncertainty), at this step in
    # internal coordinates (1 %: within the range where the training residual is
    # quadratic on the effect runs, above the solver's Newton tolerance 1e-4)
    calibrate: bool = True
    calibration_h: float = 0.01
    # after a second effect is accepted every accepted effect is refitted jointly by
    # simulation (washlab.machine.loop.joint), with this simulation budget
    joint_max_sims: int = 16
    # ... together with the base parameters the effects interact with, chosen from data
    # (washlab.machine.loop.base_params): at most this many (0: none), each correlated with
    # the effects' columns by at least R = 0.3 (below it a wrong base parameter biases the
    # effects little for its size) and, freed, moving them by at least two of their standard
    # errors to first order (less lies within the effects' 2-sigma intervals already; on the
    # housing case the foot law's parameters at their true values gave shifts up to 0.96 from
    # model error alone)
    joint_base_max: int = 2
    joint_base_min_correlation: float = 0.3
    joint_base_min_shift: float = 2.0
    # the refit with base parameters after a single accepted effect as well (it costs one
    # training-window simulation per free base parameter of the variant, 26 on the paper
    # machine, plus the refit and its calibration): off by default, where one effect is the
    # default answer and the 2-minute target of issue 18 is on that case
    joint_one_effect: bool = False
    # machine candidates fitted by simulation per round (best screened first). 2: every
    # machine candidate that screens positive. The screening goes through surrogates, and
    # on a second housing truth (30 kN/m, 300 N s/m) the housing surrogate screened 0.523
    # against the unbalance's 0.560: fitting only the first named an extra unbalance
    # (held-out residual 63 % removed) where the corners remove it all
    machine_fits: int = 2
    noise_factor: float = 1.5      # residual within this factor of the sensor noise: noise floor
    # an accepted effect may not make any held-out error measure (E_D, E_F, E_M) grow by
    # more than this share: the shipped validation run (no undeclared effect in its truth)
    # had an extra unbalance "accepted" that lowered E_F by 32 % and raised E_D by 63 %
    E_M_growth: float = 0.05
    # a fitted parameter this close to an end of its range (share of the range; of its log
    # for a positive range) is not identified: the fit wanted more than the candidate's
    # physics allows
    bound_margin: float = 0.01
    # a sensor fault is one channel's: refused when the same correction on another channel
    # removes more than this share of what it removes on its own channel
    sensor_specificity: float = 0.5
    # ... and it explains its channel: refused when it removes less than this share of its
    # own channel's held-out residual (the rest would be model error it only trims)
    sensor_own_share: float = 0.5
    # a sensor fault, or an extra unbalance, is the same at low and high speed: refused when
    # its parameter fitted on the slower and the faster half of the training run differ by
    # more than this share of its departure from the null value (gain 1, delay 0,
    # coefficient 0; for the unbalance the extra mass's vector against its length). The
    # unbalance's test was added after the fitted variant of `washlab run` (no extra mass in
    # its truth, model error only) had an extra unbalance accepted on one run
    band_spread: float = 0.5
    # an extra unbalance is accepted only with a check run (another recording) whose declared
    # unbalance differs (washlab.machine.loop.checks): on one run an extra mass and
    # a model error scaling with the declared unbalance ask for the same resultant
    unbalance_needs_second_run: bool = True
    # a housing mode is one the run passes through: refused when the fitted housing's lowest
    # mode (the housing surrogate's bounce, roll, pitch on feet and corners) lies above the
    # run's top drum frequency by more than this factor. At 1/1.25 = 0.8 of a mode's
    # frequency an undamped order-1 response is amplified 2.8x: the run sees the mode rise.
    # Further off, stiff corners act as a compliance in series with the feet, which a foot
    # law could give as well (the xi* variant of docs/notes/loop-machine-shipped-run.md took corners of 734 kN/m,
    # modes at 26-46 Hz, on a run to 10 Hz)
    housing_mode_margin: float = 1.25
    step: float = 1e-3             # s, solver step
    end: float | None = None       # s, cut the run (None: the whole recording)
    candidates: tuple = tuple(CANDIDATES)


@dataclass
class Model:
    """The model the loop compares: machine, scenario and accepted sensor effects."""

    spec: object
    scenario: object
    sensors: list = field(default_factory=list)       # (candidate, params, target)
    effects: list = field(default_factory=list)       # accepted effects, in order

    def with_sensors(self, ctx, signals: dict) -> dict:
        """The simulated `signals` seen through the accepted sensor effects; a training-window
        run (shorter than the grid) on its own stretch of the grid."""
        if not self.sensors:
            return signals
        n = len(next(iter(signals.values())))
        if n < ctx.pair.t.size:
            ctx = SimpleNamespace(pair=SimpleNamespace(t=ctx.pair.t[:n]), base=signals)
        for cand, params, target in self.sensors:
            signals = cand.apply(ctx, params, target, sim=signals)
        return signals


class Context:
    """What a candidate's fit and apply see: the pair, the base signals, the model."""

    def __init__(self, pair, model: Model, base: dict, options: LoopMachineOptions, simulate):
        self.pair, self.model, self.base, self.options = pair, model, base, options
        self.simulate = simulate
        self._order1 = {}
        self._housing = None

    @property
    def spec(self):
        return self.model.spec

    @property
    def scenario(self):
        return self.model.scenario

    def order1(self, channel: str, signals: dict):
        key = (id(signals), channel)
        if key not in self._order1:
            self._order1[key] = lr.demodulate(signals[channel], self.pair.angle, 1.0)
        return self._order1[key]

    def housing_base(self, signals: dict, feet):
        key = (id(signals), "housing")
        if key not in self._order1:
            self._order1[key] = self.housing().prepare(np.stack([signals[c] for c in feet]), self.pair.dt)
        return self._order1[key]

    def housing(self):
        if self._housing is None:
            self._housing = HousingSurrogate.from_spec(self.spec)
        return self._housing


def sse(pair, sig, mask, train):
    """E_M-weighted sum of squares of the residual on `mask`, offsets from the training
    samples `train` (None: from the whole run)."""
    off = lr.offsets(pair, sig) if train is None else {c: float(np.mean((pair.meas[c] - sig[c])[train]))
                                                       for c in pair.channels}
    return lr.weighted_sse(pair, lr.residual(pair, sig, off), mask)


def errors(pair, sig):
    """E_D, E_F, E_M of signals `sig` on the training and the held-out part."""
    return {"training": lr.error_measures(pair, sig, pair.train),
            "held_out": lr.error_measures(pair, sig, pair.hold)}
