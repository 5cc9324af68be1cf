"""Design objectives of the paper's Section 5.1: transmitted force, tub motion, walking.

- `transmitted_force` is F_D of Eq. (26): the sum over the four feet of the RMS over the
  run of each vertical foot force's change from its value at t = 0 (the static load).
- `kinematic_objective` is F_Kp of Eq. (27): the largest motion of a chosen tub point
  towards the nearest housing structure. Its default point (the front top of the tub,
  moving in -y towards the front panel) is a named value in data/objectives.toml.
- `walking_margin` compares the ratio of lateral to vertical foot force, which Section 5.1
  couples to the friction of the foot, with a friction coefficient.

All functions take the signals as arrays (SI: s, N, m) and do no I/O; where the signals
come from (a simulation, a recording) is the caller's business.
"""
from __future__ import annotations

import tomllib
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from washlab.machine.errors import MachineInputError
from washlab.data import shipped

SETTINGS_FILE = shipped("objectives.toml")
AXES = ("x", "y", "z")


@dataclass(frozen=True)
class ObjectivePoint:
    """A tub point watched by F_Kp: where it is and which way the housing is."""

    name: str
    body: str
    point: str                          # point name in the machine file's [points]
    direction: tuple[float, float, float]   # unit vector towards the housing, global axes


@dataclass(frozen=True)
class ObjectiveSettings:
    kinematic_point: ObjectivePoint
    friction_coefficient: float
    source: str


def load_objective_settings(path: str | Path | None = None) -> ObjectiveSettings:
    """The named defaults of data/objectives.toml (or of `path`)."""
    path = Path(path) if path is not None else SETTINGS_FILE
    try:
        doc = tomllib.loads(path.read_text(encoding="utf-8"))
        kp = doc["kinematic_point"]
        direction = tuple(float(v) for v in kp["direction"])
        if len(direction) != 3 or not np.isclose(np.linalg.norm(direction), 1.0):
            raise ValueError(f"direction {direction} is not a unit 3-vector")
        mu = float(doc["walking"]["friction_coefficient"])
        if not mu > 0:
            raise ValueError(f"friction_coefficient {mu} is not positive")
        point = ObjectivePoint(str(kp["name"]), str(kp["body"]), str(kp["point"]), direction)
    except FileNotFoundError:
        raise MachineInputError(f"{path}: no such objectives file") from None
    except (OSError, tomllib.TOMLDecodeError, KeyError, TypeError, ValueError) as exc:
        raise MachineInputError(f"{path}: not usable objective settings ({exc!r})") from None
    return ObjectiveSettings(point, mu, str(path))


FRONT_TOP = load_objective_settings().kinematic_point   # the default point of Eq. (27)


@dataclass(frozen=True)
class TransmittedForce:
    """F_D of Eq. (26) and its term for each foot, N."""

    F_D: float
    per_foot: dict[str, float]


def transmitted_force(t: np.ndarray, forces: Mapping[str, np.ndarray] | np.ndarray
                      ) -> TransmittedForce:
    """F_D, Eq. (26): sum_i sqrt(1/T int_0^T (F_i^z(t) - F_i^z(0))^2 dt).

    t: (N,) times, s, increasing (need not be uniform; trapezoidal integration over
    T = t[-1] - t[0]). forces: the vertical foot forces, N, as a mapping foot -> (N,) or an
    array (n_feet, N). F_i^z(0) is each force's first sample: the run starts at rest.

    >>> tt = np.linspace(0.0, 1.0, 10001)
    >>> round(transmitted_force(tt, {"LF": 200 + 10 * np.sin(2 * np.pi * 5 * tt)}).F_D, 4)
    7.0711
    """
    t = _times(t)
    named = _named_rows(forces, t.size, "foot force")
    T = t[-1] - t[0]
    per_foot = {}
    for name, f in named.items():
        d2 = (f - f[0]) ** 2
        per_foot[name] = float(np.sqrt(np.trapezoid(d2, t) / T))
    return TransmittedForce(float(sum(per_foot.values())), per_foot)


@dataclass(frozen=True)
class KinematicObjective:
    """F_Kp of Eq. (27): the largest motion towards the housing, m, and when it happens."""

    F_Kp: float
    time: float
    point: ObjectivePoint


