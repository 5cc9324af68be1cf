"""The varied quantities of a study ([[parameters]] tables): their concrete addresses on
the base machine (washlab.machine.linear.addresses), base values, SI unit and the study
values, given as values, factors of the base or a range."""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from washlab.machine.errors import MachineInputError
from washlab.machine.model.quantities import lookup, same_unit
from washlab.machine.solve.scenarios import load_scenario
from washlab.machine.linear.addresses import apply_setting, expand_target
from washlab.pipeline.study.checks import known


@dataclass(frozen=True)
class Parameter:
    """One varied quantity: a label, the concrete addresses it sets together, its values."""

    label: str
    targets: tuple[str, ...]            # concrete addresses (globs expanded)
    base: tuple[float, ...]             # their base values, SI
    unit: str                           # SI unit
    values: tuple[tuple[float, ...], ...]   # per study value: one SI value per target
    relative: bool                      # given as factors of the base

    def setting(self, k: int) -> dict[str, float]:
        return dict(zip(self.targets, self.values[k]))

    def shown(self, k: int) -> float:
        """The value of the first target (what the tables and plots show)."""
        return self.values[k][0]

    def factor(self, k: int) -> float:
        b = self.base[0]
        return self.values[k][0] / b if b else math.nan



def parse_parameter(raw: dict, i: int, spec, scenario: Path | None, fail) -> Parameter:
    """The [[parameters]] table number i on the base machine `spec`; `scenario`: the
    responses' scenario file (a scenario parameter needs one)."""
    where = f"parameters[{i}]"
    known(raw, "parameter", where, fail)
    targets = raw.get("target")
    targets = [targets] if isinstance(targets, str) else targets
    if not (isinstance(targets, list) and targets and all(isinstance(t, str) for t in targets)):
        fail(f"{where}.target", "expected an address or a list of addresses, e.g. "
                                "'strut_*.bushing_lower.K_y'")
    found: list[tuple[str, float, str]] = []
    for t in targets:
        try:
            found += expand_target(t, spec)
        except ValueError as exc:
            fail(f"{where}.target", f"'{t}': {exc}")
    addresses = [a for a, _, _ in found]
    if len(set(addresses)) != len(addresses):
        fail(f"{where}.target", "names one value twice")
    units = {u for _, _, u in found if u}
    if len(units) > 1:
        fail(f"{where}.target", f"sets values of different units together ({', '.join(sorted(units))})")
    unit = units.pop() if units else ""
    if any(a.startswith("scenario.") for a in addresses) and scenario is None:
        fail(f"{where}.target", "a scenario parameter needs [responses] scenario")
    base = [b for _, b, _ in found]
    if any(a.startswith("scenario.") for a in addresses):
        base = [float(load_scenario(scenario).unbalance_mass)]
    label = str(raw.get("label", ", ".join(targets)))
    given = [k for k in ("values", "factors", "range") if k in raw]
    if len(given) != 1:
        fail(where, "give exactly one of values, factors or range")
    kind = given[0]
    if kind == "range":
        relative = raw.get("relative", False)
        if not isinstance(relative, bool):
            fail(f"{where}.relative", f"expected true or false, got {relative!r}")
        numbers = _range(raw, where, fail)
    else:
        numbers, relative = raw[kind], kind == "factors"
        if "num" in raw or "spacing" in raw or "relative" in raw:
            fail(where, "num, spacing and relative belong to a range")
    if not (isinstance(numbers, list) and numbers and all(
            isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in numbers)):
        fail(f"{where}.{kind}", f"expected a non-empty list of numbers, got {numbers!r}")
    if len(set(numbers)) != len(numbers):
        fail(f"{where}.{kind}", "has repeated values")
    factor = 1.0
    if "unit" in raw:
        if relative:
            fail(f"{where}.unit", "factors have no unit")
        try:
            si, factor = lookup(str(raw["unit"]))
        except KeyError as exc:
            fail(f"{where}.unit", str(exc.args[0]))
        if unit and not same_unit(si, unit):
            fail(f"{where}.unit", f"'{raw['unit']}' is {si}; the target is in {unit}")
    if relative:
        if any(b == 0.0 for b in base):
            fail(f"{where}.factors", "a factor of a zero base value changes nothing; give values")
        values = tuple(tuple(float(f) * b for b in base) for f in numbers)
    else:
        values = tuple(tuple(float(v) * factor for _ in base) for v in numbers)
    return Parameter(label, tuple(addresses), tuple(base), unit, values, relative)


def _range(raw: dict, where: str, fail) -> list[float]:
    r, num, spacing = raw["range"], raw.get("num", 5), raw.get("spacing", "linear")
    if not (isinstance(r, list) and len(r) == 2 and all(
            isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in r)
            and r[0] != r[1]):
        fail(f"{where}.range", f"expected [start, stop] with start != stop, got {r!r}")
    if not isinstance(num, int) or isinstance(num, bool) or num < 2:
        fail(f"{where}.num", f"expected an integer >= 2, got {num!r}")
    if spacing == "linear":
        return np.linspace(r[0], r[1], num).tolist()
    if spacing == "log":
        if min(r) <= 0:
            fail(f"{where}.range", "a log range needs positive ends")
        return np.geomspace(r[0], r[1], num).tolist()
    fail(f"{where}.spacing", f"'{spacing}' unknown; valid: linear, log")


def check_values(params: list[Parameter], spec, fail) -> None:
    """Each study value on the base machine: a body's mass or inertia the machine refuses
    (or a negative unbalance) stops here, not at its point after the others ran."""
    for i, p in enumerate(params):
        for k in range(len(p.values)):
            setting = p.setting(k)
            if any(a.startswith("scenario.") and v < 0 for a, v in setting.items()):
                fail(f"parameters[{i}]", f"'{p.label}': a negative unbalance mass")
            try:
                apply_setting(spec, None, {a: v for a, v in setting.items()
                                           if not a.startswith("scenario.")})
            except MachineInputError as exc:
                fail(f"parameters[{i}]", f"'{p.label}' = {p.shown(k):g} {p.unit}: {exc}")
