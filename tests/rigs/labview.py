"""Test helpers: raw files written the way the rigs write them (not a test module)."""
from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
from nptdms import ChannelObject, GroupObject, RootObject, TdmsWriter

MAPS = Path(__file__).resolve().parents[2] / "data" / "maps"
START = np.datetime64("2026-03-02T09:30:00.000000")


def rig_map(rig: str) -> dict:
    return tomllib.loads((MAPS / f"{rig}.toml").read_text())


def rig_channels(rig: str, n: int = 3000, seed: int = 0) -> dict[str, np.ndarray]:
    """Raw channel name -> samples in the map's raw units, for every signal of a rig map."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / 1000.0
    out = {}
    for name, entry in rig_map(rig)["signals"].items():
        if name == "tacho":
            out[entry["channel"]] = np.where((t * 10 * 24) % 1.0 < 0.3, 10.0, 0.2) + 0.01 * rng.normal(size=n)
        else:
            out[entry["channel"]] = rng.normal(size=n).cumsum() * 0.01 + rng.uniform(-5, 5)
    return out


def rig_properties(rig: str) -> dict:
    """File properties that the rig map's conditions read (plausible values)."""
    values = {"Excitation_Frequency": 12.5, "Excitation_Amplitude": 0.4, "Preload": 80.0,
              "Specimen": "SPEC-1", "Sensor_Model": "model", "Sensor_Serial": "1234",
              "Bushing_Type": "upper", "Bushing_Axis": "x'", "Scenario": "spin 1000 rpm",
              "Unbalance_Mass": 0.5, "Unbalance_X": 10.0, "Unbalance_Y": 150.0,
              "Unbalance_Z": 200.0, "Tacho_Pulses_Per_Rev": 24}
    return {c["property"]: values[c["property"]] for c in rig_map(rig)["conditions"].values()}


def write_rig_tdms(path: Path, rig: str, channels: dict[str, np.ndarray], *, rate: float = 1000.0,
                   properties: dict | None = None, units: dict[str, str] | None = None,
                   group: str | None = None, channel_props: dict[str, dict] | None = None,
                   segments: int = 2) -> Path:
    """A TDMS file as LabVIEW writes it: waveform properties, unit strings, segments."""
    spec = rig_map(rig)
    group = group or spec["group"]
    map_units = {e["channel"]: e.get("unit", "") for e in spec["signals"].values()}
    units = {**map_units, **(units or {})}
    root = RootObject(properties=properties if properties is not None else rig_properties(rig))
    objects = []
    for name, values in channels.items():
        props = {"wf_increment": 1.0 / rate, "wf_start_time": START, "wf_start_offset": 0.0,
                 "unit_string": units.get(name, "")}
        props.update((channel_props or {}).get(name, {}))
        objects.append((name, np.asarray(values), props))
    with TdmsWriter(path) as writer:
        for k in range(segments):
            part = []
            for name, values, props in objects:
                lo, hi = k * values.size // segments, (k + 1) * values.size // segments
                part.append(ChannelObject(group, name, values[lo:hi], properties=props if k == 0 else {}))
            writer.write_segment(([root, GroupObject(group)] if k == 0 else []) + part)
    return path
