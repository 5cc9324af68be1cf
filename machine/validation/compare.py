"""Validation of a machine variant against a machine-rig recording (Section 4.3).

The recording (an archive written by `washlab ingest` with data/maps/machine.toml) names
its scenario in its conditions (`scenario`, a file data/scenarios/<name>.toml) and carries
the unbalance it was run with (`unbalance_mass`, `unbalance_x/y/z`, SI); those replace the
scenario file's unbalance. The recording is put on the scenario's time base first
(`align`): a lab's recording may start before the motor, and its tacho speed tells when
the motor started; one whose speed does not follow the scenario is refused. The variant
is simulated under that scenario (as far as the recording goes); both runs are
reduced to their upper and lower contours by the Fig. 20 function, the measurement with
the drum speed from its tachometer (`rigs.archive.read_speed`), the simulation with the
speed from its own (ideal) pulse train through the same once-per-revolution estimate
(`rigs.tacho.revolution_speed`), so both are cut into segments alike; then compared by
`washlab.machine.validation.envelope` (E_D, E_F, E_M, peak-to-peak).

The six parameters xi of Eq. (23) (the bushings' dampings C_x', C_y' lower and upper and
the upper stiffnesses K_x', K_y') are set on all four struts by `with_xi`; the
identification's unit of work (one simulation and its E_M for one xi) is
washlab.pipeline.machines.evaluate_point.

A machine with loop effects is compared as the loop applied them
(washlab.machine.loop.apply): its extra unbalance joins the scenario's, its sensor effects
act on the simulated channels.
"""
from __future__ import annotations

import dataclasses
import functools
import math

import numpy as np

from washlab.machine.validation.envelope import (ChannelContours, channel_contours, envelope_errors,
                                             load_validation_settings)
from washlab.machine.errors import MachineInputError
from washlab.machine.validation.glitches import remove_glitches
from washlab.data import shipped
from washlab.machine.model.spec import ComponentChoice
from washlab.machine.solve.scenarios import load_scenario
from washlab.rigs.archive.read import read_recording, read_speed
from washlab.rigs.errors import RecordingError
from washlab.rigs.names import safe_name
from washlab.machine.solve.simulate import DEFAULT_STEP, SolverOptions, run
from washlab.rigs.signals.tacho import TachoSampling, revolution_speed

SCENARIO_DIR = shipped("scenarios")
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

    cond = recording.conditions
    if scenario_file is None:
        name = cond.get("scenario")
        if not name:
            raise MachineInputError(f"{archive_path}: the recording names no scenario in its "
                                    "conditions; give the scenario file")
        scenario_file = SCENARIO_DIR / f"{safe_name(name, 'scenario', archive_path)}.toml"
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


# Lining the recording up with the scenario (`align`). A lab's recording need not start
# with the motor: its time base is moved so that the drum speed from its tachometer
# follows the scenario's profile best (least squares over a grid of shifts, then refined).
SHIFT_GRID = 0.01          # s: the coarse search step (1 rpm of a 100 rpm/s ramp)
SHIFT_RESOLUTION = 0.01    # s: a smaller shift is not applied: the estimate's own scatter is
                           # below 1 ms on the shipped runs, and a contour point (one per
                           # revolution, 0.1-0.6 s apart) does not move by it
MAX_SPEED_MISMATCH = 0.05  # RMS (tacho speed - scenario speed) after the shift, as a fraction
                           # of the scenario's top speed: beyond it the recording did not run
                           # this scenario (the clean runs: 0.15 %), and contours compared on
                           # the time axis would pair different speeds
MIN_OVERLAP = 0.5          # of the recording's speed values must fall within the scenario
MIN_ALIGN_VALUES = 5       # speed values (revolutions) needed to find a shift; with fewer the
                           # file's time base is kept (and its speed still checked)


