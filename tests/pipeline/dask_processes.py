"""A real Dask cluster on localhost for the tests: `dask scheduler` and `dask worker`
started as separate processes, as on a cluster, each on a port of its own (the scheduler's
chosen by the system and read from its scheduler file), with one single-threaded worker
process per `dask worker` (under a nanny, which restarts a killed worker). The processes
can import the test modules of this folder (PYTHONPATH), as a real cluster's workers
import the installed washlab.

Every wait here ends on an event - the scheduler file appearing, the workers registering,
a process exiting - never after a fixed sleep; HANG_GUARD_S only stops a test that would
otherwise hang forever (a process that never starts), and is far above any real wait.
"""
from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

HANG_GUARD_S = 600.0        # a hang, not a slow machine: the suite's whole budget is 15 min
POLL_S = 0.02               # how often a file's appearance is looked for


def wait_for(condition: Callable[[], bool], what: str, *, alive: tuple = ()) -> None:
    """Return once `condition()` holds; fail at once if a process of `alive` has exited
    (the event can no longer come), or after HANG_GUARD_S."""
    start = time.monotonic()
    while not condition():
        for proc in alive:
            if proc.poll() is not None:
                raise AssertionError(f"waiting for {what}: {proc.args[:4]} exited ({proc.returncode})")
        if time.monotonic() - start > HANG_GUARD_S:
            raise AssertionError(f"waiting for {what}: nothing after {HANG_GUARD_S:.0f} s (hung)")
        time.sleep(POLL_S)


@dataclass
class Cluster:
    address: str                      # tcp://127.0.0.1:PORT
    scheduler: subprocess.Popen
    workers: list[subprocess.Popen]
    logs: Path
    client: object = field(default=None)

    def worker_addresses(self) -> set[str]:
        return set(self.client.scheduler_info()["workers"])

    def log_text(self) -> str:
        return "\n".join(f"--- {p.name}\n{p.read_text(errors='replace')[-3000:]}"
                         for p in sorted(self.logs.glob("*.log")))


def _scheduler_address(path: Path) -> str | None:
    try:
        return json.loads(path.read_text())["address"]
    except (OSError, ValueError, KeyError):   # not there yet, or half written
        return None


@contextlib.contextmanager
def dask_processes(folder: Path, n_workers: int = 2):
    """A scheduler and `n_workers` workers as separate processes, with a client connected;
    all of it shut down afterwards."""
    from distributed import Client

    folder.mkdir(parents=True, exist_ok=True)
    logs = folder / "logs"
    logs.mkdir(exist_ok=True)
    # the processes import washlab as installed, and this folder's test modules, so that
    # the functions a test hands to the cluster travel by name, as installed code does
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parent)}
    procs: list[subprocess.Popen] = []

    def start(name: str, args: list[str]) -> subprocess.Popen:
        log = open(logs / f"{name}.log", "w")
        proc = subprocess.Popen([sys.executable, "-m", "dask", *args], cwd=folder, env=env,
                                stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                start_new_session=True)
        log.close()
        procs.append(proc)
        return proc

    client = None
    try:
        file = folder / "scheduler.json"
        scheduler = start("scheduler", ["scheduler", "--host", "127.0.0.1", "--port", "0",
                                        "--no-dashboard", "--scheduler-file", str(file)])
        wait_for(lambda: _scheduler_address(file) is not None, "the scheduler file",
                 alive=(scheduler,))
        address = _scheduler_address(file)
        workers = [start(f"worker{i}", ["worker", address, "--host", "127.0.0.1",
                                        "--nthreads", "1", "--nworkers", "1",
                                        "--name", f"w{i}", "--no-dashboard",
                                        "--local-directory", str(folder / f"w{i}")])
                   for i in range(n_workers)]
        client = Client(address)
        cluster = Cluster(address, scheduler, workers, logs, client)
        wait_for(lambda: len(cluster.worker_addresses()) >= n_workers,
                 f"{n_workers} workers", alive=(scheduler, *workers))
        yield cluster
    finally:
        if client is not None:
            with contextlib.suppress(Exception):
                client.close()
        for proc in reversed(procs):          # workers first, then the scheduler
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGTERM)
        for proc in procs:
            try:
                proc.wait(timeout=HANG_GUARD_S / 10)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
