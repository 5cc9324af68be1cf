"""Simulations for the machine-level loop, each run at most once per process.

The loop simulates its base model, then augmented models; the virtual rig's effect runs
share one truth simulation when only the sensors differ. `run_cached` keys a run by the
sha256 of the pickled (machine, scenario, solver options, end time), so an identical
request returns the stored (Recording, info) instead of simulating again.
"""
from __future__ import annotations

import hashlib
import pickle
from collections import OrderedDict
from washlab.machine.solve.simulate import SolverOptions, run

_CACHE: OrderedDict = OrderedDict()
MAX_RUNS = 12          # recordings at 1-5 kHz of a few seconds: a few MB each


def key(spec, scenario, options, end_time) -> str:
    return hashlib.sha256(pickle.dumps((spec, scenario, options, end_time))).hexdigest()


def run_cached(spec, scenario, options=None, *, end_time=None, progress=None):
    """`washlab.machine.solve.simulate.run(spec, scenario, options, end_time=...)`, cached.
    Returns (recording, info, cached: bool)."""

    options = options or SolverOptions()
    k = key(spec, scenario, options, end_time)
    if k in _CACHE:
        _CACHE.move_to_end(k)
        rec, info = _CACHE[k]
        return rec, info, True
    rec, info = run(spec, scenario, options, end_time=end_time, progress=progress)
    _CACHE[k] = (rec, info)
    while len(_CACHE) > MAX_RUNS:
        _CACHE.popitem(last=False)
    return rec, info, False
