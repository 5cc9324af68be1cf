"""The validate stage: contour-envelope validation of a variant, and identification of xi.

`run_validate(variant=..., recording=..., out_dir=...)` simulates the variant under the
recording's scenario, writes <out>/validation/errors.json (E_D, E_F, E_M, per-channel
peak-to-peak, envelope_errors.save_envelope_errors) and the contour plots against spin speed
(displacements.png, Fig. 22; forces.png, Fig. 23).

With identify=True it then finds xi (Eq. 23) by repeated simulation (`run_identify_xi`) and
writes errors.json with "before" and "after" entries, the plots of the identified variant
(*_after.png) and identification.json (every simulation's xi, E_M and time). xi* is
stored in the database as new bushing records and a new variant
`<variant>-xi-<hash>` (washlab.machine.database.merge.fitted_variant).

The optimiser and its settings are washlab.pipeline.stages.identify_xi's.
"""
from __future__ import annotations

import hashlib
import json
import time
from pathlib import Path
from typing import Any

from washlab.pipeline.errors import PipelineInputError
from washlab.pipeline.figures.files import save_figure
from washlab.data import shipped
from washlab.machine.validation.envelope import contour_figure, load_validation_settings, save_envelope_errors, finite_or_none
from washlab.machine.validation.compare import compare, xi_of, with_xi, XI_UNITS, STRUTS
from washlab.machine.solve.simulate import DEFAULT_STEP
from washlab.pipeline.machines import load_machine
from washlab.rigs.ingest.stage import run_ingest
from washlab.rigs.fileio import write_json_atomic, sha256_file, washlab_version
from washlab.pipeline.stages.identify_xi import run_identify_xi
from washlab.pipeline.stages.progress import SimulatedTime
from washlab.machine.database.connection import now_utc, open_db, transaction
from washlab.machine.database.records import add_record, add_run
from washlab.machine.database.variants import add_variant, list_variants

# The simulation budget of the identification (--identify), for `washlab validate
# --max-sims` and `[validate] max_sims` of a pipeline file alike: the 80 simulations of
# docs/notes/validation-identification.md (5 optimiser iterations on the shipped run).
MAX_SIMS = 80
WORK = "validate_work"          # <out>/validate_work/: the ingested recording, the stored simulations
                                # (outside validation/, which the report reads whole)


def _plots(contours: dict, settings, folder: Path, suffix: str, title: str) -> list[str]:
    """Fig. 22 and 23 of one run; `title` names the recording and the variant (and, with
    the identification, before or after xi*), and each figure's title its quantity."""
    sim, meas = contours["sim"], contours["meas"]
    disp = {c: (sim[c], meas[c]) for c in settings.displacement_channels}
    force = {c: (sim[c], meas[c]) for c in settings.force_channels}
    return [str(save_figure(contour_figure(disp, title=f"P_TC displacements (Fig. 22), {title}",
                                           scale=1e3, unit="mm"), folder / f"displacements{suffix}.png")),
            str(save_figure(contour_figure(force, title=f"Foot forces (Fig. 23), {title}", unit="N"),
                            folder / f"forces{suffix}.png"))]


def _spec(db_path, variant, machine_file):
    return load_machine(None if machine_file is None else str(machine_file),
                        None if db_path is None else str(db_path), variant)


def validation_archive(recording: Path, out_dir: Path, channel_map: Path | None = None) -> Path:
    """The recording as an archive: an .mcap as it is, a raw machine-rig file ingested
    (data/maps/machine.toml, or `channel_map`) into <out>/validate_work/recording/."""
    return archive_of(recording, out_dir / WORK / "recording", channel_map=channel_map)


def archive_of(recording: Path, work_dir: Path, channel_map: Path | None = None) -> Path:
    """A machine-rig recording as an archive: an .mcap as it is, a raw file ingested with
    `channel_map` (default data/maps/machine.toml, the project's own rig) into `work_dir`."""
    if not recording.exists():
        raise PipelineInputError(f"recording {recording} does not exist")
    if recording.suffix.lower() == ".mcap":
        if channel_map is not None:
            raise PipelineInputError(f"recording {recording} is an archive, already ingested: "
                                     "--map applies to raw files only")
        return recording

    maps = channel_map or shipped("maps", "machine.toml")
    s = run_ingest([recording], "machine", maps, work_dir)
    if s["failed"]:
        hint = "" if channel_map is not None else (
            " (read with the project rig's map data/maps/machine.toml; a file of another lab's "
            "layout needs its own channel map: --map FILE, see docs/raw-data.md)")
        raise PipelineInputError(f"{s['failed'][0]['error']}{hint}")
    return Path(s["ingested"][0]["output"])


