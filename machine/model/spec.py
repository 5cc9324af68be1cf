"""The machine description: bodies (Table 4), points (Table 8), assumptions, components, effects.

A `MachineSpec` holds one machine in SI: what a machine file (washlab.machine.model.machine_file)
or a database variant (washlab.machine.database.variants.resolve_variant) gives, so the
Exudyn assembly takes a MachineSpec and never reads TOML. Its `effects` are the records a
machine-level loop added (washlab.machine.model.effects), plain data; the loop applies them
(washlab.machine.loop.apply) before the machine is assembled.

Slot and body names are fixed by contracts.md: a slot is one functional-component position
(`strut_LF.damper`, `foot_RB`, ...), a body one inertial component (`drum`, `piston_LF`, ...).
"""
from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from washlab.components.errors import ModelInputError
from washlab.components.registry import get_model
from washlab.data import shipped
from washlab.machine.errors import MachineInputError
from washlab.machine.model import quantities

# the paper's machine (Tables 4-8), shipped with washlab
PAPER_MACHINE = shipped("machines", "paper.toml")

STRUTS = ("LF", "LB", "RF", "RB")

# component slot -> the model family it takes
SLOT_FAMILIES: dict[str, str] = {}
for _s in STRUTS:
    SLOT_FAMILIES[f"strut_{_s}.spring"] = "strut_spring"
    SLOT_FAMILIES[f"strut_{_s}.damper"] = "strut_damper"
    SLOT_FAMILIES[f"strut_{_s}.bushing_upper"] = "bushing"
    SLOT_FAMILIES[f"strut_{_s}.bushing_lower"] = "bushing"
SLOT_FAMILIES["top_spring_front"] = "top_spring"
SLOT_FAMILIES["top_spring_back"] = "top_spring"
for _s in STRUTS:
    SLOT_FAMILIES[f"foot_{_s}"] = "foot"

BODY_NAMES: tuple[str, ...] = ("drum", "tub", "unbalance", "housing", "motor_rotor") + tuple(
    f"{part}_{s}" for part in ("piston", "cylinder") for s in STRUTS)

# a body's values as database parameters: name -> SI unit
BODY_PARAMS: dict[str, str] = {
    "mass": "kg", "I_1": "kg m^2", "I_2": "kg m^2", "I_3": "kg m^2",
    "x": "m", "y": "m", "z": "m", "phi": "rad", "theta": "rad", "psi": "rad",
}


def rotation_zxz(angles) -> np.ndarray:
    """Rotation matrix (body -> global) of sequential rotations z-x'-z'' by `angles` (rad)."""
    a, b, c = (float(v) for v in angles)
    ca, sa, cb, sb, cc, sc = math.cos(a), math.sin(a), math.cos(b), math.sin(b), math.cos(c), math.sin(c)
    rz1 = np.array([[ca, -sa, 0.0], [sa, ca, 0.0], [0.0, 0.0, 1.0]])
    rx = np.array([[1.0, 0.0, 0.0], [0.0, cb, -sb], [0.0, sb, cb]])
    rz2 = np.array([[cc, -sc, 0.0], [sc, cc, 0.0], [0.0, 0.0, 1.0]])
    return rz1 @ rx @ rz2


def axis_angles(direction) -> tuple[float, float, float]:
    """z-x'-z'' angles (rad) whose body z axis is `direction` and whose body y axis lies as
    close to the global y axis as possible (the strut frame x'y'z' of Section 3.1)."""
    u = np.asarray(direction, float)
    u = u / np.linalg.norm(u)
    theta = math.acos(max(-1.0, min(1.0, float(u[2]))))
    psi = math.atan2(float(u[0]), float(-u[1])) if theta > 1e-12 else 0.0
    phi = math.atan2(-math.sin(psi), math.cos(theta) * math.cos(psi))
    return (psi, theta, phi)


@dataclass(frozen=True)
class Body:
    """An inertial component: mass (kg), principal inertia (kg m^2) about the inertia axes,
    centre of mass (m, global) and orientation of the inertia axes (z-x'-z'', rad)."""

    name: str
    mass: float
    inertia: tuple[float, float, float]
    com: tuple[float, float, float]
    orientation: tuple[float, float, float]
    source: str = ""

    def rotation(self) -> np.ndarray:
        return rotation_zxz(self.orientation)

    def inertia_tensor(self) -> np.ndarray:
        """Inertia tensor about the centre of mass in global axes, kg m^2."""
        r = self.rotation()
        return r @ np.diag(self.inertia) @ r.T

    def params(self) -> dict[str, float]:
        """The body as database parameters (names and units of BODY_PARAMS)."""
        values = (self.mass, *self.inertia, *self.com, *self.orientation)
        return dict(zip(BODY_PARAMS, (float(v) for v in values)))

    @classmethod
    def from_params(cls, name: str, params: Mapping[str, float], source: str = "") -> "Body":
        p = check_body_params(name, params)
        return cls(name, p["mass"], (p["I_1"], p["I_2"], p["I_3"]), (p["x"], p["y"], p["z"]),
                   (p["phi"], p["theta"], p["psi"]), source)


