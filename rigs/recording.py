"""The in-memory recording: what every stage after ingest works with.

A `Recording` holds the canonical signals of one experiment (SI units, float64, each on
its own uniform time base), the experiment conditions and the metadata that say where it
came from. It is what `washlab.rigs.archive.read.read_recording` returns for a whole MCAP file
or a time window of one, and what the virtual rigs and the simulate stage produce.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np


@dataclass
class Signal:
    """One uniformly sampled canonical signal."""

    name: str
    values: np.ndarray           # float64, SI
    rate: float                  # samples per second
    unit: str                    # SI unit (washlab.rigs.formats.units)
    t0: float = 0.0              # time of the first sample, s
    source_channel: str = ""     # the raw channel it came from
    sensor: str = ""             # sensor model / serial, as declared

    def __post_init__(self) -> None:
        self.values = np.asarray(self.values, dtype=np.float64)

    @property
    def time(self) -> np.ndarray:
        return self.t0 + np.arange(self.values.size) / self.rate

    @property
    def duration(self) -> float:
        return self.values.size / self.rate

    def window(self, start: float | None = None, stop: float | None = None) -> "Signal":
        """The samples with start <= t < stop, as a new Signal."""
        i0 = 0 if start is None else max(0, int(np.ceil((start - self.t0) * self.rate - 1e-9)))
        i1 = self.values.size if stop is None else max(i0, int(np.ceil((stop - self.t0) * self.rate - 1e-9)))
        i1 = min(i1, self.values.size)
        return Signal(self.name, self.values[i0:i1], self.rate, self.unit,
                      self.t0 + i0 / self.rate, self.source_channel, self.sensor)


@dataclass
class Recording:
    """The canonical signals, conditions and metadata of one experiment."""

    rig: str
    signals: dict[str, Signal]
    conditions: dict[str, Any] = field(default_factory=dict)
    metadata: dict[str, Any] = field(default_factory=dict)
    name: str = ""

    def __getitem__(self, name: str) -> Signal:
        try:
            return self.signals[name]
        except KeyError:
            raise KeyError(f"recording '{self.name}' has no signal '{name}'; "
                           f"it has: {', '.join(self.signals)}") from None

    def __contains__(self, name: str) -> bool:
        return name in self.signals

    def window(self, start: float | None = None, stop: float | None = None) -> "Recording":
        return Recording(self.rig, {k: s.window(start, stop) for k, s in self.signals.items()},
                         dict(self.conditions), dict(self.metadata), self.name)
