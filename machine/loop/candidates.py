"""The registry of machine-level candidate effects (`CANDIDATES`).

Each candidate states the signature it leaves in the residual, its parameters (a
`components.params.Param` table: SI unit, bounds), how it augments the model, and two
functions:

- `fit(ctx, target, mask)`: its parameters fitted to the residual on the samples `mask`
  through its surrogate (exact for a sensor candidate; for a machine candidate a
  prediction made from the base simulation without simulating again), and the signals
  the surrogate predicts; at the training mask this is the first estimate;
- `apply(ctx, params, target)`: the augmented model. A sensor candidate changes the
  simulated signals (the sensor model), a machine candidate returns the machine and the
  scenario to simulate (`washlab.machine.loop.search` fits those by simulation:
  `fit_by = "least_squares"`, Levenberg-Marquardt on the simulations started from the
  surrogate's estimate, washlab.machine.loop.lsq).

`targets(ctx)` lists what a candidate can act on: every channel for a gain or a delay,
every pair of channels of one kind (displacement, force) for crosstalk, the machine as a
whole for the others. `ctx` is a `washlab.machine.loop.search.Context`.

Candidates:
- housing_mode: the housing carried by flexible corners in series with its feet
  (washlab.machine.forces.corner; Section 4.3's suspected cause of the foot-force
  resonance near 800 rpm);
- extra_unbalance: a second mass in the declared unbalance's plane and at its radius
  (mass, angle from the declared one in the direction of rotation); a misplaced
  unbalance is the same thing (moving a mass = adding one);
- sensor_gain, sensor_delay, sensor_crosstalk: errors of one channel's measuring chain.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from washlab.components.params import Param, lookup


@dataclass(frozen=True)
class MachineCandidate:
    name: str
    level: str                           # "machine" (simulated) or "sensor" (on the signals)
    signature: str
    augments: str
    params: tuple[Param, ...]
    targets: Callable
    fit: Callable
    apply: Callable
    internal: Callable = None            # params -> internal coordinates (space mapping)
    external: Callable = None            # internal -> params
    # (ctx, params, simulated signals, mask) -> internal coordinates of the next estimate,
    # from the surrogate linearised about that simulation (None: read back through `fit`)
    local_update: Callable = None
    predict: Callable = None             # (ctx, params, target) -> signals, through the surrogate
    # how the loop fits it by simulation: "space_mapping" (the surrogate corrected by a few
    # simulations) or "least_squares" (Levenberg-Marquardt on the simulations themselves,
    # washlab.machine.loop.lsq, started from the surrogate's estimate)
    fit_by: str = "space_mapping"
    # (ctx of the run fitted, ctx of another run of the machine, params) -> the same
    # physical effect's params in the other run (washlab.machine.loop.checks);
    # None: the params as they are
    transfer: Callable = None
    # (ctx) -> (lower, upper) box of the internal coordinates for a least-squares fit
    # (None: the parameters' own bounds mapped through `internal`)
    bounds: Callable = None

    @property
    def n_params(self) -> int:
        return len(self.params)

    def to_internal(self, ctx, params) -> np.ndarray:
        if self.internal is not None:
            return self.internal(ctx, params)
        return np.array([params[p.name] for p in self.params], float)

    def to_external(self, ctx, x) -> dict:
        if self.external is not None:
            return self.external(ctx, x)
        return {p.name: float(v) for p, v in zip(self.params, x)}

    def surrogate(self, ctx, params, target) -> dict:
        return (self.predict or self.apply)(ctx, params, target)

    def table(self) -> list[dict]:
        return [{"name": p.name, "unit": p.unit, "lower": p.lower, "upper": p.upper, "doc": p.doc}
                for p in self.params]


def _centred_lstsq(cols: list[np.ndarray], y: np.ndarray) -> np.ndarray:
    """Least squares with a free offset: columns and target centred first."""
    A = np.stack([c - c.mean() for c in cols], axis=1)
    return np.linalg.lstsq(A, y - y.mean(), rcond=None)[0]


def _clip(p: Param, v: float) -> float:
    return float(min(p.upper, max(p.lower, v)))


# -- sensors ----------------------------------------------------------------------------

def _channels(ctx):
    return [{"channel": c} for c in ctx.pair.channels]


def _pairs(ctx):
    p = ctx.pair
    return [{"channel": c, "source": s} for c in p.channels for s in p.channels
            if s != c and p.kinds[s] == p.kinds[c]]


def _gain_apply(ctx, params, target, sim=None):
    sim = dict(ctx.base if sim is None else sim)
    c = target["channel"]
    sim[c] = sim[c] * params["gain"]
    return sim


def _gain_fit(ctx, target, mask):
    c = target["channel"]
    g = _centred_lstsq([ctx.base[c][mask]], ctx.pair.meas[c][mask])[0]
    params = {"gain": _clip(GAIN[0], g)}
    return params, _gain_apply(ctx, params, target)


def _shift(t, x, tau):
    return np.interp(t - tau, t, x)


def _delay_apply(ctx, params, target, sim=None):
    sim = dict(ctx.base if sim is None else sim)
    c = target["channel"]
    sim[c] = _shift(ctx.pair.t, sim[c], params["delay"])
    return sim


def _delay_fit(ctx, target, mask):
    from scipy.optimize import minimize_scalar

    c, t = target["channel"], ctx.pair.t
    y, x = ctx.pair.meas[c], ctx.base[c]
    rate = np.gradient(x, t)
    r = (y - x)[mask]
    tau0 = -float(np.dot(r - r.mean(), rate[mask] - rate[mask].mean())
                  / max(np.dot(rate[mask] - rate[mask].mean(), rate[mask] - rate[mask].mean()), 1e-300))
    lo, hi = DELAY[0].lower, DELAY[0].upper

    def sse(tau):
        d = y[mask] - _shift(t, x, tau)[mask]
        return float(np.sum((d - d.mean()) ** 2))

    span = max(4 * abs(tau0), 2e-3)
    res = minimize_scalar(sse, bounds=(max(lo, tau0 - span), min(hi, tau0 + span)), method="bounded",
                          options={"xatol": 1e-6})
    params = {"delay": _clip(DELAY[0], float(res.x))}
    return params, _delay_apply(ctx, params, target)


def _xtalk_apply(ctx, params, target, sim=None):
    sim = dict(ctx.base if sim is None else sim)
    c, s = target["channel"], target["source"]
    src = sim[s]
    sim[c] = sim[c] + params["coefficient"] * (src - src[0])
    return sim


def _xtalk_fit(ctx, target, mask):
    c, s = target["channel"], target["source"]
    y = ctx.pair.meas[c][mask] - ctx.base[c][mask]
    k = _centred_lstsq([ctx.base[s][mask]], y)[0]
    params = {"coefficient": _clip(XTALK[0], k)}
    return params, _xtalk_apply(ctx, params, target)


# -- extra unbalance ----------------------------------------------------------------------

def _q(params, m_u):
    """The order-1 factor: (declared + extra) / declared unbalance, as a complex number."""
    return 1.0 + params["mass"] / m_u * complex(math.cos(params["angle"]), math.sin(params["angle"]))


def _from_q(q: complex, m_u: float) -> dict:
    d = q - 1.0
    return {"mass": float(abs(d) * m_u), "angle": float(math.atan2(d.imag, d.real))}


def _ub_surrogate(ctx, q: complex, base=None):
    base = ctx.base if base is None else base
    e = np.exp(1j * ctx.pair.angle)
    return {c: base[c] + np.real((q - 1.0) * ctx.order1(c, base) * e) for c in ctx.pair.channels}


def _ub_fit(ctx, target, mask, meas=None, base=None):
    """(q - 1) by linear least squares over all channels (E_M-weighted, free offsets)."""
    p = ctx.pair
    meas = p.meas if meas is None else meas
    base = ctx.base if base is None else base
    e = np.exp(1j * p.angle)
    rows_a, rows_b, ys = [], [], []
    for c in p.channels:
        w = p.weights[c]
        z = ctx.order1(c, base) * e
        a, b, y = np.real(z)[mask], -np.imag(z)[mask], (meas[c] - base[c])[mask]
        rows_a.append(w * (a - a.mean()))
        rows_b.append(w * (b - b.mean()))
        ys.append(w * (y - y.mean()))
    A = np.stack([np.concatenate(rows_a), np.concatenate(rows_b)], axis=1)
    sol = np.linalg.lstsq(A, np.concatenate(ys), rcond=None)[0]
    q = 1.0 + complex(sol[0], sol[1])
    params = _from_q(q, ctx.scenario.unbalance_mass)
    params["mass"] = _clip(UNBALANCE[0], params["mass"])
    return params, _ub_surrogate(ctx, _q(params, ctx.scenario.unbalance_mass), base)


def _ub_apply(ctx, params, target):
    import dataclasses

    from washlab.machine.parts.spinning import rotation_about

    sc = ctx.scenario
    q = _q(params, sc.unbalance_mass)
    centre = np.asarray(ctx.spec.bodies["drum"].com, float)
    R = np.array(rotation_about(sc.axis, math.atan2(q.imag, q.real)))
    pos = centre + R @ (np.asarray(sc.unbalance_position, float) - centre)
    return ctx.spec, dataclasses.replace(sc, unbalance_mass=float(abs(q) * sc.unbalance_mass),
                                         unbalance_position=pos)


def _ub_local(ctx, params, sig, mask):
    """Newton-like step: the order-1 factor the measurement asks of this simulation,
    applied to its unbalance (q_next = q q_local)."""
    local, _ = _ub_fit(ctx, {}, mask, base=sig)
    m_u = ctx.scenario.unbalance_mass
    q = _q(params, m_u) * _q(local, m_u)
    return np.array([q.real, q.imag])


def _ub_internal(ctx, params):
    q = _q(params, ctx.scenario.unbalance_mass)
    return np.array([q.real, q.imag])


def _ub_external(ctx, x):
    """The extra mass of internal coordinates x = q; the box of `_ub_bounds` reaches past
    the mass bound at its corners (sqrt 2 of it), so the mass is held to its bound."""
    params = _from_q(complex(x[0], x[1]), ctx.scenario.unbalance_mass)
    params["mass"] = _clip(UNBALANCE[0], params["mass"])
    return params


def _ub_targets(ctx):
    """The machine as a whole, when the run declares an unbalance: the extra mass is
    fitted as a factor of the declared one's order-1 response (none to scale without it)."""
    return [{}] if ctx.scenario.unbalance_mass > 0 else []


