"""Excitations as a real rig runs them: imposed displacement with its exact derivatives.

- `Periodic`: the dynamic rigs (foot, strut). An optional preload ramp and hold (the foot
  rig first compresses the foot to its preload, then holds it while the relaxation
  settles), then a smooth ramp-in of the amplitude over a few periods, a steady
  part of many periods, a ramp-out, and a final hold. The phase of the sine starts at the
  beginning of the ramp-in.
- `Sweep`: the bushing static rig, a slow triangular angle sweep at a constant rate,
  0 -> +A -> -A -> 0, repeated.

Both return `Kinematics`: time, position, velocity and acceleration sampled at the rig's
rate (velocity and acceleration analytic, so inertia effects need no numerical
differentiation), plus the schedule (when the steady part starts and ends).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class Kinematics:
    t: np.ndarray        # s
    x: np.ndarray        # m or rad
    v: np.ndarray        # m/s or rad/s
    a: np.ndarray        # m/s^2 or rad/s^2
    schedule: dict = field(default_factory=dict)   # named times (s) of the phases

    @property
    def dt(self) -> float:
        return float(self.t[1] - self.t[0])


def _ramp(u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Smooth ramp 0 -> 1 on u in [0, 1], u - sin(2 pi u) / (2 pi): value, d/du, d2/du2.

    Its slope and curvature vanish at both ends, so displacement, velocity and
    acceleration stay continuous (an inertia effect sees no acceleration step)."""
    uc = np.clip(u, 0.0, 1.0)
    inside = (u > 0.0) & (u < 1.0)
    e = uc - np.sin(2.0 * np.pi * uc) / (2.0 * np.pi)
    de = np.where(inside, 1.0 - np.cos(2.0 * np.pi * uc), 0.0)
    dde = np.where(inside, 2.0 * np.pi * np.sin(2.0 * np.pi * uc), 0.0)
    return e, de, dde


@dataclass(frozen=True)
class Periodic:
    """A sine of `amplitude` (half the stroke) at `frequency` around `offset`."""

    frequency: float             # Hz
    amplitude: float             # m
    steady_periods: int
    ramp_in_periods: int = 3
    ramp_out_periods: int = 3
    offset: float = 0.0          # m, static position of the oscillation (foot preload)
    preload_time: float = 0.0    # s, smooth ramp from 0 to `offset` before the hold
    hold_before: float = 0.0     # s, at `offset` before the ramp-in
    hold_after: float = 0.0      # s, at `offset` after the ramp-out

    def __post_init__(self) -> None:
        if self.frequency <= 0 or self.amplitude < 0 or self.steady_periods < 1:
            raise ValueError(f"excitation needs frequency > 0, amplitude >= 0 and at least "
                             f"one steady period (got {self.frequency} Hz, {self.amplitude} m, "
                             f"{self.steady_periods} periods)")

    @property
    def period(self) -> float:
        return 1.0 / self.frequency

    def schedule(self) -> dict[str, float]:
        t_osc = self.preload_time + self.hold_before
        t_steady = t_osc + self.ramp_in_periods * self.period
        t_ramp_out = t_steady + self.steady_periods * self.period
        t_end_osc = t_ramp_out + self.ramp_out_periods * self.period
        return {"oscillation_start": t_osc, "steady_start": t_steady,
                "steady_end": t_ramp_out, "oscillation_end": t_end_osc,
                "end": t_end_osc + self.hold_after}

    def sample(self, rate: float) -> Kinematics:
        sch = self.schedule()
        n = int(round(sch["end"] * rate))
        t = np.arange(n) / rate
        # amplitude envelope: ramp-in, steady, ramp-out
        tau = t - sch["oscillation_start"]
        t_in = self.ramp_in_periods * self.period
        t_out = self.ramp_out_periods * self.period
        up, dup, ddup = _ramp(tau / t_in) if t_in > 0 else (np.where(tau >= 0, 1.0, 0.0), 0 * t, 0 * t)
        rem = (sch["oscillation_end"] - t)
        dn, ddn, dddn = _ramp(rem / t_out) if t_out > 0 else (np.where(rem > 0, 1.0, 0.0), 0 * t, 0 * t)
        # envelope e = up * dn; dn is a function of (end - t), so its time derivative flips sign
        s_in = 1.0 / t_in if t_in > 0 else 0.0
        s_out = 1.0 / t_out if t_out > 0 else 0.0
        e = up * dn
        de = dup * s_in * dn - up * ddn * s_out
        dde = (ddup * s_in ** 2 * dn - 2.0 * dup * s_in * ddn * s_out + up * dddn * s_out ** 2)
        w = 2.0 * np.pi * self.frequency
        active = (tau >= 0) & (rem > 0)
        sn, cs = np.sin(w * tau), np.cos(w * tau)
        A = self.amplitude
        x_osc = np.where(active, A * e * sn, 0.0)
        v_osc = np.where(active, A * (de * sn + e * w * cs), 0.0)
        a_osc = np.where(active, A * (dde * sn + 2.0 * de * w * cs - e * w ** 2 * sn), 0.0)
        # static part: preload ramp then hold
        if self.preload_time > 0:
            p, dp, ddp = _ramp(t / self.preload_time)
            s_p = 1.0 / self.preload_time
            x_st, v_st, a_st = self.offset * p, self.offset * dp * s_p, self.offset * ddp * s_p ** 2
        else:
            x_st, v_st, a_st = np.full(n, self.offset), np.zeros(n), np.zeros(n)
        return Kinematics(t, x_st + x_osc, v_st + v_osc, a_st + a_osc, sch)


@dataclass(frozen=True)
class Sweep:
    """A triangular sweep 0 -> +A -> -A -> 0 at a constant `rate`, `cycles` times."""

    amplitude: float             # rad
    rate: float                  # rad/s
    cycles: int = 3
    hold: float = 1.0            # s at zero before and after

    def __post_init__(self) -> None:
        if self.amplitude <= 0 or self.rate <= 0 or self.cycles < 1:
            raise ValueError(f"sweep needs amplitude > 0, rate > 0 and at least one cycle "
                             f"(got {self.amplitude} rad, {self.rate} rad/s, {self.cycles})")

    @property
    def period(self) -> float:
        return 4.0 * self.amplitude / self.rate

    def schedule(self) -> dict[str, float]:
        end_sweep = self.hold + self.cycles * self.period
        return {"oscillation_start": self.hold, "steady_start": self.hold,
                "steady_end": end_sweep, "oscillation_end": end_sweep,
                "end": end_sweep + self.hold}

    def sample(self, rate: float) -> Kinematics:
        sch = self.schedule()
        n = int(round(sch["end"] * rate))
        t = np.arange(n) / rate
        phase = (t - self.hold) / self.period
        active = (phase >= 0) & (phase < self.cycles)
        u = np.mod(phase, 1.0)
        # triangle starting at 0 going up: 0 -> 1 at u=1/4, -> -1 at 3/4, -> 0 at 1
        tri = np.where(u < 0.25, 4 * u, np.where(u < 0.75, 2 - 4 * u, 4 * u - 4))
        slope = np.where((u < 0.25) | (u >= 0.75), 1.0, -1.0)
        x = np.where(active, self.amplitude * tri, 0.0)
        v = np.where(active, self.rate * slope, 0.0)
        return Kinematics(t, x, v, np.zeros(n), sch)
