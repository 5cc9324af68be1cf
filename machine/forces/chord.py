"""The root of a force balance inside one time step, by the chord method.

A law with a massless (or light) internal point solves, every step, for the point's
position at which the forces on it balance. Over one step those balances are smooth and
nearly linear in the position, so one slope (a forward difference at the start) serves
every iteration: each iteration costs one evaluation of the balance, not two as Newton's
fresh slope would. Used by the housing corner (machine/forces/corner.py) and by the
virtual lab's flexible bottom plate (rigs/virtual/machine/housing.py), whose balances are
different physical models solved the same way.
"""
from __future__ import annotations

from collections.abc import Callable
from typing import Any

SLOPE_STEP = 1e-9      # m: the forward difference of the one slope (positions of mm, forces of kN)
TOLERANCE = 1e-14      # m: the last correction below which the position is taken as converged
MAX_ITERATIONS = 60


def chord_root(balance: Callable[[float], tuple[float, Any]], start: float) -> tuple[float, Any]:
    """The position `x` near `start` at which `balance(x) -> (residual, extra)` has a zero
    residual, and the `extra` the balance returned there (the law's updated state)."""
    x = start
    residual, extra = balance(x)
    slope = (balance(x + SLOPE_STEP)[0] - residual) / SLOPE_STEP
    for _ in range(MAX_ITERATIONS):
        dx = -residual / slope
        x += dx
        residual, extra = balance(x)
        if abs(dx) < TOLERANCE:
            break
    return x, extra
