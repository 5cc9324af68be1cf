"""A raw file as a reader returns it (rigs/formats/raw.py): its channels as they are, its
properties, its size and sha256.

The sha256 of a TDMS file is taken by a `FileHasher` thread beside the parse; `RawFile`
then holds the thread until `source_facts()` asks for the result.
"""
from __future__ import annotations

import datetime as dt
import hashlib
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from washlab.rigs.errors import RecordingError
from washlab.rigs.formats.tdms_samples import MappedSamples
from washlab.rigs.timing import phase


@dataclass
class RawChannel:
    name: str
    values: np.ndarray | MappedSamples     # MappedSamples only from read_raw(map_samples=True)
    group: str | None = None
    unit: str | None = None                  # the unit the file declares, if any
    increment: float | None = None           # sample interval the file declares, s
    start_time: np.datetime64 | None = None  # absolute time of the first sample
    start_offset: float = 0.0                # s, added to start_time (TDMS wf_start_offset)
    properties: dict[str, Any] = field(default_factory=dict)


@dataclass
class RawFile:
    path: Path
    format: str
    channels: list[RawChannel]
    properties: dict[str, Any]                      # file-level properties
    group_properties: dict[str, dict[str, Any]] = field(default_factory=dict)
    size: int = 0
    sha256: str = ""
    time_channel: str | None = None                 # from a sidecar's time_column
    increment: float | None = None                  # file-wide sample interval (sidecar)
    hashing: Any = field(default=None, repr=False, compare=False)   # a FileHasher still running

    def close(self) -> None:
        """Wait for the hash thread, if one is still running (errors surface in source_facts)."""
        if self.hashing is not None:
            self.hashing.join()

    @property
    def mapped(self) -> bool:
        """Whether the samples were left in the file, read on demand (MappedSamples)."""
        return any(isinstance(c.values, MappedSamples) for c in self.channels)

    def source_facts(self) -> dict[str, Any]:
        """{"source_size", "source_sha256"}, once the hash of the file is done (see read_raw)."""
        if self.hashing is not None:
            hasher, self.hashing = self.hashing, None
            hasher.join()
            if hasher.error is not None:
                raise RecordingError(self.path, f"cannot read: {hasher.error.strerror or hasher.error}")
            self.size, self.sha256 = hasher.size, hasher.sha256
        return {"source_size": self.size, "source_sha256": self.sha256}

    def find(self, name: str, group: str | None) -> list[RawChannel]:
        """The channels called `name` (in `group`; groups exist only in TDMS files)."""
        if self.format != "tdms":
            group = None
        return [c for c in self.channels if c.name == name and (group is None or c.group == group)]


class FileHasher(threading.Thread):
    """The sha256 and size of a file, read in a thread beside the parsing of the same file.

    hashlib and file reads release the GIL, so on a second core the hash costs the parse
    little time. The file is read in blocks into one reused buffer (not memory-mapped: a
    file cut short under a map kills the process with SIGBUS). `expected`: the size the
    reader found when it opened the file; another size read means the file changed while
    it was read.
    """
    BLOCK = 1 << 20

    def __init__(self, path: Path, expected: int | None = None) -> None:
        super().__init__(daemon=True)
        self._path, self._expected = path, expected
        self.sha256, self.size, self.error = "", 0, None

    def run(self) -> None:
        with phase("read.sha256"):
            self._hash()

    def _hash(self) -> None:
        try:
            digest, buffer = hashlib.sha256(), bytearray(self.BLOCK)
            view = memoryview(buffer)
            with open(self._path, "rb") as handle:
                while n := handle.readinto(buffer):
                    digest.update(view[:n])
                    self.size += n
            self.sha256 = digest.hexdigest()
        except OSError as exc:
            self.error = exc
            return
        if self._expected is not None and self.size != self._expected:
            self.error = OSError(f"the file changed while it was read ({self._expected} bytes when "
                                 f"opened, {self.size} hashed)")


def plain_value(value: Any) -> Any:
    """A property value as a plain Python value (numbers, strings, ISO times)."""
    if isinstance(value, np.datetime64):
        return str(value.astype("datetime64[us]")) + "Z"
    if isinstance(value, (dt.datetime, dt.date)):
        return value.isoformat()
    if isinstance(value, np.generic):
        return value.item()
    return value
