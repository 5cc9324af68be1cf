"""The settings of the period averaging: tolerances of the steady-state detection, of the
glitch repair and of the average itself, one named field each.

They are the options of `washlab average` and the keys of a pipeline file's `[average]`
section (docs/averaging.md says what each means); `AverageSettings.from_mapping` reads such
a section and refuses a key it does not know, naming it. The defaults are the module
constants below, each with the reason for its value.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, fields
from typing import Any

# Steady means: period amplitudes within +-AMPLITUDE_TOL (relative) of each other's band
# and the local frequency within +-FREQUENCY_TOL. A kinematic rig holds both far tighter;
# a ramp or a settling transient leaves the band within a period or two.
AMPLITUDE_TOL = 0.01
FREQUENCY_TOL = 0.005
# With noisy data the band widens to this many standard deviations of the period-to-period
# scatter (measured on the steady part only, never over the ramps) ...
NOISE_SIGMAS = 4.0
# ... but a recording that would need a band wider than this has no measurable steady part.
MAX_TOL = 0.10
# The ends of the steady part are settled in whole periods: an end period must lie within
# EDGE_SIGMAS deviations of the period-to-period scatter (at least EDGE_TOL, relative) of
# its inner neighbours: the band allows slow wander inside the steady part, but the last
# percent of a taper is not steady.
EDGE_SIGMAS = 4.0
EDGE_TOL = 0.001
# Three steady periods are what a standard short characterisation test holds (2 periods
# ramping up, 3 steady, 2 ramping down, as test machines run them): they are enough for a
# mean and a spread at each phase point (two degrees of freedom), which the fit's
# weighting and the loop's noise floor need; one or two periods give no usable spread.
MIN_PERIODS = 3
# Phase points per cycle: resolves the sharp force reversal of a friction damper (about
# 1/256 of a period) while staying small next to 10 kHz samples.
N_PHASE = 256
# A quadratic in time follows thermal and sensor drift over a steady window of seconds;
# higher orders would start following the period-to-period scatter.
DRIFT_ORDER = 2
# Gaussian noise passes 6 robust deviations about once in 10^9 values; a glitch does not.
OUTLIER_SIGMAS = 6.0
# Interference spikes and bit errors are rare, isolated events: at 2 a second (the virtual
# lab's glitches effect) they are 0.02 % of the samples at 10 kHz and 2 % on a rig sampled
# at 100 Hz (the slowest washlab ships, the bushing rig's). A repair that would change more
# than one sample in 50 is not repairing rare events: the "spikes" are part of the signal
# (friction chatter the detector misreads, a noisy or failing sensor, a signal sampled too
# slowly for its features), and interpolating them would rewrite the measurement, so the
# record is refused instead.
MAX_REPAIR_SHARE = 0.02


@dataclass(frozen=True)
class SteadySettings:
    """The tolerances of the steady-state detection (rigs/signals/steady.py)."""

    amplitude_tol: float = AMPLITUDE_TOL
    frequency_tol: float = FREQUENCY_TOL
    noise_sigmas: float = NOISE_SIGMAS
    max_tol: float = MAX_TOL
    edge_sigmas: float = EDGE_SIGMAS
    edge_tol: float = EDGE_TOL


@dataclass(frozen=True)
class AverageSettings:
    """Everything `average_recording` can be told; see docs/averaging.md for each key."""

    min_periods: int = MIN_PERIODS
    n_phase: int = N_PHASE
    amplitude_tol: float = AMPLITUDE_TOL
    frequency_tol: float = FREQUENCY_TOL
    noise_sigmas: float = NOISE_SIGMAS
    max_tol: float = MAX_TOL
    edge_sigmas: float = EDGE_SIGMAS
    edge_tol: float = EDGE_TOL
    drift_order: int = DRIFT_ORDER
    outlier_sigmas: float = OUTLIER_SIGMAS     # 0: keep every value at each phase point
    repair_glitches: bool = True
    max_repair_share: float = MAX_REPAIR_SHARE

    def __post_init__(self) -> None:
        problems = [p for p in (_check(f.name, getattr(self, f.name)) for f in fields(self)) if p]
        if problems:
            raise ValueError("; ".join(problems))

    @property
    def steady(self) -> SteadySettings:
        return SteadySettings(**{f.name: getattr(self, f.name) for f in fields(SteadySettings)})

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_mapping(cls, values: dict[str, Any], where: str = "[average]") -> "AverageSettings":
        """Settings from a mapping (a pipeline file's `[average]` table); an unknown key, or
        a value of the wrong kind or out of range, is a ValueError naming it and `where`."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ValueError(f"{where}: unknown key{'s' if len(unknown) > 1 else ''} "
                             f"{', '.join(repr(k) for k in unknown)}; the keys are "
                             f"{', '.join(sorted(known))}")
        try:
            return cls(**values)
        except ValueError as exc:
            raise ValueError(f"{where}: {exc}") from None


# key -> (kind, smallest allowed, whether the smallest is allowed itself)
_RANGES: dict[str, tuple[type, float, bool]] = {
    "min_periods": (int, 1, True), "n_phase": (int, 8, True), "drift_order": (int, 0, True),
    "amplitude_tol": (float, 0.0, False), "frequency_tol": (float, 0.0, False),
    "noise_sigmas": (float, 0.0, False), "max_tol": (float, 0.0, False),
    "edge_sigmas": (float, 0.0, False), "edge_tol": (float, 0.0, False),
    "outlier_sigmas": (float, 0.0, True), "max_repair_share": (float, 0.0, True),
}


def _check(name: str, value: Any) -> str | None:
    if name == "repair_glitches":
        return None if isinstance(value, bool) else f"{name} must be true or false, not {value!r}"
    kind, low, inclusive = _RANGES[name]
    numeric = (int,) if kind is int else (int, float)
    if isinstance(value, bool) or not isinstance(value, numeric) or value != value:
        return f"{name} must be {'an integer' if kind is int else 'a number'}, not {value!r}"
    if value < low or (value == low and not inclusive):
        return f"{name} must be {'at least' if inclusive else 'above'} {low:g}, not {value!r}"
    if name == "max_repair_share" and value > 1:
        return f"{name} is a share of the samples (0 to 1), not {value!r}"
    return None
