"""The extra-unbalance candidate of the machine-level loop: a second mass on the drum.

The extra mass sits in the declared unbalance's plane and at its radius (mass, angle from
the declared one in the direction of rotation); a misplaced unbalance is the same thing
(moving a mass = adding one). Its surrogate scales the base run's order-1 response by the
complex factor q = (declared + extra) / declared.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from washlab.machine.loop.lstsq_tools import clip
from washlab.machine.model.effects import UNBALANCE
from washlab.machine.parts.spinning import rotation_about


def declared_moment(scenario, centre, axis=None) -> np.ndarray:
    """The declared unbalance's moment about the drum axis (kg m), as a 3-vector in the
    plane normal to the axis."""
    a = np.asarray(scenario.axis if axis is None else axis, float)
    a = a / np.linalg.norm(a)
    r = np.asarray(scenario.unbalance_position, float) - np.asarray(centre, float)
    return float(scenario.unbalance_mass) * (r - (r @ a) * a)


def unbalance_rotation(scenario_from, scenario_to, centre) -> tuple[float, float]:
    """(angle, radius ratio) taking the first scenario's declared unbalance to the
    second's: the rotation about the first's drum axis (right-handed, as
    washlab.machine.parts.spinning.rotation_about) and r_to / r_from."""
    a = np.asarray(scenario_from.axis, float)
    a = a / np.linalg.norm(a)
    u1 = declared_moment(scenario_from, centre, a) / scenario_from.unbalance_mass
    u2 = declared_moment(scenario_to, centre, a) / scenario_to.unbalance_mass
    r1, r2 = float(np.linalg.norm(u1)), float(np.linalg.norm(u2))
    theta = math.atan2(float(a @ np.cross(u1, u2)), float(u1 @ u2))
    return theta, r2 / r1



def order1_factor(params, m_u):
    """The order-1 factor: (declared + extra) / declared unbalance, as a complex number."""
    return 1.0 + params["mass"] / m_u * complex(math.cos(params["angle"]), math.sin(params["angle"]))


def extra_of_factor(q: complex, m_u: float) -> dict:
    """The extra mass and its angle of order-1 factor q."""
    d = q - 1.0
    return {"mass": float(abs(d) * m_u), "angle": float(math.atan2(d.imag, d.real))}


def surrogate(ctx, q: complex, base=None):
    base = ctx.base if base is None else base
    e = np.exp(1j * ctx.pair.angle)
    return {c: base[c] + np.real((q - 1.0) * ctx.order1(c, base) * e) for c in ctx.pair.channels}


def fit(ctx, target, mask, meas=None, base=None):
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
    params = extra_of_factor(q, ctx.scenario.unbalance_mass)
    params["mass"] = clip(UNBALANCE[0], params["mass"])
    return params, surrogate(ctx, order1_factor(params, ctx.scenario.unbalance_mass), base)


def apply(ctx, params, target):
    sc = ctx.scenario
    q = order1_factor(params, sc.unbalance_mass)
    centre = np.asarray(ctx.spec.bodies["drum"].com, float)
    R = np.array(rotation_about(sc.axis, math.atan2(q.imag, q.real)))
    pos = centre + R @ (np.asarray(sc.unbalance_position, float) - centre)
    return ctx.spec, dataclasses.replace(sc, unbalance_mass=float(abs(q) * sc.unbalance_mass),
                                         unbalance_position=pos)


def local(ctx, params, sig, mask):
    """Newton-like step: the order-1 factor the measurement asks of this simulation,
    applied to its unbalance (q_next = q q_local)."""
    local, _ = fit(ctx, {}, mask, base=sig)
    m_u = ctx.scenario.unbalance_mass
    q = order1_factor(params, m_u) * order1_factor(local, m_u)
    return np.array([q.real, q.imag])


def internal(ctx, params):
    q = order1_factor(params, ctx.scenario.unbalance_mass)
    return np.array([q.real, q.imag])


def external(ctx, x):
    """The extra mass of internal coordinates x = q; the box of `bounds` reaches past
    the mass bound at its corners (sqrt 2 of it), so the mass is held to its bound."""
    params = extra_of_factor(complex(x[0], x[1]), ctx.scenario.unbalance_mass)
    params["mass"] = clip(UNBALANCE[0], params["mass"])
    return params


def targets(ctx):
    """The machine as a whole, when the run declares an unbalance: the extra mass is
    fitted as a factor of the declared one's order-1 response (none to scale without it)."""
    return [{}] if ctx.scenario.unbalance_mass > 0 else []


def transfer(ctx, ctx_to, params):
    """The same mass on the drum in another run: its angle is counted from that run's
    declared unbalance, its mass at that run's declared radius (the same moment)."""
    theta, ratio = unbalance_rotation(ctx.scenario, ctx_to.scenario, ctx.spec.bodies["drum"].com)
    angle = (params["angle"] - theta + math.pi) % (2.0 * math.pi) - math.pi
    return {"mass": params["mass"] / ratio, "angle": angle}


def band_measure(bands: dict, params: dict) -> tuple[float, float, str]:
    """The band refit of an extra unbalance compared as the extra mass's vector in the drum
    plane (its angle alone means nothing for a small mass)."""
    lo, hi = bands["low"], bands["high"]
    z = lambda p: p["mass"] * complex(math.cos(p["angle"]), math.sin(p["angle"]))  # noqa: E731
    text = (f"extra mass {lo['mass']:.4g} kg at {math.degrees(lo['angle']):.0f} deg below and "
            f"{hi['mass']:.4g} kg at {math.degrees(hi['angle']):.0f} deg above")
    return abs(z(lo) - z(hi)), abs(z(params)), text


def effect_info(ctx, params) -> dict:
    """The resultant of the declared and the extra unbalance."""
    q = order1_factor(params, ctx.scenario.unbalance_mass)
    return {"resultant_unbalance": {"mass_kg": float(abs(q) * ctx.scenario.unbalance_mass),
                                    "angle_rad": float(math.atan2(q.imag, q.real)),
                                    "declared_mass_kg": float(ctx.scenario.unbalance_mass)}}


def bounds(ctx):
    """The box of q = 1 + (m/m_u) e^{i angle} that holds every extra mass up to the bound."""
    m = UNBALANCE[0].upper / ctx.scenario.unbalance_mass
    return np.array([1.0 - m, -m]), np.array([1.0 + m, m])
