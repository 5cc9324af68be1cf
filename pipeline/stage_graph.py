"""Which stages of a run must wait for which: the order the stages' declared files impose.

Two stages touch the same thing when a path one of them declares (an input, or an output
it writes) lies inside, or is, a path the other declares. Of two stages listed in a run,
the later one waits for the earlier one when they touch the same thing and at least one of
them writes it: it reads what the earlier one writes, writes what the earlier one reads, or
writes what the earlier one writes. Any order of execution that keeps these waits gives
every stage the same inputs as running the list one after the other, so the graph comes
from the stages' StageSpec inputs and outputs alone, for the shipped pipeline and a user's
alike. A file several stages write (params.db: db writes it, validate and loop:machine add
to it, report reads it) therefore has its writers and readers run one at a time, in the
order of the list.

Outputs named only once a stage has run are declared as `Matching(folder, pattern)`: the
entries of `folder` whose names match the glob `pattern` (fits/strut.*). Any other
callable names outputs that cannot be known before the stage runs: such a stage waits for
every stage before it that declares a file, and every stage after it that declares one
waits for it (a stage that declares no file touches nothing the graph can see).
"""
from __future__ import annotations

import fnmatch
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True)
class Matching:
    """The outputs of a stage that are the entries of `folder` matching the glob `pattern`
    (not its subfolders' entries), listed when called."""

    folder: Path
    pattern: str

    def __call__(self) -> list[Path]:
        return sorted(Path(self.folder).glob(self.pattern))


ANYTHING = object()          # what a stage writes whose outputs are an unknown callable


def _absolute(path) -> Path:
    return Path(os.path.normpath(Path(path).absolute()))


def _within(inner: Path, outer: Path) -> bool:
    return inner == outer or outer in inner.parents


def _literal_ends(pattern: str) -> tuple[str, str]:
    """The literal text before the first wildcard and after the last one."""
    cut = [i for i, ch in enumerate(pattern) if ch in "*?["]
    if not cut:
        return pattern, pattern
    close = pattern.rfind("]")
    last = max(cut[-1], close if close > cut[-1] else -1)
    return pattern[:cut[0]], pattern[last + 1:]


def _patterns_disjoint(a: str, b: str) -> bool:
    """True only when no name can match both globs (their literal starts or ends differ)."""
    (pa, sa), (pb, sb) = _literal_ends(a), _literal_ends(b)
    return not (pa.startswith(pb) or pb.startswith(pa)) or not (sa.endswith(sb) or sb.endswith(sa))


def _matches(path: Path, match: Matching) -> bool:
    """A path and the entries `match` names overlap: the path holds the folder, or lies in
    an entry of it that matches."""
    folder = _absolute(match.folder)
    if _within(folder, path):
        return True
    if folder not in path.parents:
        return False
    return fnmatch.fnmatchcase(path.relative_to(folder).parts[0], match.pattern)


def _overlap(a, b) -> bool:
    if a is ANYTHING or b is ANYTHING:
        return True
    if isinstance(a, Matching) and isinstance(b, Matching):
        fa, fb = _absolute(a.folder), _absolute(b.folder)
        if fa == fb:
            return not _patterns_disjoint(a.pattern, b.pattern)
        if fa in fb.parents:
            return _matches(fb, a)
        if fb in fa.parents:
            return _matches(fa, b)
        return False
    if isinstance(a, Matching):
        return _matches(b, a)
    if isinstance(b, Matching):
        return _matches(a, b)
    return _within(a, b) or _within(b, a)


def _declared(spec) -> tuple[list, list]:
    """What the stage reads and what it writes, as absolute paths, Matching or ANYTHING."""
    reads = [_absolute(p) for p in spec.inputs]
    outputs = spec.outputs
    if isinstance(outputs, Matching):
        writes = [outputs]
    elif callable(outputs):
        writes = [ANYTHING]
    else:
        writes = [_absolute(p) for p in outputs]
    return reads, writes


def _any_overlap(xs: list, ys: list) -> bool:
    return any(_overlap(x, y) for x in xs for y in ys)


def dependencies(stages: Sequence) -> list[set[int]]:
    """For each stage (by position), the positions of the earlier stages it must wait for."""
    declared = [_declared(s) for s in stages]
    waits: list[set[int]] = []
    for j, (reads_j, writes_j) in enumerate(declared):
        waits.append({i for i, (reads_i, writes_i) in enumerate(declared[:j])
                      if _any_overlap(writes_i, reads_j + writes_j) or _any_overlap(reads_i, writes_j)})
    return waits
