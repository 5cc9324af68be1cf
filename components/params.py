"""Parameter tables and model specifications, shared by every model family.

A model's parameters live in one table of `Param` rows (name, SI unit, default, bounds,
whether a fit varies it). The fitter builds `lmfit.Parameters` from that table and the
parameter database checks records against it, so bounds and units are stated once.

A bound is either a number (a physical limit, the same for every specimen: a friction
force is not negative) or a `Scaled` bound, a factor times the data scales of the cycles
being fitted (`DATA_SCALES`): a friction force bound of ten times the largest force
amplitude serves a 20 N damper and a 50 kN one alike. A fit resolves its table once from
its cycles (`Param.resolve`); outside a fit `Param.limits` is the range a bound can reach
over any data.

    >>> p = Param("C", "N s/m", 10.0, 0.0, scaled(10.0, force=1, v_min=-1))
    >>> p.resolve({"force": 200.0, "v_min": 0.05}).upper
    40000.0
    >>> str(p.upper), p.limits
    ('10 force/v_min', (0.0, inf))
"""
from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from typing import Any

from washlab.components.errors import ModelInputError

# The data scales a `Scaled` bound may use, computed once per fit from its cycles
# (washlab.components.fitting.problem.data_scales); "force" is the rig's measured load (a
# torque on the bushing rig) and "amp" the displacement (an angle there).
DATA_SCALES: dict[str, str] = {
    "force": "largest force amplitude (half the peak-to-peak force) of the cycles",
    "force_peak": "largest magnitude of the measured force (preload and offset included)",
    "amp_min": "smallest half stroke", "amp_max": "largest half stroke",
    "z_peak": "largest magnitude of the displacement",
    "v_min": "smallest peak rate of the displacement",
    "v_max": "largest peak rate of the displacement",
    "f_min": "lowest excitation frequency", "f_max": "highest excitation frequency",
}


@dataclass(frozen=True)
class Scaled:
    """A bound that scales with the data: `factor` times the product of the data scales
    named in `powers`, each raised to its power (see `scaled`)."""

    factor: float
    powers: tuple[tuple[str, int], ...]

    def __post_init__(self) -> None:
        unknown = [n for n, _ in self.powers if n not in DATA_SCALES]
        if unknown or not (math.isfinite(self.factor) and self.factor != 0):
            raise ValueError(f"scaled bound {self.factor} x {self.powers}: factor must be finite "
                             f"and non-zero, scales among {', '.join(DATA_SCALES)}")

    def resolve(self, scales: Mapping[str, float]) -> float:
        value = self.factor
        for name, power in self.powers:
            s = float(scales[name])
            if not (math.isfinite(s) and s > 0):
                raise ModelInputError(f"the data scale {name} ({DATA_SCALES[name]}) is {s:g}: "
                                      f"the cycles give no scale for this bound")
            value *= s ** power
        return value

    def __str__(self) -> str:
        up = [n if p == 1 else f"{n}^{p}" for n, p in self.powers if p > 0]
        down = [n if p == -1 else f"{n}^{-p}" for n, p in self.powers if p < 0]
        text = f"{self.factor:g}" + (f" {' '.join(up)}" if up else "")
        return text + "".join(f"/{d}" for d in down)


def scaled(factor: float, **powers: int) -> Scaled:
    """`factor` times the named data scales to the given powers:
    `scaled(10, force=1, v_min=-1)` is ten times the largest force amplitude over the
    smallest peak rate (a damping coefficient)."""
    return Scaled(float(factor), tuple(sorted((n, int(k)) for n, k in powers.items() if k)))


Bound = float | Scaled


def _limit(bound: Bound, side: str) -> float:
    """The value a bound can reach over all data: a fixed bound itself; a scaled lower
    bound approaches 0 (a positive factor) or has none (a negative one), and the other
    way round for an upper bound."""
    if not isinstance(bound, Scaled):
        return float(bound)
    positive = bound.factor > 0
    if side == "lower":
        return 0.0 if positive else -math.inf
    return math.inf if positive else 0.0


