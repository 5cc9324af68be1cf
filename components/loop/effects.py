"""Candidate effects of the loop (issue 9): what a component model may lack.

The registry `EFFECTS` holds the paper-strut, foot and bushing candidates defined here and
those of real dampers defined beside it (issues 18, 24): elastic backlash with a contact
stiffness (effects_contact.py), direction-dependent and velocity-weakening friction
(effects_friction.py), a fixture mode and actuator lag (effects_rig.py).

Each `Effect` (effect_base.py) states how it augments a base law (`apply`), its parameters (a `Param`
table with bounds; names unique against every registry model), which of them the force is
affine in (`linear`, used for the first estimate), and a small grid over the others
(`grid`). The signature an effect leaves in a residual is scored in `scoring.py` as the
fraction of the residual the effect's first-order force change explains (the base
parameters held at their fit, the effect's linear parameters solved, the grid searched):
one rule for every candidate, so their scores compare.

`apply(damper, values, g, aux)` returns the augmented law's force over a group of cycles,
(B, M, N), for batched values (arrays of shape (B,)): `damper(group)` evaluates the base
law over a (possibly transformed) group; `aux` holds per-group arrays prepared once
(`prepare`): acceleration, travel since the last reversal and its direction, the position
of each cycle in the recording sequence.

Component level only. The machine-level candidates (a flexible housing mode, an extra or
misplaced unbalance, a sensor gain/crosstalk/delay error) work on a validation's residual
against spin speed and have a registry of their own
(`washlab.machine.loop.candidates.CANDIDATES`, `washlab loop --recording`);
`MACHINE_CANDIDATES` here only names them and says where they are.
"""
from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from washlab.components.errors import ModelInputError
from washlab.components.fitting.forward import Group
from washlab.components.loop.effect_base import Effect
from washlab.components.loop.effects_contact import CONTACT_EFFECTS
from washlab.components.loop.effects_friction import FRICTION_EFFECTS
from washlab.components.loop.effects_rig import RIG_EFFECTS
from washlab.components.params import Param, lookup, scaled

# contact stiffness of the breakaway: an averaged cycle of 256 phase points cannot resolve
# an elastic rise of a few micrometres, so it is held (sub-sample at any rig stroke)
BREAKAWAY_STIFFNESS = 1e6      # N/m


def _p(values: Mapping[str, np.ndarray], name: str) -> np.ndarray:
    return np.asarray(values[name], dtype=float)[:, None, None]


# ---------------------------------------------------------------- per-group inputs

# harmonics of z below this share of the fundamental are left out of the acceleration:
# differentiating twice multiplies the residual noise of harmonic k by k^2, and an
# actuator's own distortion (the harmonics that matter) stays well above it
ACCELERATION_HARMONIC_FLOOR = 1e-3


