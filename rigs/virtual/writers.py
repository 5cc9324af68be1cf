"""Raw-file writers of the virtual rigs: TDMS as a LabVIEW rig writes it (npTDMS).

A file holds one group (the rigs' maps say "Measurement") with one float64 channel per
sensor (LabVIEW DBL), each carrying the waveform properties LabVIEW sets
(`wf_start_time`, `wf_start_offset`, `wf_increment`, `wf_samples`) and its `unit_string`;
the file properties carry the experiment conditions and the rig settings the operator
entered. Nothing else: no truth, no effect names.

Deterministic: the start time comes from the campaign, npTDMS adds no time stamp of its
own, and the write goes to a temporary file in the same folder, renamed when complete.
"""
from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from nptdms import ChannelObject, GroupObject, RootObject, TdmsWriter


@dataclass(frozen=True)
class RawChannel:
    name: str
    values: np.ndarray        # in `unit`
    unit: str                 # unit_string
    rate: float               # Hz


def write_tdms(path: str | Path, *, group: str, channels: list[RawChannel],
               file_properties: dict, start_time: np.datetime64,
               group_properties: dict | None = None) -> Path:
    """Write one TDMS file atomically; returns its path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    start = np.datetime64(start_time, "us")
    objects = [RootObject(properties=dict(file_properties)),
               GroupObject(group, properties=dict(group_properties or {}))]
    for ch in channels:
        values = np.ascontiguousarray(ch.values, dtype=np.float64)
        props = {
            "unit_string": ch.unit,
            "wf_start_time": start,
            "wf_start_offset": 0.0,
            "wf_increment": 1.0 / ch.rate,
            "wf_samples": np.int32(values.size),
            "NI_ChannelName": ch.name,
        }
        objects.append(ChannelObject(group, ch.name, values, properties=props))
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        with TdmsWriter(tmp) as writer:
            writer.write_segment(objects)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def write_csv(path: str | Path, *, channels: list[RawChannel], file_properties: dict) -> Path:
    """Write one CSV file (a header row of channel names, one row per sample) and its
    TOML sidecar `<file>.toml` (sample_rate, [units], [conditions]: the file properties),
    each atomically, the sidecar first; returns the CSV's path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    rates = {ch.rate for ch in channels}
    if len(rates) != 1:
        raise ValueError("a CSV file holds channels of one rate")
    lines = [f"sample_rate = {rates.pop()!r}", "", "[units]"]
    lines += [f"{_toml_key(ch.name)} = {_toml_str(ch.unit)}" for ch in channels]
    lines += ["", "[conditions]"]
    for key, value in file_properties.items():
        if isinstance(value, str):
            lines.append(f"{_toml_key(key)} = {_toml_str(value)}")
        elif isinstance(value, (bool, np.bool_)):
            lines.append(f"{_toml_key(key)} = {'true' if value else 'false'}")
        else:
            lines.append(f"{_toml_key(key)} = {float(value)!r}")
    _atomic(path.with_name(path.name + ".toml"), ("\n".join(lines) + "\n").encode("utf-8"))
    table = np.column_stack([np.asarray(ch.values, dtype=np.float64) for ch in channels])
    body = "\n".join(",".join(repr(float(x)) for x in row) for row in table)
    header = ",".join(ch.name for ch in channels)
    _atomic(path, (header + "\n" + body + "\n").encode("utf-8"))
    return path


def _toml_key(key: str) -> str:
    return key if key.replace("_", "").replace("-", "").isalnum() else _toml_str(key)


def _toml_str(text: str) -> str:
    return '"' + text.replace("\\", "\\\\").replace('"', '\\"') + '"'


def _atomic(path: Path, data: bytes) -> None:
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
