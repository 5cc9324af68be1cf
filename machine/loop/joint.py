"""The joint refit of the machine-level loop: every accepted effect fitted again, together.

Forward selection fits each effect on the model the earlier ones left: the first effect
absorbs what it can of the second before the second is in the model, and the second is
then fitted with the first held where that left it. A housing mode (38 kN/m, 220 N s/m)
and a 3 ms delay on one load cell came back as 37.75 kN/m, 202.7 N s/m and 2.43 ms, 12
and 11 of their standard errors off (issue 18). So when a second effect is accepted, all
accepted effects are refitted jointly by simulation (`joint_refit`):

- the coordinates: each effect's internal coordinates stacked (a machine candidate's own:
  log k_c, log c_c; Re q, Im q), a sensor effect's parameter in tenths of its range (a
  delay in units of 4 ms, a gain of 0.15), so that one finite-difference step and one
  step limit suit all;
- the model: the round-1 base model with every machine effect applied in the order
  accepted, simulated once per point (the training window), then every sensor effect on
  the simulated signals (a change of a sensor parameter alone re-uses the simulation:
  washlab.machine.solve.cache);
- Levenberg-Marquardt (washlab.machine.loop.lsq) from the forward-selection values,
  finite-difference columns side by side; one whole run at the result;
- the uncertainty calibrated as an accepted effect's (washlab.machine.loop.uncertainty:
  statistical, convergence, held-out scatter and discretisation, from finite-difference
  whole runs and one at half the solver step), and the correlations between all the
  effects' parameters.

The base parameters the effects interact with are refitted with them
(washlab.machine.loop.base_params: chosen from data, at most `joint_base_max`): their
columns are simulated at the start beside the effects' own, which the refit's first
Jacobian re-uses, so freeing none costs only the screening's simulations. With one
accepted effect the same refit runs when `joint_one_effect` is set (the effect and the
base parameters chosen; none chosen: nothing is refitted).
"""
from __future__ import annotations

import numpy as np

from washlab.machine.loop import base_params as bp
from washlab.machine.loop.context import Context, Model, errors
from washlab.machine.loop.lsq import fd_jacobian, levenberg_marquardt, residual_vector, training_end
from washlab.machine.loop.simfit import Points, fd_about
from washlab.machine.loop.uncertainty import calibrated, external, external_jacobian, gauss_newton_step

# a sensor parameter's internal unit: this share of its range (module docstring)
SENSOR_UNIT = 0.1


class Stack:
    """The accepted effects' parameters as one vector of internal coordinates."""

    def __init__(self, ctx0, winners: list[dict], base: list | None = None):
        self.ctx0, self.winners, self.base = ctx0, winners, list(base or [])
        self.slices, self.units, lo, hi = [], [], [], []
        i = 0
        for b in winners:
            cand = b["cand"]
            n = cand.n_params
            self.slices.append(slice(i, i + n))
            i += n
            if cand.level == "machine":
                self.units.append(None)
                if cand.bounds is not None:
                    a, z = cand.bounds(ctx0)
                else:
                    a = cand.to_internal(ctx0, {p.name: p.lower for p in cand.params})
                    z = cand.to_internal(ctx0, {p.name: p.upper for p in cand.params})
            else:
                u = np.array([SENSOR_UNIT * (p.upper - p.lower) for p in cand.params])
                self.units.append(u)
                a = np.array([p.lower for p in cand.params]) / u
                z = np.array([p.upper for p in cand.params]) / u
            lo.append(np.asarray(a, float))
            hi.append(np.asarray(z, float))
        self.n_effects = i
        lo.append(np.array([q.lower for q in self.base]))
        hi.append(np.array([q.upper for q in self.base]))
        self.lower, self.upper = np.concatenate(lo), np.concatenate(hi)
        self.names = [f"{b['label']}:{p.name}" for b in winners for p in b["cand"].params] + \
            [q.name for q in self.base]

    def internal(self, params_list) -> np.ndarray:
        out = []
        for b, prm, u in zip(self.winners, params_list, self.units):
            cand = b["cand"]
            if u is None:
                out.append(np.asarray(cand.to_internal(self.ctx0, prm), float))
            else:
                out.append(np.array([prm[p.name] for p in cand.params]) / u)
        out.append(np.zeros(len(self.base)))            # the base at the variant's values
        return np.concatenate(out)

    def base_values(self, x) -> dict:
        """The base parameters at x, by their joint names (SI)."""
        u = np.asarray(x, float)[self.n_effects:]
        return {q.name: q.value(ui) for q, ui in zip(self.base, u)}

    def external(self, x) -> list[dict]:
        out = []
        for b, sl, u in zip(self.winners, self.slices, self.units):
            cand = b["cand"]
            if u is None:
                out.append(cand.to_external(self.ctx0, np.asarray(x[sl], float)))
            else:
                out.append({p.name: float(v) for p, v in zip(cand.params, np.asarray(x[sl]) * u)})
        return out

    def flat(self, x) -> dict:
        """The external parameters by their joint names (the base parameters last)."""
        vals = [val for prm in self.external(x) for val in prm.values()] + list(self.base_values(x).values())
        return dict(zip(self.names, vals))

    def model(self, x) -> Model:
        """The round-1 base with every effect at x: machine effects applied in order, the
        sensor effects listed."""
        m0 = self.ctx0.model
        spec = bp.with_base(m0.spec, self.base, np.asarray(x, float)[self.n_effects:])
        scenario, sensors = m0.scenario, list(m0.sensors)
        for b, prm in zip(self.winners, self.external(x)):
            cand = b["cand"]
            if cand.level == "machine":
                ctx = Context(self.ctx0.pair, Model(spec, scenario), None, self.ctx0.options, self.ctx0.simulate)
                spec, scenario = cand.apply(ctx, prm, b["target"])
            else:
                sensors.append((cand, prm, b["target"]))
        return Model(spec, scenario, sensors)


