"""Standard errors of the parameters the machine-level loop fits through a surrogate.

The larger of (a) the Gauss-Newton standard error of the surrogate fit on the training
data, its residual variance inflated by the residual's autocorrelation time (neighbouring
samples of a spin run are far from independent), and (b) half the difference between the
training estimate and the candidate fitted again on the held-out data alone (two passes
of the same speeds). A least-squares fit by simulation brings its own
(washlab.machine.loop.lsq).
"""
from __future__ import annotations

import math

import numpy as np

from washlab.machine.loop.lsq import autocorrelation_time, external_stderr


def split_stderr(a: dict, b: dict, params) -> dict:
    """Half the difference between two estimates (training and held-out), per parameter
    (an angle taken the short way round)."""
    out = {}
    for p in params:
        d = a[p.name] - b[p.name]
        if p.name == "angle":
            d = (d + math.pi) % (2 * math.pi) - math.pi
        out[p.name] = abs(d) / 2.0
    return out


def surrogate_stderr(ctx, cand, target, est: dict, final: dict, mask) -> dict:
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
