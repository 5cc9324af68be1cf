"""`washlab simulate`: a spin scenario on one machine variant, written as a machine-rig MCAP.

    washlab simulate --variant paper --scenario data/scenarios/ramp_1000rpm.toml --out simulations/
    washlab simulate --machine data/machines/paper.toml --scenario data/scenarios/validation.toml --out sim/
"""
from __future__ import annotations

from pathlib import Path

import click

from washlab.pipeline.cli import emit, json_option, stage
from washlab.pipeline.stages.progress import SimulatedTime
from washlab.pipeline.commands.machine_options import load_spec, machine_options
from washlab.machine.solve.scenarios import load_scenario
from washlab.machine.solve.simulate import DEFAULT_STEP, SolverOptions, simulate_to_archive


@click.command()
@machine_options
@click.option("--scenario", "scenario_file", required=True, type=click.Path(dir_okay=False, path_type=Path),
              help="Scenario TOML (data/scenarios/*.toml).")
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False, path_type=Path),
              help="Output folder for <machine>__<scenario>.mcap.")
@click.option("--step", default=DEFAULT_STEP, show_default=True, type=click.FloatRange(min=1e-5, max=0.02),
              help="Solver time step, s (0.75 ms: the 1000 rpm ramp's envelopes within 1 % of the converged "
                   "solution; 1 ms: 2.2 % off, 1.1-1.5x faster).")
@click.option("--formulation", type=click.Choice(["fast", "full"]), default="fast", show_default=True,
              help="fast: spinning parts as exact loads; full: drum and motor rotor as spinning bodies.")
@click.option("--end", "end_time", default=None, type=click.FloatRange(min=0.0, min_open=True),
              help="Stop at this time (s) instead of the scenario's end.")
@json_option
@stage
def simulate(variant, db_path, machine_file, scenario_file, out_dir, step, formulation, end_time,
             as_json) -> None:
    """Simulate a spin scenario and write the machine-rig signals (MCAP)."""
    spec = load_spec(variant, db_path, machine_file)
    # a variant with a machine-level loop's extra unbalance carries it into every scenario
    scenario = spec.scenario_with_effects(load_scenario(scenario_file))
    with SimulatedTime(f"simulate {scenario.name}", enabled=not as_json) as bar:
        s = simulate_to_archive(spec, scenario, out_dir, SolverOptions(step=step, formulation=formulation),
                                progress=bar, end_time=end_time)
    emit(s, as_json, lambda s: (
        f"simulated {s['scenario']} on {s['machine']} ({s['formulation']}, step {s['step_s'] * 1e3:g} ms): "
        f"{s['simulated_s']:.1f} s simulated in {s['wall_s']:.1f} s wall, {s['cpu_s']:.1f} s CPU "
        f"({s['real_time_factor']:.2f}x real time); {s['dof']['mechanical']} DOF + "
        f"{s['dof']['internal_states']} internal states; "
        f"equilibrium within {s['equilibrium_offset_mm']:.2f} mm / {s['equilibrium_rotation_deg']:.2f} deg "
        f"of Table 4; peak foot force change {max(v for k, v in s['peak_dynamic'].items() if k.startswith('force')):.0f} N; "
        f"wrote {s['path']}"))
