"""A machine candidate fitted by simulation: Levenberg-Marquardt, then its calibrated uncertainty.

The housing corners (k_c, c_c) and the extra unbalance are fitted by Levenberg-Marquardt
(washlab.machine.loop.lsq) on the simulated training residual itself, not through their
surrogates: the housing surrogate (washlab.machine.loop.housing) leaves out the tub's
coupling to the housing and read a simulated corner 4.3x softer than it was (45 kN/m as
10.5 kN/m), so a surrogate-based search stops where the surrogate's bias puts it. The
surrogates screen and start.

How a fit is kept short (`LoopMachineOptions.fast`; off: the search as it was before
issue 18, which benchmarks/loop_machine_speed.py runs as its baseline):
- **a start read back through the surrogate** (`MachineCandidate.readback_start`): the
  surrogate's estimate x0 is simulated, and that simulation read back through the
  surrogate as if it were the measurement; the surrogate's bias at x0 (x0 less what it
  reads) is added to x0, and the better of the two simulated points starts the fit (the
  housing surrogate's bias is nearly a constant factor in k_c);
- **finite-difference columns simulated side by side** (`LoopMachineOptions.workers`
  forked processes, washlab.machine.loop.parallel), the Jacobian of those two or three
  simulations then carried by Broyden's updates, a fresh one only after two rejected
  steps. (The extra unbalance's own order-1 sensitivities, from one simulation, as its
  starting Jacobian made the fit creep: 15 simulations against 7 on the housing run,
  docs/notes/loop-machine-virtual-rig.md.)

The simulations of the fit run over the training window only (the run-up, about 55 % of
a whole run) when the training samples come first, then one whole run at the result.

Uncertainty (washlab.machine.loop.uncertainty): every fitted candidate gets the
statistical and convergence terms from the fit's Jacobian on the training rows
(`stderr_fit`); the candidate the loop accepts is then `calibrate`d: finite-difference
whole runs about its result (side by side with the workers) give the Jacobian on the
training and the held-out rows, and its standard errors and correlations include the
held-out scatter.
"""
from __future__ import annotations

import numpy as np

from washlab.machine.errors import MachineInputError
from washlab.machine.loop.lsq import covariance, levenberg_marquardt, residual_vector, training_end
from washlab.machine.loop.parallel import run_all, will_fork
from washlab.machine.loop.context import Context
from washlab.machine.loop.uncertainty import calibrated, external, gauss_newton_step, surrogate_stderr


class Points:
    """Simulated residuals at points of a fit's internal coordinates: one by one, or side
    by side in `workers` forked processes. `signals_at(x, end, step)` simulates point x
    (the training window when `end` is given; at solver step `step`, None: the loop's);
    `describe(x)` says what x is for the history. The signals of the points simulated are
    kept by point and step (`signal`)."""

    def __init__(self, ctx, signals_at, describe, mask, workers: int):
        self.ctx, self.signals_at, self.describe, self.mask = ctx, signals_at, describe, mask
        self.workers = int(workers)
        self.history: list[dict] = []
        self.signals: dict = {}

    def _one(self, x, end, whole: bool, step):
        stats = self.ctx.simulate.stats
        before = dict(stats)
        entry = dict(self.describe(x))
        if step is not None:
            entry["solver_step_s"] = step
        try:
            sig = self.signals_at(x, end, step)
        except (MachineInputError, RuntimeError) as exc:
            entry.update(training_sse=None, failed=str(exc))
            return {"r": None, "sig": None, "entry": entry,
                    "stats": {k: stats[k] - before[k] for k in stats}}
        r = residual_vector(self.ctx.pair, sig, self.mask)
        entry["training_sse"] = float(r @ r)
        if whole:
            entry["whole_run"] = True
        return {"r": r, "sig": sig, "entry": entry, "stats": {k: stats[k] - before[k] for k in stats}}

    def run(self, jobs) -> list:
        """Residuals (or None) of the jobs [(x, end, whole, step)], side by side."""
        jobs = [(np.asarray(x, float), end, whole, step) for x, end, whole, step in jobs]
        forked = will_fork(len(jobs), self.workers)
        if forked and hasattr(self.ctx.simulate, "side_by_side"):
            self.ctx.simulate.side_by_side(len(jobs), self.workers)
        outs = run_all([lambda j=j: self._one(*j) for j in jobs], self.workers)
        for (x, _, _, step), o in zip(jobs, outs):
            if forked:             # a worker's simulations: its statistics come back with it
                for k, v in o["stats"].items():
                    self.ctx.simulate.stats[k] += v
            self.history.append(o["entry"])
            if o["sig"] is not None:
                self.signals[(tuple(x.tolist()), step)] = o["sig"]
        return [o["r"] for o in outs]

    def many(self, xs, end=None, whole: bool = False) -> list:
        """Residuals (or None) at the points xs."""
        return self.run([(x, end, whole, None) for x in xs])

    def signal(self, x, step=None) -> dict | None:
        """The signals simulated at x (at `step`), or None."""
        return self.signals.get((tuple(np.asarray(x, float).tolist()), step))

    def __call__(self, x, end=None):
        return self.many([x], end)[0]


