"""Addresses of a machine's values: what a study's parameter or a model update's free
parameter sets (washlab.pipeline.study, washlab.pipeline.stages.update).

    strut_LF.damper.C          component slot, parameter (Table 5-7 names, SI)
    strut_*.bushing_lower.K_y  a glob over slots: all four struts set together
    tub.mass, drum.I_2         body slot, body parameter (mass, I_1..I_3, x, y, z, phi, ...)
    points.R_*.z               a coordinate of a Table 8 point (m)
    scenario.unbalance_mass    the scenario's unbalance (kg)

`parse_address` reads one, `expand_target` expands a pattern's globs on a machine (with
each value's base and SI unit), `apply_setting` sets concrete addresses on a copy of the
machine and scenario. (Here, below the pipeline's stages and studies, so that both read
addresses one way; it moved from washlab.pipeline.study.addresses.)
"""
from __future__ import annotations

import dataclasses
import fnmatch
import math

from washlab.components.registry import get_model, sized_model
from washlab.machine.errors import MachineInputError
from washlab.machine.model.spec import BODY_NAMES, BODY_PARAMS, SLOT_FAMILIES, Body, ComponentChoice

SCENARIO_PARAMS = {"unbalance_mass": "kg"}
AXES = {"x": 0, "y": 1, "z": 2}


def parse_address(address: str) -> tuple[str, str, str]:
    """(kind, slot or point, parameter) of an address: kind component, body, point or
    scenario. Globs are allowed in the slot or point part."""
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
        out.append((f"{slot}.{param}", float(c.params[param]), unit_of(c.family, c.model, param, c.params)))
    return out


def unit_of(family: str, model: str, param: str, params) -> str:
    """SI unit of `param` of a component model; a law built of elements (the Iwan damper)
    has the table of its own number of elements (as many as its F_f* parameters), not the
    registry entry's."""
    spec = get_model(family, model)
    if "sized" in spec.extra:
        spec = sized_model(spec, sum(1 for name in params if name.startswith("F_f")))
    return spec.param(param).unit


def apply_setting(spec, scenario, setting: dict[str, float]):
    """(spec, scenario) with the values of `setting` (concrete addresses, SI)."""
    comps, bodies, points = dict(spec.components), dict(spec.bodies), dict(spec.points)
    for address, value in setting.items():
        kind, where, param = parse_address(address)
        value = float(value)
        if kind == "component":
            c = comps[where]
            comps[where] = ComponentChoice(c.family, c.model, {**c.params, param: value}, c.source)
        elif kind == "body":
            b = bodies[where]
            bodies[where] = Body.from_params(where, {**b.params(), param: value}, b.source)
        elif kind == "point":
            xyz = list(points[where])
            xyz[AXES[param]] = value
            points[where] = tuple(xyz)
        elif scenario is None:
            raise MachineInputError(f"{address}: a scenario parameter without a scenario")
        else:
            scenario = dataclasses.replace(scenario, unbalance_mass=value)
    return dataclasses.replace(spec, components=comps, bodies=bodies, points=points), scenario