def check_body_params(name: str, params: Mapping[str, float]) -> dict[str, float]:
    """The full, validated parameter set of body `name` (MachineInputError otherwise)."""
    if name not in BODY_NAMES:
        raise MachineInputError(f"unknown body '{name}'; the bodies are: {', '.join(BODY_NAMES)}")
    unknown = sorted(set(params) - set(BODY_PARAMS))
    missing = [k for k in BODY_PARAMS if k not in params]
    if unknown or missing:
        raise MachineInputError(f"body '{name}': " + "; ".join(
            ([f"unknown parameter(s) {', '.join(unknown)}"] if unknown else [])
            + ([f"lacks parameter(s) {', '.join(missing)}"] if missing else []))
            + f" (its parameters are: {', '.join(BODY_PARAMS)})")
    out = {k: float(params[k]) for k in BODY_PARAMS}
    bad = [k for k, v in out.items() if not math.isfinite(v)]
    if bad:
        raise MachineInputError(f"body '{name}': non-finite {', '.join(bad)}")
    if out["mass"] <= 0.0:
        raise MachineInputError(f"body '{name}': mass must be positive, got {out['mass']} kg")
    if min(out["I_1"], out["I_2"], out["I_3"]) < 0.0:
        raise MachineInputError(f"body '{name}': negative principal inertia")
    return out


@dataclass(frozen=True)
class Assumption:
    """A value the paper leaves open (or prints outside its tables), in SI, with its note."""

    name: str
    value: float | tuple[float, ...] | str
    unit: str
    note: str
    source: str = "assumption"


@dataclass(frozen=True)
class ComponentChoice:
    """The model and SI parameters chosen for one slot."""

    family: str
    model: str
    params: dict[str, float]
    source: str = ""


class Augmentation(Protocol):
    """How a machine's effects act on a simulation beyond its bodies and components (set by
    washlab.machine.loop.apply): the scenario the machine sees, and the signals its
    measuring chains give."""

    def scenario(self, scenario): ...

    def recording(self, recording): ...


@dataclass
class MachineSpec:
    """One machine: everything the Exudyn assembly needs, in SI.

    `effects`: EffectRecords of the machine-level loop, in the order added. `augmentation`:
    None until washlab.machine.loop.apply has applied them (their machine effects are then
    in `bodies` and `components`)."""

    name: str
    bodies: dict[str, Body]
    points: dict[str, tuple[float, float, float]]
    assumptions: dict[str, Assumption]
    components: dict[str, ComponentChoice]
    source: str = ""
    effects: tuple = ()
    augmentation: Augmentation | None = None

    def point(self, name: str) -> np.ndarray:
        try:
            return np.array(self.points[name], float)
        except KeyError:
            raise MachineInputError(f"machine '{self.name}' has no point '{name}'; its points are: "
                                    f"{', '.join(self.points)}") from None

    def assumption(self, name: str):
        try:
            return self.assumptions[name].value
        except KeyError:
            raise MachineInputError(f"machine '{self.name}' has no assumption '{name}'; it has: "
                                    f"{', '.join(self.assumptions)}") from None

    def missing(self) -> list[str]:
        """Slots and bodies without a choice: a machine with any cannot be assembled."""
        return ([s for s in SLOT_FAMILIES if s not in self.components]
                + [b for b in BODY_NAMES if b not in self.bodies])

    def check_applied(self) -> None:
        """MachineInputError if the machine carries effects that were not applied: assembled
        as it is, it would silently leave them out."""
        if self.effects and self.augmentation is None:
            raise MachineInputError(
                f"machine '{self.name}' carries loop effects ({', '.join(e.label or e.effect for e in self.effects)}) "
                "that were not applied; apply them with washlab.machine.loop.apply.applied before "
                "simulating or linearising it")

    def scenario_with_effects(self, scenario):
        """The scenario as this machine sees it: an extra unbalance among its effects joins the
        scenario's (the scenario itself when it has none)."""
        self.check_applied()
        return scenario if self.augmentation is None else self.augmentation.scenario(scenario)

    def recording_with_sensors(self, recording):
        """A simulated recording of this machine as its measuring chains show it: the sensor
        effects among its effects applied to the channels they act on."""
        self.check_applied()
        return recording if self.augmentation is None else self.augmentation.recording(recording)

    def content(self) -> tuple:
        """What two machines must share to be the same (a flexible-corner foot by its family,
        model, parameters and source, not by its law object; effects without record ids)."""
        comps = {s: (c.family, c.model, dict(c.params), c.source) for s, c in self.components.items()}
        return (self.bodies, self.points, self.assumptions, comps, [e.content() for e in self.effects])


def validate_component(family: str, model: str, params: Mapping[str, float],
                       units: Mapping[str, str] | None = None) -> dict[str, float]:
    """The model's full SI parameter set, checked against its registry entry: the model
    must exist and every parameter be present, known, finite and (if units are given) in
    the registry's unit. MachineInputError otherwise."""
    return checked_component(family, model, params, units)[0]


def checked_component(family: str, model: str, params: Mapping[str, float],
                      units: Mapping[str, str] | None = None) -> tuple[dict[str, float], dict[str, str]]:
    """`validate_component`, also returning each parameter's SI unit from the registry."""
    try:
        spec = get_model(family, model)
        values = spec.check_values(params)
    except ModelInputError as exc:
        raise MachineInputError(str(exc)) from None
    bad = [k for k, v in values.items() if not math.isfinite(v)]
    if bad:
        raise MachineInputError(f"model '{model}': non-finite {', '.join(bad)}")
    for p in spec.params:
        if units is not None and p.name in units and not _unit_matches(units[p.name], p.unit):
            raise MachineInputError(f"model '{model}': parameter {p.name} is given in "
                                    f"'{units[p.name]}' but the model takes '{p.unit}'")
    return values, {p.name: p.unit for p in spec.params}


def _unit_matches(given: str, expected: str) -> bool:
    if quantities.same_unit(given, expected):
        return True
    # a unit written for a general exponent ("1/m^n") accepts the given concrete power
    return "^n" in expected.replace(" ", "") and given.replace(" ", "").startswith("1/m")
