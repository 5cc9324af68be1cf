"""The chain of `washlab run`: ingest -> average -> fit -> db -> eigen -> simulate -> validate
-> report.

`plan_run(settings, data_dir, out_dir)` turns a pipeline file (data/pipeline.toml) into the
orchestrator's stages, each reading only what an earlier stage wrote under `out_dir`:

    recordings/<rig>/     ingest of <data>/raw/<rig>/ with <data>/maps/<rig>.toml
    cycles/<rig>/         averaged cycles
    fits/                 <component>.fit.json and loop figures
    params.db, db/        the database: the machine file as its variant, the fits as records,
                          and the variant `fitted-<hash>` (the base variant with the fitted
                          records) exported as db/machine.toml (pipeline/stages/db.py)
    loop/                 the component-level loop on the chosen fits
    machine/              eigen.json and the Campbell diagram of that variant
    verification/         the Fig. 19 convergence study on the start of a scenario
    simulations/          one machine-rig recording per scenario
    validation/           contour envelopes, E_D, E_F, E_M against each machine-rig recording
    studies/<spec>/       parameter studies of that variant (pipeline/study/run.py; points kept in
                          study_work/<spec>/ so that a rerun computes only new points)
    report.html

A stage whose inputs are absent (no raw files of a rig, no machine-rig recording to
validate against) is left out, and the manifest and summary say so.
"""
from __future__ import annotations

import json
import shutil
import tomllib
from pathlib import Path
from typing import Any

from washlab.pipeline.errors import PipelineInputError
from washlab.pipeline.orchestrator import StageSpec
from washlab.pipeline.stage_graph import Matching
from washlab.rigs.fileio import write_json_atomic
from washlab.rigs.names import safe_name
from washlab.rigs.ingest.stage import expand_paths, run_ingest
from washlab.pipeline.figures.average import plot_averaging
from washlab.rigs.average import run_average
from washlab.rigs.signals.settings import AverageSettings
from washlab.pipeline.stages.fit import run_fit
from washlab.pipeline.stages.db import run_db
from washlab.pipeline.stages.eigen import REFERENCE_MACHINES, run_eigen
from washlab.pipeline.machines import load_machine
from washlab.pipeline.stages.loop_component import TooFewExperiments, run_loop_component
from washlab.machine.solve.scenarios import load_scenario
from washlab.pipeline.stages.verify import run_verify
from washlab.machine.solve.simulate import DEFAULT_STEP, SolverOptions, simulate_to_archive
from washlab.pipeline.stages.progress import SimulatedTime
from washlab.pipeline.stages.validate import MAX_SIMS, run_validate
from washlab.pipeline.stages.loop_machine import MachineLoopRequest, MachineSource, run_loop_machine
from washlab.machine.objectives import SETTINGS_FILE
from washlab.pipeline.study.run import run_study
from washlab.pipeline.study.spec import load_study
from washlab.pipeline.report.build import run_report

RIG_COMPONENT = {"strut": "strut", "foot": "foot", "bushing": "bushing"}   # rig -> fitted component


