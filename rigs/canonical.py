"""Canonical signals of every rig: names, SI units and sign conventions, in one place.

Everything downstream of ingest speaks these names. A lab's own channel names and units
are mapped onto them by a channel map (see `washlab.rigs.formats.channel_map` and
docs/raw-data.md). Conventions (global frame of docs/paper-readings.md: origin at the centre of the
housing bottom plate, z up, drum axis along y, the door at negative y):

- Component rigs measure a deformation and the force the specimen resists it with. Both
  are positive in compression: a positive displacement shortens the specimen, a positive
  force pushes on it. A spring or damper law F(z, zdot) is then used unchanged.
- Foot forces on the machine rig are positive when the foot presses down on its load cell.
- The P_TC displacement is measured from the static rest position, in the global axes.
- Accelerations are in the global axes, gravity removed (what an accelerometer reports).
"""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class SignalSpec:
    name: str
    unit: str          # SI unit, as in washlab.rigs.formats.units
    quantity: str
    convention: str
    required: bool = True


@dataclass(frozen=True)
class RigSpec:
    name: str
    description: str
    signals: tuple[SignalSpec, ...]
    conditions: tuple[str, ...]      # names of the experiment conditions the rig declares

    def signal(self, name: str) -> SignalSpec:
        for spec in self.signals:
            if spec.name == name:
                return spec
        valid = ", ".join(s.name for s in self.signals)
        raise KeyError(f"rig '{self.name}' has no signal '{name}'; its signals are: {valid}")

    @property
    def required(self) -> tuple[str, ...]:
        return tuple(s.name for s in self.signals if s.required)


# Experiment conditions, with the SI unit their values carry after ingest.
CONDITIONS: dict[str, str] = {
    "excitation_frequency": "Hz",     # declared frequency of the periodic excitation
    "excitation_amplitude": "m",      # half the stroke (the paper's "amplitude")
    "preload": "N",                   # static preload force (foot rig)
    "unbalance_mass": "kg",
    "unbalance_x": "m",               # unbalance position in the drum, global axes at rest
    "unbalance_y": "m",
    "unbalance_z": "m",
    "bushing_type": "",               # "upper" or "lower"
    "bushing_axis": "",               # "x'" or "y'"
    "scenario": "",                   # spin scenario name (machine rig)
    "specimen": "",                   # specimen id
    "spring": "",                     # strut rig: the specimen's spring, "none" or strut_spring
    "spring_unloaded_length": "m",    # strut rig: that spring's unloaded length z0
    "spring_length_mid": "m",         # strut rig: its length at the rig's mid position
    "sensor_model": "",
    "sensor_serial": "",
    "tacho_pulses_per_rev": "1",      # tachometer pulses per drum revolution
}

_COMPRESSION = "positive in compression of the specimen"

RIGS: dict[str, RigSpec] = {
    "foot": RigSpec(
        "foot",
        "Foot rig: kinematic vertical compression of one rubber foot around a preload, "
        "5-200 Hz, amplitude up to 0.5 mm, laser displacement (1 um) and force at 10 kHz.",
        (
            SignalSpec("displacement", "m", "foot compression", _COMPRESSION),
            SignalSpec("force", "N", "foot force, preload included", _COMPRESSION),
        ),
        ("excitation_frequency", "excitation_amplitude", "preload", "specimen",
         "sensor_model", "sensor_serial"),
    ),
    "strut": RigSpec(
        "strut",
        "Strut rig: kinematic stroke of one strut (spring and friction damper), 0-30 Hz, "
        "amplitude 0-25 mm, LVDT displacement and load-cell force.",
        (
            SignalSpec("displacement", "m", "strut compression from the rig's mid position",
                       _COMPRESSION),
            SignalSpec("force", "N", "axial strut force", _COMPRESSION),
        ),
        ("excitation_frequency", "excitation_amplitude", "specimen", "spring",
         "spring_unloaded_length", "spring_length_mid", "sensor_model", "sensor_serial"),
    ),
    "bushing": RigSpec(
        "bushing",
        "Bushing static rig: a slow angle sweep of one rubber bushing about one axis.",
        (
            SignalSpec("angle", "rad", "bushing deflection angle", "positive about the axis"),
            SignalSpec("torque", "N m", "restoring torque", "positive resisting a positive angle"),
        ),
        ("bushing_type", "bushing_axis", "specimen", "sensor_model", "sensor_serial"),
    ),
    "machine": RigSpec(
        "machine",
        "Machine rig (Table 1): the whole machine on four load cells during a spin scenario.",
        (
            SignalSpec("force_LF", "N", "vertical force, left front foot", "positive pressing down"),
            SignalSpec("force_LB", "N", "vertical force, left back foot", "positive pressing down"),
            SignalSpec("force_RF", "N", "vertical force, right front foot", "positive pressing down"),
            SignalSpec("force_RB", "N", "vertical force, right back foot", "positive pressing down"),
            SignalSpec("acc_a1z", "m/s^2", "tub top back, vertical", "global z"),
            SignalSpec("acc_a2y", "m/s^2", "tub front right, lateral", "global y"),
            SignalSpec("acc_a3x", "m/s^2", "support part", "global x"),
            SignalSpec("acc_a3y", "m/s^2", "support part", "global y"),
            SignalSpec("acc_a3z", "m/s^2", "support part", "global z"),
            SignalSpec("disp_x", "m", "P_TC displacement (hall sensor)", "global x, from rest"),
            SignalSpec("disp_y", "m", "P_TC displacement (hall sensor)", "global y, from rest"),
            SignalSpec("disp_z", "m", "P_TC displacement (hall sensor)", "global z, from rest"),
            SignalSpec("tacho", "V", "inductive tachometer pulse train on the drive pulley",
                       "raw voltage"),
            SignalSpec("motor_speed", "rad/s", "motor controller drum speed",
                       "positive anticlockwise seen from the front", required=False),
            SignalSpec("unbalance_estimate", "kg", "motor controller unbalance estimate",
                       "mass", required=False),
        ),
        ("scenario", "unbalance_mass", "unbalance_x", "unbalance_y", "unbalance_z",
         "tacho_pulses_per_rev", "specimen"),
    ),
}


def rig(name: str) -> RigSpec:
    """The rig called `name`; KeyError listing the valid rigs if unknown."""
    try:
        return RIGS[name]
    except KeyError:
        raise KeyError(f"unknown rig '{name}'; valid rigs: {', '.join(RIGS)}") from None
