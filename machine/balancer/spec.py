"""The two-plane automatic ball balancer of Section 5.2: its parameters and contact law.

`BalancerSpec` holds the balancer of data/balancer.toml (Table 10 and the assumptions the
paper leaves open); the Hertz contact between two balls (Eq. 28-29) and the geometry of a
balancer plane are the same for every formulation (`washlab.machine.balancer.balls`: rigid
bodies on revolute joints; `washlab.machine.balancer.tree`: minimal coordinates).
"""
from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from washlab.machine.errors import MachineInputError


@dataclass(frozen=True)
class BalancerSpec:
    """Parameters of the two-plane ball balancer, SI units."""

    plane_offsets: tuple[float, ...]  # m, along the drum spin axis from the drum centre
    balls_per_plane: int
    ball_mass: float  # kg
    ball_inertia: float  # kg m^2, about the ball centre
    track_radius: float  # m
    drive_damping: float  # N m s/rad, C_B of Eq. 30
    ball_radius: float  # m
    youngs_modulus: float  # Pa
    poisson_ratio: float
    contact_damping: float = 0.0  # s/m, Hunt-Crossley factor (0: Eq. 28 as printed)
    impact_steps: float = 10.0  # integrator steps per Hertz contact time at an impact
    impact_speed: float = 0.02  # m/s: slower approaches are left to the integrator
    assumptions: dict = field(default_factory=dict, compare=False)

    def with_drive_damping(self, c_b: float) -> "BalancerSpec":
        return replace(self, drive_damping=float(c_b))

    @property
    def pitch(self) -> float:
        """Angle between the centres of two touching balls on the track (rad)."""
        return 2.0 * math.asin(self.ball_radius / self.track_radius)

    @property
    def total_mass(self) -> float:
        return self.ball_mass * self.balls_per_plane * len(self.plane_offsets)

    def initial_angles(self) -> list[list[float]]:
        """Per plane, the balls' angles on the track from its lowest point (rad): touching,
        centred on the lowest point."""
        n = self.balls_per_plane
        return [[(k - (n - 1) / 2.0) * self.pitch for k in range(n)] for _ in self.plane_offsets]


def load_balancer_toml(path: str | Path) -> BalancerSpec:
    """Read data/balancer.toml; MachineInputError naming the file on bad content."""
    path = Path(path)
    try:
        doc = tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise MachineInputError(f"{path}: cannot read balancer file: {exc}") from exc
    try:
        b, a = doc["balancer"], doc["assumptions"]
        spec = BalancerSpec(
            plane_offsets=tuple(float(x) for x in b["plane_offsets"]),
            balls_per_plane=int(b["balls_per_plane"]),
            ball_mass=float(b["ball_mass"]),
            ball_inertia=float(b["ball_inertia"]),
            track_radius=float(b["track_radius"]),
            drive_damping=float(b["drive_damping"]),
            ball_radius=float(a["ball_radius"]["value"]),
            youngs_modulus=float(a["youngs_modulus"]["value"]),
            poisson_ratio=float(a["poisson_ratio"]["value"]),
            contact_damping=float(a.get("contact_damping", {}).get("value", 0.0)),
            impact_steps=float(doc.get("step_control", {}).get("impact_steps", 10.0)),
            impact_speed=float(doc.get("step_control", {}).get("impact_speed", 0.02)),
            assumptions={k: dict(v) for k, v in a.items()},
        )
    except (KeyError, TypeError, ValueError) as exc:
        raise MachineInputError(f"{path}: missing or bad balancer entry: {exc!r}") from exc
    check_spec(spec, source=str(path))
    return spec


def check_spec(spec: BalancerSpec, *, source: str = "balancer") -> None:
    positive = ("ball_mass", "ball_inertia", "track_radius", "ball_radius", "youngs_modulus")
    for name in positive:
        if not getattr(spec, name) > 0:
            raise MachineInputError(f"{source}: {name} must be positive, got {getattr(spec, name)}")
    if not 0 <= spec.poisson_ratio < 0.5:
        raise MachineInputError(f"{source}: poisson_ratio must be in [0, 0.5)")
    if spec.drive_damping < 0 or spec.contact_damping < 0:
        raise MachineInputError(f"{source}: drive_damping and contact_damping must be >= 0")
    if spec.balls_per_plane < 1 or not spec.plane_offsets:
        raise MachineInputError(f"{source}: need at least one plane with one ball")
    if spec.balls_per_plane * spec.pitch > 2 * math.pi:
        raise MachineInputError(f"{source}: {spec.balls_per_plane} balls do not fit on the track")


def hertz_stiffness(*, youngs_modulus: float, poisson_ratio: float, ball_radius: float) -> float:
    """(4/3) E* sqrt(R*) of Eq. 28-29 for two equal spheres [N/m^1.5].

    E* = E / (2 (1 - nu^2)), R* = r_BB / 2.
    """
    e_star = youngs_modulus / (2.0 * (1.0 - poisson_ratio**2))
    return 4.0 / 3.0 * e_star * math.sqrt(ball_radius / 2.0)


def hertz_force(indentation, *, youngs_modulus: float, poisson_ratio: float, ball_radius: float):
    """Hertz contact force between two equal spheres, Eq. (28-29) [N].

    indentation: d [m] (overlap of the spheres; no force for d <= 0).
    F_H = 4/3 E* sqrt(R* d^3), E* = E / (2 (1 - nu^2)), R* = r_BB / 2.

    >>> round(float(hertz_force(1e-6, youngs_modulus=2.1e11, poisson_ratio=0.3,
    ...                         ball_radius=0.015)), 3)
    13.323
    """
    d = np.maximum(np.asarray(indentation, dtype=float), 0.0)
    k = hertz_stiffness(youngs_modulus=youngs_modulus, poisson_ratio=poisson_ratio,
                        ball_radius=ball_radius)
    return k * d * np.sqrt(d)


def contact_stiffness(spec: BalancerSpec) -> float:
    """`hertz_stiffness` of the balls of `spec`."""
    return hertz_stiffness(youngs_modulus=spec.youngs_modulus, poisson_ratio=spec.poisson_ratio,
                           ball_radius=spec.ball_radius)


def neighbour_pairs(n: int) -> list[tuple[int, int]]:
    """The touching neighbours (i, j) of a ring of n balls, the pair closing the ring last."""
    if n > 2:
        return [(k, (k + 1) % n) for k in range(n)]
    return [(0, 1)] if n == 2 else []


def plane_frame(axis, down) -> np.ndarray:
    """Rotation matrix whose columns are (x', y', z') of a balancer plane: z' along the spin
    axis, x' towards `down` (the lowest point of the track) projected into the plane."""
    z = np.asarray(axis, dtype=float)
    z = z / np.linalg.norm(z)
    x = np.asarray(down, dtype=float)
    x = x - z * (x @ z)
    if np.linalg.norm(x) < 1e-9:
        raise MachineInputError("balancer: gravity is parallel to the drum axis; no lowest point")
    x = x / np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])
