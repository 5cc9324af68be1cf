"""Progress on stderr, one look for every stage: counts, simulated time, a status line.

A stage takes `progress: bool`; a command passes `not (quiet or as_json)`, so that with
`--json` stdout holds one JSON object and nothing moves on stderr. Every line here is a
tqdm bar on stderr that leaves nothing behind when it closes (the stage's summary is what
stays), and with progress off it is tqdm's disabled bar, whose methods do nothing.

- `count(total, desc, unit)`: n of total things (models, candidates, figures, runs).
- `SimulatedTime(desc)`: "10.3/20.0 s simulated"; the simulation says how far it will go
  (`expect`, called by washlab.machine.solve.simulate.progress_hook), so a stage that runs
  several simulations (the loops, validate) shows each from 0 to its own end.
- `status(desc)`: what runs now, with its elapsed time; `bar.set_description_str(text)`
  changes it.
- `ticking(bar)`: keeps a bar's elapsed time moving on a terminal while a step that
  reports nothing runs (drawing figures, a long fit).
"""
from __future__ import annotations

import contextlib
import os
import sys
import threading
from collections.abc import Iterator

from tqdm import tqdm

# A refresh from a ticking thread is never under way while the process forks (the machine
# loop's worker processes): a fork in the middle of one would hand the worker a stderr
# whose lock is held for good.
_REFRESHING = threading.Lock()
if hasattr(os, "register_at_fork"):         # POSIX; elsewhere there is no fork
    os.register_at_fork(before=_REFRESHING.acquire, after_in_parent=_REFRESHING.release,
                        after_in_child=_REFRESHING.release)

SIMULATED = "{desc}: {percentage:3.0f}%|{bar}| {n:.1f}/{total:.1f} s simulated [{elapsed}<{remaining}]"


def count(total: int, desc: str, unit: str, *, enabled: bool = True) -> tqdm:
    """A bar of `total` things called `unit` (singular: tqdm adds "/s")."""
    return tqdm(total=total, desc=desc, unit=unit, leave=False, file=sys.stderr,
                disable=not enabled)


def status(desc: str, *, enabled: bool = True) -> tqdm:
    """A line that says what runs now and for how long."""
    return tqdm(total=None, desc=desc, leave=False, file=sys.stderr, disable=not enabled,
                bar_format="{desc} [{elapsed}]")


class SimulatedTime:
    """Simulated seconds of one simulation after another: `expect(end_s)` starts the next
    (from 0 to end_s), a call `bar(dt)` advances it (never past its end), `describe(text)`
    says which simulation it is."""

    def __init__(self, desc: str, *, enabled: bool = True, total: float = 1.0):
        self.desc = desc
        self.bar = tqdm(total=total, desc=desc, unit="s", leave=False, file=sys.stderr,
                        disable=not enabled, bar_format=SIMULATED)
        # simulations in worker processes report nothing: the elapsed time still moves
        self._ticking = ticking(self.bar)
        self._ticking.__enter__()

    def expect(self, end_s: float) -> None:
        self.bar.reset(total=round(float(end_s), 3))

    def describe(self, text: str) -> None:
        self.bar.set_description_str(f"{self.desc} {text}" if text else self.desc)

    def __call__(self, dt: float) -> None:
        room = self.bar.total - self.bar.n
        self.bar.update(max(0.0, min(round(float(dt), 6), room)))

    def close(self) -> None:
        self._ticking.__exit__(None, None, None)
        self.bar.close()

    def __enter__(self) -> SimulatedTime:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


@contextlib.contextmanager
def ticking(bar: tqdm, every: float = 1.0) -> Iterator[tqdm]:
    """Refresh `bar` every `every` s while the block runs, so that its elapsed time moves.
    Only on a terminal: written to a file, each refresh would be one more line of it."""
    stream = getattr(bar, "fp", None)
    if bar.disable or not getattr(stream, "isatty", lambda: False)():
        yield bar
        return
    stop = threading.Event()

    def refresh() -> None:
        while not stop.wait(every):
            with _REFRESHING:
                bar.refresh()

    thread = threading.Thread(target=refresh, daemon=True)
    thread.start()
    try:
        yield bar
    finally:
        stop.set()
        thread.join()
