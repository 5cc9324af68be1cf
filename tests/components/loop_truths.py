"""Truth mechanisms for the loop's evidence and coverage tests (test helper, not a test
module): each written here, apart from washlab's laws and candidates, as a different
physical mechanism from the candidate the loop would name for it.

- `gap_damper`: a dry-friction damper (Coulomb plus a dashpot) behind a gap whose faces
  meet through a stiff contact spring, the damper's end massless (it moves only when the
  contact force exceeds the friction), integrated in time (implicit steps, the force
  centred on each phase point). The loop's
  `backlash` candidate is a dead zone ahead of the law instead.
- `through_mode`: the load cell seeing the force through a lightly damped fixture mode
  (periodic steady state, frequency domain): ringing after every quick change of force.
- `mounted_mass`: a fixture mass on a stiff, damped mount, shaken by the rod: its force
  on the load cell (a resonant mount, not a rigid mass m zddot).
- `gas_spring`: a progressive gas spring p A ((L / (L - z))^gamma - 1): a stiffness that
  grows with the stroke, against the candidate's constant k z.
- `eyring_grease`: a grease force F_e asinh(v / v_e) (Eyring's viscosity), against the
  candidate's power law c |v|^q.
- `distributed_slip`: friction in many slip contacts with a spread of slip travels
  (a Masing/Iwan distribution), against the candidate's single Jenkins element.
- `lugre_friction`: the LuGre friction of Canudas de Wit et al. (1995), integrated in
  time: one bristle carries the whole friction (Coulomb level and Stribeck excess), with
  bristle damping and a viscous term. The loop's `lugre` candidate keeps the base law's
  Coulomb jump and steps an undamped bristle carrying only the excess, in space.

`averaged` turns periodic forces into the averaged cycles the loop reads: noise of the
mean of `periods` periods at each phase point, and that spread as the cycle's scatter.
"""
from __future__ import annotations

import numpy as np

from washlab.components.fitting.forward import CycleData


def sine(amp: float, freq: float, n: int, sub: int = 1, phase: float = 0.0
         ) -> tuple[np.ndarray, np.ndarray, float]:
    """(z, zdot, dt) of one period of amp sin(2 pi f t) on n * sub points, the first
    `phase` of a phase step after t = 0 (0.5: the reversals fall between phase points, as
    they do where the averaging's phase origin is not the displacement's own)."""
    t = (np.arange(n * sub) + phase * sub) / (n * sub * freq)
    w = 2 * np.pi * freq
    return amp * np.sin(w * t), amp * w * np.cos(w * t), 1.0 / (n * sub * freq)


def gap_damper(amp: float, freq: float, n: int, *, friction: float, viscous: float,
               gap: float, contact: float, sub: int = 64, periods: int = 3,
               phase: float = 0.0) -> np.ndarray:
    """Force (N) at n phase points of the periodic steady state of a Coulomb-plus-dashpot
    damper (friction N, viscous N s/m) behind a gap (total, m) closed by a contact spring
    (N/m), the rod moving amp sin(2 pi f t) (`sine`'s phase)."""
    z1, zd1, dt = sine(amp, freq, n, sub, phase)
    y, out = 0.0, np.empty(z1.size)
    half = 0.5 * gap
    for _ in range(periods):
        for i, z in enumerate(z1):
            # implicit step of the end's rate u: sliding up needs k (z - y - u dt - h) > F
            u = 0.0
            for side in (1.0, -1.0):
                trial = (contact * (side * (z - y) - half) - friction) / (viscous + contact * dt)
                if trial > 0:
                    u = side * trial
                    break
            y += u * dt
            d = z - y
            force = contact * np.sign(d) * max(abs(d) - half, 0.0)
            out[i] = force
    # a step's force carries the end's rate over that step, half a step late: the mean of
    # the steps either side of a phase point is the force at it (second order; a lag of
    # half a step would read as a negative mass of viscous x step / 2)
    return 0.5 * (out + np.roll(out, -1))[::sub]


def _periodic_response(x: np.ndarray, dt: float, h) -> np.ndarray:
    X = np.fft.rfft(x)
    w = 2 * np.pi * np.fft.rfftfreq(x.size, dt)
    return np.fft.irfft(h(w) * X, x.size)


def through_mode(force: np.ndarray, dt: float, freq_hz: float, zeta: float) -> np.ndarray:
    """The force as a load cell behind a fixture mode (freq_hz, damping ratio zeta) reads
    it, periodic steady state."""
    wn = 2 * np.pi * freq_hz
    return _periodic_response(force, dt, lambda w: wn ** 2 / (wn ** 2 - w ** 2 + 2j * zeta * wn * w))


