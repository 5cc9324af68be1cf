"""The study spec (TOML) of `washlab study`: what to vary, around which machine, for which
responses; and its expansion into parameter points. The format is in docs/study.md.

`load_study(path)` reads and checks the whole file before anything runs: every bad key
raises PipelineInputError naming the file and the key (exit 2). `expand(study)` turns the
parameters into the points of a one-at-a-time or a grid design.

A parameter's target addresses values of the machine as the database names them:

    strut_LF.damper.C          component slot, parameter (Table 5-7 names, SI)
    strut_*.bushing_lower.K_y  a glob over slots: all four struts set together
    tub.mass, drum.I_2         body slot, body parameter (mass, I_1..I_3, x, y, z, phi, ...)
    points.R_*.z               a coordinate of a Table 8 point (m)
    scenario.unbalance_mass    the scenario's unbalance (kg)
"""
from __future__ import annotations

import fnmatch
import itertools
import math
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from washlab.pipeline.errors import PipelineInputError

DESIGNS = ("one_at_a_time", "grid")
KINDS = ("parameters", "balancer")
OBJECTIVES = ("F_D", "F_Kp", "walking_margin")
STATISTICS = ("peak_to_peak", "max", "min", "max_abs", "rms", "mean", "final")
SCENARIO_PARAMS = {"unbalance_mass": "kg"}
AXES = {"x": 0, "y": 1, "z": 2}
MAX_POINTS = 10_000

_KEYS = {
    "study": {"kind", "name", "title", "design"},
    "base": {"machine", "db", "variant"},
    "parameter": {"target", "label", "values", "unit", "factors", "range", "num", "spacing",
                  "relative"},
    "responses": {"eigenfrequencies", "modes", "scenario", "objectives", "step", "end",
                  "friction_coefficient", "outputs"},
    "output": {"name", "signal", "statistic", "window"},
}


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


@dataclass(frozen=True)
class Output:
    name: str
    signal: str
    statistic: str
    window: tuple[float, float] | None


@dataclass(frozen=True)
class Responses:
    eigenfrequencies: bool
    modes: tuple[int, ...]
    scenario: Path | None
    objectives: tuple[str, ...]
    step: float
    end: float | None
    friction_coefficient: float | None
    outputs: tuple[Output, ...]

    @property
    def simulates(self) -> bool:
        return self.scenario is not None


@dataclass
class Study:
    path: Path
    kind: str
    name: str
    title: str
    design: str
    base: dict[str, Any]                # {"machine": path} or {"db": path, "variant": name}
    parameters: list[Parameter] = field(default_factory=list)
    responses: Responses | None = None


