"""Why a candidate that pays for its parameters is still not an explanation.

The machine-level loop (washlab.machine.loop.search, step 5) accepts the best
candidate nothing objects to. `objection(b, base_err, options)` returns the first reason
found, or None: an error measure that grows, a parameter at the edge of its range, a
housing mode the run never reaches, a sensor fault that is not one channel's (another
channel of its kind wants the same correction, or the same correction does well there) or
not the same at every speed, an extra unbalance that is not the same at every speed. The
thresholds are the named fields of `LoopMachineOptions`. (The check runs' objections, which
cost simulations, are washlab.machine.loop.checks.)
"""
from __future__ import annotations

import math

import numpy as np


def channel_share(pair, base: dict, sig: dict, channel: str) -> float:
    """Share of `channel`'s own held-out residual (offsets from the training part, as
    `_sse`) that the signals `sig` remove against `base`."""
    def sse(x):
        r = pair.meas[channel] - x[channel]
        r = r - float(np.mean(r[pair.train]))
        return float(np.sum((pair.weights[channel] * r[pair.hold]) ** 2))
    before = sse(base)
    return 1.0 - sse(sig) / before if before > 0 else 0.0


def band_fits(ctx, b, pair) -> dict | None:
    """The candidate fitted again on the slower and on the faster half of the training
    samples (split at their median speed): a sensor's gain, delay or crosstalk, or a mass
    on the drum, is the same at every speed; a model error it stands in for need not be.
    A sensor candidate is refitted exactly; a machine candidate fitted by simulation is
    corrected by what each half asks of the fitted simulation (its surrogate linearised
    about that simulation, the candidate's `local_update`)."""
    cand = b["cand"]
    speed = np.abs(pair.speed)
    moving = pair.train & (speed > 0)
    if np.count_nonzero(moving) < 20:
        return None
    split = float(np.median(speed[moving]))
    low, high = moving & (speed < split), moving & (speed >= split)
    if cand.level == "sensor":
        fit = lambda mask: cand.fit(ctx, b["target"], mask)[0]          # noqa: E731
    elif cand.local_update is not None:
        fit = lambda mask: cand.external(ctx, cand.local_update(ctx, b["params"], b["signals"], mask))  # noqa: E731
    else:
        return None
    return {"split_rad_s": split, "low": fit(low), "high": fit(high)}


def band_spread(cand, bands: dict, params: dict) -> tuple[float, float, str]:
    """(spread between the two halves, departure of the fitted value from the null
    effect, description) of a band refit. The unbalance is compared as the extra mass's
    vector in the drum plane (its angle alone means nothing for a small mass): the
    candidate's own `band_measure`)."""
    if cand.band_measure is not None:
        return cand.band_measure(bands, params)
    lo, hi = bands["low"], bands["high"]
    worst = None
    for p in cand.params:
        spread, dep = abs(lo[p.name] - hi[p.name]), abs(params[p.name] - p.default)
        if worst is None or spread - dep > worst[0] - worst[1]:
            worst = (spread, dep, f"{p.name} {lo[p.name]:.4g} below and {hi[p.name]:.4g} above")
    return worst


def objection(b: dict, base_err: dict, options) -> str | None:
    """Why a fitted candidate that pays for its parameters is still not an explanation, or
    None. An effect the machine has lowers every error measure on held-out data; a
    compensation of model error trades one for another, or needs a parameter at the edge
    of its range, or (a sensor fault being one channel's) leaves most of its own channel's
    residual, or corrects another channel about as well."""
    cand = b["cand"]
    for m in ("E_D", "E_F", "E_M"):
        e_b, e_a = base_err["held_out"][m], b["errors"]["held_out"][m]
        if e_b > 0 and e_a > e_b * (1.0 + options.E_M_growth):
            return f"the held-out {m} grows by {e_a / e_b - 1.0:.0%} (a trade between error measures)"
    for p in cand.params:
        if p.name == "angle":                  # periodic
            continue
        value = v = b["params"][p.name]
        lo, hi = p.lower, p.upper
        if lo > 0 and v > 0:                   # a positive range: its share in log terms
            v, lo, hi = math.log(v), math.log(lo), math.log(hi)
        if min(v - lo, hi - v) <= options.bound_margin * (hi - lo):
            return f"{p.name} = {value:.4g} {p.unit} at the edge of its range [{p.lower:g}, {p.upper:g}]"
    modes, top = b.get("housing_frequencies_hz"), b.get("top_drum_hz")
    if modes and top and min(modes) > options.housing_mode_margin * top:
        return (f"no mode of this run: the fitted housing's lowest mode is at {min(modes):.1f} Hz, the run "
                f"reaches {top:.1f} Hz (corners this stiff act as a compliance in series with the feet)")
    own = b.get("own_channel_gain")
    if own is not None and own < options.sensor_own_share:
        return (f"not a sensor fault: it removes {own:.0%} of {b['target']['channel']}'s own held-out "
                f"residual, the rest is left to the model")
    bands = b.get("band_params")
    if bands is not None:
        spread, departure, text = band_spread(cand, bands, b["params"])
        if spread > options.band_spread * departure:
            what = "a sensor's" if cand.level == "sensor" else "a mass's"
            return (f"not the same at every speed: {text} {bands['split_rad_s'] * 30 / np.pi:.0f} rpm "
                    f"({what} would be)")
    for other, prm in (b.get("same_kind_params") or {}).items():
        for p in cand.params:
            mine, theirs = abs(b["params"][p.name] - p.default), abs(prm[p.name] - p.default)
            if mine > 0 and theirs > options.sensor_specificity * mine:
                return (f"not one channel's: fitted on {other} the same fault gives {p.name} = "
                        f"{prm[p.name]:.4g} {p.unit} against {b['params'][p.name]:.4g} on "
                        f"{b['target']['channel']} (a model error its kind shares)")
    # (for a crosstalk: the best pair on another channel; the pairs on its own channel have
    # sources that move alike)
    runner = b.get("runner_up_gain")
    if cand.level == "sensor" and runner is not None and b["screening_gain"] > 0 \
            and runner > options.sensor_specificity * b["screening_gain"]:
        return (f"not one channel's: the same correction on another channel removes "
                f"{runner:+.1%} of the held-out residual against {b['screening_gain']:+.1%}")
    return None