def align(t_w: np.ndarray, w: np.ndarray, scenario, archive_path) -> dict:
    """The time shift (s) with recording time = scenario time + shift, from the
    recording's tachometer speed (t_w, w) and the scenario's profile; MachineInputError if
    the speed does not follow the scenario at any shift. Before the motor starts the
    scenario's speed is 0; tacho values after the scenario's end are not compared."""
    from scipy.optimize import minimize_scalar

    t_w, w = np.asarray(t_w, float), np.abs(np.asarray(w, float))
    top = float(np.max(np.abs(scenario.omega)))

    def mismatch(shift: float, need: float = max(MIN_ALIGN_VALUES, MIN_OVERLAP * t_w.size)) -> float:
        ts = t_w - shift
        keep = ts <= scenario.duration
        if np.count_nonzero(keep) < need:
            return np.inf
        e = w[keep] - np.interp(ts[keep], scenario.time, np.abs(scenario.omega), left=0.0)
        return float(np.mean(e * e))

    rpm = 60.0 / (2.0 * math.pi)
    if t_w.size < MIN_ALIGN_VALUES:
        # too few revolutions to find a shift: the file's own time base, if the speed fits it
        shift, aligned, rms = 0.0, False, math.sqrt(mismatch(0.0, need=1))
    else:
        grid = np.arange(t_w[0] - scenario.duration, t_w[-1] + SHIFT_GRID, SHIFT_GRID)
        costs = np.array([mismatch(g) for g in grid])
        g = float(grid[int(np.argmin(costs))])
        best = minimize_scalar(mismatch, bounds=(g - SHIFT_GRID, g + SHIFT_GRID), method="bounded",
                               options={"xatol": 1e-4})
        shift = float(best.x) if best.fun <= costs.min() else g
        if abs(shift) < SHIFT_RESOLUTION:
            shift = 0.0
        aligned, rms = True, math.sqrt(mismatch(shift))
    if not rms <= MAX_SPEED_MISMATCH * top:
        where = (f"at the best time shift ({shift:+.3f} s)" if aligned else
                 f"on the file's own time base ({t_w.size} speed values: too few revolutions to "
                 "find a shift)")
        raise MachineInputError(
            f"{archive_path}: its drum speed (tachometer) does not follow scenario {scenario.name} "
            f"({scenario.source or 'conditions'}): {rms * rpm:.3g} rpm RMS apart {where}, more than "
            f"{100 * MAX_SPEED_MISMATCH:.0f} % of its top speed {top * rpm:.4g} rpm; give the "
            "scenario the rig ran (--scenario FILE), or check the condition tacho_pulses_per_rev")
    return {"time_shift_s": shift, "aligned": aligned, "speed_values": int(t_w.size),
            "speed_rms_mismatch_rpm": rms * rpm,
            "speed_rms_mismatch_at_file_origin_rpm": math.sqrt(mismatch(0.0, need=1)) * rpm}


def read_machine_archive(archive_path, channels) -> tuple:
    """(recording of `channels`, tacho speed times, speed rad/s) of a machine-rig archive;
    MachineInputError when it cannot be read, lacks a channel or has no tachometer speed."""
    try:
        rec = read_recording(archive_path, signals=list(channels))
        t_w, w = read_speed(archive_path)
    except RecordingError as exc:
        raise MachineInputError(str(exc)) from None
    missing = [c for c in channels if c not in rec.signals]
    if missing:
        raise MachineInputError(f"{archive_path}: the recording lacks {', '.join(missing)}")
    if t_w.size < 2:
        raise MachineInputError(f"{archive_path}: no tachometer speed in the archive (signal tacho)")
    return rec, t_w, w


@functools.lru_cache(maxsize=4)
def measured(archive_path: str, end: float | None = None, settings_path: str | None = None,
             scenario_file: str | None = None):
    """(recording, {channel: ChannelContours}) of a machine-rig archive, on the time base of
    its scenario (`align`: the recording's time minus the shift, which goes into
    recording.metadata["alignment"]); samples before the motor start and after `end` (s,
    scenario time) are left out, and single-sample glitches (`validation_glitches`; their
    scenario times in recording.metadata["glitches"], by channel)."""

    settings = load_validation_settings(settings_path)
    wanted = list(_channels(settings))
    rec, t_w, w = read_machine_archive(archive_path, wanted)
    scenario = scenario_of(rec, archive_path, scenario_file)
    alignment = align(t_w, w, scenario, archive_path)
    shift = alignment["time_shift_s"]
    alignment["recording_end_s"] = max(rec[c].t0 + rec[c].duration for c in wanted) - shift
    rec.metadata["alignment"] = alignment
    out, glitches = {}, {}
    for c in wanted:
        sig = rec[c]
        t = sig.t0 + np.arange(sig.values.size) / sig.rate - shift
        keep = t >= -1e-9
        if end is not None:
            keep &= t <= end + 1e-9
        values, where = remove_glitches(sig.values[keep])
        if where.size:
            glitches[c] = [round(float(v), 6) for v in t[keep][where]]
        w_c, t_c = _from_start(t_w - shift, w, scenario)
        out[c] = channel_contours(c, t[keep], values, w_c, omega_t=t_c, settings=settings)
    rec.metadata["glitches"] = glitches
    return rec, out