def _points(ctx0, stack, options) -> Points:
    def signals_at(x, end_, step):
        m = stack.model(x)
        return m.with_sensors(ctx0, ctx0.simulate(m.spec, m.scenario, end=end_, step=step))

    return Points(ctx0, signals_at, lambda x: {"params": stack.flat(x)}, ctx0.pair.train,
                  options.workers if options.fast else 1)


def _sigma_internal(ctx0, winners, x_e) -> np.ndarray:
    """The effects' standard errors (their forward-selection ones) in the joint internal
    coordinates, through the inverse of d(external)/d(internal)."""
    stack = Stack(ctx0, winners)
    E = external_jacobian(stack.flat, stack.names, np.asarray(x_e, float))
    se = np.array([b["stderr"][p.name] for b in winners for p in b["cand"].params], float)
    return np.sqrt(np.square(np.linalg.pinv(E)) @ np.square(se))


def screen_base(ctx0, winners: list[dict], options) -> dict | None:
    """The base parameters the effects interact with (washlab.machine.loop.base_params):
    every free one's column and the effects' own, training-window simulations side by side
    at the forward-selection values. None when there is nothing to screen or the columns
    cannot be simulated."""
    cands = bp.free_base_params(ctx0.model.spec)
    if not cands or options.joint_base_max <= 0:
        return None
    stack = Stack(ctx0, winners, cands)
    pts, end = _points(ctx0, stack, options), training_end(ctx0.pair)
    x0 = np.clip(stack.internal([b["params"] for b in winners]), stack.lower, stack.upper)
    r0 = pts(x0, end)
    if r0 is None:
        return None
    try:
        J = fd_jacobian(lambda z: pts(z, end), x0, r0, options.lsq_h, stack.lower, stack.upper,
                        lambda zs: pts.many(zs, end))
    except RuntimeError:
        return None
    n_e = stack.n_effects
    sigma = _sigma_internal(ctx0, winners, x0[:n_e])
    screened = [{"name": q.name, "slots": list(q.slots), "param": q.param, "unit": q.unit, "nominal": q.nominal}
                for q in cands]
    chosen = bp.choose(J[:, :n_e], J[:, n_e:], r0, sigma, screened, options)
    return {"base": [cands[i] for i in chosen], "J0": np.column_stack([J[:, :n_e]] + [J[:, n_e + i] for i in chosen]),
            "history": pts.history,
            "record": {"candidates": screened, "chosen": [cands[i].name for i in chosen],
                       "simulations": len(pts.history),
                       "criteria": {"min_correlation": options.joint_base_min_correlation,
                                    "min_shift_sigma": options.joint_base_min_shift,
                                    "max": options.joint_base_max, "step_internal": options.lsq_h}}}


