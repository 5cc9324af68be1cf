"""The virtual machine rig: the truth machine's spin run as raw machine-rig TDMS.

`generate(campaign, out_dir, truth_path=...)` reads a machine campaign
(data/campaigns/machine_validation.toml: seed, start time, scenario, specimen and the
truth factors of the six xi parameters of Eq. 23), simulates the truth machine
(`machine_truth.truth_spec`) under the scenario with the Exudyn assembly, passes the true
signals through the machine rig's sensor chains of Table 1 (`benches.run_machine`,
tachometer pulse train included) and writes `out_dir/machine/machine_01_<scenario>.tdms`
per data/maps/machine.toml. The truth manifest (truth xi, truth laws, sensor draws) goes
to `truth_path`, never into the raw file.

Channels written: every channel of data/maps/machine.toml (Table 1): the four foot forces,
the five accelerometers, the three P_TC displacements, the motor controller's speed and
unbalance estimate (the run's unbalance mass: the controller weighs it on the distribution
plateau) and the tachometer.

For the machine-level loop's tests a campaign may also set `truth = "machine"` (the truth
machine is then the machine file's own component models, the model the loop starts from)
and switch on undeclared effects in `[effects.<name>]` (rigs/virtual/machine/effects.py:
a flexible bottom plate with corner masses, an extra unbalance, sensor gain/delay/crosstalk, a hall-sensor
pickup); the raw file and its conditions still declare only the scenario's unbalance.

A campaign may move the declared unbalance (`[declared_unbalance]`: `mass` in kg and
`angle_deg`, the scenario's unbalance turned about the drum axis in the direction of
rotation, as the extra_unbalance effect's angle) and number its run (`run`, default 1:
`machine_<run>_<scenario>.tdms`): a second run of the same machine with the unbalance
elsewhere, which tells an extra unbalance from a model error (docs/loop.md).
Identical truth simulations (e.g. effect runs that differ only in the sensors) run once
per process (washlab.machine.solve.cache).

Deterministic: the simulation is deterministic, every random draw comes from a generator
seeded by the campaign's seed, the time stamp from the campaign.
"""
from __future__ import annotations

import dataclasses
import hashlib
import tomllib
from pathlib import Path

import numpy as np

from washlab.rigs.errors import RecordingError
from washlab.rigs.virtual import benches
from washlab.rigs.virtual.machine import effects as machine_effects
from washlab.rigs.virtual.machine.housing import FEET, LoadCells
from washlab.rigs.fileio import sha256_file, washlab_version, write_json_atomic
from washlab.rigs.virtual.campaign import CAMPAIGN_DIR
from washlab.rigs.virtual.machine.truth import XI_NAMES, paper_xi, truth_spec, truth_xi
from washlab.rigs.virtual.sensors import RATES, Tachometer
from washlab.rigs.virtual.writers import write_tdms
from washlab.data import shipped
from washlab.machine.parts.spinning import rotation_about
from washlab.machine.model.machine_file import load_machine_toml
from washlab.machine.solve.scenarios import load_scenario
from washlab.machine.solve.cache import key as run_key, run_cached
from washlab.machine.solve.simulate import SolverOptions, run as simulate_run

DATA = shipped()
SIGNALS = ("force_LF", "force_LB", "force_RF", "force_RB", "acc_a1z", "acc_a2y", "acc_a3x",
           "acc_a3y", "acc_a3z", "disp_x", "disp_y", "disp_z")
KEYS = {"name", "seed", "start_time", "scenario", "specimen", "machine", "step", "xi_factors",
        "truth", "effects", "run", "declared_unbalance", "rate"}
# a campaign may sample the rig slower than 5 kHz (smaller files; the worked example's 2.5
# kHz leaves 6 samples per tachometer pulse at 1000 rpm, 24 pulses per revolution), but not
# below the 1 kHz grid the simulation and the loop compare on; whether the tachometer
# still counts its pulses the ingest checks (it refuses a train sampled too coarsely)
MIN_RATE = 1000.0
DECLARED_KEYS = {"mass", "angle_deg"}
# the truth machine: "virtual_lab" (the truth laws of machine_truth.py with the xi factors)
# or "machine" (the machine file's own component models: the model a loop test starts from)
TRUTHS = ("virtual_lab", "machine")
# truth runs whose load cells read other forces than the housing feels (flexible_plate):
# run once per process, as run_cached does for the others
_CELL_RUNS: dict = {}


