"""The foot and bushing rigs' effects at the "fixture" hook (`effects.EFFECTS`): what lies
between the actuator and the specimen, or between the specimen and the load cell.

Each maps the actuator's motion onto what the load cell reads,
`specimen(law, x, v, dt) -> (specimen displacement, force or torque)`, `law` being the
truth specimen (truth.FootTruth or truth.BushingTruth). One fixture-hook effect at a time.
"""
from __future__ import annotations

import numpy as np

from washlab.rigs.virtual.strut_effects import Backlash


class FixtureResonance:
    """A fixture mass m on a fixture stiffness k_f (natural frequency f_n with the
    specimen removed, damping ratio zeta) between the actuator and the foot.

    The laser looks at the actuator plate; the foot sees the fixture mass position z:
    m z'' = k_f (x - z) + c_f (x' - z') - F_foot(z, z'), integrated with `substeps`
    symplectic-Euler steps per sample, the actuator interpolated linearly. The load cell
    under the foot reads F_foot."""

    def __init__(self, mass: float, natural_frequency: float, damping_ratio: float,
                 substeps: float):
        self.m = mass
        w = 2.0 * np.pi * natural_frequency
        self.k = mass * w ** 2
        self.c = 2.0 * damping_ratio * mass * w
        self.substeps = int(substeps)

    def specimen(self, law, x: np.ndarray, v: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """(foot compression z, foot force) for the actuator motion x, v."""
        n = self.substeps
        h = dt / n
        k, c, m = self.k, self.c, self.m
        xs, vs = x.tolist(), v.tolist()
        stepper = law.stepper(h, xs[0])
        z, zd = xs[0], vs[0]
        z_out, f_out = np.empty(x.size), np.empty(x.size)
        force = float(law.elastic_force(z))
        # start in static equilibrium of fixture + foot at x[0]
        z -= force / k
        fractions = [j / n for j in range(1, n + 1)]
        step = stepper.step
        for i in range(x.size):
            x0, x1 = (xs[i - 1], xs[i]) if i else (xs[0], xs[0])
            v0, v1 = (vs[i - 1], vs[i]) if i else (vs[0], vs[0])
            dx, dv = x1 - x0, v1 - v0
            for s in fractions:
                acc = (k * (x0 + dx * s - z) + c * (v0 + dv * s - zd) - force) / m
                zd += h * acc
                z += h * zd
                force = step(z, zd)
            z_out[i], f_out[i] = z, force
        return z_out, f_out


def law_output(law, x: np.ndarray, v: np.ndarray, dt: float) -> np.ndarray:
    """The truth specimen's force (foot) or torque (bushing) for the path x, v."""
    torque = getattr(law, "torque", None)
    return torque(x, v, dt) if torque is not None else law.force(x, v, dt)


class PlateInertia:
    """The foot rig built with its load cell on the actuator: the plate (and adapter) that
    presses the foot sits between the load cell and the foot, so the load cell reads the
    foot force plus m times the imposed acceleration (central differences of the imposed
    rate: at 200 Hz and 10 kHz, 0.3 % below the exact acceleration)."""

    def __init__(self, mass: float):
        self.mass = mass

    def specimen(self, law, x: np.ndarray, v: np.ndarray, dt: float):
        return x, law_output(law, x, v, dt) + self.mass * np.gradient(v, dt)


class RubberWarmUp:
    """The rubber specimen warms while the rig runs (heat from the actuator and the
    specimen's own hysteresis, lumped as a constant heating rate, no cooling between the
    recordings of a quick series): T = heating_rate x running time, counted over the
    rig's recordings in order. The whole rubber force (elastic, preload included, and
    dissipative) scales by 1 - softening_coefficient T. The rig imposes the displacement
    (the foot's preload compression is set once, cold), so a warm foot carries less."""

    def __init__(self, heating_rate: float, softening_coefficient: float):
        self.rate, self.alpha = heating_rate, softening_coefficient
        self.elapsed = 0.0            # s of rig running time before this recording

    def specimen(self, law, x: np.ndarray, v: np.ndarray, dt: float):
        t = self.elapsed + np.arange(x.size) * dt
        self.elapsed += x.size * dt
        scale = np.maximum(0.1, 1.0 - self.alpha * self.rate * t)
        return x, scale * law_output(law, x, v, dt)


class SleevePlay:
    """Free play of total width `play` (rad) between the bushing rig's drive shaft and the
    bushing's inner sleeve. The bushing's own restoring torque keeps the sleeve pressed
    against the shaft after a reversal of the sweep, so the contact opens only where the
    torque reverses: the sleeve rests at the bushing's neutral (zero angle) while the
    shaft crosses the gap, and the rig reads no torque there. The neutral's small offset
    by the rubber's hysteresis (about `hysteresis` x the progression angle) is neglected."""

    def __init__(self, play: float):
        self.half = 0.5 * play

    def specimen(self, law, x: np.ndarray, v: np.ndarray, dt: float):
        engaged = np.abs(x) > self.half
        side = np.where(engaged, np.sign(x), 0.0)
        y = np.where(engaged, x - side * self.half, 0.0)
        torque = law_output(law, y, np.where(engaged, v, 0.0), dt)
        return y, Backlash.transmitted(torque, side)     # the shaft, like the piston, only pushes
