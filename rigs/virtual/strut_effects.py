"""The strut rig's effects (`effects.EFFECTS`): at the damper's friction, at the link
between piston and friction sponge, and at the load cell.

- friction hook: `Breakaway` (stiction re-established at each reversal) and `WarmUp` (the
  damper heats with the power it dissipates), each a `truth.FrictionModifier`;
- damper_link hook: `Backlash` (free play between the piston and the sponge);
- load_cell hook: `Inertia` (a moving mass on the load cell's sensing side).
"""
from __future__ import annotations

import numpy as np


# ---------------------------------------------------------------- friction modifiers
class Breakaway:
    """Static friction at velocity reversal: a stiction contact in parallel with the
    distributed friction, a stiff Jenkins element of slip force `peak_force` while the
    contact rests. Once it slips, its slip force fades as exp(-s / slip_distance) with its
    own slip s (the state of a rate-and-state law), leaving the kinetic friction to the
    other elements; a reversal of the imposed motion, where the contact comes to rest,
    re-establishes it. The force peaks just after each reversal, then falls back.

    It adds one element to the damper's (`elements`); the friction integration puts it
    last, after the distributed-friction elements."""

    def __init__(self, peak_force: float, stiffness: float, slip_distance: float):
        self.peak_force, self.stiffness = peak_force, stiffness
        self.slip_distance = slip_distance

    def elements(self) -> tuple[np.ndarray, np.ndarray]:
        return np.array([self.stiffness]), np.array([self.peak_force])

    def reset(self, n_elements: int) -> None:
        self._scale = np.ones(n_elements)
        self._slipped = 0.0
        self._direction = 0.0

    def friction_scale(self, stuck, slip, dx: float) -> np.ndarray:
        if dx != 0.0:
            direction = 1.0 if dx > 0 else -1.0
            if direction != self._direction:     # a reversal or the start from rest
                self._slipped = 0.0
                self._direction = direction
        self._slipped += float(slip[-1])
        self._scale[-1] = np.exp(-self._slipped / self.slip_distance)
        return self._scale

    def viscous_scale(self) -> float:
        return 1.0

    def dissipate(self, power: float, dt: float) -> None:
        pass


class WarmUp:
    """Lumped thermal model of the damper: C dT/dt = P - T/R (T above ambient); slip
    forces scale by 1 - alpha_f T and the grease term by 1 - alpha_v T. The temperature
    carries over from one recording to the next; `rest` cools it over a pause."""

    def __init__(self, heat_capacity: float, thermal_resistance: float,
                 friction_coefficient: float, viscous_coefficient: float):
        self.C, self.R = heat_capacity, thermal_resistance
        self.alpha_f, self.alpha_v = friction_coefficient, viscous_coefficient
        self.temperature = 0.0

    def reset(self, n_elements: int) -> None:
        self.start_temperature = self.temperature

    def rest(self, seconds: float) -> None:
        self.temperature *= float(np.exp(-seconds / (self.R * self.C)))

    def friction_scale(self, stuck, slip, dx) -> float:
        return max(0.1, 1.0 - self.alpha_f * self.temperature)

    def viscous_scale(self) -> float:
        return max(0.1, 1.0 - self.alpha_v * self.temperature)

    def dissipate(self, power: float, dt: float) -> None:
        self.temperature += dt * (power - self.temperature / self.R) / self.C


# ---------------------------------------------------------------- damper link (backlash)
class Backlash:
    """Free play of total width `play` between the piston and the friction sponge.

    The sponge follows the piston through a play operator; while the piston crosses the
    gap the sponge stands still and, pushed by nothing, transmits no force (friction and
    grease forces both act on the sponge). Re-engaged from the other side, the piston can
    only push, so the transmitted force is the damper force where it has the sign of the
    push and zero until the sponge's stuck elements have unloaded."""

    def __init__(self, play: float):
        self.half = 0.5 * play

    def sponge(self, x: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(sponge position, sponge velocity, contact side: +1 pushing, -1 pulling, 0 gap)."""
        y = np.empty_like(x)
        side = np.zeros(x.size)
        pos = x[0]
        for i, xi in enumerate(x):
            if xi - pos > self.half:
                pos, side[i] = xi - self.half, 1.0
            elif pos - xi > self.half:
                pos, side[i] = xi + self.half, -1.0
            y[i] = pos
        return y, np.where(side != 0, v, 0.0), side

    @staticmethod
    def transmitted(force: np.ndarray, side: np.ndarray) -> np.ndarray:
        return np.where(side > 0, np.maximum(force, 0.0),
                        np.where(side < 0, np.minimum(force, 0.0), 0.0))


# ---------------------------------------------------------------- load cell (inertia)
class Inertia:
    """Mass between the actuator and the specimen on the load cell's sensing side: the
    load cell reads the specimen force plus m times the imposed acceleration."""

    def __init__(self, mass: float):
        self.mass = mass

    def load_cell(self, force: np.ndarray, acceleration: np.ndarray) -> np.ndarray:
        return force + self.mass * acceleration
