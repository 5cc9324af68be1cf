"""A foreign lab's machine-rig recording chain, written independently of rigs/virtual.

The "true machine response" is a washlab simulation archive (canonical SI signals at its
own rate, starting at rest at t = 0 with the scenario). This module puts it through
another lab's recording chain and writes what that lab's DAQ would: a TDMS file with its
own group and channel names, its own units (forces kN or lbf, accelerations m/s^2, Hall
displacement in inch, motor speed in rad/s), its own sign conventions, its own sample
rate, sensor noise, a drift on the Hall displacement, a force offset, single-sample spikes,
a lead-in before the motor starts, and its own tachometer: another pulse count per
revolution, a low-passed edge with noise, a duty cycle of its own, missing and doubled
pulses. `foreign_map` writes the channel map that lab would hand over with the file.

Nothing here imports rigs/virtual; only the scenario's speed profile (the exact drum
angle, machine.scenarios) and the archive reader are shared with washlab.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

G = 9.80665
INCH = 0.0254
LBF = 4.4482216152605
KN = 1000.0

# the lab's channel names (German labels) and how each canonical signal is recorded:
# (channel, unit_string, factor from SI to the unit, sign of the lab's convention)
CHANNELS = {
    "force_LF": ("Kraft VL", "kN", 1 / KN, -1.0),     # the lab's cells read tension positive
    "force_LB": ("Kraft HL", "kN", 1 / KN, -1.0),
    "force_RF": ("Kraft VR", "kN", 1 / KN, -1.0),
    "force_RB": ("Kraft HR", "kN", 1 / KN, -1.0),
    "acc_a1z": ("B1 z", "m/s^2", 1.0, 1.0),
    "acc_a2y": ("B2 y", "m/s^2", 1.0, -1.0),            # mounted facing the other way
    "acc_a3x": ("B3 x", "m/s^2", 1.0, 1.0),
    "acc_a3y": ("B3 y", "m/s^2", 1.0, 1.0),
    "acc_a3z": ("B3 z", "m/s^2", 1.0, 1.0),
    "disp_x": ("Hall X", "in", 1 / INCH, -1.0),          # x axis towards the back
    "disp_y": ("Hall Y", "in", 1 / INCH, 1.0),
    "disp_z": ("Hall Z", "in", 1 / INCH, 1.0),
    "motor_speed": ("Drehzahl", "rad/s", 1.0, 1.0),
}
TACHO_CHANNEL = ("Impulse", "V")
GROUP = "Prüfstand B"


@dataclass
class Chain:
    """The foreign lab's recording chain (defaults: a clean, well-behaved lab)."""

    rate: float = 2048.0                 # Hz
    lead_in: float = 0.0                 # s recorded at rest before the motor starts
    end: float | None = None             # s of motor time at which the recording stops
    ppr: int = 6                         # tacho pulses per drum revolution
    duty: float = 0.5                    # fraction of a pulse period the sensor is high
    tacho_high: float = 24.0             # V (a 24 V PNP proximity switch)
    tacho_tau: float = 5e-5              # s, first-order rise/fall of the edges
    tacho_noise: float = 0.0             # V rms
    missing_pulses: tuple[int, ...] = () # pulse numbers (from the first) the sensor misses
    bounce_pulses: tuple[int, ...] = ()  # pulses that bounce: a 2nd rising edge just after
    extra_pulses: tuple[float, ...] = () # times (motor time, s) of a spurious short pulse
    noise: dict = field(default_factory=dict)       # signal -> rms in SI
    drift: dict = field(default_factory=dict)       # signal -> SI per second
    offset: dict = field(default_factory=dict)      # signal -> SI offset of the sensor
    spikes: dict = field(default_factory=dict)      # signal -> [(motor time s, SI size)]
    units: dict = field(default_factory=dict)       # signal -> (unit, factor SI->unit)
    seed: int = 0
    vr_volts_per_rad_s: float | None = None   # a variable-reluctance pickup instead (V per rad/s)
    scenario_name: str | None = None     # the file's "Versuch" property (default: the archive's)


