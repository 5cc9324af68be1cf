"""The responses of one study point: the unit of work that Dask workers run.

`evaluate_point(point)` takes plain JSON (the base machine, the values to set, the
responses wanted) and returns plain JSON:

- eigenfrequencies at standstill (Fig. 26): the undamped natural frequencies at the static
  equilibrium (washlab.machine.linear.linearise), f1_hz .. f12_hz;
- under a scenario (Fig. 27): F_D (Eq. 26, N), F_Kp (Eq. 27, m) and its time, and the
  walking margin (Section 5.1) with the largest lateral-to-vertical foot-force ratio;
- named outputs: a statistic (peak-to-peak, max, ...) of any simulated signal over a
  window.

The simulation (washlab.machine.solve.simulate.run) records the machine-rig signals; probes
added to the assembled machine record what those lack: the motion of the F_Kp point on
the tub relative to the housing at the same point (`tub_point_x/y/z`, m, as the hall
sensor sees P_TC), and the housing's motion at the four foot points, from which the
lateral foot forces of Eq. (11) follow exactly (the lateral law is linear and stateless):
`foot_fx_<foot>`, `foot_fy_<foot>` (N).
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np

from washlab.machine.errors import MachineInputError
from washlab.machine.linear.linearise import linearise, undamped_modes
from washlab.machine.objectives import ObjectivePoint, kinematic_objective, transmitted_force, walking_margin
from washlab.machine.solve.scenarios import load_scenario
from washlab.machine.solve.simulate import SolverOptions, run
from washlab.pipeline.machines import load_machine
from washlab.machine.linear.addresses import apply_setting
from washlab.rigs.canonical import rig

N_MODES = 12
PROBE_SIGNALS = ("tub_point_x", "tub_point_y", "tub_point_z") + tuple(
    f"foot_f{a}_{s}" for a in "xy" for s in ("LF", "LB", "RF", "RB"))
# simulated machine-rig signals a named output may use (the tacho pulse train has no
# meaningful statistic; the rig's unbalance estimate is not simulated)
RIG_SIGNALS = ("force_LF", "force_LB", "force_RF", "force_RB", "acc_a1z", "acc_a2y", "acc_a3x",
               "acc_a3y", "acc_a3z", "disp_x", "disp_y", "disp_z", "motor_speed")
SIGNALS = RIG_SIGNALS + PROBE_SIGNALS
# columns of the results table that a named output may not take
RESERVED = ("varied", "seconds", "key", "simulated_s", "sim_cpu_s", "F_D_N", "F_Kp_m", "F_Kp_time_s",
            "walking_margin", "walking_ratio_max", "walking_foot", "walking_time_s",
            "walking_machine_ratio_max", "lift_off")


def signal_unit(name: str) -> str:
    """SI unit of a signal a named output may use."""
    if name.startswith("tub_point_"):
        return "m"
    if name.startswith("foot_f"):
        return "N"
    return rig("machine").signal(name).unit


def base_spec(machine: str | None, db: str | None, variant: str | None):
    """The base MachineSpec, from a machine file or a database variant, its loop effects
    applied (washlab.pipeline.machines.load_machine: cached per process and file content,
    so an edited file is read again; never changed in place: `apply_setting` copies)."""
    return load_machine(machine, db, variant)


def evaluate_point(point: dict[str, Any]) -> dict[str, Any]:
    """One study point: {"base": {"machine"} or {"db", "variant"}, "setting": {address:
    SI value}, "responses": {...}} -> {response name: value}. Module level for Dask."""
    base, r = point["base"], point["responses"]
    spec = base_spec(base.get("machine"), base.get("db"), base.get("variant"))
    scenario = load_scenario(r["scenario"]) if r.get("scenario") else None
    spec, scenario = apply_setting(spec, scenario, point["setting"])
    out: dict[str, Any] = {}
    if r.get("eigenfrequencies"):
        out.update(eigen_response(spec))
    if scenario is not None:
        out.update(scenario_response(spec, scenario, r))
    return out


def eigen_response(spec) -> dict[str, float]:
    """Undamped natural frequencies at standstill (Hz), ascending: f1_hz .. f12_hz."""
    f, _ = undamped_modes(linearise(spec, damping=False))
    return {f"f{i + 1}_hz": float(v) for i, v in enumerate(f[:N_MODES])}


class Probes:
    """Sensors added to the assembled machine (washlab.machine.solve.simulate.run's
    on_assembled): the F_Kp point on the tub and on the housing, the housing's position
    and velocity at each foot point."""

    def __init__(self, point_name: str, body: str = "tub"):
        self.point_name, self.body = point_name, body
        self.machine = None

    def __call__(self, machine) -> None:
        # Exudyn is heavy: imported where a machine is assembled, as machine/ does
        import exudyn as exu
        from exudyn.itemInterface import SensorBody

        mbs, kind = machine.mbs, exu.OutputVariableType
        if self.body not in machine.bodies:
            raise MachineInputError(f"F_Kp point body '{self.body}' is not a body of the machine")

        def sensor(body, point, what):
            local = (np.asarray(point, float) - machine.com[body]).tolist()
            return mbs.AddSensor(SensorBody(bodyNumber=machine.bodies[body], localPosition=local,
                                            outputVariableType=what, storeInternal=True))

        P = machine.spec.point(self.point_name)
        self.kp = (sensor(self.body, P, kind.Position), sensor("housing", P, kind.Position))
        self.feet = {}
        for s in machine.feet:
            R = machine.spec.point(f"R_{s}")
            self.feet[s] = (sensor("housing", R, kind.Position), sensor("housing", R, kind.Velocity), R)
        self.machine = machine

    def signals(self, grid: np.ndarray) -> dict[str, np.ndarray]:
        """The probe signals on the recording's time grid."""
        mbs = self.machine.mbs

        def on_grid(sid):
            d = mbs.GetSensorStoredData(sid)
            t, keep = np.unique(d[:, 0], return_index=True)
            return np.stack([np.interp(grid, t, d[keep, 1 + i]) for i in range(3)], axis=1)

        a, b = on_grid(self.kp[0]), on_grid(self.kp[1])
        rel = (a - a[0]) - (b - b[0])
        out = {f"tub_point_{ax}": rel[:, i] for i, ax in enumerate("xyz")}
        for s, (pos, vel, R) in self.feet.items():
            x, v = on_grid(pos) - np.asarray(R, float), on_grid(vel)
            foot = self.machine.feet[s]
            fx, fy = foot.lateral(x[:, 0], x[:, 1], v[:, 0], v[:, 1], **foot.lateral_params)
            out[f"foot_fx_{s}"], out[f"foot_fy_{s}"] = np.asarray(fx), np.asarray(fy)
        return out


