"""Impacts between balls, and the step size that resolves them.

Implicit steps of ~1 ms pass through a steel-on-steel impact (contact time ~50-150 us) in
one step and can inject energy. When a neighbour pair overlaps while moving faster than
spec.impact_speed, or closes so fast that a step of this size would reach contact, the
step is redone with the contact time / spec.impact_steps (or half the time to contact, if
longer). Both formulations measure their pairs' gaps and approach speeds in their own
coordinates (`washlab.machine.balancer.balls.AttachedBalancer.recommend_step`,
`washlab.machine.balancer.tree.ImpactStepControl`) and ask `impact_step` for the step.
"""
from __future__ import annotations

import numpy as np

from washlab.machine.balancer.spec import BalancerSpec

# Exudyn redoes a step with the recommended size only if the post-Newton error exceeds
# timeIntegration.discontinuous.iterationTolerance (1 by default)
REDO = 1e3


def contact_time(speed: float, spec: BalancerSpec) -> float:
    """Duration of a Hertz impact of two balls on their tracks at approach `speed` [s].

    t_c = 2.87 (m*^2 / (R* E*^2 v))^(1/5) (Hertz), with m* half the ball's effective mass
    along its track ((I_BB + m R_BB^2) / R_BB^2).
    """
    m_track = (spec.ball_inertia + spec.ball_mass * spec.track_radius**2) / spec.track_radius**2
    m_eff = 0.5 * m_track
    e_star = spec.youngs_modulus / (2.0 * (1.0 - spec.poisson_ratio**2))
    r_star = spec.ball_radius / 2.0
    return 2.87 * (m_eff**2 / (r_star * e_star**2 * max(speed, 1e-9))) ** 0.2


def impact_step(gap: np.ndarray, approach: np.ndarray, h_now: float, spec: BalancerSpec) -> float:
    """The step size that resolves the impacts of the pairs with `gap` [m] (negative:
    overlap) and `approach` speed [m/s] (positive: closing) in a step of size h_now, or -1
    where the step needs no redoing."""
    speed = np.abs(approach)
    # overlapping at speed (an impact under way or just passed through in one step), or
    # closing so fast that the next step of this size would reach contact
    risky = ((gap < 0) & (speed > spec.impact_speed)) | (
        (approach > spec.impact_speed) & (gap < approach * h_now))
    if not risky.any():
        return -1.0
    wanted = np.array([contact_time(v, spec) for v in speed[risky]]) / spec.impact_steps
    ahead = gap[risky] > 0
    wanted[ahead] = np.maximum(wanted[ahead], 0.5 * gap[risky][ahead] / speed[risky][ahead])
    h_rec = float(wanted.min())
    return h_rec if h_now > 1.5 * h_rec else -1.0