def foreign_values(truth, scenario, chain: Chain) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """The lab's raw samples {canonical signal: values in the lab's units and signs}
    (the tacho under "tacho") and the lab's time axis (s from the recording's start)."""
    rng = np.random.default_rng(chain.seed)
    length = truth.signals["disp_x"].duration
    duration = length if chain.end is None else min(chain.end, length)
    n = int(math.floor((chain.lead_in + duration) * chain.rate)) + 1
    t_rec = np.arange(n) / chain.rate
    t_motor = t_rec - chain.lead_in
    out = {}
    for name, (_, unit, factor, sign) in CHANNELS.items():
        sig = truth.signals[name]
        t_sig = sig.t0 + np.arange(sig.values.size) / sig.rate
        si = np.interp(t_motor, t_sig, sig.values)     # held at rest before the start
        si = si + chain.offset.get(name, 0.0) + chain.drift.get(name, 0.0) * t_rec
        if name in chain.noise:
            si = si + chain.noise[name] * rng.normal(size=n)
        for when, size in chain.spikes.get(name, ()):
            si[int(round((when + chain.lead_in) * chain.rate))] += size
        unit, factor = chain.units.get(name, (unit, factor))
        out[name] = sign * si * factor
    if chain.vr_volts_per_rad_s:
        out["tacho"] = variable_reluctance_train(t_motor, scenario, chain.ppr, noise=chain.tacho_noise,
                                                 volts_per_rad_s=chain.vr_volts_per_rad_s, seed=chain.seed)
    else:
        out["tacho"] = tacho_train(t_motor, scenario, chain, rng)
    return out, t_rec


def tacho_train(t_motor: np.ndarray, scenario, chain: Chain, rng) -> np.ndarray:
    """The proximity switch's voltage: high while a tooth passes (duty `chain.duty` of each
    of `chain.ppr` equal pitches), edges low-passed with time constant tacho_tau, noise."""
    rate = chain.rate
    # the drum angle on a fine grid (the edges fall between samples), 16x oversampled
    fine = 16
    tf = t_motor[0] + np.arange(t_motor.size * fine) / (rate * fine)
    phi = np.where(tf > 0.0, scenario.angle(np.clip(tf, 0.0, None)), 0.0)
    pitch = phi * chain.ppr / (2.0 * np.pi) + 0.37        # teeth in pitches, a phase of its own
    number = np.floor(pitch)
    high = (pitch - number) < chain.duty
    first = number[0]
    for k in chain.missing_pulses:
        high &= number != first + k
    for k in chain.bounce_pulses:
        # the contact drops out for a fifth of the pulse, a third into it: two rising edges
        frac = pitch - number
        drop = (number == first + k) & (frac > chain.duty / 3) & (frac < chain.duty * (1 / 3 + 0.2))
        high &= ~drop
    for when in chain.extra_pulses:
        high |= (tf >= when) & (tf < when + 2.0 / rate)   # a 2-sample spurious pulse
    square = chain.tacho_high * high.astype(float)
    # first-order edges, then the DAQ samples every `fine`-th value
    a = math.exp(-1.0 / (rate * fine * chain.tacho_tau)) if chain.tacho_tau > 0 else 0.0
    from scipy.signal import lfilter
    v = lfilter([1.0 - a], [1.0, -a], square)[::fine]
    if chain.tacho_noise:
        v = v + chain.tacho_noise * rng.normal(size=v.size)
    return v


