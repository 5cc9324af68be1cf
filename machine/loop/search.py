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
   sensor candidate's surrogate is exact. The machine candidates that screen positive
   (at most `machine_fits`, best screened first) are fitted by simulation as their
   `fit_by` says (washlab.machine.loop.space_mapping): both shipped machine candidates
   by least squares (washlab.machine.loop.lsq), Levenberg-Marquardt on the simulated
   training residual itself, started from the surrogate's estimate, run over the
   training window only, then one whole run at the result (the housing surrogate, which
   leaves out the tub's coupling to the housing, read a simulated corner 4.3x softer
   than it is: a space mapping through it stopped 25 % and 3x off); a candidate fitted
   by space mapping simulates the surrogate's estimate and corrects it by what the
   measurement asks of that simulation, at most `max_sims` simulations.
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
   `max_effects` effects. After a second acceptance every accepted effect is refitted
   together with the base parameters they interact with (washlab.machine.loop.joint,
   washlab.machine.loop.base_params); after a single one too with `joint_one_effect`.

Uncertainty of a fitted parameter: for a least-squares fit by simulation, the
Gauss-Newton standard error from the simulations' own Jacobian (washlab.machine.loop.lsq).
Otherwise the larger of the surrogate's Gauss-Newton error and half the training/held-out
difference (washlab.machine.loop.uncertainty).
"""
from __future__ import annotations

import math
import time

import numpy as np

from washlab.machine.loop import residual as lr
from washlab.machine.loop.candidates import CANDIDATES
from washlab.machine.loop.checks import CheckRuns
from washlab.machine.loop.context import Context, LoopMachineOptions, Model, errors, sse
from washlab.machine.loop.objections import band_fits, channel_share, objection
from washlab.machine.loop.parallel import in_worker
from washlab.machine.loop.space_mapping import fit_machine
from washlab.machine.loop.joint import joint_refit
from washlab.machine.loop.simfit import calibrate
from washlab.machine.loop.uncertainty import external, split_stderr, surrogate_stderr
from washlab.machine.model.effects import target_label
from washlab.machine.solve.cache import run_cached
from washlab.machine.solve.simulate import SolverOptions


class Simulations:
    """The loop's simulations, each run at most once per process, counted; their signals
    on the pair's grid once the pair exists (`raw`: the recording itself)."""

    def __init__(self, options: LoopMachineOptions, progress=None):
        self.options, self.progress, self.pair = options, progress, None
        self.stats = {"count": 0, "cached": 0, "wall_s": 0.0, "cpu_s": 0.0, "training_window_runs": 0}
        # what the next simulations are for, shown with the progress (a `progress` with a
        # `describe(text)`: washlab.pipeline.stages.progress.SimulatedTime)
        self.task = "the base model"

    def side_by_side(self, n: int, workers: int) -> None:
        """Say that the next `n` simulations run in worker processes, which show no
        progress of their own."""
        describe = None if in_worker() else getattr(self.progress, "describe", None)
        if describe is not None:
            first = self.stats["count"] + 1
            describe(f"simulations {first}-{first + n - 1} side by side in {min(n, workers)} "
                     f"worker processes, {self.task}")

    def __call__(self, spec_, scenario_, end=None, raw=False, step=None):
        """`end` (s) cuts the run short (a training-window run: its arrays end there);
        `step` (s) another solver step than the loop's (the discretisation term of the
        uncertainty: the same output grid)."""
        options, stats = self.options, self.stats
        t, c = time.perf_counter(), time.process_time()
        stop = options.end if end is None else (end if options.end is None else min(end, options.end))
        describe = None if in_worker() else getattr(self.progress, "describe", None)
        if describe is not None:
            describe(f"simulation {stats['count'] + 1}, {self.task}")
        rec, info, cached = run_cached(spec_, scenario_, SolverOptions(step=step or options.step), end_time=stop,
                                       progress=None if in_worker() else self.progress)
        stats["count"] += 1
        stats["cached"] += int(cached)
        stats["wall_s"] += time.perf_counter() - t
        stats["cpu_s"] += time.process_time() - c
        stats["training_window_runs"] += int(end is not None)
        if raw or self.pair is None:
            return rec
        return {ch: self.pair.on_grid(rec[ch].values) for ch in self.pair.channels}