def mounted_mass(z: np.ndarray, dt: float, mass: float, freq_hz: float, zeta: float) -> np.ndarray:
    """Force (N) a mass (kg) on a mount (mode freq_hz, damping ratio zeta) puts on the
    rod moving z: m xddot, X = (wn^2 + 2 i zeta wn w) / (wn^2 - w^2 + 2 i zeta wn w) Z."""
    wn = 2 * np.pi * freq_hz

    def h(w):
        return -mass * w ** 2 * (wn ** 2 + 2j * zeta * wn * w) / (wn ** 2 - w ** 2 + 2j * zeta * wn * w)
    return _periodic_response(z, dt, h)


def gas_spring(z: np.ndarray, *, pA: float, length: float, gamma: float) -> np.ndarray:
    """Force (N) of a gas spring of charge force pA (N) and gas column length (m),
    compressed by z: pA ((L / (L - z))^gamma - 1); its stiffness at z = 0 is pA gamma / L."""
    return pA * ((length / (length - z)) ** gamma - 1.0)


def eyring_grease(v: np.ndarray, *, force: float, rate: float) -> np.ndarray:
    """Force (N) of a grease film after Eyring: force asinh(v / rate)."""
    return force * np.arcsinh(v / rate)


def distributed_slip(z: np.ndarray, *, total: float, travels: np.ndarray) -> np.ndarray:
    """Force (N) of len(travels) slip contacts in parallel, each a spring to a slider
    slipping at total / len(travels) after a travel (m) of its own, periodic z."""
    share = total / len(travels)
    out = np.zeros(z.size)
    for d in travels:
        k = share / d
        y = z[0]
        for rep in range(2):
            for i, x in enumerate(z):
                f = k * (x - y)
                if f > share:
                    y = x - d
                elif f < -share:
                    y = x + d
                if rep:
                    out[i] += k * (x - y)
    return out


def lugre_friction(amp: float, freq: float, n: int, *, coulomb: float, static: float,
                   stribeck_speed: float, stiffness: float, damping: float, viscous: float,
                   sub: int = 32, periods: int = 3, phase: float = 0.0) -> np.ndarray:
    """Force (N) at n phase points of the periodic steady state of LuGre friction
    (Canudas de Wit, Olsson, Astrom and Lischinsky 1995), the rod moving amp sin(2 pi f t)
    (`sine`'s phase): dzb/dt = v - stiffness abs(v) zb / g(v), g(v) = coulomb +
    (static - coulomb) exp(-(v / stribeck_speed)^2) (N, m/s), force stiffness zb +
    damping dzb/dt + viscous v (stiffness N/m, damping and viscous N s/m).

    Integrated in time on `sub` steps per phase step, each exact for the rate held at the
    step's midpoint; the force is taken at the phase points themselves."""
    w = 2 * np.pi * freq
    h = 1.0 / (n * sub * freq)
    t0 = phase / (n * freq)
    mid = amp * w * np.cos(w * (t0 + (np.arange(n * sub) + 0.5) * h))
    at = amp * w * np.cos(w * (t0 + np.arange(n) * sub * h))

    def g(v):
        return coulomb + (static - coulomb) * np.exp(-(v / stribeck_speed) ** 2)
    rate = stiffness * np.abs(mid) / g(mid)                      # 1/s
    decay = np.exp(-rate * h)
    # (1 - e^-ah) / a, h where a h is tiny (at rest)
    gain = np.where(rate * h > 1e-12, -np.expm1(-rate * h) / np.maximum(rate, 1e-300), h)
    zb, out = 0.0, np.empty(n)
    for _ in range(periods):
        for i in range(n):
            out[i] = zb
            for k in range(i * sub, (i + 1) * sub):
                zb = zb * decay[k] + mid[k] * gain[k]
    dzb = at - stiffness * np.abs(at) * out / g(at)
    return stiffness * out + damping * dzb + viscous * at


def averaged(name: str, z: np.ndarray, force: np.ndarray, freq: float, rng, *,
             noise: float, periods: int = 8, conditions: dict | None = None
             ) -> tuple[CycleData, np.ndarray]:
    """(the averaged cycle, the standard error of its force at each phase point): white
    noise of `noise` (N, per sample) averaged over `periods` periods."""
    sd = noise / np.sqrt(periods)
    f = force + sd * rng.standard_normal(force.size)
    cond = {"excitation_frequency": freq, "excitation_amplitude": 0.5 * np.ptp(z)}
    cond.update(conditions or {})
    return CycleData(name, z, f, 1.0 / (freq * z.size), cond), np.full(z.size, sd)
