"""The machine-level loop: residual -> candidate effects -> fit -> held-out ranking -> acceptance.

`run(archive, spec, scenario, options)`:

1. The base model is simulated under the recording's scenario and paired with the
   recording (washlab.machine.loop.residual: one grid, offsets, held-out split).
2. If its E_M-weighted residual is within `noise_factor` of the sensor noise left on the
   grid, the status is "noise floor" and nothing is fitted by simulation.
3. Screening: every candidate of washlab.machine.loop.candidates.CANDIDATES, on
   every target (channel, channel pair), is fitted on the training data through its
   surrogate; its screening gain is the share of the held-out residual (E_M-weighted
   sum of squares) it removes, its screening score that gain less `penalty` per
   parameter. The best target of each candidate is kept.
4. Fit: a candidate with a positive screening score is fitted to the training data. A
   sensor candidate's surrogate is exact. The best-screened machine candidate is fitted
   by simulation. The unbalance (space mapping, at most `max_sims` simulations; the one
   closest to the training data is kept): simulate the surrogate's estimate, then
   correct it by the order-1 factor the measurement asks of that simulation, the steps
   accelerated by Broyden's update. The housing (least squares,
   washlab.machine.loop.lsq): Levenberg-Marquardt on the simulated training
   residual itself, started from the surrogate's estimate, run over the training window
   only, then one whole run at the result (the housing surrogate, which leaves out the
   tub's coupling to the housing, read a simulated corner 4.3x softer than it is: a
   space mapping through it stopped 25 % and 3x off).
5. Ranking: the held-out gain is the share of the held-out raw residual (E_M-weighted sum
   of squares of measured - simulated) that the augmented model (simulated, for a
   machine candidate) removes; rank score = held-out gain - `penalty` x parameters. The
   best candidate is accepted when its rank score and its screening score are both
   positive (it explains residual it was not fitted to) and nothing objects to it
   (washlab.machine.loop.objections): none of its held-out E_D, E_F, E_M (Eq.
   23-25, contours of the held-out part, as the validate stage measures) grows by more
   than `E_M_growth`, no parameter sits at the edge of its range, a housing mode lies
   within the run's speeds, a sensor fault is specific to its channel (fitted on the
   other channels of its kind it stays near its null value), a sensor fault or
   an extra unbalance is the same on the slower and the faster half of the run, and it
   carries over to every check run (washlab.machine.loop.checks; an extra
   unbalance needs one with another declared unbalance). The error measures do not
   rank, being envelope measures that a delay hardly changes. Otherwise the status is
   "unexplained", with the signature.
6. After an acceptance the augmented model is the new base and the steps repeat, up to
   `max_effects` effects.

Uncertainty of a fitted parameter: for a least-squares fit by simulation, the
Gauss-Newton standard error from the simulations' own Jacobian (loop_machine_lsq).
Otherwise the larger of (a) the Gauss-Newton standard error of the surrogate fit on the
training data, its residual variance inflated by the residual's
autocorrelation time (neighbouring samples of a spin run are far from independent), and
(b) half the difference between the training estimate and the candidate fitted again on
the held-out data alone (two passes of the same speeds; through the surrogate, shifted by
the training fit's space-mapping correction).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from washlab.machine.loop import residual as lr
from washlab.machine.loop.candidates import CANDIDATES, target_label
from washlab.machine.loop.lsq import autocorrelation_time, external_stderr
from washlab.machine.loop.objections import band_fits, channel_share, objection


@dataclass
class LoopMachineOptions:
    penalty: float = 0.05          # per parameter, on the relative held-out gain (as the component loop)
    # effects accepted in turn (forward selection). 1: a second round on the effect runs of
    # tests/machine/test_loop_machine_effects.py accepted what the first effect's fit had left
    # (after the housing corners a 0.05 kg unbalance, +13 % held out; after the extra
    # unbalance a gain of 1.08 on one load cell, +17 %), so it is opt-in
    max_effects: int = 1
    max_sims: int = 3              # simulations per machine candidate fit (space mapping)
    # least-squares fits by simulation (fit_by = "least_squares": the housing corners),
    # washlab.machine.loop.lsq: the simulation budget, the stopping step and the
    # finite-difference step in internal coordinates (log k_c, log c_c), and whether to
    # take a finite-difference Jacobian at the end for the covariance (2 more training
    # runs) instead of the Broyden-updated one (on the housing run their standard errors
    # agreed within 5 %)
    lsq_max_sims: int = 16
    lsq_xtol: float = 2e-3
    lsq_h: float = 0.03
    lsq_final_jacobian: bool = False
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
    # law could give as well (the xi* variant of docs/loop.md took corners of 734 kN/m,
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
        from washlab.machine.loop.housing import HousingSurrogate
        if self._housing is None:
            self._housing = HousingSurrogate.from_spec(self.spec)
        return self._housing


def _sse(pair, sig, mask, train):
    off = lr.offsets(pair, sig) if train is None else {c: float(np.mean((pair.meas[c] - sig[c])[train]))
                                                       for c in pair.channels}
    return lr.weighted_sse(pair, lr.residual(pair, sig, off), mask)


def _errors(pair, sig):
    return {"training": lr.error_measures(pair, sig, pair.train),
            "held_out": lr.error_measures(pair, sig, pair.hold)}


def _stderr(a: dict, b: dict, params) -> dict:
    out = {}
    for p in params:
        d = a[p.name] - b[p.name]
        if p.name == "angle":
            d = (d + math.pi) % (2 * math.pi) - math.pi
        out[p.name] = abs(d) / 2.0
    return out


def _gn_stderr(ctx, cand, target, est: dict, final: dict, mask) -> dict:
    """Standard errors from the surrogate's Jacobian at the training estimate `est`
    (Gauss-Newton, the residual variance inflated by its autocorrelation time), carried
    to the final parameters in the candidate's internal coordinates."""
    pair = ctx.pair

    def vec(params):
        pred = cand.surrogate(ctx, params, target)
        out = []
        for c in pair.channels:
            r = (pair.meas[c] - pred[c])[mask]
            out.append(pair.weights[c] * (r - r.mean()))
        return np.concatenate(out)

    x0 = cand.to_internal(ctx, est)
    r0 = vec(est)
    J = []
    for i in range(x0.size):
        h = 1e-3 * (1.0 + abs(x0[i]))
        xp = x0.copy()
        xp[i] += h
        J.append((vec(cand.to_external(ctx, xp)) - r0) / h)
    J = np.stack(J, axis=1)
    tau = float(np.mean([autocorrelation_time(seg) for seg in np.split(r0, len(pair.channels))]))
    s2 = float(r0 @ r0) / max(r0.size - x0.size, 1)
    try:
        cov = s2 * tau * np.linalg.inv(J.T @ J)
    except np.linalg.LinAlgError:
        return {p.name: float("inf") for p in cand.params}
    return external_stderr(cand, ctx, cand.to_internal(ctx, final), cov)