def run_validate(*, variant: str | None, recording: Path, out_dir: Path, db_path: Path | None = None,
                 machine_file: Path | None = None, scenario_file: Path | None = None,
                 step: float = DEFAULT_STEP, end: float | None = None, identify: bool = False,
                 max_sims: int = MAX_SIMS, workers: int = 2, scheduler: str | None = None,
                 progress: bool = True, subfolder: str | None = None,
                 channel_map: Path | None = None) -> dict[str, Any]:
    """Run the validate stage; returns its summary (JSON-ready). Its files go to
    <out>/validation/, or <out>/validation/<subfolder>/ (a further recording of a run)."""

    out_dir = Path(out_dir)
    folder = out_dir / "validation" if subfolder is None else out_dir / "validation" / subfolder
    archive = validation_archive(Path(recording), out_dir, None if channel_map is None else Path(channel_map))
    spec = _spec(db_path, variant, machine_file)
    settings = load_validation_settings()
    t0 = time.perf_counter()
    with SimulatedTime(f"validate {archive.stem}", enabled=progress) as bar:
        before = compare(spec, archive, scenario_file=scenario_file, step=step, end=end, progress=bar)
    folder.mkdir(parents=True, exist_ok=True)      # after the checks: a refusal leaves no folder
    sim_before = time.perf_counter() - t0
    summary: dict[str, Any] = {
        "variant": spec.name, "recording": str(archive), "scenario": before["scenario"].name,
        "step_s": step, "end_s": end, "out": str(folder),
        "before": _brief(before["errors"]), "xi_before": xi_of(spec), "simulation_s": sim_before,
        "alignment": before["alignment"], "glitches": before["glitches"],
        "figures": _plots(before, settings, folder, "",
                         f"recording {archive.stem}\n{spec.name} vs measurement"
                         + (", before xi* identification" if identify else ""))}
    entries = {"variant": spec.name, "recording": str(archive), "scenario": before["scenario"].name,
               "alignment": before["alignment"], "glitches": before["glitches"]}
    if not identify:
        save_envelope_errors(before["errors"], folder / "errors.json", extra=entries)
        summary["errors_file"] = str(folder / "errors.json")
        return summary
    ident = run_identify_xi(spec, archive, db_path=db_path, variant=variant, machine_file=machine_file,
                            scenario_file=scenario_file, step=step, end=end, max_sims=max_sims,
                            workers=workers, scheduler=scheduler, out_dir=out_dir / WORK / "identify",
                            progress=progress)
    with SimulatedTime(f"validate {archive.stem} with xi*", enabled=progress) as bar:
        after = compare(with_xi(spec, ident["xi"], name=f"{spec.name} + xi*"), archive,
                        scenario_file=scenario_file, step=step, end=end, progress=bar)
    summary["figures"] += _plots(after, settings, folder, "_after", f"recording {archive.stem}\n"
                                  f"{spec.name} + xi* vs measurement, after xi* identification")
    summary["after"] = _brief(after["errors"])
    summary["xi_after"] = ident["xi"]
    summary["identification"] = {k: ident[k] for k in ("simulations", "wall_s", "sim_wall_s_mean",
                                                      "sim_wall_s_total", "sim_cpu_s_mean", "iterations",
                                                      "workers", "scheduler", "converged", "uncertainty")}
    if db_path is not None and variant is not None:
        summary["stored"] = store_xi(db_path, variant, ident["xi"], archive, summary)
    doc = {"before": before["errors"].to_dict(), "after": after["errors"].to_dict(), **entries,
           "xi_before": summary["xi_before"], "xi_after": ident["xi"],
           "identification": summary["identification"]}
    write_result(folder / "errors.json", doc)
    write_result(folder / "identification.json", {**ident, "xi_units": _units()})
    summary["errors_file"] = str(folder / "errors.json")
    return summary


def _units():
    return XI_UNITS


def write_result(path: Path, doc: dict) -> None:
    """A result document as sorted JSON, atomically; NaN and infinities written as null."""
    write_json_atomic(path, finite_or_none(doc), sort_keys=True)


def _brief(e) -> dict[str, Any]:
    return {"E_D": e.E_D, "E_F": e.E_F, "E_M": e.E_M, "E_D_mm": e.E_D * 1e3, "E_M_mm": e.E_M * 1e3,
            "peak_to_peak_error": {c: ce.peak_to_peak_error for c, ce in e.channels.items()},
            "peak_to_peak_relative": {c: ce.peak_to_peak_relative for c, ce in e.channels.items()}}


def store_xi(db_path: Path, variant: str, xi: dict[str, float], archive: Path, summary: dict) -> dict:
    """xi* as two bushing records (lower, upper; held parameters from the variant) in one
    run, and the variant `<variant>-xi-<hash>` with them in all eight bushing slots."""

    spec = with_xi(_spec(db_path, variant, None), xi)
    digest = hashlib.sha256(json.dumps({"variant": variant, "xi": xi}, sort_keys=True).encode()).hexdigest()[:10]
    name = f"{variant}-xi-{digest}"
    if any(v["name"] == name for v in list_variants(db_path)):
        return {"variant": name, "created": False}
    before, after = summary["before"]["E_M"], summary["after"]["E_M"]
    with open_db(db_path) as conn, transaction(conn):
        run_id = add_run(conn, kind="validation", source=f"washlab validate --identify on {archive}",
                         source_sha256=sha256_file(archive), created=now_utc(),
                         version=washlab_version(), inputs=[{"variant": variant, "recording": str(archive)}])
        ids = {}
        for kind in ("lower", "upper"):
            c = spec.components[f"strut_LF.bushing_{kind}"]
            varied = {p for p in ("C_x", "C_y", "K_x", "K_y") if f"{p}_{kind}" in xi}
            ids[kind] = add_record(
                conn, run_id=run_id, family="bushing", model="bushing", params=c.params,
                vary={p: p in varied for p in c.params}, label=f"{kind} bushing, xi* (Eq. 23)",
                provenance=(f"identified by validation (Eq. 23) against {archive.name}: "
                            f"{', '.join(sorted(varied))}; the rest from variant {variant}"),
                errors={"E_M_before": before, "E_M_after": after})
        # the records and their variant in one transaction: a run killed between the two
        # left records no variant used, and the rerun stored them again
        sets = {f"strut_{s}.bushing_{kind}": ids[kind] for s in STRUTS for kind in ("lower", "upper")}
        add_variant(conn, name, from_variant=variant, sets=sets,
                    note=f"{variant} with xi* identified against {archive.name} "
                         f"(E_M {before * 1e3:.3g} -> {after * 1e3:.3g} mm)")
    return {"variant": name, "created": True, "records": ids}