def load_machine_campaign(campaign: str | Path) -> tuple[Path, dict]:
    path = Path(campaign)
    if not path.suffix and not path.exists():
        path = CAMPAIGN_DIR / f"{campaign}.toml"
    try:
        raw = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise RecordingError(path, "no such machine campaign") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise RecordingError(path, f"not valid TOML ({exc})") from None
    unknown = sorted(set(raw) - KEYS)
    missing = sorted({"name", "seed", "start_time", "scenario"} - set(raw))
    if unknown or missing:
        raise RecordingError(path, f"machine campaign: unknown keys {unknown}, missing {missing}")
    bad = sorted(set(raw.get("xi_factors", {})) - set(XI_NAMES))
    if bad:
        raise RecordingError(path, f"[xi_factors]: unknown {', '.join(bad)}; valid: {', '.join(XI_NAMES)}")
    if any(not (isinstance(v, (int, float)) and v > 0) for v in raw.get("xi_factors", {}).values()):
        raise RecordingError(path, "[xi_factors]: every factor must be a positive number")
    if raw.get("truth", "virtual_lab") not in TRUTHS:
        raise RecordingError(path, f"truth '{raw['truth']}'; valid: {', '.join(TRUTHS)}")
    machine_effects.check(path, raw.get("effects", {}))
    rate = raw.get("rate", RATES["machine"])
    if isinstance(rate, bool) or not isinstance(rate, (int, float)) or not rate >= MIN_RATE:
        raise RecordingError(path, f"rate = {rate!r}: the rig's sampling rate in Hz, at least {MIN_RATE:g}")
    run = raw.get("run", 1)
    if not (isinstance(run, int) and not isinstance(run, bool) and 1 <= run <= 99):
        raise RecordingError(path, f"run = {run!r}: an integer from 1 to 99 (the file's number)")
    declared = raw.get("declared_unbalance", {})
    if not isinstance(declared, dict) or set(declared) - DECLARED_KEYS:
        raise RecordingError(path, f"[declared_unbalance]: only {', '.join(sorted(DECLARED_KEYS))}")
    if any(not isinstance(v, (int, float)) or isinstance(v, bool) for v in declared.values()) \
            or declared.get("mass", 1.0) <= 0:
        raise RecordingError(path, "[declared_unbalance]: mass (kg, > 0) and angle_deg are numbers")
    return path, raw


def declared_scenario(scenario, cmp: dict, drum_centre):
    """The scenario with the campaign's declared unbalance (`[declared_unbalance]`)."""

    d = cmp.get("declared_unbalance", {})
    if not d:
        return scenario
    R = np.array(rotation_about(scenario.axis, np.radians(float(d.get("angle_deg", 0.0)))))
    centre = np.asarray(drum_centre, float)
    pos = centre + R @ (np.asarray(scenario.unbalance_position, float) - centre)
    return dataclasses.replace(scenario, unbalance_mass=float(d.get("mass", scenario.unbalance_mass)),
                               unbalance_position=pos)


def truth_run(spec, scenario, options, *, end_time=None, progress=None):
    """(Recording, info) of the truth machine's run. Where the feet stand under plate
    corners with mass (rigs/virtual/machine/housing.py) the foot forces are what the load
    cells under the feet read (`LoadCells`), not the assembly's forces on the housing."""
    if not any(hasattr(getattr(spec.components[f"foot_{s}"], "law", None), "cell_force") for s in FEET):
        rec, info, _ = run_cached(spec, scenario, options, progress=progress, end_time=end_time)
        return rec, info
    k = run_key(spec, scenario, options, end_time)
    if k not in _CELL_RUNS:
        cells = LoadCells()
        rec, info = simulate_run(spec, scenario, options, progress=progress, end_time=end_time,
                                 on_assembled=cells.attach)
        end = scenario.duration if end_time is None else float(end_time)
        forces = cells.signals(rec, scenario, end, [rec[f"force_{s}"].values[0] for s in FEET])
        _CELL_RUNS[k] = (dataclasses.replace(rec, signals={**rec.signals, **forces}), info)
    return _CELL_RUNS[k]