def kinematic_objective(t: np.ndarray, displacement: np.ndarray, *,
                        point: ObjectivePoint = FRONT_TOP) -> KinematicObjective:
    """F_Kp, Eq. (27): max_t Delta X_p(t), the motion of `point` towards the housing.

    t: (N,) s. displacement: the point's motion, m: (N, 3) in global x, y, z, projected on
    `point.direction`; or (N,) along the one global axis that an axis-aligned direction
    points along (for the default point: its y displacement; the housing lies towards -y,
    so a move to the front counts positive). Delta X_p is measured from the first sample.

    >>> tt = np.linspace(0.0, 1.0, 101)
    >>> round(kinematic_objective(tt, -2e-3 * np.sin(np.pi * tt)).F_Kp, 6)
    0.002
    """
    t = _times(t)
    d = np.asarray(point.direction, dtype=float)
    x = np.asarray(displacement, dtype=float)
    if x.shape == (t.size, 3):
        along = x @ d
    elif x.shape == t.shape:
        axis = np.flatnonzero(d)
        if axis.size != 1:
            raise MachineInputError(f"point {point.name}: direction {point.direction} is not "
                                    f"along one axis; pass the (N, 3) displacement")
        along = x * d[axis[0]]
    else:
        raise MachineInputError(f"point {point.name}: displacement has shape {x.shape}, "
                                f"expected ({t.size},) or ({t.size}, 3)")
    _finite(along, f"point {point.name} displacement")
    motion = along - along[0]
    k = int(np.argmax(motion))
    return KinematicObjective(float(motion[k]), float(t[k]), point)


@dataclass(frozen=True)
class WalkingMargin:
    """Lateral-to-vertical foot force ratio against the friction coefficient."""

    friction_coefficient: float
    ratio_max: dict[str, float]      # per foot: max_t |F_lateral| / F_vertical (inf: lift-off)
    time_of_max: dict[str, float]    # s
    machine_ratio_max: float         # |sum of lateral forces| / sum of vertical forces
    margin: float                    # mu - the largest per-foot ratio; < 0: a foot slides
    lift_off: tuple[str, ...]        # feet whose vertical force reached zero or less

    @property
    def walks(self) -> bool:
        return self.margin < 0


def walking_margin(t: np.ndarray, vertical: Mapping[str, np.ndarray],
                   lateral_x: Mapping[str, np.ndarray], lateral_y: Mapping[str, np.ndarray],
                   *, friction_coefficient: float) -> WalkingMargin:
    """The walking margin (Section 5.1): how far the foot forces stay inside friction.

    vertical: foot -> (N,) vertical force, N, positive pressing down (total, weight
    included: friction holds against the total normal force). lateral_x, lateral_y: foot ->
    (N,) horizontal force components, N. A foot holds while |F_lateral| <= mu F_vertical;
    where F_vertical <= 0 the foot has lifted and nothing holds it (ratio inf).
    Returns the largest ratio per foot and for the machine as a whole, and
    margin = mu - (largest per-foot ratio): the first foot to slide starts the walking.
    """
    if not friction_coefficient > 0:
        raise MachineInputError(f"friction coefficient must be positive, got {friction_coefficient}")
    t = _times(t)
    fz = _named_rows(vertical, t.size, "vertical foot force")
    fx = _named_rows(lateral_x, t.size, "lateral x foot force")
    fy = _named_rows(lateral_y, t.size, "lateral y foot force")
    if not (fz.keys() == fx.keys() == fy.keys()):
        raise MachineInputError(f"the feet differ between vertical {sorted(fz)}, lateral x "
                                f"{sorted(fx)} and lateral y {sorted(fy)}")
    ratio_max, when, lifted = {}, {}, []
    for foot in fz:
        lateral = np.hypot(fx[foot], fy[foot])
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = np.where(fz[foot] > 0, lateral / fz[foot], np.inf)
        if np.any(fz[foot] <= 0):
            lifted.append(foot)
        k = int(np.argmax(ratio))
        ratio_max[foot], when[foot] = float(ratio[k]), float(t[k])
    total_z = sum(fz.values())
    total_lat = np.hypot(sum(fx.values()), sum(fy.values()))
    with np.errstate(divide="ignore", invalid="ignore"):
        machine = np.where(total_z > 0, total_lat / total_z, np.inf)
    worst = max(ratio_max.values())
    return WalkingMargin(friction_coefficient, ratio_max, when, float(np.max(machine)),
                         friction_coefficient - worst, tuple(lifted))


def _times(t) -> np.ndarray:
    t = np.asarray(t, dtype=float)
    if t.ndim != 1 or t.size < 2 or not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0):
        raise MachineInputError("time must be a finite, increasing 1-D array of 2 or more samples")
    return t


def _named_rows(signals, n: int, what: str) -> dict[str, np.ndarray]:
    if isinstance(signals, Mapping):
        rows = {str(k): np.asarray(v, dtype=float) for k, v in signals.items()}
    else:
        arr = np.asarray(signals, dtype=float)
        arr = arr[None, :] if arr.ndim == 1 else arr
        rows = {str(i): row for i, row in enumerate(arr)}
    if not rows:
        raise MachineInputError(f"no {what} signals given")
    for name, row in rows.items():
        if row.shape != (n,):
            raise MachineInputError(f"{what} {name}: shape {row.shape}, the time has ({n},)")
        _finite(row, f"{what} {name}")
    return rows


def _finite(x: np.ndarray, what: str) -> None:
    if not np.all(np.isfinite(x)):
        raise MachineInputError(f"{what}: non-finite values")
