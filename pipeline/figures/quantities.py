"""What a component rig measures, as its figures label it: the quantity and the unit a
reader expects (mm and deg, not m and rad), read from the rig's canonical signals
(washlab.rigs.canonical) so that a bushing's axes say angle and torque."""
from __future__ import annotations

import math
from dataclasses import dataclass

from washlab.rigs.canonical import rig as rig_spec
from washlab.rigs.signals.averaging import RIG_SIGNALS

# SI unit -> (display unit, factor from SI)
DISPLAY_UNITS = {"m": ("mm", 1e3), "rad": ("deg", 180.0 / math.pi), "N": ("N", 1.0),
                 "N m": ("N m", 1.0)}


@dataclass(frozen=True)
class Quantity:
    """One measured quantity as a figure shows it."""

    name: str       # "angle", "torque", "displacement", "force"
    unit: str       # display unit
    scale: float    # display value = scale * SI value

    @property
    def label(self) -> str:
        return f"{self.name} [{self.unit}]"


def rig_quantities(rig: str) -> tuple[Quantity, Quantity]:
    """(deformation, force) that the rig called `rig` excites and measures (foot, strut:
    displacement and force; bushing: angle and torque)."""
    if rig not in RIG_SIGNALS:
        raise KeyError(f"rig '{rig}' is not a periodically excited component rig; "
                       f"those are: {', '.join(RIG_SIGNALS)}")
    spec = rig_spec(rig)
    return tuple(_quantity(spec.signal(name)) for name in RIG_SIGNALS[rig])


def _quantity(signal) -> Quantity:
    unit, scale = DISPLAY_UNITS.get(signal.unit, (signal.unit, 1.0))
    return Quantity(signal.name, unit, scale)
