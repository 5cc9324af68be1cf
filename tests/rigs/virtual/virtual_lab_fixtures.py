"""A tiny campaign for the virtual-lab tests: every rig, a few short experiments."""
from __future__ import annotations

from pathlib import Path

TINY = """
name = "tiny"
seed = {seed}
start_time = "2026-05-04T07:00:00"
gap = 5.0

[strut]
specimen = "strut T-1"
steady_periods = 5
ramp_periods = 1
hold = 0.05
experiments = [
  {{ amplitude_mm = 5.0, frequency_hz = 13.0 }},
  {{ amplitude_mm = 2.0, frequency_hz = 30.0 }},
]

[foot]
specimen = "foot T-1"
preload = 180.0
preload_time = 0.05
hold = 0.02
steady_periods = 5
ramp_periods = 1
experiments = [
  {{ amplitude_mm = 0.05, frequency_hz = 200.0 }},
  {{ amplitude_mm = 0.1, frequency_hz = 100.0 }},
]

[bushing]
specimen = "bushing T-1"
sweep_rate_deg_s = 10.0
cycles = 2
hold = 0.2
experiments = [{{ type = "upper", axis = "y'", amplitude_deg = 3.0 }}]
{effects}
"""


def tiny_campaign(folder: Path, *, seed: int = 7, effects: str = "", name: str = "tiny.toml") -> Path:
    """Write the tiny campaign (with optional [[effects]] TOML text) and return its path."""
    path = Path(folder) / name
    path.write_text(TINY.format(seed=seed, effects=effects))
    return path
