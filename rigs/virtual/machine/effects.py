"""Undeclared effects of the virtual machine rig (the truth side of the machine-level loop).

A machine campaign (data/campaigns/machine_effect_*.toml) may switch on effects in an
`[effects.<name>]` table; `rigs/virtual/machine_rig.generate` applies them, and nothing
in the raw file says so (only the truth manifest does). Each effect acts at one of two
hooks:

- on the truth machine and its spin (`machine(spec, scenario, params, drum_centre)`):
  `housing_corner` (the housing carried by flexible corners, k_c N/m and c_c N s/m in
  series with each foot, washlab.machine.forces.corner) and `extra_unbalance` (a
  second mass, kg, at `angle_deg` from the declared unbalance about the drum axis, in
  the direction of rotation, at the same radius and axial position; the recording still
  declares only the first);
- on the true signals before the sensors (`signals(signals, t, angle, params)`):
  `sensor_gain` (channel x gain), `sensor_delay` (channel seen delay_s late),
  `sensor_crosstalk` (channel + coefficient x source channel) and `hall_pickup` (the
  hall sensor picking up the motor's field: amplitude_m at `order` times the drum angle
  on the displacement channels; the loop's registry has no such candidate).
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from washlab.rigs.errors import RecordingError
from washlab.machine.forces.corner import with_housing_corners
from washlab.machine.parts.spinning import rotation_about


@dataclass(frozen=True)
class TruthEffect:
    name: str
    hook: str                      # "machine" or "signals"
    params: tuple[str, ...]        # required parameter names
    apply: Callable
    doc: str


def _housing(spec, scenario, p, drum_centre):
    return with_housing_corners(spec, float(p["k_c"]), float(p["c_c"]), name=spec.name), scenario


def _extra_unbalance(spec, scenario, p, drum_centre):
    """The declared unbalance plus a second mass in its plane and at its radius: one
    resultant mass at the resultant angle (they spin together)."""

    m1, m2 = scenario.unbalance_mass, float(p["mass"])
    phasor = m1 + m2 * complex(math.cos(math.radians(p["angle_deg"])), math.sin(math.radians(p["angle_deg"])))
    R = np.array(rotation_about(scenario.axis, math.atan2(phasor.imag, phasor.real)))
    pos = drum_centre + R @ (np.asarray(scenario.unbalance_position, float) - drum_centre)
    return spec, dataclasses.replace(scenario, unbalance_mass=abs(phasor), unbalance_position=pos)


def _channel(signals, name):
    if name not in signals:
        raise KeyError(f"no signal '{name}'; the machine rig has {', '.join(signals)}")
    return signals[name]


def _gain(signals, t, angle, p):
    signals[p["channel"]] = _channel(signals, p["channel"]) * float(p["gain"])


def _delay(signals, t, angle, p):
    x = _channel(signals, p["channel"])
    signals[p["channel"]] = np.interp(t - float(p["delay_s"]), t, x)


def _crosstalk(signals, t, angle, p):
    src = _channel(signals, p["source"])
    signals[p["channel"]] = _channel(signals, p["channel"]) + float(p["coefficient"]) * (src - src[0])


def _pickup(signals, t, angle, p):
    for ch in p.get("channels", ["disp_x", "disp_y", "disp_z"]):
        signals[ch] = _channel(signals, ch) + float(p["amplitude_m"]) * np.sin(float(p["order"]) * angle)


EFFECTS = {e.name: e for e in (
    TruthEffect("housing_corner", "machine", ("k_c", "c_c"), _housing,
                "flexible housing corners in series with the feet"),
    TruthEffect("extra_unbalance", "machine", ("mass", "angle_deg"), _extra_unbalance,
                "a second, undeclared unbalance mass in the declared unbalance's plane"),
    TruthEffect("sensor_gain", "signals", ("channel", "gain"), _gain, "a channel's gain error"),
    TruthEffect("sensor_delay", "signals", ("channel", "delay_s"), _delay, "a channel's delay"),
    TruthEffect("sensor_crosstalk", "signals", ("channel", "source", "coefficient"), _crosstalk,
                "a channel picking up another channel's dynamic signal"),
    TruthEffect("hall_pickup", "signals", ("order", "amplitude_m"), _pickup,
                "the hall sensor picking up the motor's field (outside the loop's registry)"),
)}


def check(path, effects: dict) -> dict:
    """The campaign's [effects] table, checked (RecordingError naming the file)."""
    if not isinstance(effects, dict):
        raise RecordingError(path, "[effects] must be a table of effect tables")
    for name, p in effects.items():
        if name not in EFFECTS:
            raise RecordingError(path, f"[effects.{name}]: unknown effect; valid: {', '.join(EFFECTS)}")
        missing = [k for k in EFFECTS[name].params if k not in p]
        if missing:
            raise RecordingError(path, f"[effects.{name}]: missing {', '.join(missing)}")
    return effects


def apply_machine(effects: dict, spec, scenario, drum_centre):
    for name, p in effects.items():
        e = EFFECTS[name]
        if e.hook == "machine":
            spec, scenario = e.apply(spec, scenario, p, np.asarray(drum_centre, float))
    return spec, scenario


def apply_signals(effects: dict, signals: dict, t: np.ndarray, angle: np.ndarray) -> dict:
    out = dict(signals)
    for name, p in effects.items():
        e = EFFECTS[name]
        if e.hook == "signals":
            e.apply(out, t, angle, p)
    return out
