"""Friction dampers of other labs, made by the virtual lab (test helper, not a test
module): a campaign text for a damper of a given force scale with one effect of
rigs/virtual/damper_effects.py planted, written in a foreign layout (inch/kip CSV with a
sidecar, or kN/um TDMS), that lab's channel map, and the chain ingest -> average -> fit ->
loop on it. The loop sees only the cycles and the fit; the truth manifest is written apart.
"""
from __future__ import annotations

import json
from pathlib import Path

from washlab.pipeline.stages.fit import run_fit
from washlab.pipeline.stages.loop_component import run_loop_component
from washlab.rigs.average import run_average
from washlab.rigs.ingest.stage import run_ingest
from washlab.rigs.virtual.campaign import generate

# How the two foreign labs record: format, group, channels (name, unit, sign: +1 is
# compression positive as washlab's convention), sensor ranges relative to the damper.
LAYOUTS = {
    "inch_kip_csv": {"format": "csv", "rate": 1000.0,
                     "displacement": ("Stroke", "inch", -1.0), "force": ("Load", "kip", 1.0)},
    "kN_um_tdms": {"format": "tdms", "rate": 2000.0, "group": "Pruefstand 2",
                   "displacement": ("Weg", "um", 1.0), "force": ("Kraft", "kN", -1.0)},
}

# The experiments: strokes and frequencies a damper rig runs, 0.5-4 Hz, 8-24 mm strokes.
EXPERIMENTS = [(10.0, 0.5), (6.0, 1.5), (4.0, 3.0), (8.0, 2.0), (12.0, 1.0)]


def campaign_text(name: str, force: float, layout: str, effect: str | None,
                  params: dict[str, float], *, seed: int = 4100, steady: int = 8,
                  ramp: int = 2, experiments=EXPERIMENTS, truth_extra: str = "") -> str:
    """A friction damper of about `force` N friction (no spring; its grease term linear,
    a third of the friction at 0.1 m/s), the effect `effect` with `params` (SI), on the
    foreign lab `layout`. Sensor ranges: the load cell at 4x the friction force with
    2e-4 of its range as noise, the displacement transducer +-50 mm with 5 um noise."""
    lab = LAYOUTS[layout]
    d_name, d_unit, d_sign = lab["displacement"]
    f_name, f_unit, f_sign = lab["force"]
    lines = [f'name = "{name}"', f"seed = {seed}", 'start_time = "2026-05-04T09:00:00"',
             "gap = 30.0", "", "[strut]", 'specimen = "damper D-7"',
             f"steady_periods = {steady}", f"ramp_periods = {ramp}", "hold = 0.2",
             "experiments = ["]
    lines += [f"  {{ amplitude_mm = {a}, frequency_hz = {f} }}," for a, f in experiments]
    lines += ["]", "", "[strut.truth]", "k_s = 0.0", f"friction_force = {force}",
              "viscous_exponent = 1.0", f"viscous_coefficient = {force / 3 / 0.1}",
              "n_elements = 60", truth_extra, "", "[strut.lab]", f'format = "{lab["format"]}"',
              f"rate = {lab['rate']}", "max_amplitude_mm = 40.0", "max_frequency_hz = 10.0"]
    if "group" in lab:
        lines.append(f'group = "{lab["group"]}"')
    lines += ["", "[strut.lab.displacement]", f'channel = "{d_name}"', f'unit = "{d_unit}"',
              f"sign = {d_sign}", "full_scale = 0.05", "noise = 5e-6", "offset = 2e-5",
              "", "[strut.lab.force]", f'channel = "{f_name}"', f'unit = "{f_unit}"',
              f"sign = {f_sign}", f"full_scale = {4 * force}", f"noise = {2e-4 * 4 * force}",
              f"offset = {1e-3 * force}"]
    if effect is not None:
        lines += ["", "[[effects]]", f'name = "{effect}"']
        lines += [f"{k} = {v!r}" for k, v in params.items()]
    return "\n".join(lines) + "\n"


def channel_map(layout: str) -> str:
    """The foreign lab's channel map: its names and units, its signs undone."""
    lab = LAYOUTS[layout]
    lines = ['rig = "strut"']
    if "group" in lab:
        lines.append(f'group = "{lab["group"]}"')
    for signal in ("displacement", "force"):
        name, unit, sign = lab[signal]
        lines += ["", f"[signals.{signal}]", f'channel = "{name}"', f'unit = "{unit}"',
                  f"scale = {sign}"]
    lines += ["", "[conditions]",
              'excitation_frequency = { property = "Excitation_Frequency", unit = "Hz" }',
              'excitation_amplitude = { property = "Excitation_Amplitude", unit = "mm" }',
              'specimen = { property = "Specimen", default = "unknown" }']
    return "\n".join(lines) + "\n"


def chain(tmp: Path, text: str, layout: str, models: str = "iwan") -> tuple[dict, dict]:
    """(loop summary, truth manifest) of the campaign `text` through ingest (the lab's
    map) -> average -> fit `models` -> loop."""
    (tmp / "campaign.toml").write_text(text)
    truth_path = tmp / "truth" / "truth.json"
    generate(tmp / "campaign.toml", tmp / "raw", truth_path=truth_path, progress=False)
    (tmp / "map.toml").write_text(channel_map(layout))
    ing = run_ingest([tmp / "raw" / "strut"], "strut", tmp / "map.toml", tmp / "rec")
    assert not ing["failed"], ing["failed"]
    avg = run_average([tmp / "rec"], tmp / "cyc", n_phase=128)
    assert not avg["failed"], avg["failed"]
    run_fit([tmp / "cyc"], "strut", models, tmp / "fits", plots=False, progress=False, loo=False)
    summary = run_loop_component(tmp / "fits" / "strut.fit.json", tmp / "out", progress=False)
    return summary, json.loads(truth_path.read_text())


def accepted(summary: dict) -> list[str]:
    return list(summary["accepted"])


def param(summary: dict, effect: str, name: str) -> float:
    return summary["accepted_params"][effect][name]["value"]
