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
