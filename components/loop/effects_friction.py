"""Friction effects of real dampers that the paper's laws lack (issues 18 and 24): a
friction level that differs by direction, and friction that weakens with sliding speed
(Stribeck), statically or through a bristle state (LuGre type).

Each is a law `f(damper, values, g, aux) -> (B, M, N)` composed onto the base law, as the
candidates of `washlab.components.loop.effects`:

- `asymmetric_friction`: F (1 + a sgn F): the damper carries (1 + a) times its force
  when it pushes and (1 - a) times when it pulls. A constant asymmetry of a friction
  plateau alone is a force offset (which the rig's offset already has); what tells it
  apart is that it scales with the force: where the force is small (after a reversal,
  across a gap) the offset is not there.
- `stribeck`: F + sgn(v) dF exp(-(|v| / v_s)^2): a breakaway excess dF at rest that
  falls towards the Coulomb level as the sliding speed passes v_s (Armstrong-Helouvry's
  Gaussian Stribeck curve). After a reversal it decays over the travel the speed takes to
  pass v_s, which grows with the stroke and falls with the frequency: unlike
  `breakaway`, whose excess decays over one travel in every experiment.
- `lugre`: the same excess carried by a bristle of presliding travel d_p: its deflection
  w (in units of d_p) follows dw/dy = (1 - sgn(dy) w / phi(v)) / d_p with
  phi = exp(-(|v| / v_s)^2), the force dF w. The bristle unloads elastically after a
  reversal instead of jumping, and tends to the static curve where it slides.
"""
from __future__ import annotations

import numpy as np

from washlab.components.loop.effect_base import Effect, batched, grid_of, grid_product
from washlab.components.params import Param, scaled


def asymmetric_friction(damper, values, g, aux):
    f = damper(g)
    return f + batched(values, "friction_asymmetry") * np.abs(f)


def stribeck_shape(v: np.ndarray, v_s: np.ndarray) -> np.ndarray:
    """exp(-(|v| / v_s)^2): 1 at rest, falling past the Stribeck speed v_s (m/s)."""
    return np.exp(-(np.abs(v) / np.maximum(v_s, 1e-300)) ** 2)


def stribeck(damper, values, g, aux):
    v = g.v[None]
    excess = batched(values, "stribeck_force")
    return damper(g) + excess * np.sign(v) * stribeck_shape(v, batched(values, "stribeck_speed"))


def bristle(z: np.ndarray, v: np.ndarray, v_s: np.ndarray, travel: np.ndarray,
            periods: int = 2) -> np.ndarray:
    """The bristle deflection w (units of its presliding travel, |w| <= 1) over periodic
    paths z (M, N) with rates v (M, N), for speeds v_s and travels (B,): (B, M, N). Each
    step is the exact solution of dw/dy = (1 - s w / phi) / d_p for a straight increment
    at the sample's phi, with s the increment's sign."""
    vs, d = (np.asarray(a, dtype=float)[:, None] for a in (v_s, travel))
    B, (M, N) = vs.shape[0], z.shape
    w = np.zeros((B, M))
    out = np.empty((B, M, N))
    into = z - np.roll(z, 1, axis=1)                   # the step into each sample, wrapping
    for rep in range(periods):
        for i in range(N):
            step = into[:, i]
            phi = stribeck_shape(v[None, :, i], vs)
            w_ss = np.sign(step)[None] * phi
            w = w_ss + (w - w_ss) * np.exp(-np.abs(step)[None] / (d * np.maximum(phi, 1e-12)))
            if rep == periods - 1:
                out[:, :, i] = w
    return out


def lugre(damper, values, g, aux):
    w = bristle(g.z, g.v, np.asarray(values["bristle_speed"], float),
                np.asarray(values["bristle_travel"], float))
    return damper(g) + batched(values, "bristle_force") * w


def _speeds(s):
    return np.geomspace(0.005, 0.5, 8) * s["v_max"]


FRICTION_EFFECTS = (
    Effect("asymmetric_friction",
           "direction-dependent friction: the damper carries (1 + a) times its force when "
           "it pushes and (1 - a) times when it pulls (a sealing lip or sponge pressed "
           "harder one way)",
           "a residual even in the rate that follows the magnitude of the damper force: "
           "a level difference between the strokes that vanishes where the force does "
           "(after reversals, across a gap)",
           (Param("friction_asymmetry", "1", 0.0, -0.9, 0.9,
                  doc="relative force excess pushing (negative: pulling)"),),
           asymmetric_friction, linear=("friction_asymmetry",),
           families=("strut_damper",), neutral={"friction_asymmetry": 0.0},
           notes=("a constant asymmetry of a pure friction plateau is a force offset, which "
                  "the rig's offset already has: flagged not identifiable there",)),
    Effect("stribeck",
           "velocity-weakening friction (Stribeck): a breakaway excess stribeck_force at rest "
           "falling towards the Coulomb level as the sliding speed passes stribeck_speed, "
           "sgn(v) dF exp(-(|v| / v_s)^2)",
           "a force excess in the stroke direction just after each reversal, decaying over "
           "the travel the speed takes to pass v_s: longer at larger strokes, shorter at "
           "higher frequencies; the friction level falls with the frequency",
           (Param("stribeck_force", "N", 0.0, 0.0, scaled(5.0, force=1),
                  doc="excess of the static over the Coulomb friction"),
            Param("stribeck_speed", "m/s", 1e-2, scaled(1e-4, v_min=1), scaled(2.0, v_max=1),
                  doc="sliding speed over which the excess falls (Stribeck speed)")),
           stribeck, linear=("stribeck_force",), grid=grid_of("stribeck_speed", _speeds),
           families=("strut_damper",), neutral={"stribeck_force": 0.0}),
    Effect("lugre",
           "velocity-weakening friction through a bristle state (LuGre type): the Stribeck "
           "excess carried by a bristle of presliding travel bristle_travel, which unloads "
           "elastically after a reversal and slides at the static curve",
           "as stribeck, with the excess rising over a presliding travel after each "
           "reversal instead of at once",
           (Param("bristle_force", "N", 0.0, 0.0, scaled(5.0, force=1),
                  doc="excess of the static over the Coulomb friction"),
            Param("bristle_speed", "m/s", 1e-2, scaled(1e-4, v_min=1), scaled(2.0, v_max=1),
                  doc="Stribeck speed"),
            Param("bristle_travel", "m", 1e-4, scaled(1e-5, amp_min=1), scaled(1.0, amp_min=1),
                  doc="presliding travel of the bristle (its force over its stiffness)")),
           lugre, linear=("bristle_force",),
           grid=grid_product(bristle_speed=lambda s: np.geomspace(0.005, 0.5, 5) * s["v_max"],
                             bristle_travel=lambda s: np.geomspace(1e-3, 1e-1, 3) * s["amp_min"]),
           families=("strut_damper",), neutral={"bristle_force": 0.0}),
)
