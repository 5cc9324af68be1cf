"""Strut and foot records of known stroke, force and noise, at any scale (test helper, not
a test module), for the checks of the averaged cycle against its floor and its declared
conditions.

The specimens are physical, with parameters fixed in SI (not scaled with the stroke, as
test_averaging's `synthetic` scales its friction): a strut of 2.9 N/mm, 60 N s/m and 18 N
of friction smoothed over 5 mm/s, a foot of 180 N at 0.28 mm compression, quadratic, with
a dashpot and lift-off. A stroke of 1e-9 mm then asks a force of 1e-7 N of it, as a real
strut would. Records carry cosine ramps, a lead-in and a tail at rest, and white noise of
the given rms on each signal; `scaled` gives the same record in other units (every
force, and the declared preload, times `force`; every length, and the declared
amplitude, times `length`), which a scale-free check must judge alike.
"""
from __future__ import annotations

import numpy as np

from washlab.rigs.recording import Recording, Signal

K, C, F0, V0 = 2900.0, 60.0, 18.0, 5e-3                  # strut: N/m, N s/m, N, m/s
F_REF, Z_REF, C_FOOT = 180.0, 0.28e-3, 2000.0            # foot: N, m, N s/m


def _stroke(rate: float, frequency: float, amplitude: float, ramp: int, steady: int,
            lead: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Time, displacement about 0 and velocity of a cosine-ramped sine stroke."""
    periods = 2 * ramp + steady
    t = np.arange(int((2 * lead + periods / frequency) * rate)) / rate
    s = (t - lead) * frequency
    u, d = np.clip(s / ramp, 0, 1), np.clip((periods - s) / ramp, 0, 1)
    env = 0.25 * (1 - np.cos(np.pi * u)) * (1 - np.cos(np.pi * d))
    w = 2 * np.pi * frequency
    x = amplitude * env * np.sin(w * (t - lead))
    v = np.gradient(x, 1.0 / rate)
    return t, x, v


def strut_record(*, amplitude: float = 2e-3, frequency: float = 7.5, rate: float = 2000.0,
                 ramp: int = 2, steady: int = 12, lead: float = 0.2, noise_x: float = 5e-6,
                 noise_f: float = 0.4, quantum_x: float = 0.0, declared_amplitude=None,
                 seed: int = 0, name: str = "strut_test") -> Recording:
    """A strut record (SI). `declared_amplitude`: the excitation_amplitude condition (m;
    None: none declared); the declared frequency is the true one. `quantum_x`: the
    displacement is rounded to steps of this size after its noise (0: not)."""
    rng = np.random.default_rng(seed)
    _, x, v = _stroke(rate, frequency, amplitude, ramp, steady, lead)
    force = K * x + C * v + F0 * np.tanh(v / V0) + 40.0
    disp = x + 1e-3 + rng.normal(0, noise_x, x.size)
    if quantum_x > 0:
        disp = np.round(disp / quantum_x) * quantum_x
    conditions = {"excitation_frequency": frequency}
    if declared_amplitude is not None:
        conditions["excitation_amplitude"] = declared_amplitude
    return Recording("strut", {
        "displacement": Signal("displacement", disp, rate, "m"),
        "force": Signal("force", force + rng.normal(0, noise_f, x.size), rate, "N")},
        conditions, {"source_file": f"{name}.tdms"}, name)


def foot_record(*, amplitude: float = 0.1e-3, frequency: float = 10.0, rate: float = 10_000.0,
                ramp: int = 2, steady: int = 10, lead: float = 0.2, noise_x: float = 0.7e-6,
                noise_f: float = 3.0, declared_preload=F_REF, seed: int = 0,
                name: str = "foot_test") -> Recording:
    """A foot stroked about its static compression under 180 N (SI): F = F_REF (z /
    Z_REF)^2 in contact (none lifted off) plus a dashpot. `declared_preload`: the preload
    condition (N; None: none declared); the declared amplitude is the true one."""
    rng = np.random.default_rng(seed)
    _, x, v = _stroke(rate, frequency, amplitude, ramp, steady, lead)
    z = Z_REF + x
    force = np.where(z > 0, F_REF * (z / Z_REF) ** 2 + C_FOOT * v, 0.0)
    conditions = {"excitation_frequency": frequency, "excitation_amplitude": amplitude}
    if declared_preload is not None:
        conditions["preload"] = declared_preload
    return Recording("foot", {
        "displacement": Signal("displacement", z + rng.normal(0, noise_x, z.size), rate, "m"),
        "force": Signal("force", force + rng.normal(0, noise_f, z.size), rate, "N")},
        conditions, {"source_file": f"{name}.tdms"}, name)


def scaled(rec: Recording, *, force: float = 1.0, length: float = 1.0) -> Recording:
    """The same record in other units: forces (and the declared preload) times `force`,
    lengths (and the declared amplitude) times `length`."""
    factor = {"displacement": length, "force": force}
    signals = {n: Signal(n, s.values * factor[n], s.rate, s.unit) for n, s in rec.signals.items()}
    conditions = dict(rec.conditions)
    if "excitation_amplitude" in conditions:
        conditions["excitation_amplitude"] *= length
    if "preload" in conditions:
        conditions["preload"] *= force
    return Recording(rec.rig, signals, conditions, dict(rec.metadata), rec.name)