def generate(campaign: str | Path, out_dir: str | Path, *, truth_path: str | Path | None = None,
             end_time: float | None = None, progress=None) -> dict:
    """Simulate the truth machine and write its raw run; returns the summary."""

    path, cmp = load_machine_campaign(campaign)
    out_dir = Path(out_dir)
    truth_path = Path(truth_path) if truth_path else out_dir / f"{cmp['name']}.truth.json"
    try:
        start = np.datetime64(str(cmp["start_time"]).replace("Z", ""), "us")
    except ValueError:
        raise RecordingError(path, f"start_time '{cmp['start_time']}' is not an ISO time") from None
    base = load_machine_toml(DATA / "machines" / f"{cmp.get('machine', 'paper')}.toml")
    rate = float(cmp.get("rate", RATES["machine"]))
    scenario = load_scenario(DATA / "scenarios" / f"{cmp['scenario']}.toml")
    scenario = dataclasses.replace(scenario, rate=rate, tacho_rate=rate)
    scenario = declared_scenario(scenario, cmp, base.bodies["drum"].com)
    kind = cmp.get("truth", "virtual_lab")
    effects = dict(cmp.get("effects", {}))
    xi = truth_xi(base, dict(cmp.get("xi_factors", {}))) if kind == "virtual_lab" else paper_xi(base)
    truth = truth_spec(base, xi) if kind == "virtual_lab" else None
    # undeclared effects (machine_effects): on the machine and its spin, then on the signals;
    # the bench below still declares the scenario's own unbalance
    try:
        spec_t, scenario_t = machine_effects.apply_machine(effects, truth.spec if truth else base, scenario,
                                                           base.bodies["drum"].com)
    except ValueError as exc:         # e.g. plate corner masses heavier than the housing
        raise RecordingError(path, f"[effects]: {exc}") from None
    rec, info = truth_run(spec_t, scenario_t, SolverOptions(step=float(cmp.get("step", 1e-3))),
                          end_time=end_time, progress=progress)
    n = rec["force_LF"].values.size
    t = np.arange(n) / rate
    signals = machine_effects.apply_signals(effects, {s: rec[s].values for s in SIGNALS}, t,
                                            scenario.angle(t))
    signals["motor_speed"] = scenario.speed(t)
    signals["unbalance_estimate"] = np.full(n, scenario.unbalance_mass)
    rng = np.random.default_rng([int(cmp["seed"]), 3])
    tacho = Tachometer(pulses_per_rev=scenario.tacho_pulses_per_rev)
    bench = benches.run_machine(signals=signals, drum_angle=scenario.angle(t), rate=rate,
                                scenario=scenario.name, unbalance_mass=scenario.unbalance_mass,
                                unbalance_position=tuple(scenario.unbalance_position),
                                specimen=str(cmp.get("specimen", "")), rng=rng, tachometer=tacho)
    name = f"machine_{int(cmp.get('run', 1)):02d}_{scenario.name}"
    target = out_dir / "machine" / f"{name}.tdms"
    try:
        written = write_tdms(target, group=benches.GROUP, channels=bench.channels, start_time=start,
                             file_properties={"name": name, **bench.properties})
    except OSError as exc:
        raise RecordingError(target, f"cannot write the raw file: {exc.strerror or exc}") from None
    digest = sha256_file(written)
    manifest = {
        "campaign": cmp["name"], "campaign_sha256": hashlib.sha256(path.read_bytes()).hexdigest(),
        "seed": int(cmp["seed"]), "washlab_version": washlab_version(),
        "xi_truth": xi, "xi_paper": paper_xi(base), "xi_factors": dict(cmp.get("xi_factors", {})),
        "xi_units": {n: ("N m s/rad" if n.startswith("C") else "N m/rad") for n in XI_NAMES},
        "truth_models": ({"strut": truth.strut.manifest(), "foot": truth.foot.manifest(),
                          "bushing": "Eq. (15) linear with xi_truth; lower K from Table 7 "
                                     "(sinh progression and hysteresis of BushingTruth left out)"}
                         if truth else {"machine": f"the component models of {base.name}"}),
        "truth": kind, "effects": effects,
        "sensors": {sig: s.manifest() for sig, s in benches.SENSORS["machine"].items()
                    if sig in bench.realised},
        "tachometer": tacho.manifest(), "rate": rate,
        "simulation": {"scenario_file": scenario.source, "step_s": info["step_s"],
                       "simulated_s": info["stats"]["simulated_s"], "dof": info["dof"],
                       "formulation": info["formulation"]},
        "recordings": [{"file": written.relative_to(out_dir).as_posix(), "sha256": digest,
                        "rig": "machine", "wf_start_time": str(start),
                        "conditions": bench.conditions, "realised": bench.realised}],
    }
    try:
        write_json_atomic(truth_path, manifest, sort_keys=True)
    except OSError as exc:
        raise RecordingError(truth_path, f"cannot write the truth manifest: {exc.strerror or exc}") from None
    return {"campaign": cmp["name"], "seed": int(cmp["seed"]), "out": str(out_dir),
            "file": str(written), "bytes": written.stat().st_size, "truth": str(truth_path),
            "scenario": scenario.name, "simulated_s": info["stats"]["simulated_s"],
            "wall_s": info["stats"]["wall_s"], "channels": [c.name for c in bench.channels]}
