"""Standard short characterisation tests of a friction damper on a servo-hydraulic rig
(test helper, not a test module).

Written apart from washlab's own laws and virtual lab: the specimen and its rig are one
small ODE of their own, integrated here, so the force washlab averages carries what a real
friction-damper test shows and no washlab law describes:

- the actuator follows its command with a transport lag (`lag`, s) and holds it (a stiff
  position servo; the displacement is the actuator's LVDT), its stroke wandering by
  `servo_jitter` from period to period;
- a fixture (spring `k1`, damper `c1`, mass `m1`: a mode at `fixture_hz`, with a play of
  `gap` in its joint) carries the force from the actuator to the damper's rod and piston,
  which the friction acts on; the damper's body stands on the load cell;
- the friction is set-valued (Moreau time stepping): the piston sticks while the force on
  it stays below the static level and slides against a Stribeck curve from the static
  level `static_ratio` x `friction` down to the kinetic `friction`, larger by `asymmetry`
  in compression. After each reversal the piston sticks, breaks away and the fixture mode
  rings; at low sliding speed the light rod sticks and slips again and again (chatter:
  the load cell's samples jump up and down);
- the friction level of each stroke varies at random (`stroke_scatter`, 1 sigma, relative:
  the surface state), as real friction does by about a percent;
- a command of `periods` periods with cosine ramps over `ramp_periods` at each end, and
  `lead` s at rest before and after;
- sensor drift (`drift_x` of the amplitude, `drift_f` of the friction, over the record)
  and white sensor noise (`noise_x` of the stroke amplitude, `noise_f` of the friction).

All forces and stiffnesses scale with `friction`, so the same test exists at 20 N and at
20 kN. `record()` returns SI signals and the truth of the steady part: the steady periods
of the measured displacement are those of the command's plateau, `lag` later.
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

INCH, KIP = 0.0254, 4448.2216152605


@dataclass(frozen=True)
class FrictionTest:
    friction: float = 1e3            # N, kinetic friction level
    frequency: float = 1.0           # Hz
    amplitude: float = 10e-3         # m, half the stroke
    rate: float = 1000.0             # Hz, sampling
    periods: int = 7                 # of the command, ramps included
    ramp_periods: int = 2            # cosine ramp at each end
    lead: float = 0.2                # s at rest before and after
    lag: float = 0.03                # s, the actuator's transport lag
    static_ratio: float = 1.3        # static over kinetic friction (the breakaway)
    asymmetry: float = 1.25          # friction in compression over that in extension
    viscous: float = 0.5             # s/m: c_v = viscous * friction
    stroke_scatter: float = 0.01     # relative, per stroke
    fixture_hz: float = 20.0         # the fixture mode that rings after a reversal
    fixture_zeta: float = 0.04
    fixture_deflection: float = 1e-3     # m, friction / k1
    gap: float = 0.0                 # m, backlash in the fixture's joint (total play)
    chatter: float = 0.03            # relative size of the asperities' stick-slip jumps
    chatter_velocity: float = 0.05   # m/s: they chatter while sliding slower than this
    chatter_ms: float = 1.5          # mean time between two jumps, ms
    servo_jitter: float = 1e-3       # relative wander of the actuator's stroke, per period
    drift_x: float = 0.0             # the LVDT's drift over the record, of the amplitude
    drift_f: float = 0.0             # the load cell's drift over the record, of the friction
    noise_x: float = 2e-4            # of the amplitude
    noise_f: float = 2e-3            # of the friction
    substeps: int = 10               # integration steps per sample
    seed: int = 0

    def with_(self, **kw) -> "FrictionTest":
        return replace(self, **kw)


def command(test: FrictionTest, t: np.ndarray) -> np.ndarray:
    """The actuator's stroke: periods of a sine, cosine-ramped at both ends, its amplitude
    wandering smoothly by `servo_jitter` (1 sigma) from period to period."""
    s = (t - test.lead) * test.frequency
    n, r = test.periods, test.ramp_periods
    up = np.clip(s / r, 0.0, 1.0)
    down = np.clip((n - s) / r, 0.0, 1.0)
    env = 0.5 - 0.5 * np.cos(np.pi * np.minimum(up, down))
    knots = 1.0 + test.servo_jitter * np.random.default_rng(test.seed + 7).standard_normal(n + 3)
    wander = np.interp(s, np.arange(-1, n + 2) + 0.5, knots)
    return np.where((s >= 0) & (s <= n), test.amplitude * env * wander * np.sin(2 * np.pi * s),
                    0.0)


def record(test: FrictionTest) -> dict:
    """Simulate the test: SI displacement and force as sampled, and the steady truth.

    The actuator drives the damper's rod through a fixture (spring k1, damper c1, mass m1:
    the fixture mode); the damper's body stands on the load cell, which reads the force
    the rod's piston passes to the body: the friction (set-valued, Moreau's time
    stepping: the piston sticks while the force on it stays below the static level) and
    the viscous part. After each reversal the piston sticks, breaks away, the fixture
    rings and, where it rings faster than the drive moves, sticks and slips again."""
    rng = np.random.default_rng(test.seed)
    duration = 2 * test.lead + test.periods / test.frequency
    n_samples = int(np.ceil(duration * test.rate))
    h = 1.0 / (test.rate * test.substeps)
    tt = np.arange(n_samples * test.substeps) * h
    xa = command(test, tt - test.lag)
    va = np.gradient(xa, h)
    F = test.friction
    k1 = F / test.fixture_deflection
    m1 = k1 / (2 * np.pi * test.fixture_hz) ** 2
    c1 = 2 * test.fixture_zeta * np.sqrt(k1 * m1)
    cv = test.viscous * F
    # the friction level of each stroke (from one reversal of the command to the next) ...
    strokes = 2 * test.periods + 4
    level = F * (1.0 + test.stroke_scatter * rng.standard_normal(strokes))
    stroke_of = np.clip(np.floor(2 * (tt - test.lag - test.lead) * test.frequency + 0.5)
                        .astype(int) + 1, 0, strokes - 1)
    # ... and the asperities' chatter: a level that jumps up and down at random instants
    flips = rng.random(tt.size) < h / (test.chatter_ms * 1e-3)
    sign = np.where(np.cumsum(flips) % 2, 1.0, -1.0)
    chatter = 1.0 + test.chatter * sign
    y = v = 0.0
    half_gap = test.gap / 2
    cell = np.empty(tt.size)
    for k in range(tt.size):
        stretch = xa[k] - y
        if abs(stretch) <= half_gap:                  # across the play: nothing transmitted
            spring = 0.0
        else:
            stretch -= half_gap if stretch > 0 else -half_gap
            spring = k1 * stretch + c1 * (va[k] - v)
        push = spring - cv * v
        free = v + h * push / m1
        lvl = level[stroke_of[k]] * (test.asymmetry if free > 0 else 1.0)
        if v == 0.0:
            limit = test.static_ratio * lvl
        elif abs(v) < test.chatter_velocity:
            limit = lvl * chatter[k]
        else:
            limit = lvl
        if abs(free) * m1 / h <= limit:
            new = 0.0
        else:
            new = free - h * limit / m1 * (1.0 if free > 0 else -1.0)
        cell[k] = m1 * (free - new) / h + cv * v      # friction impulse rate + viscous
        v = new
        y += h * v
    force = cell[test.substeps - 1::test.substeps]
    t = np.arange(n_samples) / test.rate
    x = command(test, t - test.lag)
    u = t / t[-1]
    x_meas = x + test.amplitude * (test.drift_x * (0.3 * u + 0.7 * u ** 2)
                                   + test.noise_x * rng.standard_normal(n_samples))
    f_meas = force + F * (test.drift_f * u + test.noise_f * rng.standard_normal(n_samples))
    first = test.lead + test.lag + test.ramp_periods / test.frequency
    steady = test.periods - 2 * test.ramp_periods
    return {"t": t, "x": x_meas, "f": f_meas, "x_true": x, "f_true": force,
            "rate": test.rate, "frequency": test.frequency, "amplitude": test.amplitude,
            "steady_start": first, "steady_stop": first + steady / test.frequency,
            "steady_periods": steady}


# ------------------------------------------------------------- a foreign lab's files

# name, unit, SI per unit: another lab's CSV columns with a TOML sidecar
LAYOUTS = {
    "inch_kip": {"x": ("Stroke", "in", INCH), "f": ("Axial Load", "kip", KIP),
                 "freq": "Freq", "amp": ("Amp", "in", INCH)},
    "kN_um": {"x": ("Weg", "um", 1e-6), "f": ("Kraft", "kN", 1e3),
              "freq": "Frequenz", "amp": ("Amplitude", "mm", 1e-3)},
}


def write_csv(path: Path, rec: dict, layout: str) -> Path:
    """The record as the lab's CSV with a TOML sidecar (its units and conditions)."""
    lab = LAYOUTS[layout]
    (xn, xu, xs), (fn, fu, fs) = lab["x"], lab["f"]
    an, au, as_ = lab["amp"]
    table = np.column_stack([rec["x"] / xs, rec["f"] / fs])
    with open(path, "w", encoding="utf-8") as fh:
        fh.write(f"{xn},{fn}\n")
        np.savetxt(fh, table, delimiter=",", fmt="%.9g")
    Path(str(path) + ".toml").write_text(
        f'sample_rate = {rec["rate"]}\n[units]\n"{xn}" = "{xu}"\n"{fn}" = "{fu}"\n'
        f'[conditions]\n{lab["freq"]} = {rec["frequency"]!r}\n'
        f'{an} = {rec["amplitude"] / as_!r}\nPart = "FD-10"\n', encoding="utf-8")
    return path


def channel_map(layout: str) -> str:
    """The lab's channel map onto washlab's strut rig."""
    lab = LAYOUTS[layout]
    return (f'rig = "strut"\n\n[signals.displacement]\nchannel = "{lab["x"][0]}"\n\n'
            f'[signals.force]\nchannel = "{lab["f"][0]}"\n\n[conditions]\n'
            f'excitation_frequency = {{ property = "{lab["freq"]}", unit = "Hz" }}\n'
            f'excitation_amplitude = {{ property = "{lab["amp"][0]}", unit = "{lab["amp"][1]}" }}\n'
            f'specimen = {{ property = "Part" }}\n')
