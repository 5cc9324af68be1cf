"""The one error type for bad input to the rig layer.

A `RecordingError` always names the file (and, where it applies, the channel), so a
user with a folder of recordings learns which file to look at. The command line turns
it into exit status 2.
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
