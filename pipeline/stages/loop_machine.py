"""The machine-level loop as a stage: files in, files out (`washlab loop --recording`).

`run_loop_machine(recording=..., out_dir=..., variant=..., db_path=... | machine_file=...)`
runs washlab.machine.loop.search on a machine-rig recording (an archive, or a raw
machine-rig file, which is ingested first with data/maps/machine.toml into
<out>/loop_machine_work/) and writes into <out>/loop/machine/ (the report's loop section
shows everything there):

- `machine_loop.json`: status ("accepted", "unexplained", "noise floor"), message, how the
  data were held out, E_D/E_F/E_M before and after on training and held-out data, the
  accepted effects with parameters and standard errors, every candidate with its
  signature, screening and held-out scores and the reason it was accepted or rejected,
  the residual signature before (and after);
- `augmented_model.json` when an effect is accepted: the record of the augmented model
  (the base variant or machine file, the recording, the effects in order with their
  parameters and how each augments the model, the errors before and after);
- with `write_variant` (`--write-variant`, a database and a base variant): the augmented
  model as a new database variant `<base>+loop:<label>` (or `variant_name`), derived from
  the base, its effects as records of family "loop_effect" with their uncertainties and
  provenance (washlab.machine.loop.variant); `washlab simulate/eigen/validate
  --variant` then run the augmented model. "yes": no accepted effect is an error (exit
  2, after the loop's results are written); "if_accepted" (`washlab run`): a variant
  only when something was accepted, a clash of names resolved by the effects' digest;
- `envelope_residual[_after].png` (the envelope residual against spin speed, displacements
  and forces) and `residual_orders[_after].png` (the raw residual's order map and its
  order-1 amplitude against speed).
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from washlab.pipeline.errors import PipelineInputError
from washlab.pipeline.stages.validate import archive_of
from washlab.machine.validation.compare import _base_spec, scenario_of
from washlab.machine.loop.variant import check_new_variant, effects_of, scenario_with_effects, write_loop_variant
from washlab.machine.loop import residual as lr
from washlab.machine.validation.envelope import load_validation_settings, _finite_or_none
from washlab.machine.loop.search import LoopMachineOptions, run
from washlab.rigs.archive.recording_file import read_recording
from washlab.machine.errors import MachineInputError
from washlab.pipeline.figures.loop_machine import envelope_residual_plot, order_plot
from washlab.rigs.fileio import write_json_atomic

WORK = "loop_machine_work"
RPM = 60.0 / (2.0 * math.pi)


def _archive(recording: Path, out_dir: Path) -> Path:
    return archive_of(recording, out_dir / WORK / "recording")


def _spec(db_path, variant, machine_file):
    if machine_file is None and (db_path is None or variant is None):
        raise PipelineInputError("the machine-level loop needs --variant with --db, or --machine-file")
    return _base_spec(None if db_path is None else str(db_path), variant,
                      None if machine_file is None else str(machine_file))


WRITE_MODES = ("no", "yes", "if_accepted")


def _check_write(write_variant: str, db_path, variant, machine_file, variant_name) -> None:
    """Refuse a variant that could not be written before anything runs."""
    if write_variant not in WRITE_MODES:
        raise PipelineInputError(f"write_variant '{write_variant}': one of {', '.join(WRITE_MODES)}")
    if write_variant == "no":
        if variant_name is not None:
            raise PipelineInputError("--variant-name needs --write-variant")
        return
    if machine_file is not None or db_path is None or variant is None:
        raise PipelineInputError("--write-variant stores the augmented model in the parameter database: "
                                 "it needs --variant with --db (not --machine-file)")
    check_new_variant(db_path, variant, variant_name)


def run_loop_machine(*, recording: Path, out_dir: Path, checks=(), variant: str | None = None,
                     db_path: Path | None = None, machine_file: Path | None = None,
                     scenario_file: Path | None = None, step: float = 1e-3, end: float | None = None,
                     max_effects: int = 1, max_sims: int = 3, plots: bool = True,
                     progress: bool = False, write_variant: str = "no",
                     variant_name: str | None = None) -> dict[str, Any]:
    """Run the machine-level loop; returns its summary (JSON-ready). `checks`: further
    recordings of the same machine, the loop's check runs (washlab.machine.loop.checks)."""

    out_dir = Path(out_dir)
    if step <= 0 or (end is not None and end <= 0) or max_effects < 1 or max_sims < 1:
        raise PipelineInputError("--step and --end must be positive, --max-effects and --max-sims at least 1")
    _check_write(write_variant, db_path, variant, machine_file, variant_name)
    spec = _spec(db_path, variant, machine_file)
    settings = load_validation_settings()

    def load(path, scenario_file=None):
        archive = _archive(Path(path), out_dir)
        # the channels the comparison needs, and the tachometer: refused before any simulation
        lr.read_measured(archive, tuple(settings.displacement_channels + settings.force_channels))
        rec = read_recording(archive, signals=["force_LF"])
        # a base variant that a loop augmented before: its extra unbalance joins the declared one
        return archive, scenario_with_effects(spec, scenario_of(rec, archive, scenario_file))

    archive, scenario = load(recording, scenario_file)       # check runs name their own scenario
    check_runs = [load(path) for path in checks]
    if any(Path(a).resolve() == Path(archive).resolve() for a, _ in check_runs):
        raise PipelineInputError(f"{recording}: given as the loop's run and as a check run")
    options = LoopMachineOptions(step=step, end=end, max_effects=max_effects, max_sims=max_sims)
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(unit="s sim", desc="loop (machine)", leave=False)
    try:
        result = run(archive, spec, scenario, options, progress=None if bar is None else bar.update,
                     checks=check_runs)
    finally:
        if bar is not None:
            bar.close()
    arrays = result.pop("_arrays")
    model = result.pop("model")
    folder = out_dir / "loop" / "machine"
    folder.mkdir(parents=True, exist_ok=True)
    base_name = variant if machine_file is None else str(machine_file)
    summary: dict[str, Any] = {"level": "machine", "variant": spec.name, "base": base_name,
                               "recording": str(archive), "scenario": scenario.name, **result}
    pair = arrays["pair"]
    whole = pair.train | pair.hold
    summary["whole_run"] = {"before": _window(pair, arrays["before"], whole),
                            "after": _window(pair, arrays["after"], whole) if result["accepted"] else None}
    sensors = [e.label or e.effect for e in effects_of(spec) if e.level == "sensor"]
    if sensors:
        summary["base_sensor_effects_not_applied"] = sensors
    _trim(summary)
    figures = []
    if plots:
        pair = arrays["pair"]
        figures.append(str(envelope_residual_plot(pair, arrays["before"], folder / "envelope_residual.png",
                                                  f"{spec.name}: envelope residual")))
        figures.append(str(order_plot(pair, arrays["before"], folder / "residual_orders.png",
                                      f"{spec.name}: orders of the raw residual")))
        if result["accepted"]:
            label = " + ".join(e["label"] for e in result["accepted"])
            figures.append(str(envelope_residual_plot(pair, arrays["after"], folder / "envelope_residual_after.png",
                                                      f"{spec.name} + {label}: envelope residual")))
            figures.append(str(order_plot(pair, arrays["after"], folder / "residual_orders_after.png",
                                          f"{spec.name} + {label}: orders of the raw residual")))
    summary["figures"] = figures
    if result["accepted"]:
        record = {"kind": "washlab machine-level loop: augmented model", "base_variant": variant,
                  "base_machine_file": None if machine_file is None else str(machine_file),
                  "database": None if db_path is None else str(db_path), "recording": str(archive),
                  "scenario": scenario.name, "effects": result["accepted"],
                  "apply": "washlab.machine.loop.candidates.CANDIDATES[effect].apply, in order "
                           "(machine effects change the machine or the scenario's unbalance, sensor "
                           "effects the simulated signals)",
                  "scenario_unbalance_after": {"mass_kg": float(model.scenario.unbalance_mass),
                                               "position_m": [float(x) for x in model.scenario.unbalance_position]},
                  "errors_before": result["before"], "errors_after": result["after"]}
        summary["augmented_model_file"] = str(_write(folder / "augmented_model.json", record))
    summary["summary_file"] = str(folder / "machine_loop.json")
    summary["variant_written"] = None
    _write(folder / "machine_loop.json", summary)
    if write_variant == "no" or (write_variant == "if_accepted" and not result["accepted"]):
        return summary
    if not result["accepted"]:
        raise PipelineInputError(f"{archive}: the machine-level loop accepted no effect ({summary['status']}); "
                                 f"no variant written. Its results are in {folder}")
    try:
        written = write_loop_variant(db_path, base=variant, summary=summary, scenario=scenario, spec=spec,
                                     recording=archive, name=variant_name,
                                     on_clash="digest" if write_variant == "if_accepted" else "refuse",
                                     summary_file=summary["summary_file"])
    except MachineInputError as exc:
        raise MachineInputError(f"{exc} (the loop's results are in {folder}; no variant written)") from None
    summary["variant_written"] = written
    _write(folder / "machine_loop.json", summary)
    return summary


def _window(pair, signals: dict, mask) -> dict:
    """E_D, E_F, E_M of `signals` on the samples `mask` of the loop's pair (the loop's own
    measure: offsets removed, contours on the pair's grid)."""
    return lr.error_measures(pair, signals, mask)


def _trim(doc: dict) -> None:
    """Keep the summary readable in the report: no long arrays."""
    for key in ("signature_before", "signature_after"):
        sig = doc.get(key)
        if isinstance(sig, dict) and isinstance(sig.get("force_peak"), dict):
            sig["force_peak"] = {k: v for k, v in sig["force_peak"].items() if not k.startswith("profile")}


def _write(path: Path, doc: dict) -> Path:
    write_json_atomic(path, _finite_or_none(_plain(doc)), sort_keys=True)
    return path


def _plain(obj):
    if isinstance(obj, dict):
        return {str(k): _plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, (str, int, float, bool)) or obj is None:
        return obj
    return str(obj)
