"""The registry of optional effects a campaign can switch on (`[[effects]]` tables).

Each effect is physical: it changes what the rig does or what its sensors see, the way the
named mechanism would. None is on by default; the default campaign is clean. Which effects
were on, with their parameters, goes into the truth manifest only, never into a raw file.

| name | rigs | where it acts |
|---|---|---|
| breakaway | strut | a stiff stiction contact re-established at each velocity reversal, fading with slip: a force overshoot after reversal |
| backlash | strut | free play between the piston and the friction sponge: a dead zone at reversal where the damper transmits no force |
| inertia | strut | a moving mass between the actuator and the load cell's sensing side: the load cell reads F + m zddot |
| warmup | strut | the damper heats with the power it dissipates; friction and grease viscosity fall with temperature over a test |
| fixture_resonance | foot | a lightly damped mode of the fixture between the actuator (where the laser looks) and the foot |
| foot_inertia | foot | the load cell rides on the actuator: the pressing plate's mass sits on its sensing side, it reads F + m zddot |
| foot_warmup, bushing_warmup | foot; bushing | the rubber warms while the rig runs; its whole force (preload included) falls by a coefficient per kelvin |
| bushing_play | bushing | free play between the rig's drive shaft and the bushing's inner sleeve: a dead zone where the torque reverses |
| crosstalk | foot, strut, bushing | multiplexed-ADC ghosting: the force (torque) channel picks up a fraction of the displacement (angle) channel's voltage |
| glitches | foot, strut, bushing | interference spikes: isolated samples of the force (torque) channel jump by a fraction of full scale |

`EFFECTS[name].build(params)` returns an object used at its hook (see `benches.py`). The
"fixture" hook (foot and bushing benches) maps the actuator's motion onto what the load
cell reads, `specimen(law, x, v, dt) -> (specimen displacement, force or torque)`; one
fixture-hook effect at a time.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from washlab.rigs.formats import units
from washlab.rigs.errors import RecordingError


@dataclass(frozen=True)
class EffectParam:
    name: str
    unit: str
    default: float
    lower: float
    upper: float
    doc: str


@dataclass(frozen=True)
class EffectSpec:
    name: str
    rigs: tuple[str, ...]
    hook: str      # "friction", "damper_link", "load_cell", "fixture", "crosstalk", "sensor"
    doc: str
    params: tuple[EffectParam, ...]
    build: Callable[[dict[str, float]], Any]

    def resolve(self, given: dict[str, Any], where: str) -> dict[str, float]:
        """Defaults overridden by `given`; unknown names or values out of range refused."""
        names = {p.name for p in self.params}
        unknown = sorted(set(given) - names)
        if unknown:
            raise RecordingError(where, f"effect '{self.name}' has no parameter(s) "
                                 f"{', '.join(unknown)}; its parameters are: "
                                 f"{', '.join(p.name for p in self.params)}")
        out = {}
        for p in self.params:
            value = float(given.get(p.name, p.default))
            if not p.lower <= value <= p.upper:
                raise RecordingError(where, f"effect '{self.name}': {p.name} = {value} {p.unit} "
                                     f"outside [{p.lower}, {p.upper}]")
            out[p.name] = value
        return out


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


# ---------------------------------------------------------------- fixture resonance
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


def _law_output(law, x: np.ndarray, v: np.ndarray, dt: float) -> np.ndarray:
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
        return x, _law_output(law, x, v, dt) + self.mass * np.gradient(v, dt)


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
        return x, scale * _law_output(law, x, v, dt)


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
        torque = _law_output(law, y, np.where(engaged, v, 0.0), dt)
        return y, np.where(side > 0, np.maximum(torque, 0.0),
                           np.where(side < 0, np.minimum(torque, 0.0), 0.0))


# ---------------------------------------------------------------- crosstalk
class Crosstalk:
    """The force channel reads V_F + fraction V_x: a fraction of the displacement channel's
    voltage (each channel scaled to +-10 V at its full scale) leaks into it."""

    def __init__(self, fraction: float):
        self.fraction = fraction

    def mix(self, force: np.ndarray, force_full_scale: float, displacement: np.ndarray,
            displacement_full_scale: float) -> np.ndarray:
        return force + self.fraction * force_full_scale * displacement / displacement_full_scale


# ---------------------------------------------------------------- glitches
class Glitches:
    """Electromagnetic interference on the load-cell cable: isolated samples of the force
    (torque) channel jump by +-size x full scale, at `rate` per second on average (a
    Poisson process); the ADC still clips and quantises them."""

    def __init__(self, rate: float, size: float):
        self.rate, self.size = rate, size

    def apply(self, raw: np.ndarray, sensor, sample_rate: float,
              rng: np.random.Generator) -> tuple[np.ndarray, list[int]]:
        n = int(rng.poisson(self.rate * raw.size / sample_rate))
        where = np.sort(rng.choice(raw.size, size=min(n, raw.size), replace=False))
        fs = float(units.from_si(np.array(sensor.full_scale), sensor.unit))
        out = raw.copy()
        out[where] = np.clip(out[where] + rng.choice([-1.0, 1.0], where.size) * self.size * fs,
                             -fs, fs)
        lsb = 2.0 * fs / 2 ** sensor.adc_bits
        out[where] = np.round(out[where] / lsb) * lsb
        return out, where.tolist()


EFFECTS: dict[str, EffectSpec] = {spec.name: spec for spec in (
    EffectSpec(
        "breakaway", ("strut",), "friction",
        "Damper breakaway at velocity reversal: a stiff stiction contact of slip force "
        "peak_force, re-established at each reversal, fading with its own slip over "
        "slip_distance. Gives the overshoot after reversal the paper mentions (Sec. 3.1).",
        (EffectParam("peak_force", "N", 10.0, 0.0, 200.0, "static excess over kinetic friction"),
         EffectParam("stiffness", "N/m", 4e5, 1e3, 1e8, "of the resting contact"),
         EffectParam("slip_distance", "m", 1e-3, 1e-6, 1e-2, "slip over which it fades")),
        lambda p: Breakaway(p["peak_force"], p["stiffness"], p["slip_distance"])),
    EffectSpec(
        "backlash", ("strut",), "damper_link",
        "Free play between piston and friction sponge: a dead zone of total width `play` "
        "at each reversal where the damper transmits no force (the spring still does).",
        (EffectParam("play", "m", 0.6e-3, 0.0, 5e-3, "total free travel"),),
        lambda p: Backlash(p["play"])),
    EffectSpec(
        "inertia", ("strut",), "load_cell",
        "Moving mass (clevis, adapter, rod end) between actuator and specimen on the load "
        "cell's sensing side: the load cell reads F + m zddot, growing with frequency "
        "squared.",
        (EffectParam("mass", "kg", 0.5, 0.0, 20.0, "moving mass"),),
        lambda p: Inertia(p["mass"])),
    EffectSpec(
        "warmup", ("strut",), "friction",
        "Warm-up of the damper over a test series: C dT/dt = P - T/R from the dissipated "
        "power P, carried from one recording to the next (cooling in the gaps); slip "
        "forces fall by friction_coefficient and the grease term by viscous_coefficient "
        "per kelvin.",
        (EffectParam("heat_capacity", "J/K", 15.0, 1.0, 1e4, "sponge and grease"),
         EffectParam("thermal_resistance", "K/W", 3.0, 0.01, 100.0, "to ambient"),
         EffectParam("friction_coefficient", "1/K", 0.015, 0.0, 0.1, "relative slip-force loss"),
         EffectParam("viscous_coefficient", "1/K", 0.025, 0.0, 0.1, "relative grease-term loss")),
        lambda p: WarmUp(p["heat_capacity"], p["thermal_resistance"],
                         p["friction_coefficient"], p["viscous_coefficient"])),
    EffectSpec(
        "fixture_resonance", ("foot",), "fixture",
        "A lightly damped fixture mode between the actuator (laser target) and the foot; "
        "near and above natural_frequency / 3 the laser no longer sees the foot's "
        "compression.",
        (EffectParam("mass", "kg", 10.0, 0.01, 100.0, "fixture and moving plate"),
         EffectParam("natural_frequency", "Hz", 600.0, 50.0, 5000.0, "fixture alone on its stiffness"),
         EffectParam("damping_ratio", "1", 0.02, 0.0, 1.0, "of the fixture mode"),
         EffectParam("substeps", "1", 16, 4, 64, "integration steps per sample")),
        lambda p: FixtureResonance(p["mass"], p["natural_frequency"], p["damping_ratio"],
                                   p["substeps"])),
    EffectSpec(
        "foot_inertia", ("foot",), "fixture",
        "The foot rig with its load cell on the actuator: the pressing plate's mass is on "
        "the load cell's sensing side, which reads F_foot + m zddot (grows with frequency "
        "squared: 1 kg at 200 Hz and 0.05 mm is 79 N).",
        (EffectParam("mass", "kg", 1.0, 0.0, 20.0, "plate and adapter below the load cell"),),
        lambda p: PlateInertia(p["mass"])),
    *(EffectSpec(
        f"{rig}_warmup", (rig,), "fixture",
        f"The {rig}'s rubber warms at heating_rate per second of rig running time over a "
        "series (no cooling between recordings); its whole force falls by "
        "softening_coefficient per kelvin.",
        (EffectParam("heating_rate", "K/s", 0.5 if rig == "foot" else 0.05, 0.0, 10.0,
                     "while the rig runs"),
         EffectParam("softening_coefficient", "1/K", 0.005, -0.1, 0.1,
                     "relative force loss per kelvin")),
        lambda p: RubberWarmUp(p["heating_rate"], p["softening_coefficient"]))
      for rig in ("foot", "bushing")),
    EffectSpec(
        "bushing_play", ("bushing",), "fixture",
        "Free play of total width `play` between the bushing rig's shaft and the bushing's "
        "inner sleeve: a dead zone where the torque reverses (around zero angle), not at "
        "the sweep's reversal, since the rubber keeps the sleeve pressed on the shaft.",
        (EffectParam("play", "rad", 0.5 * np.pi / 180.0, 0.0, 0.1, "total free angle"),),
        lambda p: SleevePlay(p["play"])),
    EffectSpec(
        "crosstalk", ("foot", "strut", "bushing"), "crosstalk",
        "Multiplexed-ADC ghosting: the force (torque) channel carries `fraction` of the "
        "displacement (angle) channel's voltage.",
        (EffectParam("fraction", "1", 0.01, -0.1, 0.1, "voltage fraction"),),
        lambda p: Crosstalk(p["fraction"])),
    EffectSpec(
        "glitches", ("foot", "strut", "bushing"), "sensor",
        "Interference spikes: isolated samples of the force (torque) channel jump by "
        "+-size of the full scale, `rate` times per second on average.",
        (EffectParam("rate", "1/s", 0.5, 0.0, 1000.0, "mean spikes per second"),
         EffectParam("size", "1", 0.05, 0.0, 1.0, "spike height / full scale")),
        lambda p: Glitches(p["rate"], p["size"])),
)}


def effect(name: str, where: str = "") -> EffectSpec:
    try:
        return EFFECTS[name]
    except KeyError:
        raise RecordingError(where or None, f"unknown effect '{name}'; valid effects: "
                             f"{', '.join(EFFECTS)}") from None