def read_toml(path: Path) -> dict[str, Any]:
    try:
        return tomllib.loads(Path(path).read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise PipelineInputError(f"{path}: study spec not found") from None
    except (OSError, tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise PipelineInputError(f"{path}: not a valid study spec (TOML): {exc}") from None


def study_kind(doc: dict[str, Any], path: Path) -> str:
    head = doc.get("study", {})
    if not isinstance(head, dict):
        raise PipelineInputError(f"{path}: [study] must be a table")
    kind = head.get("kind", "parameters")
    if kind not in KINDS:
        raise PipelineInputError(f"{path}: [study] kind '{kind}' unknown; valid: {', '.join(KINDS)}")
    return kind


def load_study(path: str | Path, *, base_override: dict[str, Any] | None = None) -> Study:
    """Read and check a parameter study; the base machine is resolved to check targets.

    base_override replaces the spec's [base] (the chain studies the run's own variant)."""
    path = Path(path)
    doc = read_toml(path)
    fail = _failer(path)
    unknown = sorted(set(doc) - {"study", "base", "parameters", "responses"})
    if unknown:
        fail(", ".join(unknown), "unknown table(s); valid: study, base, parameters, responses")
    kind = study_kind(doc, path)
    if kind != "parameters":
        raise PipelineInputError(f"{path}: [study] kind '{kind}' is not a parameter study")
    head = doc.get("study", {})
    _known(head, "study", "[study]", fail)
    design = head.get("design", "one_at_a_time")
    if design not in DESIGNS:
        fail("study.design", f"'{design}' unknown; valid: {', '.join(DESIGNS)}")
    name = str(head.get("name", path.stem))
    if not name or any(c in name for c in "/\\") or name.startswith("."):
        fail("study.name", f"'{name}' cannot name a folder")
    base = _base(base_override if base_override is not None else doc.get("base"), path, fail)
    spec = _resolve_base(base, path)
    responses = _responses(doc.get("responses"), path, fail)
    raw = doc.get("parameters")
    if not isinstance(raw, list) or not raw or not all(isinstance(p, dict) for p in raw):
        fail("parameters", "needs one or more [[parameters]] tables")
    params = [_parameter(p, i, spec, responses, fail) for i, p in enumerate(raw)]
    labels = [p.label for p in params]
    if len(set(labels)) != len(labels):
        fail("parameters", f"labels must be distinct, got {labels}")
    from washlab.pipeline.study.responses import RESERVED
    taken_names = set(RESERVED) | {o.name for o in responses.outputs}
    factor_columns = {f"{label} / base" for label in labels}
    for label in labels:
        if label in taken_names or re.fullmatch(r"f\d+_hz", label):
            fail("parameters", f"label '{label}' is the name of a response column")
        if label in factor_columns:
            fail("parameters", f"label '{label}' is the name of another parameter's factor column")
    taken: dict[str, str] = {}
    for p in params:
        for t in p.targets:
            if t in taken:
                fail("parameters", f"'{t}' is set by both '{taken[t]}' and '{p.label}'")
            taken[t] = p.label
    _check_values(params, spec, fail)
    study = Study(path, kind, name, str(head.get("title", name)), design, base, params, responses)
    # counted before expanding: a grid of a few long lists is millions of points
    n = math.prod(len(p.values) for p in params) if design == "grid" else len(expand(study))
    if n > MAX_POINTS:
        fail("parameters", f"the {design} design has {n} points, more than {MAX_POINTS}")
    return study


def _check_values(params: list[Parameter], spec, fail) -> None:
    """Each study value on the base machine: a body's mass or inertia the machine refuses
    (or a negative unbalance) stops here, not at its point after the others ran."""
    from washlab.machine.errors import MachineInputError
    from washlab.pipeline.study.responses import apply_setting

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


def _failer(path: Path):
    def fail(key: str, msg: str):
        raise PipelineInputError(f"{path}: {key}: {msg}")
    return fail


def _known(table: dict, kind: str, where: str, fail) -> None:
    bad = sorted(set(table) - _KEYS[kind])
    if bad:
        fail(where, f"unknown key(s) {', '.join(bad)}; valid: {', '.join(sorted(_KEYS[kind]))}")


def _base(raw, path: Path, fail) -> dict[str, Any]:
    if not isinstance(raw, dict):
        fail("base", "needs a [base] table: machine = FILE, or db = FILE and variant = NAME")
    _known(raw, "base", "[base]", fail)
    if "machine" in raw and ("db" in raw or "variant" in raw):
        fail("base", "give either machine, or db and variant, not both")
    if "machine" in raw:
        f = _relative(raw["machine"], path, "base.machine", fail)
        if not f.is_file():
            fail("base.machine", f"machine file {f} does not exist")
        return {"machine": str(f)}
    if "variant" not in raw or "db" not in raw:
        fail("base", "needs machine = FILE, or db = FILE and variant = NAME")
    db = _relative(raw["db"], path, "base.db", fail)
    if not db.is_file():
        fail("base.db", f"parameter database {db} does not exist")
    return {"db": str(db), "variant": str(raw["variant"])}


def _relative(value, path: Path, key: str, fail) -> Path:
    if not isinstance(value, str) or not value:
        fail(key, f"expected a file path, got {value!r}")
    p = Path(value)
    return p if p.is_absolute() else (path.parent / p).resolve()


def _resolve_base(base: dict[str, Any], path: Path):
    from washlab.machine.errors import MachineInputError
    from washlab.pipeline.study.responses import base_spec

    try:
        return base_spec(base.get("machine"), base.get("db"), base.get("variant"))
    except MachineInputError as exc:
        raise PipelineInputError(f"{path}: base: {exc}") from None


def _responses(raw, path: Path, fail) -> Responses:
    if not isinstance(raw, dict):
        fail("responses", "needs a [responses] table")
    _known(raw, "responses", "[responses]", fail)
    eigen = raw.get("eigenfrequencies", False)
    if not isinstance(eigen, bool):
        fail("responses.eigenfrequencies", f"expected true or false, got {eigen!r}")
    modes = raw.get("modes", [1, 2, 3, 4, 5, 6])
    if not (isinstance(modes, list) and modes and all(
            isinstance(m, int) and not isinstance(m, bool) and 1 <= m <= 12 for m in modes)):
        fail("responses.modes", f"expected a list of mode numbers 1-12, got {modes!r}")
    scenario, duration = None, None
    if "scenario" in raw:
        scenario = _relative(raw["scenario"], path, "responses.scenario", fail)
        from washlab.machine.errors import MachineInputError
        from washlab.machine.solve.scenarios import load_scenario
        try:
            duration = load_scenario(scenario).duration
        except MachineInputError as exc:
            fail("responses.scenario", str(exc))
    objectives = raw.get("objectives", list(OBJECTIVES) if scenario else [])
    if not isinstance(objectives, list) or any(o not in OBJECTIVES for o in objectives):
        fail("responses.objectives", f"expected a list from {', '.join(OBJECTIVES)}, got {objectives!r}")
    outputs = raw.get("outputs", [])
    if not isinstance(outputs, list) or not all(isinstance(o, dict) for o in outputs):
        fail("responses.outputs", "expected [[responses.outputs]] tables")
    outs = tuple(_output(o, i, fail) for i, o in enumerate(outputs))
    if len({o.name for o in outs}) != len(outs):
        fail("responses.outputs", "names must be distinct")
    if (objectives or outs) and scenario is None:
        fail("responses.scenario", "the objectives and outputs need a scenario to simulate")
    step = _number(raw.get("step", 1e-3), "responses.step", fail, positive=True)
    end = raw.get("end")
    if end is not None:
        end = _number(end, "responses.end", fail, positive=True)
        if duration is not None and end > duration:
            fail("responses.end", f"{end:g} s is past the end of the scenario ({duration:g} s)")
    span = end if end is not None else duration
    for i, o in enumerate(outs):     # a window past the simulated span fails only after it ran
        if o.window is not None and span is not None and o.window[0] >= span:
            fail(f"responses.outputs[{i}].window", f"starts at {o.window[0]:g} s, after the "
                 f"simulated {span:g} s")
    mu = raw.get("friction_coefficient")
    if mu is not None:
        mu = _number(mu, "responses.friction_coefficient", fail, positive=True)
    if not eigen and not objectives and not outs:
        fail("responses", "asks for nothing: set eigenfrequencies = true, or a scenario with "
                          "objectives or outputs")
    return Responses(eigen, tuple(modes), scenario, tuple(objectives), step, end, mu, outs)


def _output(raw: dict, i: int, fail) -> Output:
    where = f"responses.outputs[{i}]"
    _known(raw, "output", where, fail)
    signal = raw.get("signal")
    if not isinstance(signal, str) or not signal:
        fail(f"{where}.signal", "needs a signal name (e.g. disp_z, force_LF, tub_point_y)")
    stat = raw.get("statistic", "peak_to_peak")
    if stat not in STATISTICS:
        fail(f"{where}.statistic", f"'{stat}' unknown; valid: {', '.join(STATISTICS)}")
    window = raw.get("window")
    if window is not None:
        if not (isinstance(window, list) and len(window) == 2
                and all(isinstance(w, (int, float)) and not isinstance(w, bool) for w in window)
                and 0 <= window[0] < window[1]):
            fail(f"{where}.window", f"expected [start, stop] in s with 0 <= start < stop, got {window!r}")
        window = (float(window[0]), float(window[1]))
    from washlab.pipeline.study.responses import RESERVED, SIGNALS

    if signal not in SIGNALS:
        fail(f"{where}.signal", f"'{signal}' is not a simulated signal; valid: {', '.join(SIGNALS)}")
    name = str(raw.get("name", f"{signal}_{stat}"))
    if name in RESERVED or re.fullmatch(r"f\d+_hz", name):
        fail(f"{where}.name", f"'{name}' is the name of a built-in response column")
    return Output(name, signal, stat, window)


def _number(v, key: str, fail, positive: bool = False) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        fail(key, f"expected a number, got {v!r}")
    if positive and v <= 0:
        fail(key, f"must be positive, got {v}")
    return float(v)


# ----------------------------------------------------------------------------- targets

def parse_address(address: str) -> tuple[str, str, str]:
    """(kind, slot or point, parameter) of an address: kind component, body, point or
    scenario. Globs are allowed in the slot or point part."""
    from washlab.machine.model.spec import BODY_NAMES, SLOT_FAMILIES

    parts = address.split(".")
    if parts[0] == "points":
        if len(parts) != 3 or parts[2] not in AXES:
            raise ValueError("a point coordinate reads points.<point>.<x|y|z>")
        return "point", parts[1], parts[2]
    if parts[0] == "scenario":
        if len(parts) != 2 or parts[1] not in SCENARIO_PARAMS:
            raise ValueError(f"scenario parameters: {', '.join('scenario.' + k for k in SCENARIO_PARAMS)}")
        return "scenario", "", parts[1]
    if len(parts) < 2:
        raise ValueError("expected <slot>.<parameter>, e.g. strut_LF.damper.C or foot_*.k0")
    slot, param = ".".join(parts[:-1]), parts[-1]
    if any(fnmatch.fnmatchcase(s, slot) for s in SLOT_FAMILIES):
        return "component", slot, param
    if any(fnmatch.fnmatchcase(b, slot) for b in BODY_NAMES):
        return "body", slot, param
    raise ValueError(f"no slot or body matches '{slot}'; slots: {', '.join(SLOT_FAMILIES)}; "
                     f"bodies: {', '.join(BODY_NAMES)}")


def expand_target(pattern: str, spec) -> list[tuple[str, float, str]]:
    """[(concrete address, base value SI, SI unit)] of a target pattern on machine `spec`."""
    from washlab.machine.model.spec import BODY_NAMES, BODY_PARAMS, SLOT_FAMILIES

    kind, where, param = parse_address(pattern)
    if kind == "scenario":
        return [(pattern, math.nan, SCENARIO_PARAMS[param])]   # base: the scenario's own
    if kind == "point":
        names = [p for p in spec.points if fnmatch.fnmatchcase(p, where)]
        if not names:
            raise ValueError(f"no point matches '{where}'; points: {', '.join(spec.points)}")
        return [(f"points.{n}.{param}", float(spec.points[n][AXES[param]]), "m") for n in names]
    if kind == "body":
        if param not in BODY_PARAMS:
            raise ValueError(f"bodies have no parameter '{param}'; valid: {', '.join(BODY_PARAMS)}")
        return [(f"{b}.{param}", float(spec.bodies[b].params()[param]), BODY_PARAMS[param])
                for b in BODY_NAMES if fnmatch.fnmatchcase(b, where)]
    out = []
    for slot in SLOT_FAMILIES:
        if not fnmatch.fnmatchcase(slot, where):
            continue
        c = spec.components[slot]
        if param not in c.params:
            raise ValueError(f"slot {slot} ({c.family}/{c.model}) has no parameter '{param}'; "
                             f"its parameters: {', '.join(c.params)}")
        out.append((f"{slot}.{param}", float(c.params[param]), _unit(c.family, c.model, param, c.params)))
    return out


def _unit(family: str, model: str, param: str, params) -> str:
    """SI unit of `param` of a component model; an Iwan damper's table is that of its own
    number of Jenkins elements (as many as its F_f* parameters), not the registry's five."""
    from washlab.components.registry import get_model, iwan_spec

    if family == "strut_damper" and model == "iwan":
        spec = iwan_spec(sum(1 for name in params if name.startswith("F_f")))
    else:
        spec = get_model(family, model)
    return spec.param(param).unit


def _parameter(raw: dict, i: int, spec, responses: Responses, fail) -> Parameter:
    from washlab.machine.model.quantities import lookup, same_unit

    where = f"parameters[{i}]"
    _known(raw, "parameter", where, fail)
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
    if any(a.startswith("scenario.") for a in addresses) and not responses.simulates:
        fail(f"{where}.target", "a scenario parameter needs [responses] scenario")
    base = [b for _, b, _ in found]
    if any(a.startswith("scenario.") for a in addresses):
        from washlab.machine.solve.scenarios import load_scenario
        base = [float(load_scenario(responses.scenario).unbalance_mass)]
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


# ----------------------------------------------------------------------------- designs

@dataclass(frozen=True)
class PlannedPoint:
    """A point of the design: what it sets (SI, concrete addresses), and which study
    value of each parameter it stands for (index into Parameter.values; None = base)."""

    varied: str                       # the parameter's label, "base" or "grid"
    setting: dict[str, float]
    index: dict[str, int | None]


def expand(study: Study) -> list[PlannedPoint]:
    """The design's points. One-at-a-time: the base point, then each parameter's values
    with the others at base (a value equal to the base is the base point). Grid: every
    combination of the parameters' values."""
    params = study.parameters
    if study.design == "grid":
        out = []
        for combo in itertools.product(*(range(len(p.values)) for p in params)):
            setting: dict[str, float] = {}
            for p, k in zip(params, combo):
                setting.update(_differing(p, k))
            out.append(PlannedPoint("grid", setting, {p.label: k for p, k in zip(params, combo)}))
        return out
    none = {p.label: None for p in params}
    out = [PlannedPoint("base", {}, none)]
    for p in params:
        for k in range(len(p.values)):
            setting = _differing(p, k)
            if setting:
                out.append(PlannedPoint(p.label, setting, {**none, p.label: k}))
    return out


def _differing(p: Parameter, k: int) -> dict[str, float]:
    """The part of the k-th setting that differs from the base."""
    return {a: v for a, v, b in zip(p.targets, p.values[k], p.base) if v != b}