def _doing(ctx, task: str) -> None:
    """Say what the next simulations of the loop are for (its progress line)."""
    if isinstance(ctx.simulate, Simulations):
        ctx.simulate.task = task


def run(archive, spec, scenario, options: LoopMachineOptions | None = None, *, progress=None,
        checks=()) -> dict:
    """The machine-level loop on one recording (module docstring); JSON-ready result plus
    the arrays the plots need under the key "_arrays". `checks`: (archive, scenario) of
    other runs of the machine, which an accepted candidate must carry over to
    (washlab.machine.loop.checks)."""
    options = options or LoopMachineOptions()
    t0 = time.perf_counter()
    simulate = Simulations(options, progress)
    pair = lr.pair(archive, simulate(spec, scenario), scenario)
    simulate.pair = pair
    base = before_sig = dict(pair.sim)
    model = Model(spec, scenario)
    simulate.task = "a check run"
    check_runs = CheckRuns(checks, spec, options, simulate)
    before = errors(pair, base)
    res0 = lr.residual(pair, base)
    sig0 = lr.signature(pair, base, res0)
    noise_ratio = math.sqrt(lr.weighted_sse(pair, res0, pair.train) / max(lr.noise_sse(pair, pair.train), 1e-300))
    status = "noise floor" if noise_ratio <= options.noise_factor else None
    candidates_out, accepted, winners, joints = [], [], [], []
    model0 = model

    def refit(task):
        """The joint refit of the accepted effects (and the base parameters they interact
        with) from the base model; its result if it succeeded, with the model's effects."""
        simulate.task = task
        joint = _joint(Context(pair, model0, before_sig, options, simulate), winners, accepted, options)
        joints.append(joint)
        if not joint.get("ok"):
            return None
        joint["model"].effects = list(accepted)
        return joint
    for rnd in range(1, options.max_effects + 1):
        ctx = Context(pair, model, base, options, simulate)
        base_err = errors(pair, base) if rnd > 1 else before
        screened = _screen(ctx, accepted)
        fitted = _fit(ctx, screened, rnd, status, base_err)
        winner = _choose(ctx, fitted, base_err, check_runs)
        if winner is not None:
            simulate.task = f"the uncertainty of {winner['cand'].name}"
            calibrate(ctx, winner, options)
        candidates_out += [_public(b, pair) for b in screened]
        if winner is None:
            break
        effect = _effect(ctx, winner, rnd)
        accepted.append(effect)
        winner["label"] = effect["label"]
        winners.append(winner)
        check_runs.accept(winner, ctx)
        model = _next_model(ctx, model, winner)
        model.effects.append(effect)
        base = winner["signals"]
        if len(winners) >= 2:
            joint = refit("the joint refit")
            if joint:
                model, base = joint["model"], joint["signals"]
                check_runs.refit(winners, ctx)
    if len(winners) == 1 and options.joint_one_effect:
        joint = refit("the refit with the base parameters")
        if joint:
            model, base = joint["model"], joint["signals"]
    if status is None:
        status = "accepted" if accepted else "unexplained"
    return {"status": status, "message": _message(status, accepted, noise_ratio, options, sig0, candidates_out),
            "holdout": pair.holdout, "noise_ratio": noise_ratio, "check_runs": check_runs.summary(),
            "before": before, "after": errors(pair, base) if accepted else None, "accepted": accepted,
            "candidates": candidates_out, "signature_before": sig0,
            "joint_refit": joints[-1]["record"] if joints and joints[-1].get("ok") else
            (joints[-1] if joints else None),
            "signature_after": lr.signature(pair, base, lr.residual(pair, base)) if accepted else None,
            "simulations": {**simulate.stats, "loop_wall_s": time.perf_counter() - t0},
            "options": dict(options.__dict__), "model": model,
            "_arrays": {"pair": pair, "before": before_sig, "after": base}}


