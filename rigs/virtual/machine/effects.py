"""Undeclared effects of the virtual machine rig (the truth side of the machine-level loop).

A machine campaign (data/campaigns/machine_effect_*.toml) may switch on effects in an
`[effects.<name>]` table; `rigs/virtual/machine_rig.generate` applies them, and nothing
in the raw file says so (only the truth manifest does). Each effect acts at one of two
hooks:

- on the truth machine and its spin (`machine(spec, scenario, params, drum_centre)`):
  `flexible_plate` (the feet under the corners of a flexible bottom plate whose corner
  regions have mass, softer at the front than at the back: rigs/virtual/machine/housing.py,
  a different mechanism from the loop's massless, equal housing corners; the load cells
  then read the feet's own forces) and `extra_unbalance` (a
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
from washlab.machine.parts.spinning import rotation_about
from washlab.rigs.virtual.machine.housing import with_flexible_plate


@dataclass(frozen=True)
class TruthEffect:
    name: str
    hook: str                      # "machine" or "signals"
    params: tuple[str, ...]        # required parameter names
    apply: Callable
    doc: str
    check: Callable | None = None  # params -> what is wrong with their values, or None


def _plate_values(p) -> str | None:
    values = {k: p[k] for k in ("m_plate", "k_front", "k_back", "c_plate")}
    if any(isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v)
           for v in values.values()):
        return "m_plate (kg), k_front, k_back (N/m) and c_plate (N s/m) must be numbers"
    if values["m_plate"] < 0 or values["c_plate"] < 0 or values["k_front"] <= 0 or values["k_back"] <= 0:
        return "m_plate and c_plate must be >= 0, k_front and k_back > 0"
    return None


def _plate(spec, scenario, p, drum_centre):
    return with_flexible_plate(spec, m_plate=float(p["m_plate"]), k_front=float(p["k_front"]),
                               k_back=float(p["k_back"]), c_plate=float(p["c_plate"])), scenario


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
    TruthEffect("flexible_plate", "machine", ("m_plate", "k_front", "k_back", "c_plate"), _plate,
                "the feet under the corners of a flexible bottom plate: corner masses (kg) joined to "
                "the housing by the plate's stiffness (N/m, front and back) and loss (N s/m)",
                _plate_values),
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
        problem = EFFECTS[name].check(p) if EFFECTS[name].check else None
        if problem:
            raise RecordingError(path, f"[effects.{name}]: {problem}")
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
