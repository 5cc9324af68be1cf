"""`washlab validate`: a variant against a machine-rig recording by contour envelopes
(Section 4.3, Fig. 20-23), and with --identify the identification of xi (Eq. 23).

    washlab validate --variant paper --db build/params.db --recording recordings/machine/run.mcap --out build
    washlab validate --variant paper --recording data/raw/machine/machine_01_validation_short.tdms --identify
    washlab validate --machine data/machines/paper.toml --recording other_lab/run7.tdms --map other_lab/map.toml
"""
from __future__ import annotations

from pathlib import Path

import click

from washlab.pipeline.cli import emit, json_option, stage
from washlab.pipeline.commands.machine_options import DEFAULT_DB
from washlab.pipeline.errors import PipelineInputError
from washlab.pipeline.stages.validate import DEFAULT_STEP, MAX_SIMS, run_validate


@click.command()
@click.option("--variant", default=None, help="Machine variant in the parameter database.")
@click.option("--db", "db_path", type=click.Path(dir_okay=False, path_type=Path), default=DEFAULT_DB,
              show_default=True, help="The parameter database (SQLite).")
@click.option("--machine", "machine_file", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Read the machine from a machine TOML file instead (nothing is stored).")
@click.option("--recording", required=True, type=click.Path(dir_okay=False, path_type=Path),
              help="Machine-rig recording: an archive (.mcap) or a raw file (ingested with --map, "
                   "default data/maps/machine.toml).")
@click.option("--map", "channel_map", type=click.Path(exists=True, dir_okay=False, path_type=Path), default=None,
              help="Channel map (TOML) of a raw recording from another rig; default data/maps/machine.toml.")
@click.option("--out", "out_dir", default=Path("build"), show_default=True,
              type=click.Path(file_okay=False, path_type=Path), help="Results go to OUT/validation/.")
@click.option("--scenario", "scenario_file", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Scenario TOML; default: data/scenarios/<the recording's scenario>.toml.")
@click.option("--identify", is_flag=True, help="Identify xi (Eq. 23) by repeated simulation on Dask.")
@click.option("--step", default=DEFAULT_STEP, show_default=True, type=click.FloatRange(min=1e-5, max=0.02),
              help="Solver time step, s.")
@click.option("--end", "end_time", default=None, type=click.FloatRange(min=0.0, min_open=True),
              help="Compare only the first END seconds (simulations stop there).")
@click.option("--max-sims", default=MAX_SIMS, show_default=True, type=click.IntRange(min=1),
              help="Simulation budget of the identification.")
@click.option("--workers", default=2, show_default=True, type=click.IntRange(min=0),
              help="Local Dask workers (0: no Dask, in this process).")
@click.option("--scheduler", default=None,
              help="Address of a running Dask scheduler (tcp://host:8786) to run the identification's "
                   "simulations on instead of local workers (README.md, 'A real Dask cluster').")
@click.option("--quiet", is_flag=True, help="No progress bars.")
@json_option
@stage
def validate(variant, db_path, machine_file, recording, channel_map, out_dir, scenario_file, identify, step, end_time,
             max_sims, workers, scheduler, quiet, as_json) -> None:
    """Validate a machine variant against a machine-rig RECORDING (E_D, E_F, E_M)."""

    if (variant is None) == (machine_file is None):
        raise PipelineInputError("give exactly one of --variant NAME (with --db) or --machine FILE")
    if variant is not None and not db_path.exists():
        raise PipelineInputError(f"parameter database {db_path} does not exist "
                                 "(create it with `washlab db import`)")
    if machine_file is not None and not machine_file.exists():
        raise PipelineInputError(f"machine file {machine_file} does not exist")
    s = run_validate(variant=variant, recording=recording, out_dir=out_dir,
                     db_path=db_path if variant is not None else None, machine_file=machine_file,
                     scenario_file=scenario_file, step=step, end=end_time, identify=identify,
                     max_sims=max_sims, workers=workers, scheduler=scheduler,
                     progress=not (quiet or as_json),
                     channel_map=channel_map)
    emit(s, as_json, _text)


def _text(s: dict) -> str:
    def errs(e):
        return f"E_D {e['E_D_mm']:.3g} mm, E_F {e['E_F']:.3g} N, E_M {e['E_M_mm']:.3g} mm"
    worst = max(s["before"]["peak_to_peak_relative"].items(), key=lambda kv: abs(kv[1] or 0.0))
    lines = [f"validated {s['variant']} against {s['recording']} ({s['scenario']}): {errs(s['before'])}; "
             f"largest peak-to-peak error {worst[0]} {100 * (worst[1] or 0.0):+.0f} %"]
    a = s.get("alignment") or {}
    if a.get("time_shift_s"):
        shift = a["time_shift_s"]
        when = (f"the motor starts {shift:.3f} s into the recording" if shift > 0 else
                f"the recording starts {-shift:.3f} s after the motor")
        lines.append(f"{when}: compared on the scenario's time base (tacho speed "
                     f"{a['speed_rms_mismatch_rpm']:.2g} rpm RMS from the scenario's)")
    if s.get("glitches"):
        lines.append("left out single-sample glitches: " + ", ".join(
            f"{c} {len(ts)} (at {', '.join(f'{t:.3f}' for t in ts[:3])}{', ...' if len(ts) > 3 else ''} s)"
            for c, ts in s["glitches"].items()))
    if "after" in s:
        i = s["identification"]
        lines.append(f"identified xi in {i['simulations']} simulations ({i['wall_s']:.0f} s wall, "
                     f"{i['sim_wall_s_mean']:.1f} s per simulation): {errs(s['after'])}")
        sig = (i.get("uncertainty") or {}).get("sigma_factor") or {}
        lines.append("xi*: " + ", ".join(f"{n} {v:.3g}" + (f" (x/ {sig[n]:.3g})" if n in sig else "")
                                         for n, v in s["xi_after"].items()))
        if s.get("stored"):
            lines.append(f"stored as variant {s['stored']['variant']}")
    lines.append(f"wrote {s['errors_file']} and {len(s['figures'])} figures")
    return "\n".join(lines)
