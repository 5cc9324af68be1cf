"""The machine-level loop as a stage: files in, files out (`washlab loop --recording`).

`run_loop_machine(MachineLoopRequest(recording=..., machine=MachineSource(...)), out_dir)`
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
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from washlab.machine.errors import MachineInputError
from washlab.machine.loop import residual as lr
from washlab.machine.loop.search import run
from washlab.machine.loop.context import LoopMachineOptions
from washlab.machine.loop.variant import check_new_variant, write_loop_variant
from washlab.machine.validation.compare import scenario_of
from washlab.machine.validation.envelope import finite_or_none, load_validation_settings
from washlab.pipeline.errors import PipelineInputError
from washlab.pipeline.stages.progress import SimulatedTime
from washlab.pipeline.figures.loop_machine import envelope_residual_plot, order_plot
from washlab.pipeline.machines import load_machine
from washlab.pipeline.stages.validate import archive_of
from washlab.rigs.archive.read import read_recording
from washlab.rigs.fileio import write_json_atomic

WORK = "loop_machine_work"
RPM = 60.0 / (2.0 * math.pi)
WRITE_MODES = ("no", "yes", "if_accepted")


@dataclass(frozen=True)
class MachineSource:
    """The machine the loop starts from: a database variant, or a machine file."""

    variant: str | None = None
    db_path: Path | None = None
    machine_file: Path | None = None

    def load(self):
        if self.machine_file is None and (self.db_path is None or self.variant is None):
            raise PipelineInputError("the machine-level loop needs --variant with --db, or --machine-file")
        return load_machine(None if self.machine_file is None else str(self.machine_file),
                            None if self.db_path is None else str(self.db_path), self.variant)


@dataclass(frozen=True)
class MachineLoopRequest:
    """One machine-level loop: the run fitted, its check runs (further recordings of the
    same machine, washlab.machine.loop.checks), the machine, the search's settings and
    what to write. `write_variant`: "no", "yes" (no accepted effect is an error),
    "if_accepted" (`washlab run`: a variant only when something was accepted)."""

    recording: Path
    machine: MachineSource
    checks: tuple = ()
    scenario_file: Path | None = None
    step: float = 1e-3
    end: float | None = None
    max_effects: int = 1
    max_sims: int = 3
    plots: bool = True
    progress: bool = False
    write_variant: str = "no"
    variant_name: str | None = None

    def check(self) -> None:
        """Refuse bad settings and a variant that could not be written, before anything runs."""
        if self.step <= 0 or (self.end is not None and self.end <= 0) or self.max_effects < 1 \
                or self.max_sims < 1:
            raise PipelineInputError("--step and --end must be positive, --max-effects and --max-sims at least 1")
        if self.write_variant not in WRITE_MODES:
            raise PipelineInputError(f"write_variant '{self.write_variant}': one of {', '.join(WRITE_MODES)}")
        m = self.machine
        if self.write_variant == "no":
            if self.variant_name is not None:
                raise PipelineInputError("--variant-name needs --write-variant")
            return
        if m.machine_file is not None or m.db_path is None or m.variant is None:
            raise PipelineInputError("--write-variant stores the augmented model in the parameter database: "
                                     "it needs --variant with --db (not --machine-file)")
        check_new_variant(m.db_path, m.variant, self.variant_name)


def run_loop_machine(request: MachineLoopRequest, out_dir: Path) -> dict[str, Any]:
    """Run the machine-level loop; returns its summary (JSON-ready, module docstring)."""
    out_dir = Path(out_dir)
    request.check()
    spec = request.machine.load()
    archive, scenario = _load_run(spec, request.recording, out_dir, request.scenario_file)
    check_runs = [_load_run(spec, path, out_dir) for path in request.checks]   # they name their own scenario
    if any(Path(a).resolve() == Path(archive).resolve() for a, _ in check_runs):
        raise PipelineInputError(f"{request.recording}: given as the loop's run and as a check run")
    result = _search(request, archive, spec, scenario, check_runs)
    arrays, model = result.pop("_arrays"), result.pop("model")
    folder = out_dir / "loop" / "machine"
    folder.mkdir(parents=True, exist_ok=True)
    summary = _summary(request, spec, archive, scenario, result, arrays)
    summary["figures"] = _figures(folder, spec.name, arrays, result["accepted"]) if request.plots else []
    if result["accepted"]:
        record = _augmented_record(request, archive, scenario, result, model)
        summary["augmented_model_file"] = str(_write(folder / "augmented_model.json", record))
    summary["summary_file"] = str(folder / "machine_loop.json")
    summary["variant_written"] = None
    _write(folder / "machine_loop.json", summary)
    if request.write_variant == "no" or (request.write_variant == "if_accepted" and not result["accepted"]):
        return summary
    summary["variant_written"] = _store_variant(request, summary, scenario, spec, archive, folder)
    _write(folder / "machine_loop.json", summary)
    return summary


def _load_run(spec, path: Path, out_dir: Path, scenario_file=None):
    """(archive, scenario) of one run: a raw file ingested first, the channels the comparison
    needs and the tachometer checked before any simulation; a base variant that a loop
    augmented before brings its extra unbalance into the declared one."""
    settings = load_validation_settings()
    archive = archive_of(Path(path), out_dir / WORK / "recording")
    lr.read_measured(archive, tuple(settings.displacement_channels + settings.force_channels))
    rec = read_recording(archive, signals=["force_LF"])
    return archive, spec.scenario_with_effects(scenario_of(rec, archive, scenario_file))


def _search(request: MachineLoopRequest, archive, spec, scenario, check_runs) -> dict:
    options = LoopMachineOptions(step=request.step, end=request.end, max_effects=request.max_effects,
                                 max_sims=request.max_sims)
    with SimulatedTime("loop (machine)", enabled=request.progress) as bar:
        return run(archive, spec, scenario, options, progress=bar, checks=check_runs)


def _summary(request, spec, archive, scenario, result: dict, arrays: dict) -> dict[str, Any]:
    m = request.machine
    base_name = m.variant if m.machine_file is None else str(m.machine_file)
    summary: dict[str, Any] = {"level": "machine", "variant": spec.name, "base": base_name,
                               "recording": str(archive), "scenario": scenario.name, **result}
    pair = arrays["pair"]
    whole = pair.train | pair.hold
    summary["whole_run"] = {"before": _window(pair, arrays["before"], whole),
                            "after": _window(pair, arrays["after"], whole) if result["accepted"] else None}
    sensors = [e.label or e.effect for e in spec.effects if e.level == "sensor"]
    if sensors:
        summary["base_sensor_effects_not_applied"] = sensors
    _trim(summary)
    return summary


def _figures(folder: Path, name: str, arrays: dict, accepted: list) -> list[str]:
    pair = arrays["pair"]
    figures = [str(envelope_residual_plot(pair, arrays["before"], folder / "envelope_residual.png",
                                          f"{name}: envelope residual")),
               str(order_plot(pair, arrays["before"], folder / "residual_orders.png",
                              f"{name}: orders of the raw residual"))]
    if accepted:
        label = " + ".join(e["label"] for e in accepted)
        figures.append(str(envelope_residual_plot(pair, arrays["after"], folder / "envelope_residual_after.png",
                                                  f"{name} + {label}: envelope residual")))
        figures.append(str(order_plot(pair, arrays["after"], folder / "residual_orders_after.png",
                                      f"{name} + {label}: orders of the raw residual")))
    return figures


def _augmented_record(request, archive, scenario, result: dict, model) -> dict:
    m = request.machine
    return {"kind": "washlab machine-level loop: augmented model", "base_variant": m.variant,
            "base_machine_file": None if m.machine_file is None else str(m.machine_file),
            "database": None if m.db_path is None else str(m.db_path), "recording": str(archive),
            "scenario": scenario.name, "effects": result["accepted"],
            "apply": "washlab.machine.loop.candidates.CANDIDATES[effect].apply, in order "
                     "(machine effects change the machine or the scenario's unbalance, sensor "
                     "effects the simulated signals)",
            "scenario_unbalance_after": {"mass_kg": float(model.scenario.unbalance_mass),
                                         "position_m": [float(x) for x in model.scenario.unbalance_position]},
            "errors_before": result["before"], "errors_after": result["after"]}


def _store_variant(request, summary: dict, scenario, spec, archive, folder: Path) -> dict:
    if not summary["accepted"]:
        raise PipelineInputError(f"{archive}: the machine-level loop accepted no effect ({summary['status']}); "
                                 f"no variant written. Its results are in {folder}")
    try:
        return write_loop_variant(request.machine.db_path, base=request.machine.variant, summary=summary,
                                  scenario=scenario, spec=spec, recording=archive, name=request.variant_name,
                                  on_clash="digest" if request.write_variant == "if_accepted" else "refuse",
                                  summary_file=summary["summary_file"])
    except MachineInputError as exc:
        raise MachineInputError(f"{exc} (the loop's results are in {folder}; no variant written)") from None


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
    write_json_atomic(path, finite_or_none(_plain(doc)), sort_keys=True)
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
