"""The averaged cycle: one steady period of one experiment, with its spread.

A `Cycle` is what the averaging stage makes of a recording (Section 4.2, Fig. 10a): force
and displacement averaged over all complete steady periods on a common phase grid, the
standard deviation over those periods at each phase point and the number of periods used.
The fit stage reads cycles and nothing else from the rig side.

On disk a cycle is one JSON file, `<name>.cycle.json`, written atomically. Floats are
written with Python's shortest round-trip repr, so `load_cycle(save_cycle(c))` gives back
exactly the same numbers. The file carries the sha256 of its content (rigs/checksums.py),
which `load_cycle` checks: a cycle edited by hand or damaged is refused naming the file,
one written before checksums is read with a warning.

For the bushing rig, displacement is the angle (rad) and force the torque (N m).
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from washlab.rigs.checksums import verify_checksum, with_checksum
from washlab.rigs.errors import RecordingError
from washlab.rigs.fileio import write_json_atomic

SUFFIX = ".cycle.json"
FORMAT = "washlab.cycle"
FORMAT_VERSION = 1
WRITER = "washlab average"

_ARRAYS = ("phase", "time", "displacement", "force", "displacement_std", "force_std")


@dataclass
class Cycle:
    """One averaged steady period of one experiment (SI units)."""

    name: str                      # experiment name, also the file stem
    rig: str                       # foot, strut or bushing
    frequency: float               # refined excitation frequency, Hz
    amplitude: float               # half the stroke of the averaged displacement, m (rad)
    phase: np.ndarray              # (N,) in [0, 1)
    time: np.ndarray               # (N,) phase / frequency, s
    displacement: np.ndarray       # (N,) m (bushing: rad)
    force: np.ndarray              # (N,) N (bushing: N m)
    displacement_std: np.ndarray   # (N,) spread over the periods at each phase point
    force_std: np.ndarray          # (N,)
    n_periods: int                 # complete steady periods averaged
    conditions: dict[str, Any] = field(default_factory=dict)
    provenance: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for key in _ARRAYS:
            setattr(self, key, np.asarray(getattr(self, key), dtype=np.float64))

    @property
    def period(self) -> float:
        """The period, s."""
        return 1.0 / self.frequency

    @property
    def velocity(self) -> np.ndarray:
        """d displacement / dt on the periodic grid (central differences, wrapping), m/s."""
        dt = np.diff(np.append(self.time, self.time[0] + self.period))
        x = self.displacement
        return (np.roll(x, -1) - np.roll(x, 1)) / (dt + np.roll(dt, 1))


def cycle_path(out_dir: str | Path, name: str) -> Path:
    """Where the cycle called `name` lives in `out_dir`."""
    return Path(out_dir) / f"{name}{SUFFIX}"


def save_cycle(cycle: Cycle, path: str | Path) -> Path:
    """Write `cycle` as JSON, atomically; returns the path written.

    `path` is either a folder (the file is then `<folder>/<name>.cycle.json`) or the full
    file name. The file appears complete or not at all.
    """
    path = Path(path)
    if path.is_dir():
        path = cycle_path(path, cycle.name)
    problems = _problems(cycle)
    if problems:
        raise RecordingError(path, "not a valid cycle: " + "; ".join(problems))
    doc = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "name": cycle.name,
        "rig": cycle.rig,
        "frequency": float(cycle.frequency),
        "amplitude": float(cycle.amplitude),
        "n_periods": int(cycle.n_periods),
        "conditions": cycle.conditions,
        "provenance": cycle.provenance,
    }
    for key in _ARRAYS:
        doc[key] = [float(v) for v in getattr(cycle, key)]
    return write_json_atomic(path, with_checksum(doc))


def load_cycle(path: str | Path) -> Cycle:
    """Read a `<name>.cycle.json`; RecordingError naming the file if it is not one, or if
    its content does not match its checksum (checked after the structure, so that a file
    that is not a cycle at all is told so)."""
    path = Path(path)
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise RecordingError(path, "no such cycle file") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise RecordingError(path, f"not a readable cycle file ({exc})") from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise RecordingError(path, f"not a cycle file (no \"format\": \"{FORMAT}\")")
    if doc.get("format_version") != FORMAT_VERSION:
        raise RecordingError(path, f"cycle format version {doc.get('format_version')!r} "
                                   f"is not the supported {FORMAT_VERSION}")
    missing = [k for k in ("name", "rig", "frequency", "amplitude", "n_periods", *_ARRAYS)
               if k not in doc]
    if missing:
        raise RecordingError(path, f"cycle file lacks {', '.join(missing)}")
    try:
        cycle = Cycle(
            name=str(doc["name"]), rig=str(doc["rig"]),
            frequency=float(doc["frequency"]), amplitude=float(doc["amplitude"]),
            n_periods=doc["n_periods"],
            conditions=dict(doc.get("conditions") or {}),
            provenance=dict(doc.get("provenance") or {}),
            **{k: np.asarray(doc[k], dtype=np.float64) for k in _ARRAYS},
        )
    except (TypeError, ValueError) as exc:
        raise RecordingError(path, f"cycle file has a malformed field ({exc})") from None
    problems = _problems(cycle)
    if problems:
        raise RecordingError(path, "not a valid cycle: " + "; ".join(problems))
    verify_checksum(doc, path, WRITER)
    return cycle


def _problems(cycle: Cycle) -> list[str]:
    """What makes `cycle` unfit to be written or used; empty if nothing."""
    found = []
    if not cycle.name or any(c in cycle.name for c in "/\\\0"):
        found.append(f"name {cycle.name!r} cannot be a file name")
    if not (isinstance(cycle.frequency, (int, float)) and math.isfinite(cycle.frequency)
            and cycle.frequency > 0):
        found.append(f"frequency {cycle.frequency!r} is not a positive number")
    if not (isinstance(cycle.amplitude, (int, float)) and math.isfinite(cycle.amplitude)
            and cycle.amplitude >= 0):
        found.append(f"amplitude {cycle.amplitude!r} is not a non-negative number")
    if isinstance(cycle.n_periods, bool) or not isinstance(cycle.n_periods, (int, np.integer)) \
            or cycle.n_periods < 1:
        found.append(f"n_periods {cycle.n_periods!r} is not a positive integer")
    n = cycle.phase.shape
    for key in _ARRAYS:
        arr = getattr(cycle, key)
        if arr.ndim != 1 or arr.shape != n:
            found.append(f"{key} has shape {arr.shape}, phase has {n}")
        elif not np.all(np.isfinite(arr)):
            found.append(f"{key} has non-finite values")
    if not found:
        if n[0] < 2:
            found.append("fewer than 2 phase points")
        elif (np.any(cycle.phase < 0) or np.any(cycle.phase >= 1)
              or np.any(np.diff(cycle.phase) <= 0)):
            found.append("phase is not increasing within [0, 1)")
        elif np.any(cycle.displacement_std < 0) or np.any(cycle.force_std < 0):
            found.append("a spread is negative")
        elif not np.allclose(cycle.time, cycle.phase / cycle.frequency, rtol=1e-9, atol=0):
            found.append("time is not phase / frequency")
    return found