def _ub_transfer(ctx, ctx_to, params):
    """The same mass on the drum in another run: its angle is counted from that run's
    declared unbalance, its mass at that run's declared radius (the same moment)."""
    from washlab.machine.loop.checks import unbalance_rotation
    theta, ratio = unbalance_rotation(ctx.scenario, ctx_to.scenario, ctx.spec.bodies["drum"].com)
    angle = (params["angle"] - theta + math.pi) % (2.0 * math.pi) - math.pi
    return {"mass": params["mass"] / ratio, "angle": angle}


def _ub_bounds(ctx):
    """The box of q = 1 + (m/m_u) e^{i angle} that holds every extra mass up to the bound."""
    m = UNBALANCE[0].upper / ctx.scenario.unbalance_mass
    return np.array([1.0 - m, -m]), np.array([1.0 + m, m])


# -- housing mode -------------------------------------------------------------------------

def _housing_surrogate(ctx, params, base=None):
    base = ctx.base if base is None else base
    h = ctx.housing()
    feet = [c for c in ctx.pair.channels if c.startswith("force_")]
    dF, dX = h.change(ctx.housing_base(base, feet), params["k_c"], params["c_c"])
    out = dict(base)
    for i, c in enumerate(feet):
        out[c] = base[c] + dF[i]
    for i, c in enumerate(("disp_x", "disp_y", "disp_z")):
        if c in out:
            out[c] = base[c] + dX[i]
    return out


