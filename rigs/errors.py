"""The error types of the rig layer.

A `RecordingError` always names the file (and, where it applies, the channel), so a
user with a folder of recordings learns which file to look at. The command line turns
it into exit status 2. A `DiskFullError` is one naming an output that did not fit on its
disk. A `SteadyStateError` comes from the signal processing, which knows no file; its
caller (the averaging) names the file.
"""
from __future__ import annotations

from pathlib import Path


class RecordingError(ValueError):
    """A raw file, channel map or archive that washlab cannot accept."""

    def __init__(self, path: str | Path | None, problem: str, *, channel: str | None = None):
        self.path = None if path is None else Path(path)
        self.channel = channel
        self.problem = problem
        where = "" if path is None else f"{self.path}: "
        which = "" if channel is None else f"channel '{channel}': "
        super().__init__(f"{where}{which}{problem}")


class NonFiniteSamples(RecordingError):
    """A signal holds NaN or infinite samples (raised by the archive writer, which finds
    them while computing the previews; the ingest names the raw channel instead)."""

    def __init__(self, path: str | Path | None, signal: str, count: int, first: int, kind: str,
                 time: float):
        self.signal, self.count, self.first, self.kind, self.time = signal, count, first, kind, time
        super().__init__(path, f"{count} non-finite samples ({kind} first), the first at index "
                               f"{first} (t = {time:.6g} s)", channel=signal)


class DiskFullError(RecordingError):
    """An output could not be written: its disk is full, a quota is reached, or the file
    is larger than the file system allows (ENOSPC, EDQUOT, EFBIG). The writer has removed
    its temporary file, so nothing is left under the output's name; exit status 2, since
    the fix (free space, run again) is the user's, not washlab's."""

    def __init__(self, path: str | Path, reason: str):
        self.path, self.channel = Path(path), None
        self.problem = (f"{reason} while writing {self.path}; nothing was written (no partial "
                        "file is left): free space and run again")
        ValueError.__init__(self, self.problem)


class SteadyStateError(ValueError):
    """The data have no steady part or period that can be measured (no file known here)."""
