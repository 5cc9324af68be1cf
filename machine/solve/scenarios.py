"""Spin scenarios: a drum speed profile, the unbalance and the spin direction (TOML).

A scenario file (data/scenarios/*.toml):

    [scenario]
    name = "ramp_1000rpm"
    direction = "anticlockwise_from_front"   # or "clockwise_from_front"
    [profile]                                 # piecewise linear omega(t)
    time = [0.0, 20.0]                        # s
    rpm = [0.0, 1000.0]                       # drum speed, rpm
    # or: file = "profile.csv"  (two columns: time in s, speed in rpm; relative to the TOML)
    [unbalance]
    mass = 0.5                                # kg
    position = [0.0, -167.0, 215.0]           # mm, global, at drum angle 0
    [output]
    rate = 1000.0                             # Hz, mechanical signals
    tacho_rate = 10000.0                      # Hz, tachometer pulse train
    tacho_pulses_per_rev = 24
    [assumptions.<name>]                      # open choices, each with value and note

The drum angle phi(t) is the exact integral of the piecewise-linear speed, so phi' is
continuous and phi'' piecewise constant.
"""
from __future__ import annotations

import bisect
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from washlab.machine.errors import MachineInputError
from washlab.rigs.names import safe_name

RPM = 2.0 * math.pi / 60.0
DIRECTIONS = {"anticlockwise_from_front": (0.0, -1.0, 0.0), "clockwise_from_front": (0.0, 1.0, 0.0)}


@dataclass
class Scenario:
    name: str
    time: np.ndarray                # s, knots of the speed profile
    omega: np.ndarray               # rad/s at the knots
    unbalance_mass: float           # kg
    unbalance_position: np.ndarray  # m, global at drum angle 0
    direction: str = "anticlockwise_from_front"
    rate: float = 1000.0
    tacho_rate: float = 10000.0
    tacho_pulses_per_rev: int = 24
    assumptions: dict = field(default_factory=dict)
    source: str = ""

    def __post_init__(self) -> None:
        self.time = np.asarray(self.time, float)
        self.omega = np.asarray(self.omega, float)
        self._alpha = np.diff(self.omega) / np.diff(self.time)
        self._phi = np.concatenate([[0.0], np.cumsum(0.5 * (self.omega[1:] + self.omega[:-1])
                                                     * np.diff(self.time))])
        # plain-float copies for `spin`, which the native path calls once per step, where
        # numpy's per-call overhead on scalars cost ~9 us of its ~10 (the same arithmetic)
        self._knots = self.time.tolist()
        self._f = (self.omega.tolist(), self._alpha.tolist(), self._phi.tolist())

    @property
    def duration(self) -> float:
        return float(self.time[-1])

    @property
    def axis(self) -> tuple:
        return DIRECTIONS[self.direction]

    def spin(self, t: float) -> tuple[float, float, float]:
        """(phi, phi', phi'') at time t (rad, rad/s, rad/s^2); held after the last knot."""
        knots, (omega, alpha, phi) = self._knots, self._f
        t = float(t)
        if t <= knots[0]:
            return 0.0, omega[0], 0.0
        i = bisect.bisect_right(knots, t) - 1
        if i >= len(knots) - 1:
            dt = t - knots[-1]
            return phi[-1] + omega[-1] * dt, omega[-1], 0.0
        dt = t - knots[i]
        a = alpha[i]
        return phi[i] + omega[i] * dt + 0.5 * a * dt * dt, omega[i] + a * dt, a

    def angle(self, t) -> np.ndarray:
        t = np.asarray(t, float)
        return np.array([self.spin(float(x))[0] for x in t.ravel()]).reshape(t.shape)

    def speed(self, t) -> np.ndarray:
        return np.interp(t, self.time, self.omega)

    def conditions(self) -> dict:
        return {"scenario": self.name, "unbalance_mass": self.unbalance_mass,
                "unbalance_x": float(self.unbalance_position[0]),
                "unbalance_y": float(self.unbalance_position[1]),
                "unbalance_z": float(self.unbalance_position[2]),
                "tacho_pulses_per_rev": int(self.tacho_pulses_per_rev)}


def load_scenario(path) -> Scenario:
    """Read a scenario TOML; MachineInputError naming the file on anything wrong."""
    path = Path(path)
    try:
        doc = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise MachineInputError(f"scenario file {path} does not exist") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise MachineInputError(f"scenario file {path}: not valid TOML ({exc})") from None

    def fail(msg):
        raise MachineInputError(f"scenario file {path}: {msg}")

    head = doc.get("scenario", {})
    name = safe_name(str(head.get("name", path.stem)), "scenario", path)   # it names the .mcap
    direction = head.get("direction", "anticlockwise_from_front")
    if direction not in DIRECTIONS:
        fail(f"[scenario] direction '{direction}' unknown; valid: {', '.join(DIRECTIONS)}")
    prof = doc.get("profile")
    if not isinstance(prof, dict):
        fail("no [profile] table (time and rpm, or file)")
    if "file" in prof:
        f = (path.parent / prof["file"]).resolve()
        try:
            data = np.loadtxt(f, delimiter=",", comments="#", ndmin=2)
        except (OSError, ValueError) as exc:
            fail(f"profile file {f}: {exc}")
        if data.shape[1] < 2:
            fail(f"profile file {f}: needs two columns (time s, speed rpm)")
        t, rpm = data[:, 0], data[:, 1]
    else:
        try:
            t = np.asarray(prof["time"], float)
            rpm = np.asarray(prof["rpm"], float)
        except (KeyError, TypeError, ValueError):
            fail("[profile] needs numeric arrays 'time' (s) and 'rpm'")
    if t.ndim != 1 or t.shape != rpm.shape or t.size < 2:
        fail("[profile] time and rpm must be equal-length lists of at least two values")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(rpm))):
        fail("[profile] has non-finite values")
    if t[0] != 0.0 or np.any(np.diff(t) <= 0.0):
        fail("[profile] time must start at 0 and increase strictly")
    if np.any(rpm < 0.0):
        fail("[profile] rpm must be >= 0 (the direction is set by [scenario] direction)")
    ub = doc.get("unbalance", {})
    try:
        mass = float(ub.get("mass", 0.0))
        pos = np.asarray(ub.get("position", [0.0, -167.0, 215.0]), float) * 1e-3
    except (TypeError, ValueError):
        fail("[unbalance] mass (kg) and position (mm, 3 values) must be numbers")
    if mass < 0.0 or pos.shape != (3,):
        fail("[unbalance] mass must be >= 0 kg and position three coordinates in mm")
    out = doc.get("output", {})
    rate = float(out.get("rate", 1000.0))
    tacho_rate = float(out.get("tacho_rate", 10000.0))
    ppr = int(out.get("tacho_pulses_per_rev", 24))
    if rate <= 0 or tacho_rate <= 0 or ppr < 1:
        fail("[output] rates must be positive and tacho_pulses_per_rev >= 1")
    return Scenario(name, t, rpm * RPM, mass, pos, direction, rate, tacho_rate, ppr,
                    dict(doc.get("assumptions", {})), str(path))
