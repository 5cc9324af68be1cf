"""The machine-rig signals of a simulated run (washlab.rigs.canonical "machine").

What the machine rig records: the four vertical foot forces, the accelerometers at their
positions (data/scenarios/machine_rig_sensors.toml), the P_TC displacement as the hall
sensor sees it, the tachometer pulse train and the motor controller's drum speed. Exudyn
sensors store the bodies' points at the solver's steps; here they become signals on the
scenario's output grid.
"""
from __future__ import annotations

import tomllib
from pathlib import Path

import exudyn as exu
import numpy as np
from exudyn.itemInterface import SensorBody
from scipy.interpolate import CubicSpline

from washlab.data import shipped
from washlab.machine.errors import MachineInputError
from washlab.rigs.canonical import rig as rig_spec
from washlab.rigs.recording import Signal

SENSORS_FILE = shipped("scenarios", "machine_rig_sensors.toml")
AXES = {"x": 0, "y": 1, "z": 2}


def load_sensors(path=SENSORS_FILE) -> dict:
    path = Path(path)
    try:
        return tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise MachineInputError(f"sensor positions file {path}: {exc}") from None


def add_rig_sensors(machine, sensors: dict) -> dict:
    """Exudyn sensors for the machine-rig signals: name -> (sensor, how to read it)."""
    mbs, out = machine.mbs, exu.OutputVariableType
    found = {}

    def body_sensor(body, point, kind):
        local = (np.asarray(point, float) - machine.com[body]).tolist()
        return mbs.AddSensor(SensorBody(bodyNumber=machine.bodies[body], localPosition=local,
                                        outputVariableType=kind, storeInternal=True))

    for name, acc in sensors.get("accelerometers", {}).items():
        if acc.get("body") not in machine.bodies:
            raise MachineInputError(f"sensor file: accelerometer {name} on unknown body {acc.get('body')}")
        # positions, differentiated twice on the output grid: the accelerations Newton solves
        # for carry its tolerance, the positions hardly
        sid = body_sensor(acc["body"], np.asarray(acc["position"], float) * 1e-3, out.Position)
        for signal, axis in acc["signals"].items():
            found[signal] = (sid, AXES[axis], "acceleration")
    hall = sensors.get("hall_sensor", {})
    P = machine.spec.point(hall.get("point", "P_TC"))
    s_tub = body_sensor("tub", P, out.Position)
    s_mount = body_sensor(hall.get("mount", "housing"), P, out.Position)
    for axis, i in AXES.items():
        found[f"disp_{axis}"] = ((s_tub, s_mount), i, 1.0)
    return found


def output_grid(end: float, rate: float) -> np.ndarray:
    """The sample times from 0 to `end` at `rate` (Hz)."""
    return np.arange(int(np.floor(end * rate + 1e-9)) + 1) / rate


def simulated(name: str, values, rate: float, unit: str, source: str) -> Signal:
    return Signal(name, values, rate, unit, source_channel=source, sensor="simulated")


def sensor_signals(mbs, found: dict, scenario, end: float) -> dict:
    """The accelerometers' and the hall sensor's signals from their Exudyn sensors."""
    grid = output_grid(end, scenario.rate)
    machine_rig = rig_spec("machine")
    signals = {}
    for name, (sid, i, sign) in found.items():
        derivative = 0
        if isinstance(sid, tuple):            # the hall sensor: tub point less its mount's
            a, b = (mbs.GetSensorStoredData(x) for x in sid)
            t, vals = a[:, 0], (a[:, 1 + i] - a[0, 1 + i]) - (b[:, 1 + i] - b[0, 1 + i])
        elif sign == "acceleration":
            d = mbs.GetSensorStoredData(sid)
            t, vals, derivative = d[:, 0], d[:, 1 + i], 2
        else:
            d = mbs.GetSensorStoredData(sid)
            t, vals = d[:, 0], sign * d[:, 1 + i]
        signals[name] = simulated(name, resample(t, vals, grid, derivative=derivative), scenario.rate,
                                  machine_rig.signal(name).unit, f"exudyn:{name}")
    return signals


def foot_force_signals(log, feet, scenario, end: float) -> dict:
    """The vertical foot forces from the force log [(t, forces of `feet`)]."""
    grid = output_grid(end, scenario.rate)
    t_log = np.array([t for t, _ in log])
    f_log = np.array([f for _, f in log])
    return {f"force_{s}": simulated(f"force_{s}", resample(t_log, f_log[:, j], grid), scenario.rate,
                                    "N", f"exudyn:force_{s}")
            for j, s in enumerate(feet)}


def drive_signals(scenario, sensors: dict, end: float) -> dict:
    """The tachometer's pulse train and the motor controller's speed, from the scenario."""
    tacho = sensors.get("tacho", {})
    tgrid = output_grid(end, scenario.tacho_rate)
    teeth = scenario.angle(tgrid) * scenario.tacho_pulses_per_rev / (2.0 * np.pi)
    high = float(tacho.get("high", 10.0))
    low = float(tacho.get("low", 0.0))
    train = np.where(np.mod(teeth, 1.0) < float(tacho.get("duty", 0.5)), high, low)
    return {"tacho": simulated("tacho", train, scenario.tacho_rate, "V", "exudyn:tacho"),
            "motor_speed": simulated("motor_speed", scenario.speed(output_grid(end, scenario.rate)),
                                     scenario.rate, "rad/s", "scenario:omega")}


def resample(t, values, grid, derivative: int = 0):
    """Values at the solver's steps as a cubic spline on the output grid (or its
    `derivative`-th derivative)."""
    t, keep = np.unique(np.asarray(t, float), return_index=True)
    values = np.asarray(values, float)[keep]
    if t.size < 4:
        return np.interp(grid, t, values) if derivative == 0 else np.zeros(len(grid))
    return CubicSpline(t, values)(np.clip(grid, t[0], t[-1]), derivative)
