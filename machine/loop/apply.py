"""Applying a machine's effects (washlab.machine.model.effects) before it is simulated.

A machine described with effects (a variant the machine-level loop wrote, or its machine
file exported with [[loop_effect]] entries) carries them as records. `applied(spec)` is the
machine to assemble, the machine effects applied:

- housing_mode: every foot carries the housing through a flexible corner
  (washlab.machine.forces.corner.with_housing_corners), so simulate, validate and eigen all
  run the flexible housing;
- extra_unbalance: a point mass on the drum, stored as the loop fitted it (mass, angle from
  the recording's declared unbalance in its direction of rotation) and as an absolute
  position (global, drum angle 0). Any scenario's unbalance becomes the resultant of its
  declared unbalance and the extra mass (`EffectAugmentation.scenario`: the first moment
  about the drum axis kept, at the declared unbalance's radius and axial position; on the
  loop's own recording this is exactly the loop's own augmented scenario). Table 4's
  unbalance body (the standstill linearisation of `washlab eigen`) becomes the same
  resultant.

Sensor effects (gain, delay, crosstalk of one channel's measuring chain) are not the
machine: they are calibration records. `washlab simulate` writes the machine's own signals
without them; validation applies them to the simulated channels before comparing
(`EffectAugmentation.recording`: the forward sensor model, what the rig's chain would have
shown, as the loop compares), never to the measured ones (inverting a delay or crosstalk on
noisy measured data would amplify its noise). The applied spec carries both as its
`augmentation` (`MachineSpec.scenario_with_effects`, `MachineSpec.recording_with_sensors`).
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from types import SimpleNamespace

import numpy as np

from washlab.machine.errors import MachineInputError
from washlab.machine.forces.corner import with_housing_corners
from washlab.machine.loop.candidates import CANDIDATES
from washlab.machine.model.effects import LEVELS
from washlab.machine.model.spec import Body, MachineSpec


def _perp(v: np.ndarray, d: np.ndarray) -> np.ndarray:
    return v - float(v @ d) * d


def resultant_unbalance(centre, axis, mass: float, position, extras) -> tuple[float, np.ndarray]:
    """(mass, position) of one unbalance equivalent to `mass` at `position` plus the extra
    masses `extras` [(m, position)], all global at drum angle 0: the first moment about
    the drum axis (through `centre` along `axis`) kept, at the declared mass's radius and
    axial position (the form the loop fits); with no declared mass, a single extra mass
    as it is."""
    c = np.asarray(centre, float)
    d = np.asarray(axis, float) / np.linalg.norm(axis)
    u = np.asarray(position, float) - c
    moment = float(mass) * _perp(u, d)
    for m_e, r_e in extras:
        moment = moment + float(m_e) * _perp(np.asarray(r_e, float) - c, d)
    radius = float(np.linalg.norm(_perp(u, d)))
    if mass > 0.0 and radius > 0.0:
        size = float(np.linalg.norm(moment))
        if size == 0.0:
            return 0.0, np.asarray(position, float)
        return size / radius, c + float(u @ d) * d + radius * moment / size
    if len(extras) == 1:
        return float(extras[0][0]), np.asarray(extras[0][1], float)
    total = sum(float(m) for m, _ in extras)
    if total <= 0.0:
        return 0.0, np.asarray(position, float)
    first = sum(float(m) * (np.asarray(r, float) - c) for m, r in extras)
    return total, c + first / total


def _extra_masses(effects) -> list[tuple[float, np.ndarray]]:
    return [(float(e.extra["extra_mass_kg"]), np.asarray(e.extra["extra_position_m"], float))
            for e in effects if e.effect == "extra_unbalance"]


def _axis(effects) -> tuple:
    for e in effects:
        if e.effect == "extra_unbalance":
            return tuple(e.extra["axis"])
    return (0.0, -1.0, 0.0)


def _check(e) -> None:
    if e.level not in LEVELS:
        raise MachineInputError(f"loop effect record {e.record_id}: level '{e.level}' is not one of "
                                f"{', '.join(LEVELS)}")
    if e.effect == "extra_unbalance":
        for key in ("extra_mass_kg", "extra_position_m", "axis"):
            if key not in e.extra:
                raise MachineInputError(f"loop effect record {e.record_id} (extra_unbalance) lacks "
                                        f"'{key}' in its extra data")


def applied(spec: MachineSpec) -> MachineSpec:
    """`spec` with its effects applied (module docstring); the same spec when it has none
    or they are applied already."""
    if not spec.effects or spec.augmentation is not None:
        return spec
    for e in spec.effects:
        _check(e)
    out = spec
    for e in spec.effects:
        if e.effect == "housing_mode":
            out = with_housing_corners(out, e.params["k_c"], e.params["c_c"], name=out.name)
    extras = _extra_masses(spec.effects)
    if extras:
        ub = out.bodies["unbalance"]
        m, pos = resultant_unbalance(out.bodies["drum"].com, _axis(spec.effects), ub.mass, ub.com, extras)
        bodies = dict(out.bodies)
        bodies["unbalance"] = Body(ub.name, m, ub.inertia, tuple(float(x) for x in pos), ub.orientation,
                                   f"{ub.source} + the machine-level loop's extra unbalance")
        out = dataclasses.replace(out, bodies=bodies)
    return dataclasses.replace(out, augmentation=EffectAugmentation(spec.name, tuple(spec.effects),
                                                                    tuple(spec.bodies["drum"].com)))


@dataclass(frozen=True)
class EffectAugmentation:
    """What a machine's effects do to a simulation beyond its bodies and components
    (`washlab.machine.model.spec.Augmentation`): the scenario's unbalance joined by the
    extra unbalance, and the sensor effects on the simulated channels."""

    machine: str
    effects: tuple
    drum_centre: tuple

    def scenario(self, scenario):
        """The scenario's unbalance combined with the extra unbalance (unchanged without one)."""
        extras = _extra_masses(self.effects)
        if not extras:
            return scenario
        m, pos = resultant_unbalance(self.drum_centre, scenario.axis, scenario.unbalance_mass,
                                     scenario.unbalance_position, extras)
        return dataclasses.replace(scenario, unbalance_mass=float(m), unbalance_position=np.asarray(pos, float))

    def recording(self, rec):
        """A simulated Recording with the sensor effects applied to its channels (the same
        Recording when there are none)."""
        effects = [e for e in self.effects if e.level == "sensor"]
        if not effects:
            return rec
        names = sorted({c for e in effects for c in e.target.values()})
        missing = [c for c in names if c not in rec.signals]
        if missing:
            raise MachineInputError(f"machine '{self.machine}': its sensor effects act on {', '.join(missing)}, "
                                    "which the simulation does not write")
        rates = {rec.signals[c].rate for c in names}
        n = {rec.signals[c].values.size for c in names}
        if len(rates) != 1 or len(n) != 1:
            raise MachineInputError(f"machine '{self.machine}': the channels of its sensor effects are not on one grid")
        first = rec.signals[names[0]]
        t = first.t0 + np.arange(first.values.size) / first.rate
        new = signals_with_sensors(effects, t, {c: np.asarray(rec.signals[c].values, float) for c in names})
        signals = dict(rec.signals)
        for c in names:
            signals[c] = dataclasses.replace(rec.signals[c], values=new[c])
        return dataclasses.replace(rec, signals=signals)


def signals_with_sensors(effects, t: np.ndarray, signals: dict) -> dict:
    """Simulated signals {channel: values on the grid t} seen through the sensor effects
    (the registry's own sensor models, in the order accepted)."""
    out = dict(signals)
    for e in effects:
        if e.level != "sensor":
            continue
        missing = [c for c in e.target.values() if c not in out]
        if missing:
            raise MachineInputError(f"loop effect {e.label or e.effect} (record {e.record_id}) acts on "
                                    f"{', '.join(missing)}, which the simulation lacks")
        ctx = SimpleNamespace(base=out, pair=SimpleNamespace(t=t))
        out = CANDIDATES[e.effect].apply(ctx, e.params, e.target, sim=out)
    return out