def joint_refit(ctx0, winners: list[dict], options) -> dict:
    """Refit the effects `winners` (the accepted candidates, in order, each with cand,
    target, label, params and stderr) together with the base parameters they interact
    with on the round-1 context `ctx0` (module docstring). Returns the refit's record, the
    model and its whole-run signals; "ok" False when the model could not be simulated or
    (one effect) no base parameter interacts with it."""
    pair = ctx0.pair
    screen = screen_base(ctx0, winners, options)
    base = screen["base"] if screen else []
    screening = screen["record"] if screen else None
    if len(winners) == 1 and not base:
        return {"ok": False, "reason": "no base parameter interacts with the accepted effect: nothing refitted",
                "base_screening": screening}
    stack = Stack(ctx0, winners, base)
    end = training_end(pair)
    pts = _points(ctx0, stack, options)
    x0 = np.clip(stack.internal([b["params"] for b in winners]), stack.lower, stack.upper)
    res = levenberg_marquardt(lambda x: pts(x, end), x0, stack.lower, stack.upper, h=options.lsq_h,
                              xtol=options.lsq_xtol, max_sims=options.joint_max_sims,
                              evaluate_many=lambda xs: pts.many(xs, end),
                              J0=screen["J0"] if screen else None)
    history = (screen["history"] if screen else []) + pts.history
    if res["r"] is None:
        return {"ok": False, "reason": "the joint model could not be simulated", "history": history,
                "base_screening": screening}
    x = np.clip(res["polished"], stack.lower, stack.upper)
    if pts.many([x], None, whole=True)[0] is None:
        x = res["x"]
        pts.many([x], None, whole=True)
    sig = pts.signal(x)
    about = fd_about(pts, pair, x, sig, options.calibration_h, stack.upper, 0.5 * options.step)
    history = (screen["history"] if screen else []) + pts.history
    if about is None:
        return {"ok": False, "reason": "no whole run at either side of the joint fit", "base_screening": screening}
    J_tr, J_ho, r_tr, r_ho, r_half = about
    shift = None if r_half is None else gauss_newton_step(J_tr, r_half) - gauss_newton_step(J_tr, r_tr)
    cov, info = calibrated(J_tr, r_tr, len(pair.channels), J_ho=J_ho, r_ho=r_ho, step_shift=shift)
    sd, corr = external(stack.flat, stack.names, x, cov)
    # each term of the standard errors in the parameters' units, per effect (as an
    # accepted effect's own calibration reports them: simfit)
    parts_all = {k: external(stack.flat, stack.names, x, np.diag(np.square(v)))[0]
                 for k, v in info["parts_sigma_internal"].items()}
    parts = {k: _by_effect(stack, v) for k, v in parts_all.items()}
    params = stack.external(x)
    before = [dict(b["params"]) for b in winners]
    values = stack.base_values(x)
    base_out = [{"name": q.name, "group": q.group, "slots": list(q.slots), "param": q.param, "unit": q.unit,
                 "nominal": q.nominal, "value": values[q.name], "stderr": sd[q.name],
                 "parts": {k: v[q.name] for k, v in parts_all.items()}} for q in base]
    return {"ok": True, "x": x, "params": params, "stderr": _by_effect(stack, sd), "signals": sig,
            "parts_external": [{k: p[i] for k, p in parts.items()} for i in range(len(winners))],
            "model": stack.model(x), "errors": errors(pair, sig), "base": base_out,
            "record": {"method": "Levenberg-Marquardt on simulations of all accepted effects and the base "
                                 "parameters they interact with together (training window), then "
                                 "finite-difference whole runs for the uncertainty",
                       "effects": [b["label"] for b in winners], "names": stack.names,
                       "before": before, "after": params, "stderr": _by_effect(stack, sd),
                       "base": base_out, "base_screening": screening,
                       "correlation": corr, "correlation_statistical": _statistical(stack, x, info),
                       "converged": bool(res["converged"]), "jacobian_start": res["jacobian_start"],
                       "stopped": res.get("stopped"), "simulations": len(history),
                       "training_sse_before": pts.history[0].get("training_sse") if pts.history else None,
                       "training_sse_after": float(residual_vector(pair, sig, pair.train) @
                                                   residual_vector(pair, sig, pair.train)),
                       "uncertainty": info, "fit_history": history}}


def _statistical(stack, x, info) -> list | None:
    """The correlations of the statistical term alone, of the external parameters."""
    c = info.get("correlation_statistical")
    s = info["parts_sigma_internal"]["statistical"]
    if c is None:
        return None
    cov = np.asarray(c) * np.outer(s, s)
    return external(stack.flat, stack.names, x, cov)[1]


def _by_effect(stack, sd: dict) -> list[dict]:
    out = []
    for b in stack.winners:
        out.append({p.name: sd[f"{b['label']}:{p.name}"] for p in b["cand"].params})
    return out
