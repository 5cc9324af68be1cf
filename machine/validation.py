"""Validation of a machine variant against a machine-rig recording (Section 4.3).

The recording (an archive written by `washlab ingest` with data/maps/machine.toml) names
its scenario in its conditions (`scenario`, a file data/scenarios/<name>.toml) and carries
the unbalance it was run with (`unbalance_mass`, `unbalance_x/y/z`, SI); those replace the
scenario file's unbalance. The variant is simulated under that scenario; both runs are
reduced to their upper and lower contours by the Fig. 20 function, the measurement with
the drum speed from its tachometer (`rigs.archive.read_speed`), the simulation with the
speed from its own (ideal) pulse train through the same once-per-revolution estimate
(`rigs.tacho.revolution_speed`), so both are cut into segments alike; then compared by
`washlab.machine.envelope_errors` (E_D, E_F, E_M, peak-to-peak).

The six parameters xi of Eq. (23) (the bushings' dampings C_x', C_y' lower and upper and
the upper stiffnesses K_x', K_y') are set on all four struts by `with_xi`. `evaluate_point`
is the unit of work of the identification: one simulation and its E_M for one xi, plain
JSON in and out, so that Dask workers can run it.
"""
from __future__ import annotations

import dataclasses
import functools
import time
from pathlib import Path

import numpy as np

from washlab.machine.envelope_errors import (ChannelContours, channel_contours, envelope_errors,
                                             load_validation_settings)
from washlab.machine.errors import MachineInputError

SCENARIO_DIR = Path(__file__).resolve().parents[1] / "data" / "scenarios"
STRUTS = ("LF", "LB", "RF", "RB")
XI = (("lower", "C_x"), ("lower", "C_y"), ("upper", "C_x"), ("upper", "C_y"),
      ("upper", "K_x"), ("upper", "K_y"))
XI_NAMES = tuple(f"{p}_{kind}" for kind, p in XI)
XI_UNITS = {n: ("N m s/rad" if n.startswith("C") else "N m/rad") for n in XI_NAMES}
SIM_RATE = 1000.0      # Hz: output rate of the validation simulations (contours need no more)
SIM_TACHO_RATE = 10_000.0   # Hz: the simulated pulse train, sampled finely enough for its edges


def xi_of(spec) -> dict[str, float]:
    """The xi values (SI) of a MachineSpec (from its LF strut; MachineInputError if the four
    struts disagree, as xi is one value per parameter for all struts)."""
    out = {}
    for kind, p in XI:
        values = {float(spec.components[f"strut_{s}.bushing_{kind}"].params[p]) for s in STRUTS}
        if len(values) != 1:
            raise MachineInputError(f"machine '{spec.name}': the four {kind} bushings differ in {p}; "
                                    "xi (Eq. 23) is one value for all struts")
        out[f"{p}_{kind}"] = values.pop()
    return out


def with_xi(spec, xi: dict[str, float], name: str | None = None):
    """A copy of `spec` with the xi values (SI, by XI_NAMES) on all four struts."""
    from washlab.machine.geometry import ComponentChoice

    unknown = sorted(set(xi) - set(XI_NAMES))
    if unknown:
        raise MachineInputError(f"unknown xi parameter(s) {', '.join(unknown)}; valid: {', '.join(XI_NAMES)}")
    comps = dict(spec.components)
    for kind in ("lower", "upper"):
        for s in STRUTS:
            slot = f"strut_{s}.bushing_{kind}"
            c = comps[slot]
            params = dict(c.params)
            params.update({p: float(xi[f"{p}_{kind}"]) for k, p in XI if k == kind and f"{p}_{kind}" in xi})
            comps[slot] = ComponentChoice(c.family, c.model, params, c.source)
    return dataclasses.replace(spec, components=comps, name=name or spec.name)


def scenario_of(recording, archive_path, scenario_file=None):
    """The scenario a recording was run under, with the recording's unbalance."""
    from washlab.machine.scenarios import load_scenario

    cond = recording.conditions
    if scenario_file is None:
        name = cond.get("scenario")
        if not name:
            raise MachineInputError(f"{archive_path}: the recording names no scenario in its "
                                    "conditions; give the scenario file")
        scenario_file = SCENARIO_DIR / f"{name}.toml"
        if not scenario_file.exists():
            raise MachineInputError(f"{archive_path}: its scenario '{name}' has no file {scenario_file}")
    sc = load_scenario(scenario_file)
    try:
        if "unbalance_mass" in cond:
            pos = np.array([float(cond[f"unbalance_{a}"]) for a in "xyz"])
            sc = dataclasses.replace(sc, unbalance_mass=float(cond["unbalance_mass"]),
                                     unbalance_position=pos)
    except (KeyError, TypeError, ValueError) as exc:
        raise MachineInputError(f"{archive_path}: unusable unbalance conditions ({exc})") from None
    return dataclasses.replace(sc, rate=SIM_RATE, tacho_rate=SIM_TACHO_RATE)


def _channels(settings):
    return settings.displacement_channels + settings.force_channels