def run(archive, spec, scenario, options: LoopMachineOptions | None = None, *, progress=None,
        checks=()) -> dict:
    """The machine-level loop on one recording (module docstring); JSON-ready result plus
    the arrays the plots need under the key "_arrays". `checks`: (archive, scenario) of
    other runs of the machine, which an accepted candidate must carry over to
    (washlab.machine.loop.checks)."""
    from washlab.machine.loop.checks import CheckRuns
    from washlab.machine.solve.cache import run_cached
    from washlab.machine.solve.simulate import SolverOptions

    options = options or LoopMachineOptions()
    t0 = time.perf_counter()
    sims = {"count": 0, "cached": 0, "wall_s": 0.0, "cpu_s": 0.0, "training_window_runs": 0}
    pair_holder = {}

    def simulate(spec_, scenario_, end=None, raw=False):
        """The signals of a simulation on the pair's grid (`raw`: its recording); `end` (s)
        cuts the run short (a training-window run: its arrays end there)."""
        t, c = time.perf_counter(), time.process_time()
        stop = options.end if end is None else (end if options.end is None else min(end, options.end))
        rec, info, cached = run_cached(spec_, scenario_, SolverOptions(step=options.step),
                                       end_time=stop, progress=progress)
        sims["count"] += 1
        sims["cached"] += int(cached)
        sims["wall_s"] += time.perf_counter() - t
        sims["cpu_s"] += time.process_time() - c
        sims["training_window_runs"] += int(end is not None)
        if raw or "pair" not in pair_holder:
            return rec
        p = pair_holder["pair"]
        return {c: p.on_grid(rec[c].values) for c in p.channels}

    rec = simulate(spec, scenario)
    pair = lr.pair(archive, rec, scenario)
    pair_holder["pair"] = pair
    base = dict(pair.sim)
    model = Model(spec, scenario)
    check_runs = CheckRuns(checks, spec, options, simulate)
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
            best, gains, fits = None, [], []
            for target in cand.targets(ctx):
                params, pred = cand.fit(ctx, target, pair.train)
                fits.append((target, params))
                gain = 1.0 - _sse(pair, pred, pair.hold, pair.train) / base_ho
                expl = 1.0 - _sse(pair, pred, pair.train, pair.train) / base_tr
                gains.append((gain, target.get("channel")))
                if best is None or gain > best["screening_gain"]:
                    best = {"cand": cand, "target": target, "estimate": params, "pred": pred,
                            "screening_gain": gain, "explained_training": expl}
            if best is None:                 # nothing it can act on (no declared unbalance to scale)
                continue
            # the best target on another channel (a crosstalk's other sources share its channel)
            others = [g for g, ch in gains if ch is None or ch != best["target"].get("channel")]
            best["runner_up_gain"] = max(others) if others and "channel" in best["target"] else None
            best["screening_score"] = best["screening_gain"] - options.penalty * cand.n_params
            own = best["target"].get("channel")
            if cand.level == "sensor" and set(best["target"]) == {"channel"}:
                # the same fault fitted on the other channels of its kind (one channel's: at null there)
                best["same_kind_params"] = {t["channel"]: prm for t, prm in fits if t["channel"] != own
                                            and pair.kinds[t["channel"]] == pair.kinds[own]}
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
                if not _fit_machine(ctx, b, options):
                    b["reason"] = "not fitted: the candidate's model could not be simulated near its estimate"
                    continue
            else:
                b["params"], b["signals"] = b["estimate"], b["pred"]
                hold_params, _ = cand.fit(ctx, b["target"], pair.hold)
                b["held_out_estimate"] = hold_params
                b["stderr_split"] = _stderr(b["params"], hold_params, cand.params)
            if "stderr_fit" not in b:       # a least-squares fit brings its own (the simulations' Jacobian)
                b["stderr_fit"] = _gn_stderr(ctx, cand, b["target"], b["estimate"], b["params"], pair.train)
            split = b.get("stderr_split") or {}
            b["stderr"] = {k: max(v, split.get(k, 0.0)) for k, v in b["stderr_fit"].items()}
            b["errors"] = _errors(pair, b["signals"])
            e_b, e_a = base_err["held_out"]["E_M"], b["errors"]["held_out"]["E_M"]
            b["held_out_E_M_gain"] = 1.0 - e_a / e_b if e_b > 0 else 0.0
            b["held_out_gain"] = 1.0 - _sse(pair, b["signals"], pair.hold, pair.train) / base_ho
            b["rank_score"] = b["held_out_gain"] - options.penalty * cand.n_params
            if cand.level == "sensor":
                b["own_channel_gain"] = channel_share(pair, base, b["signals"], b["target"]["channel"])
            if cand.name == "housing_mode":
                b["housing_frequencies_hz"] = ctx.housing().frequencies(b["params"]["k_c"])
                b["top_drum_hz"] = float(np.max(np.abs(pair.speed))) / (2.0 * math.pi)
            bands = band_fits(ctx, b, pair)
            if bands is not None:
                b["band_params"] = bands
            fitted.append(b)
        fitted.sort(key=lambda b: -b["rank_score"])
        for b in fitted:
            b["objection"] = objection(b, base_err, options)
        winner = None
        for b in fitted:                  # the check runs, in rank order until one carries over
            if b["rank_score"] > 0 and b["objection"] is None:
                b["objection"] = check_runs.objection(b, ctx)
                if b["objection"] is None:
                    winner = b
                    break
        for b in fitted:
            gains = (f"held-out residual {b['held_out_gain']:+.1%}, held-out E_M {b['held_out_E_M_gain']:+.1%}")
            if b is winner:
                b["reason"] = f"accepted: {gains} (rank score {b['rank_score']:+.3f})"
            elif b["rank_score"] <= 0:
                b["reason"] = f"rejected: {gains}; does not pay for {b['cand'].n_params} parameter(s)"
            elif b["objection"] is not None:
                b["reason"] = f"rejected: {gains}; {b['objection']}"
            else:
                b["reason"] = f"rejected: {gains}; a better candidate was accepted this round"
        candidates_out += [_public(b, pair) for b in screened]
        if winner is None:
            break
        cand = winner["cand"]
        effect = {"effect": cand.name, "label": target_label(cand.name, winner["target"]),
                  "level": cand.level, "target": winner["target"], "round": rnd,
                  "params": {p.name: {"value": winner["params"][p.name], "unit": p.unit,
                                      "stderr": winner["stderr"][p.name]} for p in cand.params},
                  "augments": cand.augments, "held_out_gain": winner["held_out_gain"],
                  "held_out_E_M_gain": winner["held_out_E_M_gain"],
                  "errors_after": winner["errors"]}
        if cand.name == "extra_unbalance":
            effect["resultant_unbalance"] = _resultant(ctx, winner["params"])
        if cand.name == "housing_mode":
            effect["housing_frequencies_hz"] = {
                "rigid_corners": ctx.housing().frequencies(),
                "fitted": ctx.housing().frequencies(winner["params"]["k_c"])}
        if "check_runs" in winner:
            effect["check_runs"] = winner["check_runs"]
        accepted.append(effect)
        check_runs.accept(winner, ctx)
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
        message = "accepted: " + ", ".join(f"{e['label']} (held-out residual {e['held_out_gain']:+.1%}, "
                                           f"held-out E_M {e['held_out_E_M_gain']:+.1%})" for e in accepted)
    elif status == "noise floor":
        message = (f"the residual is {noise_ratio:.2f}x the sensor noise (<= {options.noise_factor}): "
                   "nothing to explain")
    else:
        message = "unexplained: no candidate explains held-out residual; signature: " + "; ".join(sig0["features"])
        best = max((c for c in candidates_out if c.get("objection") and (c.get("rank_score") or 0) > 0),
                   key=lambda c: c["rank_score"], default=None)
        if best is not None:
            message += (f". Best candidate {best['label']} (held-out residual {best['held_out_gain']:+.1%}) "
                        f"refused: {best['objection']}")
    return {"status": status, "message": message, "holdout": pair.holdout,
            "noise_ratio": noise_ratio, "check_runs": check_runs.summary(), "before": before, "after": after, "accepted": accepted,
            "candidates": candidates_out, "signature_before": sig0, "signature_after": sig1,
            "simulations": {**sims, "loop_wall_s": time.perf_counter() - t0},
            "options": {k: v for k, v in options.__dict__.items()},
            "model": model,
            "_arrays": {"pair": pair, "before": before_sig, "after": base}}