def _from_start(t_w: np.ndarray, w: np.ndarray, scenario) -> tuple[np.ndarray, np.ndarray]:
    """The tacho speed (once per revolution, the first value at the end of the first
    revolution) with the scenario's speed at its start (t = 0) in front: the contours'
    segments count revolutions from t = 0, and a speed held at its first value back to
    t = 0 would count revolutions the drum did not turn, more or fewer depending on the
    angle at which the tacho's first pulse sits: (omega, omega_t) for the contours."""
    if t_w.size and t_w[0] > 0.0:
        t_w = np.concatenate(([0.0], t_w))
        w = np.concatenate(([abs(float(scenario.speed(0.0)))], np.abs(w)))
    return w, t_w


def simulated(spec, scenario, *, step: float = DEFAULT_STEP, end: float | None = None, settings=None,
              progress=None) -> tuple[dict[str, ChannelContours], dict]:
    """Contours of the variant simulated under `scenario`, and the run's info."""

    settings = settings or load_validation_settings()

    # a variant the machine-level loop augmented: its extra unbalance joins the scenario's,
    # its sensor effects act on the simulated channels (washlab.machine.loop.apply)
    rec, info = run(spec, spec.scenario_with_effects(scenario), SolverOptions(step=step), end_time=end,
                    progress=progress)
    rec = spec.recording_with_sensors(rec)
    tacho = rec["tacho"]
    try:
        t_w, w = revolution_speed(tacho.values, tacho.rate,
                                  pulses_per_rev=scenario.tacho_pulses_per_rev)
    except TachoSampling as exc:
        raise MachineInputError(f"scenario {scenario.name}: its simulated tachometer: {exc} "
                                "([output] tacho_rate)") from None
    if t_w.size < 2:
        raise MachineInputError(f"scenario {scenario.name}: fewer than two drum revolutions simulated")
    out = {}
    for c in _channels(settings):
        sig = rec[c]
        t = np.arange(sig.values.size) / sig.rate
        w_c, t_c = _from_start(t_w, w, scenario)
        out[c] = channel_contours(c, t, sig.values, w_c, omega_t=t_c, settings=settings)
    return out, info


def compare(spec, archive_path, *, scenario_file=None, step: float = DEFAULT_STEP, end: float | None = None,
            settings_path=None, progress=None) -> dict:
    """Simulate `spec` under the recording's scenario and compare: {"errors", "sim",
    "meas", "scenario", "info"}."""
    settings = load_validation_settings(settings_path)
    rec, meas = measured(str(archive_path), end, None if settings_path is None else str(settings_path),
                         None if scenario_file is None else str(scenario_file))
    scenario = scenario_of(rec, archive_path, scenario_file)
    alignment = rec.metadata["alignment"]
    # a recording that stops before the scenario's end is simulated only as far as it goes
    stop = min(end if end is not None else scenario.duration, alignment["recording_end_s"])
    sim_end = None if stop >= scenario.duration else stop
    sim, info = simulated(spec, scenario, step=step, end=sim_end, settings=settings, progress=progress)
    return {"errors": envelope_errors(sim, meas, settings=settings), "sim": sim, "meas": meas,
            "scenario": scenario, "info": info, "alignment": alignment,
            "glitches": rec.metadata["glitches"]}


RESIDUAL_DT = 5e-3     # s: spacing of the residual grid (a contour has one point per revolution,
                       # at most 20 per second at 1200 rpm)


def residual_grid(meas: dict[str, ChannelContours], dt: float = RESIDUAL_DT) -> tuple[list, int]:
    """The fixed time grid [t0, t1, n] on which every simulation's residual vector is taken
    (inside the span of every measured contour, its first 0.5 s left out, where the first
    revolutions make the contours start), and the number of measured contour points in it:
    the independent residuals of `washlab.machine.validation.identifiability`."""
    curves = [c for m in meas.values() for c in (m.upper, m.lower)]
    t0 = max(c.t[0] for c in curves) + 0.5
    t1 = min(c.t[-1] for c in curves)
    if not t1 > t0 + 10 * dt:
        raise MachineInputError("the measured contours share too short a time span for residuals")
    n = int(round((t1 - t0) / dt)) + 1
    n_eff = sum(int(np.count_nonzero((c.t >= t0) & (c.t <= t1))) for c in curves)
    return [float(t0), float(t1), n], n_eff