def _candidate_points(ctx, cand, target, options) -> Points:
    def signals_at(x, end, step):
        spec_, scenario_ = cand.apply(ctx, cand.to_external(ctx, x), target)
        return ctx.model.with_sensors(ctx, ctx.simulate(spec_, scenario_, end=end, step=step))

    return Points(ctx, signals_at, lambda x: {"params": cand.to_external(ctx, x)}, ctx.pair.train,
                  options.workers if options.fast else 1)


def fd_about(pts, pair, x, sig, h, upper, step_half=None) -> tuple | None:
    """(J on the training rows, J on the held-out rows, r_tr, r_ho, half-step training
    residual or None) of finite-difference whole runs about x (signals `sig` there), run
    side by side with a run at half the solver step (`step_half`) over the training window
    only where the training samples come first (its residual is read on the training rows
    alone: a whole run there cost twice a whole run at the loop's step, 18 of the housing
    case's 107 s of CPU); None when a column cannot be simulated on either side."""
    r_tr0, r_ho0 = residual_vector(pair, sig, pair.train), residual_vector(pair, sig, pair.hold)
    steps = [h if x[i] + h <= upper[i] else -h for i in range(x.size)]
    points = [x + s * np.eye(x.size)[i] for i, s in enumerate(steps)]
    jobs = [(pt, None, True, None) for pt in points]
    if step_half is not None:
        # first: the longest job (half the step over 55 % of the run) starts at once
        end = training_end(pair)
        jobs.insert(0, (x, end, end is None, step_half))
    outs = pts.run(jobs)
    if step_half is not None:
        outs = outs[1:]
    cols_tr, cols_ho = [], []
    for i, (pt, r) in enumerate(zip(points, outs)):
        s = steps[i]
        if r is None:                                   # the other side
            s = -s
            pt = x + s * np.eye(x.size)[i]
            r = pts.many([pt], None, whole=True)[0]
        if r is None:
            return None
        other = pts.signal(pt)
        cols_tr.append((residual_vector(pair, other, pair.train) - r_tr0) / s)
        cols_ho.append((residual_vector(pair, other, pair.hold) - r_ho0) / s)
    half = pts.signal(x, step_half) if step_half is not None else None
    r_half = None if half is None else residual_vector(pair, half, pair.train)
    return np.stack(cols_tr, axis=1), np.stack(cols_ho, axis=1), r_tr0, r_ho0, r_half


def _bounds(ctx, cand):
    if cand.bounds is not None:
        return cand.bounds(ctx)
    return (cand.to_internal(ctx, {p.name: p.lower for p in cand.params}),
            cand.to_internal(ctx, {p.name: p.upper for p in cand.params}))


def _start(ctx, cand, target, pts, x0, lower, upper, end):
    """The fit's start: x0, or x0 moved by the surrogate's bias at x0 (module docstring)
    where that simulates better. Returns (start, record)."""
    r0 = pts(x0, end)
    sig0 = pts.signal(x0)
    if r0 is None or sig0 is None:
        return x0, {"readback": "the surrogate's estimate could not be simulated"}
    read, _ = cand.fit(ctx, target, ctx.pair.train, meas=_full(ctx, sig0))
    x1 = np.clip(2.0 * x0 - cand.to_internal(ctx, read), lower, upper)
    r1 = pts(x1, end)
    better = r1 is not None and float(r1 @ r1) < float(r0 @ r0)
    return (x1 if better else x0), {"readback": cand.to_external(ctx, cand.to_internal(ctx, read)),
                                    "corrected_start": cand.to_external(ctx, x1), "taken": bool(better)}


def _full(ctx, sig):
    """A training-window simulation padded to the pair's grid with the measured signals
    (the read-back fits the training samples only)."""
    n = ctx.pair.t.size
    return {c: (v if len(v) >= n else np.concatenate([v, ctx.pair.meas[c][len(v):]])) for c, v in sig.items()}