def write_foreign_tdms(path: Path, truth, scenario, chain: Chain) -> Path:
    """The foreign lab's TDMS file of `truth` (a washlab Recording) under `scenario`."""
    from nptdms import ChannelObject, GroupObject, RootObject, TdmsWriter

    values, _ = foreign_values(truth, scenario, chain)
    cond = truth.conditions
    pos = [cond["unbalance_x"], cond["unbalance_y"], cond["unbalance_z"]]
    root = RootObject(properties={
        "Versuch": chain.scenario_name or cond["scenario"], "Prüfling": "WM-B 7",
        "Unwucht Masse": 1000.0 * cond["unbalance_mass"],      # g
        "Unwucht X": 100.0 * pos[0], "Unwucht Y": 100.0 * pos[1], "Unwucht Z": 100.0 * pos[2],  # cm
        "Impulse je Umdrehung": int(chain.ppr)})
    start = np.datetime64("2025-06-03T09:12:30.250000")
    objs = [root, GroupObject(GROUP, properties={"Operator": "lab B"})]
    for name, (channel, unit, _, _) in CHANNELS.items():
        unit = chain.units.get(name, (unit, None))[0]
        objs.append(ChannelObject(GROUP, channel, values[name].astype(np.float64), properties={
            "unit_string": unit, "wf_increment": 1.0 / chain.rate, "wf_start_time": start,
            "wf_start_offset": 0.0}))
    objs.append(ChannelObject(GROUP, TACHO_CHANNEL[0], values["tacho"].astype(np.float64), properties={
        "unit_string": TACHO_CHANNEL[1], "wf_increment": 1.0 / chain.rate, "wf_start_time": start,
        "wf_start_offset": 0.0}))
    path = Path(path)
    with TdmsWriter(str(path)) as w:
        w.write_segment(objs)
    return path


def foreign_map(path: Path, chain: Chain | None = None) -> Path:
    """The channel map lab B hands over (its names, units, signs as negative scales)."""
    chain = chain or Chain()
    lines = ['rig = "machine"', f'group = "{GROUP}"', ""]
    for name, (channel, unit, _, sign) in CHANNELS.items():
        unit = chain.units.get(name, (unit, None))[0]
        lines += [f"[signals.{name}]", f'channel = "{channel}"', f'unit = "{unit}"']
        if sign < 0:
            lines.append("scale = -1.0")
        lines.append("")
    lines += ["[signals.tacho]", f'channel = "{TACHO_CHANNEL[0]}"', f'unit = "{TACHO_CHANNEL[1]}"', "",
              "[conditions]",
              'scenario = { property = "Versuch" }',
              'specimen = { property = "Prüfling" }',
              'unbalance_mass = { property = "Unwucht Masse", unit = "g_mass" }',
              'unbalance_x = { property = "Unwucht X", unit = "cm" }',
              'unbalance_y = { property = "Unwucht Y", unit = "cm" }',
              'unbalance_z = { property = "Unwucht Z", unit = "cm" }',
              'tacho_pulses_per_rev = { property = "Impulse je Umdrehung" }', ""]
    path = Path(path)
    path.write_text("\n".join(lines), encoding="utf-8")
    return path


def true_speed(scenario, t_motor: np.ndarray) -> np.ndarray:
    """The drum speed (rad/s) the scenario prescribes at motor times `t_motor`."""
    return np.where(t_motor > 0.0, scenario.speed(np.clip(t_motor, 0.0, None)), 0.0)


def variable_reluctance_train(t_motor: np.ndarray, scenario, ppr: int, *, volts_per_rad_s: float,
                              noise: float = 0.0, seed: int = 0) -> np.ndarray:
    """A passive variable-reluctance pickup: per tooth one full sine period whose amplitude
    grows with the drum speed (about 0.2 V at 30 rpm to some volts at speed)."""
    phi = np.where(t_motor > 0.0, scenario.angle(np.clip(t_motor, 0.0, None)), 0.0)
    w = true_speed(scenario, t_motor)
    v = volts_per_rad_s * w * np.sin(ppr * phi)
    if noise:
        v = v + noise * np.random.default_rng(seed).normal(size=v.size)
    return v
