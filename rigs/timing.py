"""Where an ingest spends its time: wall and CPU time per named phase, off by default.

The ingest's work runs in several threads (the source hash, the previews, compression and
writing), so the time of the whole says little about its parts. Code marks a phase with
`with phase("zstd"):`; while a `recording_phases()` block is active, each phase's wall time
and the CPU time of the thread it ran in (`time.thread_time`) are added up per name.
Outside such a block `phase` costs a dictionary lookup (a shared do-nothing context). benchmarks/ingest_throughput.py
prints the breakdown. The raw-file readers and the archive writer mark their phases too,
so this module sits below them, at the bottom of the rig layer.

>>> with recording_phases() as table:
...     with phase("sum"):
...         _ = sum(range(1000))
>>> sorted(table)
['sum']
>>> table["sum"]["calls"]
1
"""
from __future__ import annotations

import threading
import time
from contextlib import AbstractContextManager, contextmanager, nullcontext
from typing import Iterator

_state: dict[str, dict[str, dict[str, float]] | None] = {"table": None}
_lock = threading.Lock()


class _Timed:
    """A phase being timed: wall and thread CPU time from __enter__ to __exit__."""

    __slots__ = ("name", "table", "wall", "cpu")

    def __init__(self, name: str, table: dict[str, dict[str, float]]) -> None:
        self.name, self.table = name, table

    def __enter__(self) -> None:
        self.wall, self.cpu = time.perf_counter(), time.thread_time()

    def __exit__(self, *exc) -> None:
        wall, cpu = time.perf_counter() - self.wall, time.thread_time() - self.cpu
        with _lock:
            entry = self.table.setdefault(self.name, {"wall_s": 0.0, "cpu_s": 0.0, "calls": 0})
            entry["wall_s"] += wall
            entry["cpu_s"] += cpu
            entry["calls"] += 1


_OFF = nullcontext()


def phase(name: str) -> AbstractContextManager[None]:
    """Count the enclosed code as phase `name` (if phases are being recorded)."""
    table = _state["table"]
    return _OFF if table is None else _Timed(name, table)


@contextmanager
def recording_phases() -> Iterator[dict[str, dict[str, float]]]:
    """Record phases while the block runs; yields {name: {"wall_s", "cpu_s", "calls"}}.

    Wall times of phases in different threads overlap, so they do not add up to the
    elapsed time; CPU times do add up to (most of) the process's CPU time.
    """
    if _state["table"] is not None:
        raise RuntimeError("phases are already being recorded")
    table: dict[str, dict[str, float]] = {}
    _state["table"] = table
    try:
        yield table
    finally:
        _state["table"] = None