def fit_candidate(ctx, b: dict, options) -> bool:
    """Fit machine candidate b["cand"] by least squares on simulations (module docstring);
    fills b with params, signals, fit_history, stderr_fit (the fit's Jacobian on the
    training rows), x_internal and "least_squares" (the optimiser's record). False when
    no simulation of the candidate ran."""
    cand, target, pair = b["cand"], b["target"], ctx.pair
    end = training_end(pair)
    lower, upper = _bounds(ctx, cand)
    home = cand.to_internal(ctx, {p.name: p.default for p in cand.params})
    pts = _candidate_points(ctx, cand, target, options)
    x0 = np.clip(cand.to_internal(ctx, b["estimate"]), lower, upper)
    start_info = None
    if options.fast and cand.readback_start:
        x0, start_info = _start(ctx, cand, target, pts, x0, lower, upper, end)
    res = levenberg_marquardt(lambda x: pts(x, end), x0, lower, upper, h=options.lsq_h,
                              xtol=options.lsq_xtol, max_sims=options.lsq_max_sims, fallback=home,
                              evaluate_many=(lambda xs: pts.many(xs, end)) if options.fast else None)
    if res["r"] is None:
        b.update(fit_history=pts.history, least_squares=_record(res, None, start_info))
        return False
    x = np.clip(res["polished"], lower, upper)
    r = pts.many([x], None, whole=True)[0]
    if r is None:                            # the polished step: fall back to x
        x = res["x"]
        r = pts.many([x], None, whole=True)[0]
    sig = pts.signal(x)
    r_tr = residual_vector(pair, sig, pair.train)
    J = res["J"]
    names = [p.name for p in cand.params]
    if options.fast:
        cov, info = calibrated(J, r_tr, len(pair.channels))
    else:
        cov, info = covariance(J, r_tr, len(pair.channels))
    sd, corr = external(lambda z: cand.to_external(ctx, z), names, x, cov)
    info["correlation_external"] = corr
    b.update(params=cand.to_external(ctx, x), signals=sig, fit_history=pts.history, stderr_fit=sd,
             x_internal=x, least_squares=_record(res, info, start_info))
    return True


def calibrate(ctx, b: dict, options) -> None:
    """The accepted machine candidate's standard errors and correlations with the held-out
    scatter and the discretisation term (module docstring): p finite-difference whole runs
    about its result and one whole run there at half the solver step, side by side."""
    cand, target, pair = b["cand"], b["target"], ctx.pair
    if not options.calibrate:
        return
    if cand.level == "sensor":
        _calibrate_sensor(ctx, b, options)
        return
    if "x_internal" not in b:
        return
    _, upper = _bounds(ctx, cand)
    pts = _candidate_points(ctx, cand, target, options)
    x = np.asarray(b["x_internal"], float)
    about = fd_about(pts, pair, x, b["signals"], options.calibration_h, upper, 0.5 * options.step)
    if about is None:
        b["uncertainty"] = {"calibrated": False, "reason": "no whole run at either side of the fit"}
        return
    J_tr, J_ho, r_tr, r_ho, r_half = about
    shift = None if r_half is None else gauss_newton_step(J_tr, r_half) - gauss_newton_step(J_tr, r_tr)
    cov, info = calibrated(J_tr, r_tr, len(pair.channels), J_ho=J_ho, r_ho=r_ho, step_shift=shift)
    names = [p.name for p in cand.params]

    def ext(z):
        return cand.to_external(ctx, z)

    sd, corr = external(ext, names, x, cov)
    info.update(calibrated=True, correlation_external=corr, jacobian="finite differences, whole runs",
                step_internal=options.calibration_h, half_step_s=0.5 * options.step,
                simulations=len(pts.history),
                parts_external={k: external(ext, names, x, np.diag(np.square(v)))[0]
                                for k, v in info["parts_sigma_internal"].items()})
    b["stderr_fit_before_calibration"] = b.get("stderr_fit")
    b["stderr"] = sd
    b["uncertainty"] = info
    b.setdefault("fit_history", []).extend(pts.history)


def _calibrate_sensor(ctx, b: dict, options) -> None:
    """An accepted sensor effect's discretisation term: the base model simulated at half
    the solver step (one whole run), the sensor fitted again on it exactly."""
    cand, m = b["cand"], ctx.model
    before = dict(ctx.simulate.stats)
    half = m.with_sensors(ctx, ctx.simulate(m.spec, m.scenario, step=0.5 * options.step))
    params_half, _ = cand.fit(Context(ctx.pair, m, half, options, ctx.simulate), b["target"], ctx.pair.train)
    b["stderr"], info = surrogate_stderr(ctx, cand, b["target"], b["params"], b.get("held_out_estimate"),
                                         params_half)
    names = [p.name for p in cand.params]

    def ext(z):
        return cand.to_external(ctx, z)

    x = cand.to_internal(ctx, b["params"])
    info.update(calibrated=True, half_step_s=0.5 * options.step, half_step_params=params_half,
                simulations=int(ctx.simulate.stats["count"] - before["count"]),
                parts_external={k: external(ext, names, x, np.diag(np.square(v)))[0]
                                for k, v in info["parts_sigma_internal"].items()})
    b["uncertainty"] = info


def _record(res: dict, info: dict | None, start: dict | None) -> dict:
    return {"method": "Levenberg-Marquardt on simulations (training window)",
            "converged": bool(res["converged"]), "simulations": int(res["n_sims"]),
            "jacobian": res["jacobian"], "stopped": res.get("stopped"), "xtol_internal": res["xtol"],
            "last_step_internal": res["last_step"], "failed_simulations": len(res["failed"]),
            "start": start, "covariance": info}