def _screen(ctx, accepted: list) -> list[dict]:
    """Step 3: every candidate on every target fitted through its surrogate on the training
    data; the best target of each, by its held-out screening gain, best score first."""
    pair, options, base = ctx.pair, ctx.options, ctx.base
    base_tr = sse(pair, base, pair.train, pair.train)
    base_ho = sse(pair, base, pair.hold, pair.train)
    screened = []
    for name in options.candidates:
        cand = CANDIDATES[name]
        if any(e["effect"] == name for e in accepted) and cand.level == "machine":
            continue
        best, gains, fits = None, [], []
        for target in cand.targets(ctx):
            params, pred = cand.fit(ctx, target, pair.train)
            fits.append((target, params))
            gain = 1.0 - sse(pair, pred, pair.hold, pair.train) / base_ho
            expl = 1.0 - sse(pair, pred, pair.train, pair.train) / base_tr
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
    return screened


def _fit(ctx, screened: list[dict], rnd: int, status, base_err: dict) -> list[dict]:
    """Step 4: the candidates that pay for their parameters fitted to the training data (a
    machine candidate by simulation), with their held-out gains, best rank first."""
    options = ctx.options
    fitted, n_machine = [], 0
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
            _doing(ctx, f"fitting candidate {cand.name} (machine candidate {n_machine} of at most "
                        f"{options.machine_fits})")
            if not fit_machine(ctx, b, options):
                b["reason"] = "not fitted: the candidate's model could not be simulated near its estimate"
                continue
        else:
            b["params"], b["signals"] = b["estimate"], b["pred"]
            hold_params, _ = cand.fit(ctx, b["target"], ctx.pair.hold)
            b["held_out_estimate"] = hold_params
            b["stderr_split"] = split_stderr(b["params"], hold_params, cand.params)
        _rank(ctx, b, base_err)
        fitted.append(b)
    fitted.sort(key=lambda b: -b["rank_score"])
    return fitted


def _rank(ctx, b: dict, base_err: dict) -> None:
    """Step 5's figures of one fitted candidate: standard errors, error measures, held-out
    gains and rank score, and what its objections need."""
    pair, options, cand = ctx.pair, ctx.options, b["cand"]
    if "stderr_fit" in b:
        # a least-squares fit by simulation: statistical and convergence terms from its
        # Jacobian; the accepted one is calibrated with the held-out scatter (simfit.calibrate)
        b["stderr"] = dict(b["stderr_fit"])
    else:
        # an exact surrogate (a sensor): statistical term plus the held-out scatter
        b["stderr"], b["uncertainty"] = surrogate_stderr(ctx, cand, b["target"], b["params"],
                                                        b.get("held_out_estimate"))
        b["stderr_fit"] = {p.name: v for p, v in zip(
            cand.params, external(lambda z: cand.to_external(ctx, z), [p.name for p in cand.params],
                                  cand.to_internal(ctx, b["params"]),
                                  np.diag(np.square(b["uncertainty"]["parts_sigma_internal"]["statistical"])))[0]
            .values())}
    b["errors"] = errors(pair, b["signals"])
    e_b, e_a = base_err["held_out"]["E_M"], b["errors"]["held_out"]["E_M"]
    b["held_out_E_M_gain"] = 1.0 - e_a / e_b if e_b > 0 else 0.0
    b["held_out_gain"] = 1.0 - sse(pair, b["signals"], pair.hold, pair.train) / sse(pair, ctx.base, pair.hold, pair.train)
    b["rank_score"] = b["held_out_gain"] - options.penalty * cand.n_params
    if cand.level == "sensor":
        b["own_channel_gain"] = channel_share(pair, ctx.base, b["signals"], b["target"]["channel"])
    if cand.fit_info is not None:
        b.update(cand.fit_info(ctx, b["params"]))
    bands = band_fits(ctx, b, pair)
    if bands is not None:
        b["band_params"] = bands


def _choose(ctx, fitted: list[dict], base_err: dict, check_runs) -> dict | None:
    """Step 5's decision: the best-ranked candidate with a positive rank score that nothing
    objects to and that carries over to the check runs; every candidate's reason."""
    for b in fitted:
        b["objection"] = objection(b, base_err, ctx.options)
    winner = None
    for b in fitted:                  # the check runs, in rank order until one carries over
        if b["rank_score"] > 0 and b["objection"] is None:
            _doing(ctx, f"candidate {b['cand'].name} on the check runs")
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
    return winner


