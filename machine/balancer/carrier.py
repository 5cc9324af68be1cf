"""The tub system a balancer rides on in the Section 5.2 studies: a carrier.

A carrier (data/carriers/*.toml) is one rigid tub system on a linear 6-DOF spring-damper,
with the drum + unbalance as a second rigid body whose rotation relative to the tub is
prescribed by the spin profile, and optionally further rotors (the motor rotor). It is a
stand-in for the full machine, small enough to sweep C_B 300 times: hand-placed
(suspended_tub.toml) or condensed from a machine variant (`washlab.machine.balancer.condense`).

What both formulations of a carrier share is here: the carrier file, the drum + unbalance
as one body, and the suspension preloaded so that the reference pose is static. The
formulations: `washlab.machine.balancer.tree` (minimal coordinates, the default) and
`washlab.machine.balancer.bodies` (rigid-body balls on revolute joints); the run of a case:
`washlab.machine.balancer.carrier_case.run_balancer_case`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from washlab.machine.balancer.case import read_toml
from washlab.machine.balancer.spec import plane_frame
from washlab.machine.errors import MachineInputError


@dataclass(frozen=True)
class Rotor:
    """A part turning relative to the tub about the drum axis at `ratio` x the drum speed
    (the motor rotor: belt ratio), carried by the tree formulation as a link of its own."""

    name: str
    mass: float
    centre: np.ndarray  # global, m (its centre of mass, on its own axis)
    inertia: np.ndarray  # (3, 3) about its centre, global axes, kg m^2
    ratio: float


@dataclass(frozen=True)
class CarrierSpec:
    """The tub system the balancer rides on. Its suspension is either six uncoupled
    frequencies with one damping ratio (the hand-placed carrier) or a full 6 x 6 stiffness
    and damping acting at `suspension_point` on (displacement of that point, small rotation
    vector), global axes (the carrier condensed from a machine, machine/balancer/condense.py)."""

    tub_mass: float
    tub_com: np.ndarray  # global, m
    tub_inertia: np.ndarray  # (3,) moments in global axes or (3, 3) tensor, about the CoM, kg m^2
    drum_mass: float
    drum_centre: np.ndarray  # global, m
    drum_inertia: np.ndarray  # (3,) or (3, 3), global axes
    drum_axis: np.ndarray  # unit, global
    frequencies: np.ndarray | None = None  # Hz: x, y, z, rx, ry, rz (uncoupled form)
    damping_ratio: float | None = None
    stiffness: np.ndarray | None = None  # (6, 6): N/m, N/rad, N m/m, N m/rad
    damping: np.ndarray | None = None  # (6, 6): N s/m, N s/rad, N m s/m, N m s/rad
    suspension_point: np.ndarray | None = None  # global, m; default tub_com
    rotors: tuple = ()  # Rotor, each a link of the tree formulation
    source: str = ""

    @property
    def origin(self) -> np.ndarray:
        """The point whose displacement the tub coordinates and the suspension measure."""
        return self.tub_com if self.suspension_point is None else self.suspension_point

    @property
    def coupled(self) -> bool:
        return self.stiffness is not None


def tensor(inertia) -> np.ndarray:
    """An inertia given as three moments (global axes) or as a 3 x 3 tensor, as the tensor."""
    a = np.asarray(inertia, dtype=float)
    return np.diag(a) if a.shape == (3,) else 0.5 * (a + a.T)


def load_carrier_toml(path: str | Path) -> CarrierSpec:
    """Read a carrier file (data/carriers/*.toml); MachineInputError naming it when bad."""
    doc = read_toml(Path(path))

    def matrix(value, shape, what):
        a = np.asarray(value, dtype=float)
        if a.shape != shape or not np.all(np.isfinite(a)):
            raise ValueError(f"{what} must be {shape[0]} x {shape[1]} finite numbers")
        return a

    try:
        t, d, s = doc["tub"], doc["drum"], doc["suspension"]
        axis = np.asarray(d["axis"], dtype=float)
        common = dict(
            tub_mass=float(t["mass"]), tub_com=matrix(t["centre_of_mass"], (3,), "tub centre_of_mass"),
            tub_inertia=tensor(t["inertia"]), drum_mass=float(d["mass"]),
            drum_centre=matrix(d["centre"], (3,), "drum centre"), drum_inertia=tensor(d["inertia"]),
            drum_axis=axis / np.linalg.norm(axis), source=str(path),
            rotors=tuple(Rotor(str(r["name"]), float(r["mass"]), matrix(r["centre"], (3,), "rotor centre"),
                               tensor(r["inertia"]), float(r["ratio"])) for r in doc.get("rotor", [])))
        if "stiffness" in s:
            k = matrix(s["stiffness"], (6, 6), "[suspension] stiffness")
            c = matrix(s["damping"], (6, 6), "[suspension] damping")
            if np.any(np.linalg.eigvalsh(0.5 * (k + k.T)) <= 0):
                raise ValueError("[suspension] stiffness is not positive definite")
            if np.any(np.linalg.eigvalsh(0.5 * (c + c.T)) < -1e-9 * np.abs(c).max()):
                raise ValueError("[suspension] damping is not positive semi-definite")
            return CarrierSpec(**common, stiffness=k, damping=c,
                               suspension_point=matrix(s["point"], (3,), "[suspension] point"))
        return CarrierSpec(
            **common,
            frequencies=np.array([float(s[f"frequency_{k}"]) for k in ("x", "y", "z", "rx", "ry", "rz")]),
            damping_ratio=float(s["damping_ratio"]))
    except (KeyError, TypeError, ValueError) as exc:
        raise MachineInputError(f"{path}: missing or bad carrier entry: {exc!r}") from exc


@dataclass(frozen=True)
class RotatingDrum:
    """The drum + unbalance as one rigid body, in the drum joint's frame (the columns of
    `frame`: x' towards the track's lowest point, z' along the spin axis), its reference
    point the drum centre."""

    frame: np.ndarray
    mass: float
    com: np.ndarray      # from the drum centre, drum frame
    inertia: np.ndarray  # about `com`, drum frame

    @property
    def centre_of_mass(self):
        """Where `com` is at reference, relative to the drum centre (global axes)."""
        return self.frame @ self.com


def rotating_drum(carrier: CarrierSpec, *, unbalance_radius: float, unbalance_offset: float,
                  unbalance_mass: float, gravity) -> RotatingDrum:
    """The drum with the unbalance at `unbalance_radius` below the drum axis (drum angle 0)
    and `unbalance_offset` along global y from the drum centre."""
    g = np.asarray(gravity, dtype=float)
    frame = plane_frame(carrier.drum_axis, g if np.linalg.norm(g) > 0 else [0, 0, -1.0])
    eye = np.eye(3)
    u_local = np.array([unbalance_radius, 0.0, 0.0]) + frame.T @ np.array([0.0, unbalance_offset, 0.0])
    m_rot = carrier.drum_mass + unbalance_mass
    com_local = unbalance_mass * u_local / m_rot
    inertia = frame.T @ carrier.drum_inertia @ frame
    inertia += unbalance_mass * ((u_local @ u_local) * eye - np.outer(u_local, u_local))
    inertia -= m_rot * ((com_local @ com_local) * eye - np.outer(com_local, com_local))
    return RotatingDrum(frame, m_rot, com_local, inertia)


def held_masses(carrier: CarrierSpec, drum: RotatingDrum, planes, balancer) -> list:
    """(mass, global position) at reference of everything the suspension holds: the tub,
    the drum + unbalance, the rotors and the balls. planes: per balancer plane (track
    centre from `carrier.origin`, plane frame, ball angles on the track)."""
    masses = [(carrier.tub_mass, carrier.tub_com), (drum.mass, carrier.drum_centre + drum.centre_of_mass)]
    masses += [(r.mass, r.centre) for r in carrier.rotors]
    for c, frm, angles in planes:
        for th in angles:
            p = carrier.origin + c + frm @ np.array([math.cos(th), math.sin(th), 0.0]) * balancer.track_radius
            masses.append((balancer.ball_mass, p))
    return masses


def suspension_laws(carrier: CarrierSpec, masses, g) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Stiffness and damping (6 x 6) of the carrier's suspension at `carrier.origin`, and the
    preload offset that makes the reference pose static. masses: (mass, global position) of
    everything it holds at reference (`held_masses`)."""
    total = sum(m for m, _ in masses)
    weight = total * g
    moment = sum(np.cross(p - carrier.origin, m * g) for m, p in masses)
    if carrier.coupled:
        k, c = 0.5 * (carrier.stiffness + carrier.stiffness.T), carrier.damping
    else:
        # stiffness tuned on the total mass and the tub + drum inertias (frequencies nominal)
        modal = np.concatenate([[total] * 3, np.diag(carrier.tub_inertia) + np.diag(carrier.drum_inertia)])
        omega_n = 2 * np.pi * carrier.frequencies
        k = np.diag(modal * omega_n**2)
        c = np.diag(2 * carrier.damping_ratio * modal * omega_n)
    # the spring holds the weight at u = 0
    return k, c, -np.linalg.solve(k, np.concatenate([weight, moment]))
