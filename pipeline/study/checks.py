"""How a study spec is checked: each bad value raises PipelineInputError naming the file
and the key (`fail(key, why)`), before anything runs."""
from __future__ import annotations

import math
from pathlib import Path

from washlab.pipeline.errors import PipelineInputError

KEYS = {
    "study": {"kind", "name", "title", "design"},
    "base": {"machine", "db", "variant"},
    "parameter": {"target", "label", "values", "unit", "factors", "range", "num", "spacing",
                  "relative"},
    "responses": {"eigenfrequencies", "modes", "scenario", "objectives", "step", "end",
                  "friction_coefficient", "outputs"},
    "output": {"name", "signal", "statistic", "window"},
}


def failer(path: Path):
    """fail(key, why): PipelineInputError "<path>: <key>: <why>"."""
    def fail(key: str, msg: str):
        raise PipelineInputError(f"{path}: {key}: {msg}")
    return fail


def known(table: dict, kind: str, where: str, fail) -> None:
    """Refuse keys of `table` that a table of `kind` (KEYS) does not have."""
    bad = sorted(set(table) - KEYS[kind])
    if bad:
        fail(where, f"unknown key(s) {', '.join(bad)}; valid: {', '.join(sorted(KEYS[kind]))}")


def relative_path(value, path: Path, key: str, fail) -> Path:
    """A path given in the spec at `path`; relative ones are taken from the spec's folder."""
    if not isinstance(value, str) or not value:
        fail(key, f"expected a file path, got {value!r}")
    p = Path(value)
    return p if p.is_absolute() else (path.parent / p).resolve()


def number(v, key: str, fail, positive: bool = False) -> float:
    """A finite number (positive if asked), as float."""
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        fail(key, f"expected a number, got {v!r}")
    if positive and v <= 0:
        fail(key, f"must be positive, got {v}")
    return float(v)