def _joint(ctx0, winners: list, accepted: list, options) -> dict:
    """Every accepted effect refitted together (washlab.machine.loop.joint); the accepted
    effects' parameters, standard errors and errors after take the joint values."""
    joint = joint_refit(ctx0, winners, options)
    if not joint.get("ok"):
        return {k: v for k, v in joint.items() if k != "history"}
    for e, b, prm, sd, parts in zip(accepted, winners, joint["params"], joint["stderr"],
                                    joint["parts_external"]):
        e["sequential"] = {k: dict(v) for k, v in e["params"].items()}
        # the standard errors are the joint refit's now, and so are their terms
        e["sequential_uncertainty"] = e.get("uncertainty")
        e["uncertainty"] = {"calibrated": True, "from": "joint refit", "parts_external": parts,
                            "simulations": joint["record"]["simulations"]}
        for name, v in prm.items():
            e["params"][name] = {"value": v, "unit": e["params"][name]["unit"], "stderr": sd[name]}
        b["params"], b["stderr"] = dict(prm), dict(sd)
        if b["cand"].effect_info is not None:        # e.g. the resultant unbalance, at the joint values
            e.update(b["cand"].effect_info(ctx0, prm))
        e["errors_after"] = joint["errors"]
        e["joint_refit"] = {"with": [x["label"] for x in accepted if x is not e],
                            "base": [{k: q[k] for k in ("name", "nominal", "value", "stderr", "unit")}
                                     for q in joint["base"]],
                            "correlation_names": joint["record"]["names"],
                            "correlation": joint["record"]["correlation"]}
    return joint


def _effect(ctx, winner: dict, rnd: int) -> dict:
    """The accepted effect as the summary and the database variant hold it."""
    cand = winner["cand"]
    effect = {"effect": cand.name, "label": target_label(cand.name, winner["target"]),
              "level": cand.level, "target": winner["target"], "round": rnd,
              "params": {p.name: {"value": winner["params"][p.name], "unit": p.unit,
                                  "stderr": winner["stderr"][p.name]} for p in cand.params},
              "augments": cand.augments, "held_out_gain": winner["held_out_gain"],
              "held_out_E_M_gain": winner["held_out_E_M_gain"],
              "errors_after": winner["errors"],
              "uncertainty": _uncertainty_summary(winner)}
    if cand.effect_info is not None:
        effect.update(cand.effect_info(ctx, winner["params"]))
    if "check_runs" in winner:
        effect["check_runs"] = winner["check_runs"]
    return effect


def _uncertainty_summary(b: dict) -> dict | None:
    """How the accepted effect's standard errors were made: the terms in the parameters'
    units, and the correlation between its parameters."""
    u = b.get("uncertainty") or (b.get("least_squares") or {}).get("covariance")
    if not u:
        return None
    return {k: u.get(k) for k in ("calibrated", "parts_external", "correlation_external", "blocks",
                                  "block_samples", "simulations") if k in u}


def _next_model(ctx, model: Model, winner: dict) -> Model:
    """Step 6: the augmented model, the next round's base."""
    cand = winner["cand"]
    if cand.level == "machine":
        spec_, scenario_ = cand.apply(ctx, winner["params"], winner["target"])
        return Model(spec_, scenario_, list(model.sensors), list(model.effects))
    return Model(model.spec, model.scenario,
                 model.sensors + [(cand, winner["params"], winner["target"])], list(model.effects))


def _message(status: str, accepted: list, noise_ratio: float, options, sig0: dict, candidates_out: list) -> str:
    if status == "accepted":
        return "accepted: " + ", ".join(f"{e['label']} (held-out residual {e['held_out_gain']:+.1%}, "
                                        f"held-out E_M {e['held_out_E_M_gain']:+.1%})" for e in accepted)
    if status == "noise floor":
        return (f"the residual is {noise_ratio:.2f}x the sensor noise (<= {options.noise_factor}): "
                "nothing to explain")
    message = "unexplained: no candidate explains held-out residual; signature: " + "; ".join(sig0["features"])
    best = max((c for c in candidates_out if c.get("objection") and (c.get("rank_score") or 0) > 0),
               key=lambda c: c["rank_score"], default=None)
    if best is not None:
        message += (f". Best candidate {best['label']} (held-out residual {best['held_out_gain']:+.1%}) "
                    f"refused: {best['objection']}")
    return message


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
              "housing_frequencies_hz", "top_drum_hz", "same_kind_params", "uncertainty"):
        if k in b:
            out[k] = b[k]
    return out
