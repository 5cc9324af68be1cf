"""Simulations of the machine-level loop run side by side: forked worker processes.

A finite-difference Jacobian needs one simulation per parameter at the same point, and
they do not depend on each other; `run_all(tasks, workers)` runs such independent tasks
(argument-free callables) in `workers` forked processes and returns their results in
order. Forking copies the loop's state (the pair, the model, the simulation cache) into
each worker, so a task is a plain closure; what it returns must pickle (arrays, dicts).
A worker's simulations are not in the parent's cache, and its statistics come back with
its result (`Simulations.stats`).

With `workers` <= 1, one task, or no fork on the platform (Windows, macOS's default
spawn is not used), the tasks run one after the other in this process: the same results,
since each simulation is deterministic.
"""
from __future__ import annotations

import multiprocessing as mp

_TASKS: list = []
_IN_WORKER = [False]


def _run(i: int):
    _IN_WORKER[0] = True          # a forked worker: no progress bar of its own
    return _TASKS[i]()


def in_worker() -> bool:
    """Whether this process is one of `run_all`'s workers."""
    return _IN_WORKER[0]


def can_fork() -> bool:
    return "fork" in mp.get_all_start_methods()


def will_fork(n_tasks: int, workers: int) -> bool:
    """Whether `run_all` runs `n_tasks` tasks in worker processes."""
    return min(int(workers), n_tasks) > 1 and can_fork()


def run_all(tasks: list, workers: int) -> list:
    """[task() for task in tasks], in up to `workers` forked processes (module docstring)."""
    n = min(int(workers), len(tasks))
    if not will_fork(len(tasks), workers):
        return [t() for t in tasks]
    global _TASKS
    _TASKS = list(tasks)
    try:
        with mp.get_context("fork").Pool(n) as pool:
            return pool.map(_run, range(len(tasks)), chunksize=1)
    finally:
        _TASKS = []
