"""The study spec (TOML) of `washlab study`: what to vary, around which machine, for which
responses; and its expansion into parameter points. The format is in docs/study.md.

`load_study(path)` reads and checks the whole file before anything runs: every bad key
raises PipelineInputError naming the file and the key (exit 2). `expand(study)` turns the
parameters into the points of a one-at-a-time or a grid design.

A parameter's target addresses values of the machine as the database names them
(washlab.machine.linear.addresses); its table is read by washlab.pipeline.study.parameters,
each value checked as washlab.pipeline.study.checks says.
"""
from __future__ import annotations

import itertools
import math
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from washlab.machine.errors import MachineInputError
from washlab.machine.solve.scenarios import load_scenario
from washlab.machine.solve.simulate import DEFAULT_STEP
from washlab.pipeline.errors import PipelineInputError
from washlab.pipeline.study.checks import failer, known, number, relative_path
from washlab.pipeline.study.parameters import Parameter, check_values, parse_parameter
from washlab.pipeline.study.responses import RESERVED, SIGNALS, base_spec, signal_unit
from washlab.rigs.names import safe_name

DESIGNS = ("one_at_a_time", "grid")
KINDS = ("parameters", "balancer")
OBJECTIVES = ("F_D", "F_Kp", "walking_margin")
STATISTICS = ("peak_to_peak", "max", "min", "max_abs", "rms", "mean", "final")
MAX_POINTS = 10_000


@dataclass(frozen=True)
class Output:
    name: str
    signal: str
    statistic: str
    window: tuple[float, float] | None
    unit: str                           # the signal's SI unit (what the figures label)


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
    fail = failer(path)
    unknown = sorted(set(doc) - {"study", "base", "parameters", "responses"})
    if unknown:
        fail(", ".join(unknown), "unknown table(s); valid: study, base, parameters, responses")
    kind = study_kind(doc, path)
    if kind != "parameters":
        raise PipelineInputError(f"{path}: [study] kind '{kind}' is not a parameter study")
    head = doc.get("study", {})
    known(head, "study", "[study]", fail)
    design = head.get("design", "one_at_a_time")
    if design not in DESIGNS:
        fail("study.design", f"'{design}' unknown; valid: {', '.join(DESIGNS)}")
    name = safe_name(str(head.get("name", path.stem)), "study", path)   # it names <study>.json
    base = _base(base_override if base_override is not None else doc.get("base"), path, fail)
    spec = _resolve_base(base, path)
    responses = _responses(doc.get("responses"), path, fail)
    raw = doc.get("parameters")
    if not isinstance(raw, list) or not raw or not all(isinstance(p, dict) for p in raw):
        fail("parameters", "needs one or more [[parameters]] tables")
    params = [parse_parameter(p, i, spec, responses.scenario, fail) for i, p in enumerate(raw)]
    labels = [p.label for p in params]
    if len(set(labels)) != len(labels):
        fail("parameters", f"labels must be distinct, got {labels}")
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
    check_values(params, spec, fail)
    study = Study(path, kind, name, str(head.get("title", name)), design, base, params, responses)
    # counted before expanding: a grid of a few long lists is millions of points
    n = math.prod(len(p.values) for p in params) if design == "grid" else len(expand(study))
    if n > MAX_POINTS:
        fail("parameters", f"the {design} design has {n} points, more than {MAX_POINTS}")
    return study


def _base(raw, path: Path, fail) -> dict[str, Any]:
    if not isinstance(raw, dict):
        fail("base", "needs a [base] table: machine = FILE, or db = FILE and variant = NAME")
    known(raw, "base", "[base]", fail)
    if "machine" in raw and ("db" in raw or "variant" in raw):
        fail("base", "give either machine, or db and variant, not both")
    if "machine" in raw:
        f = relative_path(raw["machine"], path, "base.machine", fail)
        if not f.is_file():
            fail("base.machine", f"machine file {f} does not exist")
        return {"machine": str(f)}
    if "variant" not in raw or "db" not in raw:
        fail("base", "needs machine = FILE, or db = FILE and variant = NAME")
    db = relative_path(raw["db"], path, "base.db", fail)
    if not db.is_file():
        fail("base.db", f"parameter database {db} does not exist")
    return {"db": str(db), "variant": str(raw["variant"])}


def _resolve_base(base: dict[str, Any], path: Path):
    try:
        return base_spec(base.get("machine"), base.get("db"), base.get("variant"))
    except MachineInputError as exc:
        raise PipelineInputError(f"{path}: base: {exc}") from None


def _responses(raw, path: Path, fail) -> Responses:
    if not isinstance(raw, dict):
        fail("responses", "needs a [responses] table")
    known(raw, "responses", "[responses]", fail)
    eigen = raw.get("eigenfrequencies", False)
    if not isinstance(eigen, bool):
        fail("responses.eigenfrequencies", f"expected true or false, got {eigen!r}")
    modes = raw.get("modes", [1, 2, 3, 4, 5, 6])
    if not (isinstance(modes, list) and modes and all(
            isinstance(m, int) and not isinstance(m, bool) and 1 <= m <= 12 for m in modes)):
        fail("responses.modes", f"expected a list of mode numbers 1-12, got {modes!r}")
    scenario, duration = None, None
    if "scenario" in raw:
        scenario = relative_path(raw["scenario"], path, "responses.scenario", fail)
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
    step = number(raw.get("step", DEFAULT_STEP), "responses.step", fail, positive=True)
    end = raw.get("end")
    if end is not None:
        end = number(end, "responses.end", fail, positive=True)
        if duration is not None and end > duration:
            fail("responses.end", f"{end:g} s is past the end of the scenario ({duration:g} s)")
    span = end if end is not None else duration
    for i, o in enumerate(outs):     # a window past the simulated span fails only after it ran
        if o.window is not None and span is not None and o.window[0] >= span:
            fail(f"responses.outputs[{i}].window", f"starts at {o.window[0]:g} s, after the "
                 f"simulated {span:g} s")
    mu = raw.get("friction_coefficient")
    if mu is not None:
        mu = number(mu, "responses.friction_coefficient", fail, positive=True)
    if not eigen and not objectives and not outs:
        fail("responses", "asks for nothing: set eigenfrequencies = true, or a scenario with "
                          "objectives or outputs")
    return Responses(eigen, tuple(modes), scenario, tuple(objectives), step, end, mu, outs)


def _output(raw: dict, i: int, fail) -> Output:
    where = f"responses.outputs[{i}]"
    known(raw, "output", where, fail)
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
    if signal not in SIGNALS:
        fail(f"{where}.signal", f"'{signal}' is not a simulated signal; valid: {', '.join(SIGNALS)}")
    name = str(raw.get("name", f"{signal}_{stat}"))
    if name in RESERVED or re.fullmatch(r"f\d+_hz", name):
        fail(f"{where}.name", f"'{name}' is the name of a built-in response column")
    return Output(name, signal, stat, window, signal_unit(signal))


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
