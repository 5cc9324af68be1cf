"""Sensors of the virtual rigs: what stands between the truth and the raw file.

`Sensor` turns a true SI signal into the samples a LabVIEW rig stores for one channel, in
the channel's own unit, in this order:

1. a zero offset and a slow linear drift (thermal, charge leakage), each drawn per
   recording from the sensor's stated maxima;
2. white noise of the stated rms;
3. the sensor's own resolution (the laser's 1 um steps, an encoder's counts);
4. the ADC: clipping at +-full scale and quantisation to 2 full_scale / 2^bits.

What was drawn (offset, drift) is returned for the truth manifest; it never goes into the
raw file. `Tachometer` is the machine rig's inductive proximity switch on the drive
pulley: a rectangular pulse train, one pulse per tooth (up to 24 per revolution), with
small tooth-spacing errors, seen through an integrating ADC front end so that edge times
survive at sub-sample resolution.

Sampling rates (`RATES`): the foot rig samples at 10 kHz (Section 4.1). The paper gives no
rate for the strut and bushing rigs; we choose 2 kHz for the strut rig (at 30 Hz still
about 67 samples per period, and a friction breakaway of a millisecond spans two samples;
the NI PCI-MIO-16E-4 allows far more) and 100 Hz for the bushing static rig (a sweep of a
few degrees per second). The machine rig (for the validation issue) gets 5 kHz: the
tachometer needs about ten samples per pulse at the top speed (24 pulses x 1000 rpm =
400 Hz).
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from washlab.rigs.formats import units

RATES = {"foot": 10_000.0, "strut": 2_000.0, "bushing": 100.0, "machine": 5_000.0}


@dataclass(frozen=True)
class Sensor:
    """One measuring chain (sensor, conditioning, ADC channel). SI parameters."""

    channel: str                 # raw channel name in the TDMS file
    unit: str                    # the channel's unit_string (washlab.rigs.formats.units)
    full_scale: float            # SI, the ADC range is +-full_scale
    adc_bits: int = 16
    resolution: float = 0.0      # SI, the sensor's own output step (0: none)
    noise: float = 0.0           # SI, rms white noise
    offset: float = 0.0          # SI, largest zero offset
    drift: float = 0.0           # SI per second, largest drift rate
    model: str = ""
    serial: str = ""

    @property
    def lsb(self) -> float:
        """One ADC step in SI units."""
        return 2.0 * self.full_scale / 2 ** self.adc_bits

    def measure(self, values: np.ndarray, rate: float,
                rng: np.random.Generator) -> tuple[np.ndarray, dict]:
        """The raw channel (in `unit`) for the true SI `values` sampled at `rate` (Hz).

        Returns the samples and what was drawn: {"offset": SI, "drift": SI/s}.
        """
        values = np.asarray(values, dtype=np.float64)
        t = np.arange(values.size) / rate
        offset = self.offset * rng.uniform(-1.0, 1.0)
        drift = self.drift * rng.uniform(-1.0, 1.0)
        noisy = values + offset + drift * t
        if self.noise > 0:
            noisy = noisy + rng.normal(0.0, self.noise, values.size)
        raw = units.from_si(noisy, self.unit)
        # quantise in the channel's own unit so the stored steps are clean decimals
        if self.resolution > 0:
            raw = _quantise(raw, float(units.from_si(np.array(self.resolution), self.unit)))
        fs = float(units.from_si(np.array(self.full_scale), self.unit))
        raw = _quantise(np.clip(raw, -fs, fs), 2.0 * fs / 2 ** self.adc_bits)
        return raw, {"offset": offset, "drift": drift}

    def manifest(self) -> dict:
        return asdict(self)


def _quantise(values: np.ndarray, step: float) -> np.ndarray:
    return np.round(values / step) * step


@dataclass(frozen=True)
class Tachometer:
    """Inductive proximity switch seeing `pulses_per_rev` teeth of the drive pulley."""

    channel: str = "Tacho"
    unit: str = "V"
    pulses_per_rev: int = 24
    duty: float = 0.5            # fraction of a tooth pitch during which the switch is on
    v_low: float = 0.2           # V, output when off
    v_high: float = 4.8          # V, output when on (PNP switch through a divider)
    noise: float = 0.02          # V rms
    spacing_error: float = 0.004  # rad, rms angular error of the teeth positions
    adc_bits: int = 16
    full_scale: float = 10.0     # V
    model: str = "inductive sensor M12KS04-WP-C1"
    serial: str = ""

    def __post_init__(self) -> None:
        if not 1 <= self.pulses_per_rev <= 24:
            raise ValueError(f"the tachometer gives 1 to 24 pulses per revolution "
                             f"(Table 1), not {self.pulses_per_rev}")

    def tooth_angles(self, rng: np.random.Generator) -> np.ndarray:
        """Angles (rad) of the teeth's leading edges, evenly spaced plus spacing errors."""
        n = self.pulses_per_rev
        return 2.0 * np.pi * np.arange(n) / n + rng.normal(0.0, self.spacing_error, n)

    def measure(self, angle: np.ndarray, rate: float,
                rng: np.random.Generator) -> tuple[np.ndarray, dict]:
        """The pulse train (V) for the pulley angle history `angle` (rad) sampled at `rate`.

        Each sample is the mean of the ideal switch output over the preceding sample
        interval (an integrating front end), found from the angle interpolated linearly
        between samples, so an edge inside an interval gives an intermediate value.
        """
        angle = np.asarray(angle, dtype=np.float64)
        teeth = np.sort(np.mod(self.tooth_angles(rng), 2.0 * np.pi))
        width = self.duty * 2.0 * np.pi / self.pulses_per_rev
        sub = 8    # sub-samples per interval for the mean over the interval
        frac = (np.arange(sub) + 0.5) / sub
        prev = np.concatenate([angle[:1], angle[:-1]])
        phi = prev[:, None] + (angle - prev)[:, None] * frac[None, :]
        on = _switch_on(np.mod(phi, 2.0 * np.pi), teeth, width).mean(axis=1)
        volts = self.v_low + (self.v_high - self.v_low) * on
        volts = volts + rng.normal(0.0, self.noise, volts.size)
        lsb = 2.0 * self.full_scale / 2 ** self.adc_bits
        raw = _quantise(np.clip(units.from_si(volts, self.unit), -self.full_scale,
                                self.full_scale), lsb)
        return raw, {"tooth_angles": teeth.tolist()}

    def manifest(self) -> dict:
        return asdict(self)


def _switch_on(phi: np.ndarray, teeth: np.ndarray, width: float) -> np.ndarray:
    """1.0 where the angle phi (in [0, 2 pi)) lies on a tooth, else 0.0."""
    # the last tooth edge at or below phi (wrapping to the last tooth of the turn)
    idx = np.searchsorted(teeth, phi, side="right") - 1
    start = teeth[idx]
    start = np.where(idx < 0, teeth[-1] - 2.0 * np.pi, start)
    return ((phi - start) < width).astype(np.float64)
