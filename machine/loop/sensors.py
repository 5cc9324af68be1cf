"""The sensor candidates of the machine-level loop: gain, delay and crosstalk of one channel's chain.

Each is exact on the signals (no simulation): `*_apply(ctx, params, target, sim=None)` is
the sensor model on the simulated signals, `*_fit(ctx, target, mask)` its least-squares
fit to the measured ones on `mask`.
"""
from __future__ import annotations

import numpy as np
from scipy.optimize import minimize_scalar

from washlab.machine.loop.lstsq_tools import centred_lstsq, clip
from washlab.machine.model.effects import CROSSTALK, DELAY, GAIN


def channels(ctx):
    return [{"channel": c} for c in ctx.pair.channels]


def pairs(ctx):
    p = ctx.pair
    return [{"channel": c, "source": s} for c in p.channels for s in p.channels
            if s != c and p.kinds[s] == p.kinds[c]]


def gain_apply(ctx, params, target, sim=None):
    sim = dict(ctx.base if sim is None else sim)
    c = target["channel"]
    sim[c] = sim[c] * params["gain"]
    return sim


def gain_fit(ctx, target, mask):
    c = target["channel"]
    g = centred_lstsq([ctx.base[c][mask]], ctx.pair.meas[c][mask])[0]
    params = {"gain": clip(GAIN[0], g)}
    return params, gain_apply(ctx, params, target)


def shift(t, x, tau):
    return np.interp(t - tau, t, x)


def delay_apply(ctx, params, target, sim=None):
    sim = dict(ctx.base if sim is None else sim)
    c = target["channel"]
    sim[c] = shift(ctx.pair.t, sim[c], params["delay"])
    return sim


def delay_fit(ctx, target, mask):
    c, t = target["channel"], ctx.pair.t
    y, x = ctx.pair.meas[c], ctx.base[c]
    rate = np.gradient(x, t)
    r = (y - x)[mask]
    tau0 = -float(np.dot(r - r.mean(), rate[mask] - rate[mask].mean())
                  / max(np.dot(rate[mask] - rate[mask].mean(), rate[mask] - rate[mask].mean()), 1e-300))
    lo, hi = DELAY[0].lower, DELAY[0].upper

    def sse(tau):
        d = y[mask] - shift(t, x, tau)[mask]
        return float(np.sum((d - d.mean()) ** 2))

    span = max(4 * abs(tau0), 2e-3)
    res = minimize_scalar(sse, bounds=(max(lo, tau0 - span), min(hi, tau0 + span)), method="bounded",
                          options={"xatol": 1e-6})
    params = {"delay": clip(DELAY[0], float(res.x))}
    return params, delay_apply(ctx, params, target)


def xtalk_apply(ctx, params, target, sim=None):
    sim = dict(ctx.base if sim is None else sim)
    c, s = target["channel"], target["source"]
    src = sim[s]
    sim[c] = sim[c] + params["coefficient"] * (src - src[0])
    return sim


def xtalk_fit(ctx, target, mask):
    c, s = target["channel"], target["source"]
    y = ctx.pair.meas[c][mask] - ctx.base[c][mask]
    k = centred_lstsq([ctx.base[s][mask]], y)[0]
    params = {"coefficient": clip(CROSSTALK[0], k)}
    return params, xtalk_apply(ctx, params, target)