def _housing_fit(ctx, target, mask, meas=None, base=None):
    """Grid in (log k_c, log c_c), then Nelder-Mead on the surrogate: the screening and
    the first estimate of the least-squares fit on simulations. Reading a
    simulation back (`meas` given: a space mapping, unused by the loop's default fit) searches 20 times beyond the
    bounds and does not clip: the surrogate, which leaves out the tub's coupling to the
    housing, reads a simulated corner softer than it is (on the housing run about 4x),
    and a read-back clipped at the bound would stall the mapping."""
    from scipy.optimize import minimize

    p = ctx.pair
    readback = meas is not None
    meas = p.meas if meas is None else meas
    kc_p, cc_p = HOUSING
    wide = 20.0 if readback else 1.0

    def sse(x):
        pred = _housing_surrogate(ctx, {"k_c": math.exp(x[0]), "c_c": math.exp(x[1])}, base)
        return sum(float(np.sum((p.weights[c] * ((meas[c] - pred[c])[mask] - (meas[c] - pred[c])[mask].mean())) ** 2))
                   for c in p.channels)

    lk = np.linspace(math.log(kc_p.lower / wide), math.log(kc_p.upper), 22 + (5 if readback else 0))
    lc = np.linspace(math.log(cc_p.lower / wide), math.log(cc_p.upper * wide), 6 + (2 if readback else 0))
    grid = [(a, b) for a in lk for b in lc]
    best = min(grid, key=sse)
    res = minimize(sse, np.array(best), method="Nelder-Mead",
                   options={"xatol": 1e-3, "fatol": 1e-12, "maxfev": 120})
    x = res.x if res.fun <= sse(np.array(best)) else np.array(best)
    if readback:
        params = {"k_c": math.exp(x[0]), "c_c": math.exp(x[1])}
    else:
        params = {"k_c": _clip(kc_p, math.exp(x[0])), "c_c": _clip(cc_p, math.exp(x[1]))}
    return params, _housing_surrogate(ctx, params, base)


