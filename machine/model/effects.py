"""Effects a machine description carries beyond Tables 4-8: the records a machine-level loop adds.

A variant written by the machine-level loop (washlab.machine.loop) carries, besides its
component records, one record per accepted effect: a flexible housing, an extra
unbalance, or an error of one channel's measuring chain. Here they are plain data:

- `EFFECT_KINDS`: what kinds of effect exist, at which level they act ("machine": the
  simulated machine changes; "sensor": one channel's measuring chain), their parameters
  (a `components.params.Param` table: SI unit, bounds), what they act on (`target` keys:
  none for the machine, a channel, or a channel and its source channel), and in words the
  residual they leave and how they change the model;
- `EffectRecord`: one effect of a machine, as the database and a machine file hold it.

Only washlab.machine.loop knows how to search for an effect and how to apply it to a
simulation (washlab.machine.loop.apply); a machine with effects is assembled only after
the loop applied them (`MachineSpec.check_applied`).
"""
from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

from washlab.components.params import Param
from washlab.machine.errors import MachineInputError

LEVELS = ("machine", "sensor")


@dataclass(frozen=True)
class EffectKind:
    """One kind of effect: its level, parameter table, target keys and description."""

    name: str
    level: str                       # "machine" (simulated) or "sensor" (on the signals)
    params: tuple[Param, ...]
    target: tuple[str, ...]          # () the machine; ("channel",); ("channel", "source")
    signature: str                   # the residual it leaves
    augments: str                    # how it changes the model


GAIN = (Param("gain", "1", 1.0, 0.5, 2.0, doc="measured = gain x true"),)
DELAY = (Param("delay", "s", 0.0, -0.02, 0.02, doc="measured(t) = true(t - delay)"),)
CROSSTALK = (Param("coefficient", "1", 0.0, -0.5, 0.5,
                   doc="measured = true + coefficient x (source - its start value)"),)
UNBALANCE = (Param("mass", "kg", 0.1, 0.0, 2.0, doc="extra mass at the declared radius"),
             Param("angle", "rad", 0.0, -math.pi, math.pi,
                   doc="from the declared unbalance, in the direction of rotation"))
HOUSING = (Param("k_c", "N/m", 1e5, 5e3, 5e6, doc="corner stiffness, each of four, in series with the foot"),
           Param("c_c", "N s/m", 200.0, 5.0, 2e4, doc="corner damping, parallel to k_c"))

EFFECT_KINDS: dict[str, EffectKind] = {k.name: k for k in (
    EffectKind(
        "housing_mode", "machine", HOUSING, (),
        "foot forces resonate at a speed where the rigid model has no mode (a narrow peak of "
        "the force envelope residual, order 1), with little change in the tub's P_TC motion",
        "each foot carries the housing through a flexible corner (k_c, c_c in series with the "
        "foot law): the housing's bounce and rocking on its feet come down into the spin range"),
    EffectKind(
        "extra_unbalance", "machine", UNBALANCE, (),
        "the order-1 residual of every channel is one complex multiple of the simulated order-1 "
        "response (all channels scaled and phase-shifted alike, at every speed)",
        "a second unbalance mass in the declared unbalance's plane, at its radius (the scenario's "
        "unbalance becomes their resultant)"),
    EffectKind(
        "sensor_gain", "sensor", GAIN, ("channel",),
        "one channel's residual is proportional to its own simulated signal",
        "the channel's sensor model: measured = gain x true"),
    EffectKind(
        "sensor_delay", "sensor", DELAY, ("channel",),
        "one channel's residual is proportional to its simulated rate, growing with speed "
        "(a phase lag proportional to frequency)",
        "the channel's sensor model: measured(t) = true(t - delay)"),
    EffectKind(
        "sensor_crosstalk", "sensor", CROSSTALK, ("channel", "source"),
        "one channel's residual follows another channel of the same kind",
        "the channel's sensor model: measured = true + coefficient x source channel"),
)}


def effect_kind(name: str) -> EffectKind:
    """The kind `name`; MachineInputError listing the kinds otherwise."""
    kind = EFFECT_KINDS.get(name)
    if kind is None:
        raise MachineInputError(f"unknown machine-level loop effect '{name}'; the effects are: "
                                f"{', '.join(EFFECT_KINDS)}")
    return kind


def target_label(name: str, target: Mapping[str, str]) -> str:
    """The label of an effect on its target: `sensor_gain[force_LF]`, `sensor_crosstalk[a<-b]`."""
    if "source" in target:
        return f"{name}[{target['channel']}<-{target['source']}]"
    if "channel" in target:
        return f"{name}[{target['channel']}]"
    return name


def checked_params(name: str, params: Mapping[str, float],
                   units: Mapping[str, str] | None = None) -> tuple[dict[str, float], dict[str, str]]:
    """(values, SI units) of an effect's parameters, checked against its kind's table
    (names, units, finite, within the bounds); MachineInputError otherwise."""
    kind = effect_kind(name)
    table = {p.name: p for p in kind.params}
    unknown, missing = sorted(set(params) - set(table)), [n for n in table if n not in params]
    if unknown or missing:
        raise MachineInputError("; ".join(([f"unknown parameter(s) {', '.join(unknown)}"] if unknown else [])
                                          + ([f"lacks parameter(s) {', '.join(missing)}"] if missing else []))
                                + f" (its parameters are: {', '.join(table)})")
    values = {}
    for pname, p in table.items():
        v = params[pname]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise MachineInputError(f"parameter {pname}: {v!r} is not a finite number")
        if not p.lower <= float(v) <= p.upper:
            raise MachineInputError(f"parameter {pname} = {v} {p.unit} outside its bounds "
                                    f"[{p.lower}, {p.upper}]")
        if units and pname in units and units[pname] != p.unit:
            raise MachineInputError(f"parameter {pname} in '{units[pname]}', not in its SI unit '{p.unit}'")
        values[pname] = float(v)
    return values, {n: p.unit for n, p in table.items()}


@dataclass(frozen=True)
class EffectRecord:
    """One effect of a machine (SI), as a database record or a machine file's
    [[loop_effect]] entry holds it.

    `extra` is what the loop stored beside the parameters: the round and scores, the
    recording it came from, and for an extra unbalance the extra mass's absolute position
    (`extra_mass_kg`, `extra_position_m` at drum angle 0, the drum `axis`)."""

    effect: str                      # an EFFECT_KINDS name
    level: str                       # "machine" or "sensor"
    target: dict                     # {} or {"channel": ...} or {"channel": ..., "source": ...}
    params: dict                     # SI values
    record_id: int | None = None
    label: str = ""
    extra: dict = field(default_factory=dict)

    def content(self) -> tuple:
        """What two records of one effect share (the record id left out)."""
        return (self.effect, self.level, self.target, self.params, self.label, self.extra)