def scenario_response(spec, scenario, r: dict[str, Any]) -> dict[str, Any]:
    """Simulate `scenario` and reduce it to the objectives and named outputs asked for."""
    kp = r["kinematic_point"]
    point = ObjectivePoint(kp["name"], kp["body"], kp["point"], tuple(kp["direction"]))
    probes = Probes(point.point, point.body)
    rec, info = run(spec, scenario, SolverOptions(step=float(r["step"])), end_time=r.get("end"),
                    on_assembled=probes)
    grid = rec["force_LF"].time
    signals = {n: rec[n].values for n in RIG_SIGNALS if n in rec.signals}
    signals.update(probes.signals(grid))
    feet = list(spec_feet(rec))
    out: dict[str, Any] = {"simulated_s": float(grid[-1]), "sim_cpu_s": info["stats"]["cpu_s"]}
    wanted = r.get("objectives", [])
    if "F_D" in wanted:
        out["F_D_N"] = transmitted_force(grid, {s: signals[f"force_{s}"] for s in feet}).F_D
    if "F_Kp" in wanted:
        xyz = np.stack([signals[f"tub_point_{a}"] for a in "xyz"], axis=1)
        k = kinematic_objective(grid, xyz, point=point)
        out["F_Kp_m"], out["F_Kp_time_s"] = k.F_Kp, k.time
    if "walking_margin" in wanted:
        w = walking_margin(grid, {s: signals[f"force_{s}"] for s in feet},
                           {s: signals[f"foot_fx_{s}"] for s in feet},
                           {s: signals[f"foot_fy_{s}"] for s in feet},
                           friction_coefficient=float(r["friction_coefficient"]))
        worst = max(w.ratio_max, key=w.ratio_max.get)
        out.update({"walking_margin": w.margin, "walking_ratio_max": w.ratio_max[worst],
                    "walking_foot": worst, "walking_time_s": w.time_of_max[worst],
                    "walking_machine_ratio_max": w.machine_ratio_max, "lift_off": ",".join(w.lift_off)})
    for o in r.get("outputs", []):
        if o["signal"] not in signals:
            raise MachineInputError(f"output {o['name']}: the simulation has no signal "
                                    f"'{o['signal']}'; it has: {', '.join(signals)}")
        out[o["name"]] = statistic(grid, signals[o["signal"]], o["statistic"], o.get("window"))
    return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in out.items()}


def spec_feet(rec) -> list[str]:
    return [n.removeprefix("force_") for n in ("force_LF", "force_LB", "force_RF", "force_RB")
            if n in rec.signals]


def statistic(t: np.ndarray, x: np.ndarray, name: str, window=None) -> float:
    """A scalar of signal x(t) over window [start, stop) s (the whole run if None)."""
    if window is not None:
        keep = (t >= window[0]) & (t < window[1])
        if keep.sum() < 1:
            raise MachineInputError(f"window {list(window)} s holds no sample of a run of "
                                    f"{t[-1]:g} s")
        x = x[keep]
    reducers = {"peak_to_peak": np.ptp, "max": np.max, "min": np.min,
                "max_abs": lambda v: np.max(np.abs(v)), "rms": lambda v: np.sqrt(np.mean(v * v)),
                "mean": np.mean, "final": lambda v: v[-1]}
    return float(reducers[name](x))
