"""The files washlab ships: the paper's machine and tables, settings, channel maps,
scenarios, campaigns and the shipped raw recordings.

They are package data, so `shipped(...)` finds them from a checkout (editable install)
and from an installed wheel alike. Nothing here is written at run time.
"""
from __future__ import annotations

from importlib.resources import files
from pathlib import Path


def shipped(*parts: str) -> Path:
    """The path of a shipped file or folder, e.g. `shipped("machines", "paper.toml")`."""
    return Path(str(files(__name__).joinpath(*parts)))
