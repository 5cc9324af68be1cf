"""A machine candidate fitted by simulation: space mapping through its surrogate, or least squares.

`fit_machine` dispatches on the candidate's `fit_by`: "least_squares" runs
Levenberg-Marquardt on the simulations themselves (washlab.machine.loop.simfit); the space
mapping simulates the surrogate's estimate and corrects it by what the measurement asks of
that simulation, at most `max_sims` simulations, keeping the one closest to the training
data.
"""
from __future__ import annotations

import numpy as np

from washlab.machine.loop.context import sse
from washlab.machine.loop.simfit import fit_candidate
from washlab.machine.loop.uncertainty import split_stderr


def fit_machine(ctx, b, options):
    """Space mapping of a machine candidate (module docstring, step 4). With a local
    update (the unbalance), Broyden's update of how the correction responds to the
    estimate: the first step takes the correction as it is, later ones scale it by what
    the earlier simulations showed (the friction dampers make the machine answer an
    unbalance change less than linearly: plain steps closed only a third of the gap)."""
    cand, target, pair = b["cand"], b["target"], ctx.pair
    if cand.fit_by == "least_squares":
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
        train_sse = sse(pair, sig, pair.train, pair.train)
        history.append({"params": params, "training_sse": train_sse})
        if best is None or train_sse < best[0]:
            best = (train_sse, params, sig, theta.copy())
        if cand.local_update is not None:        # the surrogate linearised about this simulation
            d = cand.local_update(ctx, params, sig, pair.train) - theta
        elif prev is None:                      # the simulated change read back through the surrogate
            read, _ = cand.fit(ctx, target, pair.train, meas=sig)
            d = theta_t - cand.internal(ctx, read)
        else:
            # the last two simulations as the model: the measured residual projected on
            # their difference gives the step along the line through them (a secant in
            # the signals; the surrogate's read-back of the housing corners is too flat)
            d = secant(pair, sig, prev[2], pair.train) * (theta - prev[0])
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
             stderr_split=split_stderr(params, hold, cand.params))
    return True


def secant(pair, sig, sig_prev, mask, limit: float = 2.0) -> float:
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
