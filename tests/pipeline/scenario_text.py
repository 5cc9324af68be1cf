"""The text of a short spin scenario file (data/scenarios/*.toml format) for tests that
simulate a few seconds of their own."""
from __future__ import annotations

from collections.abc import Sequence


def scenario_toml(name: str, time: Sequence[float], rpm: Sequence[float], *,
                  unbalance_mass: float, rate: float, tacho_rate: float,
                  tacho_pulses_per_rev: int | None = None) -> str:
    """Scenario `name`: the drum speed profile (time in s, speed in rpm), the unbalance (kg)
    at the paper's position, the output and tachometer rates (Hz)."""
    pulses = "" if tacho_pulses_per_rev is None else f"tacho_pulses_per_rev = {tacho_pulses_per_rev}\n"
    return (f'[scenario]\nname = "{name}"\n'
            f"[profile]\ntime = {[float(t) for t in time]}\nrpm = {[float(r) for r in rpm]}\n"
            f"[unbalance]\nmass = {float(unbalance_mass)}\nposition = [0.0, -167.0, 215.0]\n"
            f"[output]\nrate = {float(rate)}\ntacho_rate = {float(tacho_rate)}\n{pulses}")