def _resultant(ctx, params):
    from washlab.machine.loop.candidates import _q
    q = _q(params, ctx.scenario.unbalance_mass)
    return {"mass_kg": float(abs(q) * ctx.scenario.unbalance_mass),
            "angle_rad": float(math.atan2(q.imag, q.real)),
            "declared_mass_kg": float(ctx.scenario.unbalance_mass)}


def _fit_machine(ctx, b, options):
    """Space mapping of a machine candidate (module docstring, step 4). With a local
    update (the unbalance), Broyden's update of how the correction responds to the
    estimate: the first step takes the correction as it is, later ones scale it by what
    the earlier simulations showed (the friction dampers make the machine answer an
    unbalance change less than linearly: plain steps closed only a third of the gap)."""
    cand, target, pair = b["cand"], b["target"], ctx.pair
    if cand.fit_by == "least_squares":
        from washlab.machine.loop.lsq import fit_candidate
        return fit_candidate(ctx, b, options)
    theta_t = cand.internal(ctx, b["estimate"])
    theta = theta_t.copy()
    history, best = [], None
    J = -np.eye(theta.size)                  # d(correction)/d(estimate), updated by Broyden
    prev = None
    for _ in range(options.max_sims):
        params = cand.external(ctx, theta)
        theta = cand.internal(ctx, params)       # within the bounds
        spec_, scenario_ = cand.apply(ctx, params, target)
        sig = ctx.model.with_sensors(ctx, ctx.simulate(spec_, scenario_))
        sse = _sse(pair, sig, pair.train, pair.train)
        history.append({"params": params, "training_sse": sse})
        if best is None or sse < best[0]:
            best = (sse, params, sig, theta.copy())
        if cand.local_update is not None:        # the surrogate linearised about this simulation
            d = cand.local_update(ctx, params, sig, pair.train) - theta
        elif prev is None:                      # the simulated change read back through the surrogate
            read, _ = cand.fit(ctx, target, pair.train, meas=sig)
            d = theta_t - cand.internal(ctx, read)
        else:
            # the last two simulations as the model: the measured residual projected on
            # their difference gives the step along the line through them (a secant in
            # the signals; the surrogate's read-back of the housing corners is too flat)
            d = _secant(pair, sig, prev[2], pair.train) * (theta - prev[0])
        if float(np.max(np.abs(d))) < 0.01:
            break
        if prev is not None and cand.local_update is not None:
            # Broyden only where the correction comes from a local linearisation: read back
            # through the housing surrogate, the corner damping is too weakly mapped for it
            # (on the housing run it sent k_c from 46 to 22 kN/m against a truth of 45)
            dt, dd = theta - prev[0], d - prev[1]
            if float(dt @ dt) > 0:
                J = J + np.outer(dd - J @ dt, dt) / float(dt @ dt)
        prev = (theta.copy(), d.copy(), sig)
        if cand.local_update is None and len(history) > 1:
            theta = theta + d
            continue
        try:
            step = -np.linalg.solve(J, d)
        except np.linalg.LinAlgError:
            step = d
        if not np.all(np.isfinite(step)) or float(np.max(np.abs(step))) > 10 * float(np.max(np.abs(d))) + 1.0:
            step = d                               # a degenerate update: fall back to the plain step
        theta = theta + step
    _, params, sig, theta_best = best
    if cand.local_update is not None:
        hold = cand.external(ctx, cand.local_update(ctx, params, sig, pair.hold))
    else:
        hold_raw, _ = cand.fit(ctx, target, pair.hold)
        hold = cand.external(ctx, cand.internal(ctx, hold_raw) + (theta_best - theta_t))
    b.update(params=params, signals=sig, fit_history=history, held_out_estimate=hold,
             stderr_split=_stderr(params, hold, cand.params))
    return True