def _housing_apply(ctx, params, target):
    from washlab.machine.forces.corner import with_housing_corners
    return with_housing_corners(ctx.spec, params["k_c"], params["c_c"], name=ctx.spec.name), ctx.scenario


def _housing_internal(ctx, params):
    return np.array([math.log(params["k_c"]), math.log(params["c_c"])])


def _housing_external(ctx, x):
    return {"k_c": _clip(HOUSING[0], math.exp(x[0])), "c_c": _clip(HOUSING[1], math.exp(x[1]))}


# -- the registry -------------------------------------------------------------------------

GAIN = (Param("gain", "1", 1.0, 0.5, 2.0, doc="measured = gain x true"),)
DELAY = (Param("delay", "s", 0.0, -0.02, 0.02, doc="measured(t) = true(t - delay)"),)
XTALK = (Param("coefficient", "1", 0.0, -0.5, 0.5,
               doc="measured = true + coefficient x (source - its start value)"),)
UNBALANCE = (Param("mass", "kg", 0.1, 0.0, 2.0, doc="extra mass at the declared radius"),
             Param("angle", "rad", 0.0, -math.pi, math.pi,
                   doc="from the declared unbalance, in the direction of rotation"))
HOUSING = (Param("k_c", "N/m", 1e5, 5e3, 5e6, doc="corner stiffness, each of four, in series with the foot"),
           Param("c_c", "N s/m", 200.0, 5.0, 2e4, doc="corner damping, parallel to k_c"))

CANDIDATES: dict[str, MachineCandidate] = {c.name: c for c in (
    MachineCandidate(
        "housing_mode", "machine",
        "foot forces resonate at a speed where the rigid model has no mode (a narrow peak of "
        "the force envelope residual, order 1), with little change in the tub's P_TC motion",
        "each foot carries the housing through a flexible corner (k_c, c_c in series with the "
        "foot law): the housing's bounce and rocking on its feet come down into the spin range",
        HOUSING, lambda ctx: [{}], _housing_fit, _housing_apply, _housing_internal, _housing_external,
        predict=lambda ctx, params, target: _housing_surrogate(ctx, params), fit_by="least_squares"),
    MachineCandidate(
        "extra_unbalance", "machine",
        "the order-1 residual of every channel is one complex multiple of the simulated order-1 "
        "response (all channels scaled and phase-shifted alike, at every speed)",
        "a second unbalance mass in the declared unbalance's plane, at its radius (the scenario's "
        "unbalance becomes their resultant)",
        UNBALANCE, _ub_targets, _ub_fit, _ub_apply, _ub_internal, _ub_external, _ub_local,
        predict=lambda ctx, params, target: _ub_surrogate(ctx, _q(params, ctx.scenario.unbalance_mass)),
        fit_by="least_squares", bounds=_ub_bounds, transfer=_ub_transfer),
    MachineCandidate(
        "sensor_gain", "sensor",
        "one channel's residual is proportional to its own simulated signal",
        "the channel's sensor model: measured = gain x true", GAIN, _channels, _gain_fit, _gain_apply),
    MachineCandidate(
        "sensor_delay", "sensor",
        "one channel's residual is proportional to its simulated rate, growing with speed "
        "(a phase lag proportional to frequency)",
        "the channel's sensor model: measured(t) = true(t - delay)", DELAY, _channels, _delay_fit,
        _delay_apply),
    MachineCandidate(
        "sensor_crosstalk", "sensor",
        "one channel's residual follows another channel of the same kind",
        "the channel's sensor model: measured = true + coefficient x source channel", XTALK, _pairs,
        _xtalk_fit, _xtalk_apply),
)}


def get_candidate(name: str) -> MachineCandidate:
    return lookup(CANDIDATES, name, "machine-level candidate", "candidates")


def target_label(name: str, target: dict) -> str:
    if "source" in target:
        return f"{name}[{target['channel']}<-{target['source']}]"
    if "channel" in target:
        return f"{name}[{target['channel']}]"
    return name
