"""The virtual test benches: foot rig, strut rig, bushing static rig, and the machine
rig's sensor side (`run_machine`, for the truth machine of the validation issue).

Each bench runs one experiment kinematically (the excitation imposes the displacement,
the truth model answers with a force), applies the switched-on effects at their hooks and
passes the result through its sensors. It returns the raw channels and file properties a
LabVIEW rig would store (channel names and units of data/maps/<rig>.toml) and, kept
apart, what the truth manifest needs (drawn offsets and drifts, preload compression).

Sensor chains, per rig (SI). "Rather noisy" force signals (Sec. 4.1): the foot rig's piezo
load cell has 3 N rms noise on a 10 kN range, the laser 0.7 um rms (speckle) on its 1 um
steps.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from washlab.rigs.virtual.fixture_effects import law_output
from washlab.rigs.virtual.signal_chain_effects import Crosstalk
from washlab.rigs.virtual.strut_effects import Backlash, Inertia
from washlab.rigs.virtual.excitation import Kinematics, Periodic, Sweep
from washlab.rigs.virtual.layout import Layout
from washlab.rigs.virtual.sensors import RATES, Sensor, Tachometer
from washlab.rigs.virtual.truth import DEG, BushingTruth, FootTruth, StrutTruth
from washlab.rigs.virtual.writers import RawChannel

GROUP = "Measurement"

SENSORS: dict[str, dict[str, Sensor]] = {
    "foot": {
        "displacement": Sensor("Laser_Displacement", "mm", full_scale=5e-3, resolution=1e-6,
                               noise=0.7e-6, offset=3e-6, drift=0.05e-6,
                               model="laser displacement sensor", serial="LD-1187"),
        "force": Sensor("Load_Cell_Force", "N", full_scale=10_000.0, noise=3.0, offset=2.0,
                        drift=0.05, model="piezo load cell PLC-10k", serial="PZ-20417"),
    },
    "strut": {
        "displacement": Sensor("LVDT", "mm", full_scale=50e-3, noise=5e-6, offset=50e-6,
                               drift=0.2e-6, model="LVDT +-50 mm", serial="LV-5532"),
        "force": Sensor("Load_Cell", "N", full_scale=1_000.0, noise=0.4, offset=0.8,
                        drift=0.005, model="strain-gauge load cell SG-1k", serial="SG-0981"),
    },
    "bushing": {
        "angle": Sensor("Angle", "deg", full_scale=30 * DEG, resolution=0.01 * DEG,
                        offset=0.02 * DEG, model="rotary encoder", serial="RE-3310"),
        "torque": Sensor("Torque", "Nm", full_scale=200.0, noise=0.05, offset=0.2,
                         drift=0.001, model="torque transducer TT-200", serial="TT-7745"),
    },
}


# The machine rig's chains (Table 1, data/maps/machine.toml), for the virtual machine rig
# of the validation issue; the tachometer is `sensors.Tachometer`.
_G = 9.80665
SENSORS["machine"] = {
    **{f"force_{c}": Sensor(f"Fz_{c}", "N", full_scale=2_000.0, noise=0.5, offset=1.0,
                            drift=0.01, model="load cell CTS63100KC35", serial=serial)
       for c, serial in (("LF", "312281"), ("LB", "0205"), ("RF", "313303"), ("RB", "200063"))},
    **{f"acc_{ch}": Sensor(ch, "g", full_scale=50 * _G, noise=0.02, offset=0.05,
                           model=model, serial=serial)
       for ch, model, serial in (("a1z", "B&K4507", "10881"), ("a2y", "B&K4507", "2054257"),
                                 ("a3x", "B&K4508", "1937280"), ("a3y", "B&K4508", "1937280"),
                                 ("a3z", "B&K4508", "1937280"))},
    **{f"disp_{ax}": Sensor(f"PTC_{ax.upper()}", "mm", full_scale=50e-3, noise=20e-6,
                            offset=0.1e-3, drift=0.5e-6, model="hall-effect displacement sensor")
       for ax in "xyz"},
    "motor_speed": Sensor("Motor_Speed", "rpm", full_scale=2_000 * np.pi / 30,
                          resolution=np.pi / 30, model="motor controller AKO"),
    "unbalance_estimate": Sensor("Unbalance_Est", "kg", full_scale=5.0, resolution=0.01,
                                 model="motor controller AKO"),
}


@dataclass
class BenchRun:
    channels: list[RawChannel]
    properties: dict                 # TDMS file properties (conditions, rig settings)
    conditions: dict                 # the same conditions in SI, for the manifest
    schedule: dict                   # excitation phase times (s)
    realised: dict = field(default_factory=dict)   # drawn sensor errors, effect states


def _measure(rig: str, true: dict[str, np.ndarray], rate: float,
             rng: np.random.Generator, hooks: dict | None = None,
             layout: Layout | None = None) -> tuple[list[RawChannel], dict]:
    channels, realised = [], {}
    glitches = (hooks or {}).get("sensor")
    sensors = layout.sensors if layout is not None else SENSORS[rig]
    for signal, values in true.items():
        sensor = sensors[signal]
        if layout is not None:          # another lab's sign convention
            values = layout.signs[signal] * np.asarray(values)
        raw, drawn = sensor.measure(values, rate, rng)
        channels.append(RawChannel(sensor.channel, raw, sensor.unit, rate))
        realised[signal] = drawn
    if glitches is not None:        # drawn after the sensors: the clean draws stay the same
        signal = "torque" if rig == "bushing" else "force"
        k = list(true).index(signal)
        sensor = sensors[signal]
        raw, where = glitches.apply(channels[k].values, sensor, rate, rng)
        channels[k] = RawChannel(sensor.channel, raw, sensor.unit, rate)
        realised[signal]["glitch_samples"] = where
    return channels, realised


def _sensor_properties(rig: str, main: str) -> dict:
    s = SENSORS[rig][main]
    return {"Sensor_Model": s.model, "Sensor_Serial": s.serial}


def _crosstalk(rig: str, hooks: dict, force: np.ndarray, disp: np.ndarray,
               force_signal: str, disp_signal: str) -> np.ndarray:
    ct: Crosstalk | None = hooks.get("crosstalk")
    if ct is None:
        return force
    return ct.mix(force, SENSORS[rig][force_signal].full_scale, disp,
                  SENSORS[rig][disp_signal].full_scale)


def _specimen_channels(rig: str, truth, kin: Kinematics, rate: float, rng: np.random.Generator,
                       hooks: dict, motion: str, reading: str) -> tuple[list[RawChannel], dict]:
    """The raw channels of a foot or bushing run: the truth specimen's force or torque
    through the fixture-hook effect if one is on (fixture_effects.py), the crosstalk, and
    the sensors of `motion` (displacement, angle) and `reading` (force, torque)."""
    fixture = hooks.get("fixture")
    if fixture is not None:
        _, output = fixture.specimen(truth, kin.x, kin.v, kin.dt)
    else:
        output = law_output(truth, kin.x, kin.v, kin.dt)
    output = _crosstalk(rig, hooks, output, kin.x, reading, motion)
    return _measure(rig, {motion: kin.x, reading: output}, rate, rng, hooks)


def _strut_force(truth: StrutTruth, hooks: dict, x, v, a, dt) -> np.ndarray:
    """What the strut rig's load cell sees for the motion x, v, a the specimen is given:
    the spring and the damper through the damper-link, friction and load-cell effects."""
    mods = tuple(hooks.get("friction", ()))
    for mod in mods:                       # friction that follows the sliding speed
        if hasattr(mod, "sample_step"):
            mod.sample_step = dt
    fixture = hooks.get("strut_fixture")
    link = hooks.get("damper_link")
    if fixture is not None:                # the specimen coupled to a fixture mass
        if isinstance(link, Backlash):
            raise ValueError("fixture_mass takes a contact_gap as its damper link, not backlash")
        return fixture.reading(truth, x, v, dt, mods, link)
    if isinstance(link, Backlash):
        y, vy, side = link.sponge(x, v)
        damper = Backlash.transmitted(truth.damper_force(y, vy, dt, mods), side)
    elif link is not None:                 # a gap closed by a contact: solved per sample
        damper = link.force(truth, x, v, dt, mods)
    else:
        damper = truth.damper_force(x, v, dt, mods)
    force = truth.spring_force(x) + damper
    inertia: Inertia | None = hooks.get("load_cell")
    if inertia is not None:
        force = inertia.load_cell(force, a)
    return force


def run_strut(*, truth: StrutTruth, frequency: float, amplitude: float, steady_periods: int,
              ramp_periods: int, hold: float, specimen: str, hooks: dict,
              rng: np.random.Generator, layout: Layout | None = None) -> BenchRun:
    """One strut experiment: a sine stroke of `amplitude` (m) at `frequency` (Hz), on the
    virtual lab's strut rig or on another lab's (`layout`: rate, sensors, signs)."""
    rate = layout.rate if layout is not None else RATES["strut"]
    exc = Periodic(frequency, amplitude, steady_periods, ramp_periods, ramp_periods,
                   hold_before=hold, hold_after=hold)
    kin = exc.sample(rate)
    dt = kin.dt
    servo = hooks.get("actuator")          # the specimen follows the recorded command
    x, v, a = servo.follow(kin.x, dt) if servo is not None else (kin.x, kin.v, kin.a)
    force = _strut_force(truth, hooks, x, v, a, dt)
    force = _crosstalk("strut", hooks, force, kin.x, "force", "displacement")
    channels, realised = _measure("strut", {"displacement": kin.x, "force": force}, rate, rng,
                                  hooks, layout)
    mods = tuple(hooks.get("friction", ()))
    for mod in mods:
        if hasattr(mod, "temperature"):
            realised["damper_temperature_K"] = {"start": float(mod.start_temperature),
                                                "end": float(mod.temperature)}
    props = {
        "Excitation_Frequency": float(frequency),
        "Excitation_Amplitude": float(amplitude * 1e3),
        "Installation_Length": float(truth.installation_length * 1e3),
        "Specimen": specimen,
        **_sensor_properties("strut", "force"),
        **_profile(exc),
    }
    conditions = {"excitation_frequency": frequency, "excitation_amplitude": amplitude,
                  "specimen": specimen}
    return BenchRun(channels, props, conditions, kin.schedule, realised)


def run_foot(*, truth: FootTruth, frequency: float, amplitude: float, preload: float,
             steady_periods: int, ramp_periods: int, preload_time: float, hold: float,
             specimen: str, hooks: dict, rng: np.random.Generator) -> BenchRun:
    """One foot experiment: preload to `preload` (N), then a sine around it."""
    rate = RATES["foot"]
    z_pre = truth.compression_at(preload)
    exc = Periodic(frequency, amplitude, steady_periods, ramp_periods, ramp_periods,
                   offset=z_pre, preload_time=preload_time, hold_before=hold, hold_after=hold)
    kin = exc.sample(rate)
    channels, realised = _specimen_channels("foot", truth, kin, rate, rng, hooks,
                                            "displacement", "force")
    realised["preload_compression_m"] = z_pre
    props = {
        "Excitation_Frequency": float(frequency),
        "Excitation_Amplitude": float(amplitude * 1e3),
        "Preload": float(preload),
        "Specimen": specimen,
        **_sensor_properties("foot", "force"),
        **_profile(exc),
        "Preload_Time": float(preload_time),
    }
    conditions = {"excitation_frequency": frequency, "excitation_amplitude": amplitude,
                  "preload": preload, "specimen": specimen}
    return BenchRun(channels, props, conditions, kin.schedule, realised)


def run_bushing(*, truth: BushingTruth, bushing_type: str, axis: str, amplitude: float,
                sweep_rate: float, cycles: int, hold: float, specimen: str, hooks: dict,
                rng: np.random.Generator) -> BenchRun:
    """One static sweep of `amplitude` (rad) at `sweep_rate` (rad/s) about one axis."""
    rate = RATES["bushing"]
    exc = Sweep(amplitude, sweep_rate, cycles, hold)
    kin: Kinematics = exc.sample(rate)
    # a fixture-hook effect sits between the rig's shaft and the bushing
    channels, realised = _specimen_channels("bushing", truth, kin, rate, rng, hooks, "angle", "torque")
    props = {
        "Bushing_Type": bushing_type,
        "Bushing_Axis": axis,
        "Specimen": specimen,
        **_sensor_properties("bushing", "torque"),
        "Sweep_Amplitude": float(amplitude / DEG),
        "Sweep_Rate": float(sweep_rate / DEG),
        "Sweep_Cycles": int(cycles),
    }
    conditions = {"bushing_type": bushing_type, "bushing_axis": axis, "specimen": specimen}
    return BenchRun(channels, props, conditions, kin.schedule, realised)


def run_machine(*, signals: dict[str, np.ndarray], drum_angle: np.ndarray, rate: float,
                scenario: str, unbalance_mass: float, unbalance_position: tuple[float, float, float],
                specimen: str, rng: np.random.Generator,
                tachometer: Tachometer | None = None) -> BenchRun:
    """The machine rig's raw channels for true SI signals of one spin run.

    signals: canonical machine signals (rigs/canonical.py, e.g. from the truth machine's
    simulation), each sampled at `rate`; drum_angle (rad) drives the tachometer;
    unbalance_position (m, global axes at rest). Optional signals may be left out."""
    tacho = tachometer or Tachometer()
    unknown = sorted(set(signals) - set(SENSORS["machine"]))
    if unknown:
        raise KeyError(f"no machine-rig sensor for {', '.join(unknown)}; the rig measures "
                       f"{', '.join(SENSORS['machine'])}")
    ordered = {name: signals[name] for name in SENSORS["machine"] if name in signals}
    channels, realised = _measure("machine", ordered, rate, rng)
    pulses, drawn = tacho.measure(drum_angle, rate, rng)
    channels.append(RawChannel(tacho.channel, pulses, tacho.unit, rate))
    realised["tacho"] = drawn
    ux, uy, uz = unbalance_position
    props = {
        "Scenario": scenario, "Specimen": specimen,
        "Unbalance_Mass": float(unbalance_mass),
        "Unbalance_X": float(ux * 1e3), "Unbalance_Y": float(uy * 1e3),
        "Unbalance_Z": float(uz * 1e3),
        "Tacho_Pulses_Per_Rev": int(tacho.pulses_per_rev),
    }
    conditions = {"scenario": scenario, "specimen": specimen, "unbalance_mass": unbalance_mass,
                  "unbalance_x": ux, "unbalance_y": uy, "unbalance_z": uz,
                  "tacho_pulses_per_rev": tacho.pulses_per_rev}
    return BenchRun(channels, props, conditions, {}, realised)


def _profile(exc: Periodic) -> dict:
    """The test profile as the rig's operator program records it."""
    return {"Ramp_In_Periods": int(exc.ramp_in_periods), "Steady_Periods": int(exc.steady_periods),
            "Ramp_Out_Periods": int(exc.ramp_out_periods)}
