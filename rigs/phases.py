"""Where an ingest spends its time: wall and CPU time per named phase, off by default.

The ingest's work runs in several threads (the source hash, the previews, compression and
writing), so the time of the whole says little about its parts. Code marks a phase with
`with phase("zstd"):`; while a `recording_phases()` block is active, each phase's wall time
and the CPU time of the thread it ran in (`time.thread_time`) are added up per name.
Outside such a block `phase` costs one dictionary lookup. benchmarks/ingest_throughput.py
prints the breakdown.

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
from contextlib import contextmanager
from typing import Iterator

_state: dict[str, dict[str, dict[str, float]] | None] = {"table": None}
_lock = threading.Lock()


@contextmanager
def phase(name: str) -> Iterator[None]:
    """Count the enclosed code as phase `name` (if phases are being recorded)."""
    table = _state["table"]
    if table is None:
        yield
        return
    wall, cpu = time.perf_counter(), time.thread_time()
    try:
        yield
    finally:
        wall, cpu = time.perf_counter() - wall, time.thread_time() - cpu
        with _lock:
            entry = table.setdefault(name, {"wall_s": 0.0, "cpu_s": 0.0, "calls": 0})
            entry["wall_s"] += wall
            entry["cpu_s"] += cpu
            entry["calls"] += 1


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
