"""Effects of the signal chain (`effects.EFFECTS`), on any component rig: what the
force (torque) channel picks up between the sensor and the file.

- crosstalk hook: `Crosstalk` (multiplexed-ADC ghosting of the displacement channel);
- sensor hook: `Glitches` (interference spikes, clipped and quantised by the ADC).
"""
from __future__ import annotations

import numpy as np

from washlab.rigs.formats import units


# ---------------------------------------------------------------- crosstalk
class Crosstalk:
    """The force channel reads V_F + fraction V_x: a fraction of the displacement channel's
    voltage (each channel scaled to +-10 V at its full scale) leaks into it."""

    def __init__(self, fraction: float):
        self.fraction = fraction

    def mix(self, force: np.ndarray, force_full_scale: float, displacement: np.ndarray,
            displacement_full_scale: float) -> np.ndarray:
        return force + self.fraction * force_full_scale * displacement / displacement_full_scale


# ---------------------------------------------------------------- glitches
class Glitches:
    """Electromagnetic interference on the load-cell cable: isolated samples of the force
    (torque) channel jump by +-size x full scale, at `rate` per second on average (a
    Poisson process); the ADC still clips and quantises them."""

    def __init__(self, rate: float, size: float):
        self.rate, self.size = rate, size

    def apply(self, raw: np.ndarray, sensor, sample_rate: float,
              rng: np.random.Generator) -> tuple[np.ndarray, list[int]]:
        n = int(rng.poisson(self.rate * raw.size / sample_rate))
        where = np.sort(rng.choice(raw.size, size=min(n, raw.size), replace=False))
        fs = float(units.from_si(np.array(sensor.full_scale), sensor.unit))
        out = raw.copy()
        out[where] = np.clip(out[where] + rng.choice([-1.0, 1.0], where.size) * self.size * fs,
                             -fs, fs)
        lsb = 2.0 * fs / 2 ** sensor.adc_bits
        out[where] = np.round(out[where] / lsb) * lsb
        return out, where.tolist()