def _secant(pair, sig, sig_prev, mask, limit: float = 2.0) -> float:
    """s minimising the training residual of sig + s (sig - sig_prev) (E_M-weighted, free
    offsets), within +-limit."""
    num = den = 0.0
    for c in pair.channels:
        w = pair.weights[c]
        D = (sig[c] - sig_prev[c])[mask]
        r = (pair.meas[c] - sig[c])[mask]
        D, r = D - D.mean(), r - r.mean()
        num += w * w * float(D @ r)
        den += w * w * float(D @ D)
    return float(np.clip(num / den, -limit, limit)) if den > 0 else 0.0


def _public(b: dict, pair) -> dict:
    cand = b["cand"]
    out = {"effect": cand.name, "label": target_label(cand.name, b["target"]), "level": cand.level,
           "round": b.get("round"), "target": b["target"], "n_params": cand.n_params,
           "signature": cand.signature, "augments": cand.augments, "param_table": cand.table(),
           "first_estimate": b["estimate"], "screening_gain": b["screening_gain"],
           "explained_training": b["explained_training"], "screening_score": b["screening_score"],
           "reason": b.get("reason", "")}
    for k in ("params", "stderr", "stderr_fit", "stderr_split", "held_out_estimate", "held_out_gain",
              "held_out_E_M_gain", "rank_score", "errors", "fit_history", "least_squares",
              "runner_up_gain", "own_channel_gain", "band_params", "objection", "check_runs",
              "housing_frequencies_hz", "top_drum_hz", "same_kind_params"):
        if k in b:
            out[k] = b[k]
    return out
