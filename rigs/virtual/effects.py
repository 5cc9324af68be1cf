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
| contact_gap | strut | a gap between rod and piston closed by a damped Hunt-Crossley contact, the piston end massless: the force unloads, stays at zero across the gap, re-engages |
| directional_friction | strut | slip forces and grease term larger one way than the other |
| velocity_weakening | strut | every friction element's slip force weakens with the sliding speed (a Stribeck curve) |
| fixture_mass | strut | the specimen's far end on a fixture mass on the load cell's spring, integrated with the specimen: ringing after reversals |
| servo_lag | strut | the actuator follows the recorded command through a second-order servo |

`EFFECTS[name].build(params)` returns an object used at its hook (see `benches.py`),
defined with the other effects of its rig: rigs/virtual/strut_effects.py (friction,
damper_link, load_cell hooks), fixture_effects.py (the foot and bushing benches' "fixture"
hook, which maps the actuator's motion onto what the load cell reads; one fixture-hook
effect at a time), damper_effects.py (real friction dampers and their rigs: damper_link,
friction, strut_fixture and actuator hooks) and signal_chain_effects.py (crosstalk,
sensor hooks).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from washlab.rigs.errors import RecordingError
from washlab.rigs.virtual.damper_effects import (ContactGap, DirectionalFriction, FixtureMass,
                                                 Servo, VelocityWeakening)
from washlab.rigs.virtual.fixture_effects import FixtureResonance, PlateInertia, RubberWarmUp, SleevePlay
from washlab.rigs.virtual.signal_chain_effects import Crosstalk, Glitches
from washlab.rigs.virtual.strut_effects import Backlash, Breakaway, Inertia, WarmUp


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
    hook: str      # "friction", "damper_link", "load_cell", "fixture", "strut_fixture",
    #                "actuator", "crosstalk", "sensor"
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
    # real friction dampers and their rigs (issues 18, 24): damper_effects.py
    EffectSpec(
        "contact_gap", ("strut",), "damper_link",
        "A gap of total width `gap` between the rod and the piston, closed on either side "
        "by a Hunt-Crossley contact F = stiffness d^1.5 (1 + damping d') of penetration d; "
        "the piston end massless, solved each sample: after a reversal the force unloads "
        "elastically, stays at zero across the gap and re-engages (with the contact's "
        "damping, an overshoot).",
        (EffectParam("gap", "m", 1e-3, 0.0, 0.1, "total free travel"),
         EffectParam("stiffness", "N/m^1.5", 1e9, 1.0, 1e16, "Hertzian contact stiffness"),
         EffectParam("damping", "s/m", 0.5, 0.0, 1e3, "Hunt-Crossley damping")),
        lambda p: ContactGap(p["gap"], p["stiffness"], p["damping"])),
    EffectSpec(
        "directional_friction", ("strut",), "friction",
        "Direction-dependent friction: every friction element slips at (1 + asymmetry) "
        "times its slip force in compression and (1 - asymmetry) times in extension, and "
        "the grease term is scaled the same way by the direction of sliding.",
        (EffectParam("asymmetry", "1", 0.12, -0.9, 0.9, "relative excess in compression"),),
        lambda p: DirectionalFriction(p["asymmetry"])),
    EffectSpec(
        "velocity_weakening", ("strut",), "friction",
        "Velocity-weakening friction: every friction element's slip force is "
        "1 + (ratio - 1) exp(-(v / stribeck_speed)^2) times its kinetic value at the "
        "sliding speed v: static friction `ratio` times the kinetic, falling over the "
        "Stribeck speed.",
        (EffectParam("ratio", "1", 1.6, 1.0, 10.0, "static over kinetic friction"),
         EffectParam("stribeck_speed", "m/s", 6e-3, 1e-6, 10.0, "Stribeck speed")),
        lambda p: VelocityWeakening(p["ratio"], p["stribeck_speed"])),
    EffectSpec(
        "fixture_mass", ("strut",), "strut_fixture",
        "The specimen's far end on a fixture mass resting on the load cell through a "
        "spring and damper (natural_frequency of the mass on that spring, damping_ratio), "
        "integrated with the specimen as one ODE in `substeps` steps per sample; the load "
        "cell reads the spring and damper force: ringing after each reversal.",
        (EffectParam("mass", "kg", 2.0, 1e-3, 1e4, "fixture mass"),
         EffectParam("natural_frequency", "Hz", 40.0, 0.1, 1e4, "of the mass on the load cell"),
         EffectParam("damping_ratio", "1", 0.05, 0.0, 2.0, "of that mode"),
         EffectParam("substeps", "1", 8, 1, 256, "integration steps per sample")),
        lambda p: FixtureMass(p["mass"], p["natural_frequency"], p["damping_ratio"],
                              p["substeps"])),
    EffectSpec(
        "servo_lag", ("strut",), "actuator",
        "The actuator follows the recorded displacement command through a second-order "
        "servo (natural_frequency, damping_ratio); the specimen sees the actuator, the "
        "displacement channel records the command. Low-frequency delay 2 zeta / omega.",
        (EffectParam("natural_frequency", "Hz", 8.0, 0.01, 1e4, "servo bandwidth"),
         EffectParam("damping_ratio", "1", 0.7, 0.01, 5.0, "servo damping")),
        lambda p: Servo(p["natural_frequency"], p["damping_ratio"])),
)}


def effect(name: str, where: str = "") -> EffectSpec:
    try:
        return EFFECTS[name]
    except KeyError:
        raise RecordingError(where or None, f"unknown effect '{name}'; valid effects: "
                             f"{', '.join(EFFECTS)}") from None
