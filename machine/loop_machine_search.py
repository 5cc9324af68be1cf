"""The machine-level loop: residual -> candidate effects -> fit -> held-out ranking -> acceptance.

`run(archive, spec, scenario, options)`:

1. The base model is simulated under the recording's scenario and paired with the
   recording (washlab.machine.loop_machine_residual: one grid, offsets, held-out split).
2. If its E_M-weighted residual is within `noise_factor` of the sensor noise left on the
   grid, the status is "noise floor" and nothing is fitted by simulation.
3. Screening: every candidate of washlab.machine.loop_machine_effects.CANDIDATES, on
   every target (channel, channel pair), is fitted on the training data through its
   surrogate; its screening gain is the share of the held-out residual (E_M-weighted
   sum of squares) it removes, its screening score that gain less `penalty` per
   parameter. The best target of each candidate is kept.
4. Fit: a candidate with a positive screening score is fitted to the training data. A
   sensor candidate's surrogate is exact. A machine candidate is fitted by simulation
   (space mapping, derivative-free): simulate the surrogate's estimate, read the
   simulated change back through the surrogate, shift the estimate by the difference,
   at most `max_sims` simulations; the simulation closest to the training data is kept.
5. Ranking: the held-out gain is the relative fall of E_M (Eq. 23-25: contours of the
   run-down, as the validate stage measures) from the base model to the augmented one;
   rank score = held-out gain - `penalty` x parameters. The best candidate is accepted
   when its rank score and its screening score are both positive: it explains residual
   it was not fitted to. Otherwise the status is "unexplained", with the signature.
6. After an acceptance the augmented model is the new base and the steps repeat, up to
   `max_effects` effects.

Uncertainty of a fitted parameter: the candidate is fitted again on the held-out data
alone (through the surrogate, shifted by the training fit's space-mapping correction);
stderr = half the difference of the two estimates (two independent passes of the same
speeds), which also holds what autocorrelated residuals would hide from a
least-squares covariance.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from washlab.machine import loop_machine_residual as lr
from washlab.machine.loop_machine_effects import CANDIDATES, target_label


@dataclass
class LoopMachineOptions:
    penalty: float = 0.05          # per parameter, on the relative held-out gain (as the component loop)
    max_effects: int = 2
    max_sims: int = 3              # simulations per machine candidate fit
    machine_fits: int = 2          # machine candidates fitted by simulation per round, at most
    noise_factor: float = 1.5      # residual within this factor of the sensor noise: noise floor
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
        from washlab.machine.loop_machine_housing import HousingSurrogate
        if self._housing is None:
            self._housing = HousingSurrogate.from_spec(self.spec)
        return self._housing


def _sse(pair, sig, mask, train):
    off = lr.offsets(pair, sig) if train is None else {c: float(np.mean((pair.meas[c] - sig[c])[train]))
                                                       for c in pair.channels}
    return lr.weighted_sse(pair, lr.residual(pair, sig, off), mask)


def _errors(pair, sig):
    out = {}
    for label, mask in (("training", pair.train), ("held_out", pair.hold)):
        e, _, _ = lr.window_errors(pair, sig, mask)
        out[label] = {"E_D": e.E_D, "E_F": e.E_F, "E_M": e.E_M, "E_D_mm": e.E_D * 1e3, "E_M_mm": e.E_M * 1e3}
    return out


def _stderr(a: dict, b: dict, params) -> dict:
    out = {}
    for p in params:
        d = a[p.name] - b[p.name]
        if p.name == "angle":
            d = (d + math.pi) % (2 * math.pi) - math.pi
        out[p.name] = abs(d) / 2.0
    return out


def run(archive, spec, scenario, options: LoopMachineOptions | None = None, *, progress=None) -> dict:
    """The machine-level loop on one recording (module docstring); JSON-ready result plus
    the arrays the plots need under the key "_arrays"."""
    from washlab.machine.loop_machine_sim import run_cached
    from washlab.machine.simulate import SolverOptions

    options = options or LoopMachineOptions()
    t0 = time.perf_counter()
    sims = {"count": 0, "cached": 0, "wall_s": 0.0}
    pair_holder = {}

    def simulate(spec_, scenario_):
        t = time.perf_counter()
        rec, info, cached = run_cached(spec_, scenario_, SolverOptions(step=options.step),
                                       end_time=options.end, progress=progress)
        sims["count"] += 1
        sims["cached"] += int(cached)
        sims["wall_s"] += time.perf_counter() - t
        if "pair" not in pair_holder:
            return rec
        p = pair_holder["pair"]
        return {c: np.asarray(rec[c].values, float)[:p.t.size] for c in p.channels}

    rec = simulate(spec, scenario)
    pair = lr.pair(archive, rec, scenario)
    pair_holder["pair"] = pair
    base = dict(pair.sim)
    model = Model(spec, scenario)
    before_sig = base
    before = _errors(pair, base)
    res0 = lr.residual(pair, base)
    sig0 = lr.signature(pair, base, res0)
    noise_ratio = math.sqrt(lr.weighted_sse(pair, res0, pair.train) / max(lr.noise_sse(pair, pair.train), 1e-300))
    candidates_out, accepted = [], []
    status = None
    if noise_ratio <= options.noise_factor:
        status = "noise floor"
    for rnd in range(1, options.max_effects + 1):
        ctx = Context(pair, model, base, options, simulate)
        base_tr = _sse(pair, base, pair.train, pair.train)
        base_ho = _sse(pair, base, pair.hold, pair.train)
        base_err = _errors(pair, base) if rnd > 1 else before
        screened = []
        for name in options.candidates:
            cand = CANDIDATES[name]
            if any(e["effect"] == name for e in accepted) and cand.level == "machine":
                continue
            best = None
            for target in cand.targets(ctx):
                params, pred = cand.fit(ctx, target, pair.train)
                gain = 1.0 - _sse(pair, pred, pair.hold, pair.train) / base_ho
                expl = 1.0 - _sse(pair, pred, pair.train, pair.train) / base_tr
                if best is None or gain > best["screening_gain"]:
                    best = {"cand": cand, "target": target, "estimate": params, "pred": pred,
                            "screening_gain": gain, "explained_training": expl}
            best["screening_score"] = best["screening_gain"] - options.penalty * cand.n_params
            screened.append(best)
        screened.sort(key=lambda b: -b["screening_score"])
        fitted = []
        n_machine = 0
        for b in screened:
            cand = b["cand"]
            b["round"] = rnd
            if status == "noise floor":
                b["reason"] = "not fitted: the residual is at the sensor noise floor"
                continue
            if b["screening_score"] <= 0:
                b["reason"] = (f"rejected: screening gain {b['screening_gain']:+.3f} does not pay for "
                               f"{cand.n_params} parameter(s) at {options.penalty} each")
                continue
            if cand.level == "machine":
                if n_machine >= options.machine_fits:
                    b["reason"] = "not fitted: lower screening score than the machine candidates fitted"
                    continue
                n_machine += 1
                _fit_machine(ctx, b, options)
            else:
                b["params"], b["signals"] = b["estimate"], b["pred"]
                hold_params, _ = cand.fit(ctx, b["target"], pair.hold)
                b["held_out_estimate"] = hold_params
                b["stderr"] = _stderr(b["params"], hold_params, cand.params)
            b["errors"] = _errors(pair, b["signals"])
            e_b, e_a = base_err["held_out"]["E_M"], b["errors"]["held_out"]["E_M"]
            b["held_out_gain"] = 1.0 - e_a / e_b if e_b > 0 else 0.0
            b["rank_score"] = b["held_out_gain"] - options.penalty * cand.n_params
            fitted.append(b)
        fitted.sort(key=lambda b: -b["rank_score"])
        winner = fitted[0] if fitted and fitted[0]["rank_score"] > 0 else None
        for b in fitted:
            if b is winner:
                b["reason"] = (f"accepted: held-out E_M {b['held_out_gain']:+.1%} "
                               f"(rank score {b['rank_score']:+.3f})")
            elif b["rank_score"] <= 0:
                b["reason"] = (f"rejected: held-out E_M gain {b['held_out_gain']:+.1%} does not pay for "
                               f"{b['cand'].n_params} parameter(s)")
            else:
                b["reason"] = f"rejected: a better candidate was accepted this round (rank score {b['rank_score']:+.3f})"
        candidates_out += [_public(b, pair) for b in screened]
        if winner is None:
            break
        cand = winner["cand"]
        effect = {"effect": cand.name, "label": target_label(cand.name, winner["target"]),
                  "level": cand.level, "target": winner["target"], "round": rnd,
                  "params": {p.name: {"value": winner["params"][p.name], "unit": p.unit,
                                      "stderr": winner["stderr"][p.name]} for p in cand.params},
                  "augments": cand.augments, "held_out_gain": winner["held_out_gain"],
                  "errors_after": winner["errors"]}
        if cand.name == "extra_unbalance":
            effect["resultant_unbalance"] = _resultant(ctx, winner["params"])
        if cand.name == "housing_mode":
            effect["housing_frequencies_hz"] = {
                "rigid_corners": ctx.housing().frequencies(),
                "fitted": ctx.housing().frequencies(winner["params"]["k_c"])}
        accepted.append(effect)
        if cand.level == "machine":
            spec_, scenario_ = cand.apply(ctx, winner["params"], winner["target"])
            model = Model(spec_, scenario_, list(model.sensors), list(model.effects))
        else:
            model = Model(model.spec, model.scenario,
                          model.sensors + [(cand, winner["params"], winner["target"])], list(model.effects))
        model.effects.append(effect)
        base = winner["signals"]
    if status is None:
        status = "accepted" if accepted else "unexplained"
    after = _errors(pair, base) if accepted else None
    res1 = lr.residual(pair, base)
    sig1 = lr.signature(pair, base, res1) if accepted else None
    if status == "accepted":
        message = "accepted: " + ", ".join(f"{e['label']} (held-out E_M {e['held_out_gain']:+.1%})"
                                           for e in accepted)
    elif status == "noise floor":
        message = (f"the residual is {noise_ratio:.2f}x the sensor noise (<= {options.noise_factor}): "
                   "nothing to explain")
    else:
        message = "unexplained: no candidate explains held-out residual; signature: " + "; ".join(sig0["features"])
    return {"status": status, "message": message, "holdout": pair.holdout,
            "noise_ratio": noise_ratio, "before": before, "after": after, "accepted": accepted,
            "candidates": candidates_out, "signature_before": sig0, "signature_after": sig1,
            "simulations": {**sims, "loop_wall_s": time.perf_counter() - t0},
            "options": {k: v for k, v in options.__dict__.items()},
            "model": model,
            "_arrays": {"pair": pair, "before": before_sig, "after": base}}


def _resultant(ctx, params):
    from washlab.machine.loop_machine_effects import _q
    q = _q(params, ctx.scenario.unbalance_mass)
    return {"mass_kg": float(abs(q) * ctx.scenario.unbalance_mass),
            "angle_rad": float(math.atan2(q.imag, q.real)),
            "declared_mass_kg": float(ctx.scenario.unbalance_mass)}


def _fit_machine(ctx, b, options):
    """Space mapping of a machine candidate (module docstring, step 4)."""
    cand, target, pair = b["cand"], b["target"], ctx.pair
    theta_t = cand.internal(ctx, b["estimate"])
    theta = theta_t.copy()
    history, best = [], None
    for _ in range(options.max_sims):
        params = cand.external(ctx, theta)
        spec_, scenario_ = cand.apply(ctx, params, target)
        sig = ctx.model.with_sensors(ctx, ctx.simulate(spec_, scenario_))
        sse = _sse(pair, sig, pair.train, pair.train)
        history.append({"params": params, "training_sse": sse})
        if best is None or sse < best[0]:
            best = (sse, params, sig, theta.copy())
        read, _ = cand.fit(ctx, target, pair.train, meas=sig)
        d = theta_t - cand.internal(ctx, read)
        if float(np.max(np.abs(d))) < 0.02:
            break
        theta = theta + d
    _, params, sig, theta_best = best
    hold_raw, _ = cand.fit(ctx, target, pair.hold)
    hold = cand.external(ctx, cand.internal(ctx, hold_raw) + (theta_best - theta_t))
    b.update(params=params, signals=sig, fit_history=history, held_out_estimate=hold,
             stderr=_stderr(params, hold, cand.params))


def _public(b: dict, pair) -> dict:
    cand = b["cand"]
    out = {"effect": cand.name, "label": target_label(cand.name, b["target"]), "level": cand.level,
           "round": b.get("round"), "target": b["target"], "n_params": cand.n_params,
           "signature": cand.signature, "augments": cand.augments, "param_table": cand.table(),
           "first_estimate": b["estimate"], "screening_gain": b["screening_gain"],
           "explained_training": b["explained_training"], "screening_score": b["screening_score"],
           "reason": b.get("reason", "")}
    for k in ("params", "stderr", "held_out_estimate", "held_out_gain", "rank_score", "errors", "fit_history"):
        if k in b:
            out[k] = b[k]
    return out