def load_settings(path: Path) -> dict[str, Any]:
    try:
        return tomllib.loads(Path(path).read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise PipelineInputError(f"{path}: pipeline file not found") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise PipelineInputError(f"{path}: not a valid pipeline file: {exc}") from None


def _section(settings: dict, name: str) -> dict[str, Any]:
    value = settings.get(name, {})
    if not isinstance(value, dict):
        raise PipelineInputError(f"pipeline file: [{name}] must be a table")
    return value


def _fresh(folder: Path) -> Path:
    """An empty output folder: a stage owns its folder and rewrites it whole."""
    if folder.exists():
        shutil.rmtree(folder)
    folder.mkdir(parents=True)
    return folder


def plan_run(settings: dict[str, Any], data_dir: Path, out_dir: Path, *,
             progress: bool = True) -> tuple[list[StageSpec], list[str]]:
    """The stages of a run, and what it leaves out (with the reason)."""

    stages: list[StageSpec] = []
    left_out: list[str] = []
    ingest, average, fit = (_section(settings, n) for n in ("ingest", "average", "fit"))
    rigs = [r for r in ingest.get("rigs", ["foot", "strut", "bushing", "machine"])]
    present = []
    for rig in rigs:
        raw = data_dir / "raw" / rig
        if not (raw.is_dir() and expand_paths([raw])):
            left_out.append(f"ingest {rig}: no raw files in {raw}")
            continue
        present.append(rig)
        stages.append(_ingest_stage(rig, raw, data_dir / "maps" / f"{rig}.toml", out_dir,
                                    bool(ingest.get("attach_raw", False))))
        if rig in RIG_COMPONENT:
            stages.append(_average_stage(rig, out_dir, average, progress))
            stages.append(_fit_stage(RIG_COMPONENT[rig], rig, out_dir, fit, progress))
    fitted = [RIG_COMPONENT[r] for r in present if r in RIG_COMPONENT]
    db = _section(settings, "db")
    stages.append(_db_stage(fitted, data_dir / db.get("machine", "machines/paper.toml"), out_dir, db))
    loop = _section(settings, "loop")
    for component in loop.get("components", []):
        if component in fitted:
            stages.append(_loop_stage(component, out_dir, progress))
        else:
            left_out.append(f"loop {component}: no {component} fit in this run")
    machine_toml = out_dir / "db" / "machine.toml"
    stages.append(_eigen_stage(machine_toml, out_dir, _section(settings, "machine")))
    verify = _section(settings, "verify")
    if verify.get("scenario"):
        stages.append(_verify_stage(machine_toml, data_dir / verify["scenario"], out_dir, verify,
                                    progress))
    sim = _section(settings, "simulate")
    for scenario in sim.get("scenarios", []):
        stages.append(_simulate_stage(machine_toml, data_dir / scenario, out_dir, sim, progress))
    validation = _section(settings, "validate")
    if "machine" not in present:
        left_out.append("validate: no machine-rig recording in raw/machine to validate against")
    else:
        stages.append(_validate_stage(out_dir, validation, progress))
        if loop.get("machine", True):
            stages.append(_loop_machine_stage(out_dir, loop, progress))
        else:
            left_out.append("loop machine (the machine-level loop, a few simulations): "
                            "[loop] machine = false in the pipeline file")
        if not validation.get("identify", False):
            left_out.append("validate --identify (xi of Eq. 23 by repeated simulation, several "
                            "minutes): set [validate] identify = true in the pipeline file")
    study = _section(settings, "study")
    for spec in study.get("specs", []):
        stages.append(_study_stage(machine_toml, data_dir / spec, out_dir, study, progress))
    stages.append(_report_stage(out_dir))
    return stages, left_out


def _ingest_stage(rig: str, raw: Path, map_path: Path, out_dir: Path, attach_raw: bool) -> StageSpec:
    target = out_dir / "recordings" / rig

    def run():
        result = run_ingest([raw], rig, map_path, _fresh(target), attach_raw=attach_raw)
        return {"ingested": len(result["ingested"]), "failed": result["failed"]}

    return StageSpec(f"ingest:{rig}", run, inputs=[raw, map_path],
                     params={"rig": rig, "attach_raw": attach_raw}, outputs=[target],
                     code=("rigs", "pipeline"))


def _average_stage(rig: str, out_dir: Path, settings: dict, progress: bool) -> StageSpec:
    """The average stage of `rig`; `settings`: the pipeline file's [average] table, whose
    keys are AverageSettings' (docs/averaging.md); an unknown key or a bad value is refused."""
    source, target = out_dir / "recordings" / rig, out_dir / "cycles" / rig
    try:
        params = AverageSettings.from_mapping(settings, "pipeline file [average]").as_dict()
    except ValueError as exc:
        raise PipelineInputError(str(exc)) from None

    def run():
        result = run_average([source], _fresh(target), figure=plot_averaging, progress=progress,
                             **params)
        return {k: v for k, v in result.items() if k in ("averaged", "failed", "out_dir")}

    return StageSpec(f"average:{rig}", run, inputs=[source], params=params, outputs=[target],
                     code=("rigs", "pipeline"))


def _fit_stage(component: str, rig: str, out_dir: Path, settings: dict, progress: bool) -> StageSpec:
    source, target = out_dir / "cycles" / rig, out_dir / "fits"
    models = settings.get(component, "all")
    params = {"models": models, "iwan_elements": int(settings.get("iwan_elements", 5)),
              "loo": bool(settings.get("leave_one_out", True))}

    outputs = Matching(target, f"{component}.*")

    def run():
        for old in outputs():
            old.unlink()
        result = run_fit(sorted(source.glob("*.cycle.json")), component, models, target,
                         iwan_elements=params["iwan_elements"], loo=params["loo"], progress=progress)
        return {k: result[k] for k in ("fit_file", "table", "best_model", "n_cycles")}

    return StageSpec(f"fit:{component}", run, inputs=[source], params=params, outputs=outputs,
                     code=("components", "rigs", "pipeline"))


def _db_stage(components: list[str], machine_file: Path, out_dir: Path, settings: dict) -> StageSpec:
    fits = [out_dir / "fits" / f"{c}.fit.json" for c in components]
    target, db_path = out_dir / "db", out_dir / "params.db"
    params = {"base_variant": settings.get("base_variant", "paper"),
              "strut_damper": settings.get("strut_damper", "haversine"),
              "foot": settings.get("foot", "best")}

    def run():
        return run_db(db_path, _fresh(target), machine_file=machine_file, fit_files=fits, **params)

    return StageSpec("db", run, inputs=fits + [machine_file], params=params,
                     outputs=[target / "machine.toml", target / "chain.json", target / "summary.json",
                              db_path],
                     code=("machine", "components", "pipeline"))


def _eigen_stage(machine_toml: Path, out_dir: Path, settings: dict) -> StageSpec:
    target = out_dir / "machine"
    rpms = [float(r) for r in settings.get("eigen_rpm", [0, 250, 500, 750, 1000])]

    def run():
        return run_eigen(machine_toml, _fresh(target), rpms)

    return StageSpec("eigen", run, inputs=[machine_toml, *REFERENCE_MACHINES], params={"rpm": rpms},
                     outputs=[target], code=("machine", "components", "pipeline"))


def _loop_stage(component: str, out_dir: Path, progress: bool) -> StageSpec:
    fit, target = out_dir / "fits" / f"{component}.fit.json", out_dir / "loop"
    cycles = out_dir / "cycles" / {v: k for k, v in RIG_COMPONENT.items()}[component]

    outputs = Matching(target, f"*{component}*")

    def run():
        for old in outputs():
            old.unlink()
        try:
            result = run_loop_component(fit, out_dir, progress=progress,
                                        cycle_paths=sorted(cycles.glob("*.cycle.json")))
        except TooFewExperiments as exc:     # e.g. 2 bushings of each type: none to hold out
            target.mkdir(parents=True, exist_ok=True)
            write_json_atomic(target / f"component_{component}.json",
                              {"level": "component", "component": component,
                               "status": "not run", "message": str(exc)})
            return {"status": "not run"}
        return {k: result[k] for k in ("status", "accepted") if k in result}

    return StageSpec(f"loop:{component}", run, inputs=[fit, cycles], outputs=outputs,
                     code=("components", "rigs", "pipeline"))


def _verify_stage(machine_toml: Path, scenario: Path, out_dir: Path, settings: dict,
                  progress: bool) -> StageSpec:
    target = out_dir / "verification"
    params = {"steps_ms": [float(h) for h in settings.get("steps_ms", [8, 4, 2, 1, 0.5])],
              "end": settings.get("end"), "signal": settings.get("signal", "force_LF")}

    def run():
        result = run_verify(load_machine(str(machine_toml)), load_scenario(scenario),
                            [h * 1e-3 for h in params["steps_ms"]], _fresh(target),
                            end_time=params["end"], signal=params["signal"], progress=progress)
        return {"converged_step_s": result["converged_step_s"],
                "rel_max_diff": {r["step_s"]: r["rel_max_diff"] for r in result["runs"]}}

    return StageSpec("verify", run, inputs=[machine_toml, scenario], params=params,
                     outputs=[target], code=("machine", "components", "pipeline"))


def _simulate_stage(machine_toml: Path, scenario: Path, out_dir: Path, settings: dict,
                    progress: bool) -> StageSpec:
    target = out_dir / "simulations" / safe_name(scenario.stem, "scenario", scenario)
    params = {"step": float(settings.get("step", DEFAULT_STEP)),
              "formulation": settings.get("formulation", "fast")}

    def run():
        spec = load_machine(str(machine_toml))
        sc = spec.scenario_with_effects(load_scenario(scenario))
        options = SolverOptions(step=params["step"], formulation=params["formulation"])
        with SimulatedTime(f"simulate {scenario.stem}", enabled=progress) as bar:
            result = simulate_to_archive(spec, sc, _fresh(target), options, progress=bar)
        return {k: result[k] for k in ("path", "simulated_s", "wall_s", "real_time_factor",
                                       "equilibrium_offset_mm")}

    return StageSpec(f"simulate:{scenario.stem}", run, inputs=[machine_toml, scenario],
                     params=params, outputs=[target], code=("machine", "components", "rigs"))


def _validate_stage(out_dir: Path, settings: dict, progress: bool) -> StageSpec:
    """Validate the run's variant against every ingested machine-rig recording."""
    source, target = out_dir / "recordings" / "machine", out_dir / "validation"
    machine_toml, chain_json = out_dir / "db" / "machine.toml", out_dir / "db" / "chain.json"
    params = {"step": float(settings.get("step", DEFAULT_STEP)), "end": settings.get("end"),
              "identify": bool(settings.get("identify", False)),
              "max_sims": int(settings.get("max_sims", MAX_SIMS)), "workers": int(settings.get("workers", 2))}

    def run():
        recordings = sorted(source.glob("*.mcap"))
        if not recordings:
            raise PipelineInputError(f"{source}: no machine-rig recording was ingested")
        variant = json.loads(chain_json.read_text())["variant"]
        _fresh(target)
        results = []
        for i, rec in enumerate(recordings):   # the first in validation/, the others in validation/<name>/
            results.append(run_validate(variant=variant, recording=rec, out_dir=out_dir,
                                        db_path=out_dir / "params.db", step=params["step"],
                                        end=params["end"], identify=params["identify"],
                                        max_sims=params["max_sims"], workers=params["workers"],
                                        scheduler=settings.get("scheduler"),
                                        progress=progress, subfolder=None if i == 0 else rec.stem))
        return {"validated": [{k: r.get(k) for k in ("variant", "recording", "scenario", "before",
                                                     "after", "xi_after")} for r in results]}

    # params.db: read, and written by --identify (xi stored as a variant)
    return StageSpec("validate", run, inputs=[source, machine_toml, out_dir / "params.db"],
                     params=params, outputs=[target, out_dir / "params.db"],
                     code=("machine", "components", "rigs", "pipeline"))


def _loop_machine_stage(out_dir: Path, settings: dict, progress: bool) -> StageSpec:
    """The machine-level loop (pipeline/stages/loop_machine.py) of the run's variant on the
    first ingested machine-rig recording, the others its check runs; results in loop/machine/, and an accepted
    effect's augmented model as a variant of params.db (`<variant>+loop:<effect>`)."""
    source, target = out_dir / "recordings" / "machine", out_dir / "loop" / "machine"
    machine_toml, chain_json = out_dir / "db" / "machine.toml", out_dir / "db" / "chain.json"
    params = {"step": float(settings.get("machine_step", 1e-3)), "end": settings.get("machine_end"),
              "max_sims": int(settings.get("machine_max_sims", 3)),
              "max_effects": int(settings.get("machine_max_effects", 1))}

    def run():
        recordings = sorted(source.glob("*.mcap"))
        if not recordings:
            raise PipelineInputError(f"{source}: no machine-rig recording was ingested")
        _fresh(target)
        machine = MachineSource(variant=json.loads(chain_json.read_text())["variant"],
                                db_path=out_dir / "params.db")
        r = run_loop_machine(MachineLoopRequest(recordings[0], machine, checks=tuple(recordings[1:]),
                                                step=params["step"], end=params["end"],
                                                max_sims=params["max_sims"], max_effects=params["max_effects"],
                                                progress=progress, write_variant="if_accepted"), out_dir)
        out = {k: r.get(k) for k in ("status", "message", "recording")}
        out["variant_written"] = (r.get("variant_written") or {}).get("variant")
        return out

    # params.db: read, and written when an effect is accepted (its augmented variant)
    return StageSpec("loop:machine", run, inputs=[source, machine_toml, out_dir / "params.db"],
                     params=params, outputs=[target, out_dir / "params.db"],
                     code=("machine", "components", "rigs", "pipeline"))


def _study_stage(machine_toml: Path, spec: Path, out_dir: Path, settings: dict,
                 progress: bool) -> StageSpec:
    """A parameter study (pipeline/study/run.py) of the run's variant: results in
    studies/<spec stem>/, the stored points in study_work/<spec stem>/ (kept across runs,
    outside the folder the report reads)."""
    stem = safe_name(spec.stem, "study", spec)
    target, work = out_dir / "studies" / stem, out_dir / "study_work" / stem
    params = {"workers": int(settings.get("workers", 2))}
    inputs = [machine_toml, spec]
    try:
        responses = load_settings(spec).get("responses")
    except PipelineInputError:
        responses = None                  # the stage itself reports the bad spec
    if isinstance(responses, dict) and isinstance(responses.get("scenario"), str):
        # the F_Kp point and the default friction coefficient of the scenario responses
        inputs += [(spec.parent / responses["scenario"]).resolve(), SETTINGS_FILE]

    def run():
        # absolute: a spec's own relative paths are taken from the spec's folder, the
        # build folder's from where the run started
        base = {"machine": str(machine_toml.resolve())}
        load_study(spec, base_override=base)      # a bad spec fails before anything is removed
        # the scheduler is not a parameter: a point is the same wherever it is computed
        result = run_study(spec, _fresh(target), work_dir=work, workers=params["workers"],
                           scheduler=settings.get("scheduler"), base_override=base, progress=progress)
        return {k: result[k] for k in ("study", "points", "computed", "reused", "wall_s")}

    return StageSpec(f"study:{spec.stem}", run, inputs=inputs, params=params, outputs=[target],
                     code=("machine", "components", "rigs", "pipeline"))


def _report_stage(out_dir: Path) -> StageSpec:
    report = out_dir / "report.html"
    inputs = [out_dir / d for d in ("recordings", "cycles", "fits", "db", "machine", "verification",
                                    "simulations", "validation", "loop", "studies", "params.db")]

    def run():
        return run_report(out_dir, report)

    return StageSpec("report", run, inputs=inputs, outputs=[report], code=("pipeline",))