def acceleration(z: np.ndarray, dt: float, threshold: float = 5.0) -> np.ndarray:
    """d2z/dt2 of one period of z: the periodic spectral second derivative over the
    harmonics above both `threshold` times the noise floor and
    ACCELERATION_HARMONIC_FLOOR times the fundamental.

    The noise floor is the median magnitude of harmonics 2 to N/4, not of the upper half
    of the spectrum (as `denoised_velocity`): a short period (a foot cycle at 200 Hz has
    50 raw samples) resampled onto the phase grid has its upper harmonics smoothed away,
    and a floor taken there lets noise harmonics through, each multiplied by k^2."""
    n = z.size
    Z = np.fft.rfft(np.asarray(z, dtype=float))
    mag = np.abs(Z)
    floor = np.median(mag[2:max(5, Z.size // 2)]) if Z.size > 4 else 0.0
    keep = mag > max(threshold * floor, ACCELERATION_HARMONIC_FLOOR * mag[1])
    keep[0] = False
    keep[1] = True
    omega = 2.0 * np.pi * np.arange(Z.size) / (n * dt)
    dZ = np.where(keep, -(omega ** 2) * Z, 0.0)
    if n % 2 == 0:
        dZ[-1] = 0.0
    return np.fft.irfft(dZ, n)


def prepare(g: Group, order: np.ndarray) -> dict[str, np.ndarray]:
    """Per-group arrays the effects need: acceleration (spectral derivative of the
    denoised rate), travel since the last reversal and the stroke direction (reversals at
    the displacement's extremes), the cycles' positions in the recording sequence."""
    acc = np.stack([acceleration(z, dt) for z, dt in zip(g.z, g.dt)])
    travel = np.empty_like(g.z)
    direction = np.empty_like(g.z)
    for k, z in enumerate(g.z):
        lo, hi = int(np.argmin(z)), int(np.argmax(z))
        n = z.size
        idx = np.arange(n)
        up = ((idx - lo) % n) < ((hi - lo) % n)          # from the minimum to the maximum
        start = np.where(up, z[lo], z[hi])
        direction[k] = np.where(up, 1.0, -1.0)
        travel[k] = np.abs(z - start)
    return {"acc": acc, "travel": travel, "direction": direction,
            "order": np.asarray(order, dtype=float)}


# ---------------------------------------------------------------- the laws

def _breakaway(damper, values, g, aux):
    peak, dist = _p(values, "breakaway_force"), _p(values, "breakaway_distance")
    s, d = aux["travel"][None], aux["direction"][None]
    s_el = peak / BREAKAWAY_STIFFNESS
    with np.errstate(divide="ignore", invalid="ignore"):
        f = np.where(s < s_el, BREAKAWAY_STIFFNESS * s,
                     peak * np.exp(-(s - s_el) / np.maximum(dist, 1e-12)))
    return damper(g) + d * f


def play_operator(z: np.ndarray, half: float) -> tuple[np.ndarray, np.ndarray]:
    """Periodic play operator of half-width `half` over rows of z (M, N): (sponge
    position, side: +1 pushed up, -1 pulled down, 0 in the gap). Two periods are run and
    the second kept, so the result is the periodic steady state."""
    m, n = z.shape
    pos = z[:, 0].copy()
    y, side = np.empty_like(z), np.zeros_like(z)
    for rep in range(2):
        for i in range(n):
            zi = z[:, i]
            up, down = zi - pos > half, pos - zi > half
            pos = np.where(up, zi - half, np.where(down, zi + half, pos))
            if rep:
                y[:, i] = pos
                side[:, i] = np.where(up, 1.0, np.where(down, -1.0, 0.0))
    return y, side


def _behind_play(damper, values, g, name: str, operator) -> np.ndarray:
    """The law driven through a play of total width values[name] (`operator`: the play
    operator or the dead zone): no rate in the gap, and a contact that only pushes."""
    play = np.asarray(values[name], dtype=float)
    out = None
    for u in np.unique(play):
        idx = np.flatnonzero(play == u)
        y, side = operator(g.z, 0.5 * u)
        sub = {k: np.asarray(v)[idx] for k, v in values.items()}
        f = damper(dataclasses.replace(g, z=y, v=np.where(side != 0, g.v, 0.0)), sub)
        f = np.where(side > 0, np.maximum(f, 0.0), np.where(side < 0, np.minimum(f, 0.0), 0.0))
        if out is None:
            out = np.empty((play.size,) + f.shape[1:])
        out[idx] = f
    return out


def _backlash(damper, values, g, aux):
    return _behind_play(damper, values, g, "backlash_play", play_operator)


def dead_zone(z: np.ndarray, half: float) -> tuple[np.ndarray, np.ndarray]:
    """(the element's deflection, contact side +1/-1/0) behind a play of half-width `half`
    centred on the rig's zero, for an elastic element: its own restoring force keeps the
    contact closed after a reversal of the motion, so the gap opens only where the force
    reverses (about zero deflection)."""
    side = np.where(np.abs(z) > half, np.sign(z), 0.0)
    return np.where(side != 0, z - side * half, 0.0), side


def _elastic_backlash(damper, values, g, aux):
    return _behind_play(damper, values, g, "elastic_play", dead_zone)


def _rubber_friction(damper, values, g, aux):
    """A Jenkins element (a spring to a slip contact) in parallel with the law: its force
    F_s (z - P(z)) / delta, with P the play operator of half-width delta = F_s / k_j (the
    slip travel), in its periodic steady state: k_j (z - y) while it sticks (y the contact's
    position), +-F_s once it slips."""
    force = _p(values, "slip_force")
    travel = np.asarray(values["slip_travel"], dtype=float)
    out = None
    for u in np.unique(travel):
        idx = np.flatnonzero(travel == u)
        y, _ = play_operator(g.z, u)
        shape = (g.z - y) / max(u, 1e-12)               # -1..1: the contact's force share
        if out is None:
            out = np.empty((travel.size,) + g.z.shape)
        out[idx] = shape[None]
    return damper(g) + force * out


def _inertia(damper, values, g, aux):
    return damper(g) + _p(values, "moving_mass") * aux["acc"][None]


def _stiffness(damper, values, g, aux):
    # about the rig's zero, not each cycle's mean: a per-cycle mean would let the term
    # fit each recording's own offset, which no stiffness does
    return damper(g) + _p(values, "k_extra") * g.z[None]


def _viscous(damper, values, g, aux):
    return damper(g) + _p(values, "c_extra") * g.v[None]


def _rate(damper, values, g, aux):
    c, q = _p(values, "c_rate"), _p(values, "q_rate")
    v = g.v[None]
    return damper(g) + c * np.sign(v) * np.abs(v) ** q


def _warmup(damper, values, g, aux):
    drift = _p(values, "drift_per_experiment")
    return damper(g) * (1.0 - drift * aux["order"][None, :, None])


def _grid(name: str, points: Callable[[Mapping[str, float]], list[float]]):
    return lambda scales: [{name: float(x)} for x in points(scales)]


EFFECTS: dict[str, Effect] = {e.name: e for e in (
    Effect("breakaway",
           "stick-slip / breakaway at reversal: a stiction contact re-established at each "
           "reversal whose slip force fades exponentially with the travel since",
           "a force overshoot just after each reversal, in the stroke direction, decaying "
           "over a travel independent of frequency and stroke",
           (Param("breakaway_force", "N", 1.0, 0.0, scaled(5.0, force=1),
                  doc="static excess at reversal"),
            Param("breakaway_distance", "m", 1e-3, scaled(5e-3, amp_min=1),
                  scaled(4.0, amp_max=1), doc="travel over which the excess fades")),
           _breakaway, linear=("breakaway_force",),
           grid=_grid("breakaway_distance",
                      lambda s: np.geomspace(0.02 * s["amp_min"], 0.8 * s["amp_max"], 10)),
           families=("strut_damper",), neutral={"breakaway_force": 0.0},
           notes=(f"contact stiffness held at {BREAKAWAY_STIFFNESS:g} N/m (sub-sample)",)),
    Effect("backlash",
           "backlash: free play between the rig's motion and the damper, a dead zone at "
           "reversal where the damper transmits no force",
           "after each reversal the damper force stays away for a fixed travel: the "
           "residual is minus the hysteretic force over the first part of each stroke",
           (Param("backlash_play", "m", 1e-4, 0.0, scaled(2.0, amp_min=1),
                  doc="total free travel (within the smallest stroke)"),),
           _backlash,
           grid=_grid("backlash_play", lambda s: np.geomspace(0.01, 0.5, 12) * s["amp_min"]),
           families=("strut_damper",), neutral={"backlash_play": 0.0}),
    Effect("elastic_backlash",
           "backlash ahead of an elastic element (the bushing rig's shaft and the bushing's "
           "sleeve): a dead zone of total width `elastic_play` about the neutral, where the "
           "element's force reverses; after a reversal of the motion its own restoring "
           "force keeps the contact closed",
           "the force vanishes over a band of deflection about zero in both directions and "
           "the curve beyond is shifted by half the play: a residual even in the rate, odd "
           "in the deflection, largest just outside the band",
           (Param("elastic_play", "rad", 1e-3, 0.0, 0.1, doc="total free angle"),),
           _elastic_backlash,
           grid=_grid("elastic_play", lambda s: np.geomspace(0.01, 0.5, 12) * s["amp_min"]),
           families=("bushing",), neutral={"elastic_play": 0.0},
           notes=("centred on the rig's zero angle",)),
    Effect("rubber_friction",
           "rate-independent friction in the rubber (filler friction, the Berg and Jenkins "
           "elements of rubber-isolator models): a spring to a slip contact in parallel with "
           "the law, stiff until the force reaches slip_force, which it then holds",
           "a hysteresis the same at every frequency: a force step of 2 slip_force at each "
           "reversal rounded over the slip travel, largest relative to the elastic force in "
           "the smallest strokes (the loop's area grows with the stroke, not the rate)",
           (Param("slip_force", "N", 0.0, 0.0, 1e4, doc="force at which the contact slips"),
            Param("slip_travel", "m", 1e-5, 1e-8, 5e-3,
                  doc="slip_force over the contact stiffness (half the travel from a "
                      "reversal to slipping the other way)")),
           _rubber_friction, linear=("slip_force",),
           grid=_grid("slip_travel", lambda s: np.geomspace(0.005, 0.8, 12) * s["amp_min"]),
           families=("foot",), neutral={"slip_force": 0.0},
           notes=("foot only: the strut laws are friction laws already, and the bushing rig "
                  "sweeps at one rate, where friction and the laws' own hysteresis are one",)),
    Effect("inertia",
           "moving-mass inertia: a mass on the load cell's sensing side, F + m zddot",
           "a residual in phase with the acceleration (minus the displacement at a "
           "sinusoid), growing with frequency squared",
           (Param("moving_mass", "kg", 0.0, 0.0, 50.0, doc="moving mass (a mass is positive)"),),
           _inertia, linear=("moving_mass",), families=("strut_damper", "foot"),
           notes=("not on the bushing static rig: a constant-rate sweep has no acceleration "
                  "but at its reversal kinks",)),
    Effect("missing_stiffness",
           "a missing linear stiffness, k z",
           "a residual in phase with the displacement, even in the rate, with one "
           "coefficient for every experiment",
           (Param("k_extra", "N/m", 0.0, -1e7, 1e7, doc="missing stiffness"),),
           _stiffness, linear=("k_extra",),
           notes=("not identifiable beside a linear stiffness of the model or rig (the "
                  "strut spring, the foot's k0 / k_z, the bushing's K): flagged, never "
                  "accepted",)),
    Effect("missing_viscous",
           "a missing linear viscous term, c zdot",
           "a residual in phase with the rate, growing with frequency times stroke, with one "
           "coefficient for every experiment",
           (Param("c_extra", "N s/m", 0.0, 0.0, 1e5,
                  doc="missing viscous coefficient (dissipative: >= 0)"),),
           _viscous, linear=("c_extra",), families=("strut_damper", "foot"),
           notes=("not on the bushing static rig: at one sweep rate a viscous term cannot be "
                  "told from dry friction, and the rig does not measure damping (Sec. 4.2)",
                  "foot: not identifiable beside the foot law's own c0 / c_z (flagged)")),
    Effect("rate_dependence",
           "rate dependence: a force c sign(zdot) |zdot|^q, q < 1 (shear-thinning grease, "
           "friction rising with sliding speed)",
           "a residual odd in the rate, rising steeply at low speed and flattening at high "
           "speed, larger in the faster experiments",
           (Param("c_rate", "N (s/m)^q", 0.0, 0.0, 1e5,
                  doc="rate coefficient (a force rising with the rate: >= 0)"),
            Param("q_rate", "1", 0.5, 0.05, 0.95, doc="rate exponent")),
           _rate, linear=("c_rate",),
           grid=_grid("q_rate", lambda s: [0.15, 0.3, 0.45, 0.6, 0.75, 0.9]),
           families=("strut_damper",),
           notes=("not on the foot: a rubber foot's rate dependence is viscoelastic (the "
                  "Maxwell branch); a power-law sliding term has no mechanism on the "
                  "vertical foot rig",)),
    Effect("warmup",
           "warm-up drift: the component's force falls (or rises) steadily over the "
           "recording sequence, a factor 1 - d j on the law for the j-th recording",
           "the fitted force level of each experiment trends with its position in the "
           "recording sequence, whatever its frequency and amplitude",
           (Param("drift_per_experiment", "1", 0.0, -0.5, 0.5,
                  doc="relative force change per recording in the sequence"),),
           _warmup, linear=("drift_per_experiment",)),
    # the effects of real dampers (issues 18 and 24): effects_contact, _friction, _rig
    *CONTACT_EFFECTS, *FRICTION_EFFECTS, *RIG_EFFECTS,
)}

# machine level (issue 9): on a validation's residual, not a fit's; built in
# washlab.machine.loop.candidates and run by `washlab loop --recording`
MACHINE_CANDIDATES: dict[str, str] = {
    "housing_mode": "a flexible housing mode (the paper's suspected cause of the foot-force "
                    "resonance near 800 rpm): machine level, candidate housing_mode",
    "unbalance": "an extra or misplaced unbalance: machine level, candidate extra_unbalance",
    "sensor_error": "a sensor gain, crosstalk or delay error: machine level, candidates "
                    "sensor_gain, sensor_crosstalk, sensor_delay",
}


def compose(first: Effect | None, then: Effect) -> Effect:
    """`then` applied on top of the law already augmented by `first` (None: the base law):
    how a second effect joins an accepted one. An effect that steps the base law itself
    (`Effect.steps_base_law`: a contact gap between the rod and the damper) cannot act on
    a law another effect has changed; it goes inside the other instead (a servo lag then
    delays the rod that closes the gap, a fixture mode filters the force the gap passes),
    which is also where it sits physically: between the rig and the damper."""
    if first is None:
        return then
    if first.steps_base_law and then.steps_base_law:
        raise ModelInputError(f"effects {first.name} and {then.name} both step the base law: "
                              f"they cannot be composed")

    def apply(damper, values, g, aux):
        if then.steps_base_law:
            return first.apply(lambda g2, v2=None: then.apply(
                damper, values if v2 is None else v2, g2, aux), values, g, aux)

        def inner(gg, vals=None):
            v = values if vals is None else vals
            return first.apply(lambda g2, v2=None: damper(g2, v if v2 is None else v2),
                               v, gg, aux)
        return then.apply(inner, values, g, aux)

    return Effect(f"{first.name}+{then.name}", f"{first.description}; {then.description}",
                  then.signature, first.params + then.params, apply,
                  linear=first.linear + then.linear, grid=then.grid,
                  families=tuple(f for f in then.families if f in first.families),
                  notes=first.notes + then.notes, neutral={**first.neutral, **then.neutral},
                  steps_base_law=first.steps_base_law or then.steps_base_law)


def get_effect(name: str) -> Effect:
    return lookup(EFFECTS, name, "candidate effect", "effects")


def effects_for(family: str) -> list[Effect]:
    """The candidates that apply to a component family, registry order."""
    return [e for e in EFFECTS.values() if family in e.families]


def describe(effect: Effect) -> dict[str, Any]:
    return {"name": effect.name, "description": effect.description,
            "signature": effect.signature,
            "params": {p.name: {"unit": p.unit, "lower": _bound(p.lower),
                                "upper": _bound(p.upper), "doc": p.doc}
                       for p in effect.params},
            "notes": list(effect.notes)}


def _bound(b) -> float | str:
    """A bound as a number, or a scaled one in words ("2 amp_min")."""
    return float(b) if isinstance(b, (int, float)) else str(b)
