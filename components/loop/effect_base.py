"""What a candidate effect of the component loop is (`Effect`), and the helpers its laws
share: batched parameters, first-estimate grids over the data scales, periodic shifts.

An effect's `params` table is a `Param` table like a model's: where a range follows the
data (a gap shorter than the smallest stroke, a force within a multiple of the measured
force amplitude, a speed within the rates of the cycles) its bounds are `scaled` ones
(washlab.components.params), resolved from the cycles of each fit as the model's are.
The grids of first estimates take the same data scales (`Problem.scales()`).
"""
from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from washlab.components.params import Param


@dataclass(frozen=True)
class Effect:
    name: str
    description: str
    signature: str                  # what it leaves in a residual, in words
    params: tuple[Param, ...]
    apply: Callable[..., np.ndarray]
    linear: tuple[str, ...] = ()    # parameters the augmented force is affine in
    grid: Callable[[Mapping[str, float]], list[dict[str, float]]] = lambda scales: [{}]
    families: tuple[str, ...] = ("strut_damper", "foot", "bushing")
    notes: tuple[str, ...] = field(default_factory=tuple)
    neutral: Mapping[str, float] = field(default_factory=dict)   # values that switch it off
    # the effect steps the base law itself (its state sample by sample behind the effect),
    # so it cannot take a law another effect has already changed: `compose` puts it
    # inside the other effect instead (the contact gap between the rod and the damper)
    steps_base_law: bool = False

    @property
    def param_names(self) -> tuple[str, ...]:
        return tuple(p.name for p in self.params)


def batched(values: Mapping[str, np.ndarray], name: str) -> np.ndarray:
    """A batched parameter (B,) shaped (B, 1, 1) to act on forces (B, M, N)."""
    return np.asarray(values[name], dtype=float)[:, None, None]


def grid_of(name: str, points: Callable[[Mapping[str, float]], Sequence[float]]):
    """A first-estimate grid over one shape parameter, its points from the data scales."""
    return lambda scales: [{name: float(x)} for x in points(scales)]


def grid_product(**axes: Callable[[Mapping[str, float]], Sequence[float]]):
    """A first-estimate grid over several shape parameters (every combination)."""
    def grid(scales):
        out = [{}]
        for name, points in axes.items():
            out = [dict(d, **{name: float(x)}) for d in out for x in points(scales)]
        return out
    return grid


def periodic_shift(x: np.ndarray, delay: np.ndarray) -> np.ndarray:
    """x(t - delay) of periodic rows x (M, N), each row one period, for delays (B, M) in
    periods of the row: (B, M, N), by the Fourier shift (exact for a band-limited
    periodic signal)."""
    n = x.shape[-1]
    X = np.fft.rfft(x, axis=-1)
    k = np.arange(X.shape[-1])
    d = np.asarray(delay, dtype=float)[..., None]
    phase = np.exp(-2j * np.pi * k * d)
    if n % 2 == 0:
        phase[..., -1] = np.cos(np.pi * n * d[..., 0])      # the Nyquist term stays real
    return np.fft.irfft(X[None] * phase, n, axis=-1)