@dataclass(frozen=True)
class Param:
    name: str
    unit: str            # SI unit of the value
    default: float       # a representative value: the law's examples, a held parameter's value
    lower: Bound
    upper: Bound
    vary: bool = True    # False: held at its value in a fit (it can still be set)
    doc: str = ""

    def __post_init__(self) -> None:
        lo, hi = self.limits
        if not (lo <= self.default <= hi):
            raise ValueError(f"parameter {self.name}: default {self.default} outside "
                             f"[{self.lower}, {self.upper}]")
        if not self.vary and self.scaled:
            # a held value is used as it stands: bounds that moved with the data could
            # exclude it
            raise ValueError(f"parameter {self.name}: a held parameter takes fixed bounds")

    @property
    def scaled(self) -> bool:
        return isinstance(self.lower, Scaled) or isinstance(self.upper, Scaled)

    @property
    def limits(self) -> tuple[float, float]:
        """The range the bounds can reach over any data (the bounds, if fixed)."""
        return _limit(self.lower, "lower"), _limit(self.upper, "upper")

    def resolve(self, scales: Mapping[str, float]) -> "Param":
        """This row with its bounds in numbers for the data `scales` of one fit (its
        default, a representative value and no start, moved inside them)."""
        if not self.scaled:
            return self
        lo = self.lower.resolve(scales) if isinstance(self.lower, Scaled) else float(self.lower)
        hi = self.upper.resolve(scales) if isinstance(self.upper, Scaled) else float(self.upper)
        if not lo < hi:
            raise ModelInputError(f"parameter {self.name}: the data give the bounds "
                                  f"[{lo:g}, {hi:g}] ({self.lower}, {self.upper})")
        return replace(self, lower=lo, upper=hi, default=min(max(self.default, lo), hi))

    @property
    def safety(self) -> float:
        """The largest factor of this row's scaled bounds (1 for fixed bounds): the range
        of a resolved row over this is the range the data themselves give."""
        return max([abs(b.factor) for b in (self.lower, self.upper) if isinstance(b, Scaled)],
                   default=1.0)

    def at_bound(self, value: float, rel: float = 1e-6, safety: float = 1.0) -> str | None:
        """"lower" or "upper" when `value` ends within `rel` of the range (divided by
        `safety`, the declared row's `safety`; the bound's magnitude where the range is
        unbounded) of that bound of a resolved row. Without the division a bound 1e10
        times the data's scale (the Iwan stiffnesses) would take a value a thousand
        times that scale for one on its lower bound."""
        lo, hi = float(self.lower), float(self.upper)
        span = (hi - lo) / max(safety, 1.0)
        for side, b in (("lower", lo), ("upper", hi)):
            if not math.isfinite(b):
                continue
            tol = rel * (span if math.isfinite(span) else max(abs(b), abs(value)))
            if abs(value - b) <= tol:
                return side
        return None


@dataclass(frozen=True)
class ModelSpec:
    """One entry of a model registry.

    `law` is the force law (a vectorised function for a stateless model, or a class for a
    stateful one; see the family modules). `params` is its parameter table.
    """

    name: str
    family: str
    equation: str                       # the paper's equation number, e.g. "Eq. (7)"
    description: str
    params: tuple[Param, ...]
    law: Callable[..., Any]
    stateful: bool = False
    extra: Mapping[str, Any] = field(default_factory=dict)

    @property
    def param_names(self) -> tuple[str, ...]:
        return tuple(p.name for p in self.params)

    def param(self, name: str) -> Param:
        for p in self.params:
            if p.name == name:
                return p
        raise ModelInputError(f"model '{self.name}' has no parameter '{name}'; "
                              f"its parameters are: {', '.join(self.param_names)}")

    def defaults(self) -> dict[str, float]:
        return {p.name: p.default for p in self.params}

    def check_values(self, values: Mapping[str, float]) -> dict[str, float]:
        """The full, validated parameter set: every parameter present, none unknown."""
        unknown = sorted(set(values) - set(self.param_names))
        missing = [n for n in self.param_names if n not in values]
        if unknown:
            raise ModelInputError(f"model '{self.name}' has no parameter(s) {', '.join(unknown)}; "
                                  f"its parameters are: {', '.join(self.param_names)}")
        if missing:
            raise ModelInputError(f"model '{self.name}' lacks parameter(s) {', '.join(missing)}")
        return {n: float(values[n]) for n in self.param_names}


def lookup(table: Mapping[str, Any], name: str, what: str, plural: str) -> Any:
    """`table[name]`, or ModelInputError naming `what` and listing the valid `plural`."""
    try:
        return table[name]
    except KeyError:
        raise ModelInputError(f"unknown {what} '{name}'; valid {plural}: "
                              f"{', '.join(table)}") from None
