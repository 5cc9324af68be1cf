"""Parameter tables and model specifications, shared by every model family.

A model's parameters live in one table of `Param` rows (name, SI unit, default, bounds,
whether a fit varies it). The fitter builds `lmfit.Parameters` from that table and the
parameter database checks records against it, so bounds and units are stated once.
"""
from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

from washlab.components.errors import ModelInputError


@dataclass(frozen=True)
class Param:
    name: str
    unit: str            # SI unit of the value
    default: float
    lower: float
    upper: float
    vary: bool = True    # False: held at its value in a fit (it can still be set)
    doc: str = ""

    def __post_init__(self) -> None:
        if not (self.lower <= self.default <= self.upper):
            raise ValueError(f"parameter {self.name}: default {self.default} outside "
                             f"[{self.lower}, {self.upper}]")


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