@functools.lru_cache(maxsize=4)
def measured(archive_path: str, end: float | None = None, settings_path: str | None = None):
    """(recording conditions, scenario duration-independent contours) of a machine-rig
    archive: {channel: ChannelContours}, the signals cut at `end` (s) if given."""
    from washlab.rigs.archive import read_recording, read_speed
    from washlab.rigs.errors import RecordingError

    settings = load_validation_settings(settings_path)
    wanted = list(_channels(settings))
    try:
        rec = read_recording(archive_path, signals=wanted)
        t_w, w = read_speed(archive_path)
    except RecordingError as exc:
        raise MachineInputError(str(exc)) from None
    missing = [c for c in wanted if c not in rec.signals]
    if missing:
        raise MachineInputError(f"{archive_path}: the recording lacks {', '.join(missing)}")
    if t_w.size < 2:
        raise MachineInputError(f"{archive_path}: no tachometer speed in the archive (signal tacho)")
    out = {}
    for c in wanted:
        sig = rec[c]
        t = sig.t0 + np.arange(sig.values.size) / sig.rate
        keep = t <= end + 1e-9 if end is not None else slice(None)
        out[c] = channel_contours(c, t[keep], sig.values[keep], w, omega_t=t_w, settings=settings)
    return rec, out


def simulated(spec, scenario, *, step: float = 1e-3, end: float | None = None, settings=None,
              progress=None) -> tuple[dict[str, ChannelContours], dict]:
    """Contours of the variant simulated under `scenario`, and the run's info."""
    from washlab.machine.simulate import SolverOptions, run

    settings = settings or load_validation_settings()
    from washlab.rigs.tacho import revolution_speed

    from washlab.machine.loop_machine_variant import recording_with_sensors, scenario_with_effects
    # a variant the machine-level loop augmented: its extra unbalance joins the scenario's,
    # its sensor effects act on the simulated channels (washlab.machine.loop_machine_variant)
    rec, info = run(spec, scenario_with_effects(spec, scenario), SolverOptions(step=step), end_time=end,
                    progress=progress)
    rec = recording_with_sensors(spec, rec)
    tacho = rec["tacho"]
    t_w, w = revolution_speed(tacho.values, tacho.rate, pulses_per_rev=scenario.tacho_pulses_per_rev)
    if t_w.size < 2:
        raise MachineInputError(f"scenario {scenario.name}: fewer than two drum revolutions simulated")
    out = {}
    for c in _channels(settings):
        sig = rec[c]
        t = np.arange(sig.values.size) / sig.rate
        out[c] = channel_contours(c, t, sig.values, w, omega_t=t_w, settings=settings)
    return out, info


def compare(spec, archive_path, *, scenario_file=None, step: float = 1e-3, end: float | None = None,
            settings_path=None, progress=None) -> dict:
    """Simulate `spec` under the recording's scenario and compare: {"errors", "sim",
    "meas", "scenario", "info"}."""
    settings = load_validation_settings(settings_path)
    rec, meas = measured(str(archive_path), end, None if settings_path is None else str(settings_path))
    scenario = scenario_of(rec, archive_path, scenario_file)
    sim, info = simulated(spec, scenario, step=step, end=end, settings=settings, progress=progress)
    return {"errors": envelope_errors(sim, meas, settings=settings), "sim": sim, "meas": meas,
            "scenario": scenario, "info": info}


RESIDUAL_DT = 5e-3     # s: spacing of the residual grid (a contour has one point per revolution,
                       # at most 20 per second at 1200 rpm)


def residual_grid(meas: dict[str, ChannelContours], dt: float = RESIDUAL_DT) -> tuple[list, int]:
    """The fixed time grid [t0, t1, n] on which every simulation's residual vector is taken
    (inside the span of every measured contour, its first 0.5 s left out, where the first
    revolutions make the contours start), and the number of measured contour points in it:
    the independent residuals of `washlab.machine.identifiability`."""
    curves = [c for m in meas.values() for c in (m.upper, m.lower)]
    t0 = max(c.t[0] for c in curves) + 0.5
    t1 = min(c.t[-1] for c in curves)
    if not t1 > t0 + 10 * dt:
        raise MachineInputError("the measured contours share too short a time span for residuals")
    n = int(round((t1 - t0) / dt)) + 1
    n_eff = sum(int(np.count_nonzero((c.t >= t0) & (c.t <= t1))) for c in curves)
    return [float(t0), float(t1), n], n_eff


def evaluate_point(point: dict) -> dict:
    """One identification simulation: point = {"xi": {name: SI value}, "db", "variant"
    (or "machine_file"), "recording", "scenario_file", "step", "end"}; returns E_D, E_F,
    E_M and the simulation's wall and CPU time (process time of the worker); with
    "residual_grid": [t0, t1, n] also "residual", the contour residual vector on that time
    grid (`envelope_errors.residual_vector`). Module level, so Dask workers can import it."""
    spec = _base_spec(point.get("db"), point.get("variant"), point.get("machine_file"))
    t0, c0 = time.perf_counter(), time.process_time()
    out = compare(with_xi(spec, point["xi"]), point["recording"], scenario_file=point.get("scenario_file"),
                  step=float(point["step"]), end=point.get("end"))
    e = out["errors"]
    result = {"E_D": e.E_D, "E_F": e.E_F, "E_M": e.E_M, "sim_wall_s": time.perf_counter() - t0,
              "sim_cpu_s": time.process_time() - c0}
    if point.get("residual_grid"):
        from washlab.machine.envelope_errors import residual_vector
        t0_, t1_, n = point["residual_grid"]
        grid = np.linspace(float(t0_), float(t1_), int(n))
        result["residual"] = [float(f"{v:.6g}") for v in residual_vector(out["sim"], out["meas"], grid)]
    return result


@functools.lru_cache(maxsize=4)
def _base_spec(db, variant, machine_file):
    if machine_file:
        from washlab.machine.geometry import load_machine_toml
        return load_machine_toml(machine_file)
    from washlab.machine.db_variants import resolve_variant
    return resolve_variant(db, variant)
