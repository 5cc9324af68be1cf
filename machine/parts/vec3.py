"""3-vectors and 3x3 matrices as plain floats and nested lists.

The force batch (`washlab.machine.forces.batch`), the linearly implicit forces, the spin
loads (`washlab.machine.parts.spinning`) and the compiled spin terms
(`washlab.machine.native.spin`) work on a handful of 3-vectors inside every residual
evaluation or once per step, where numpy's per-call overhead on small arrays costs more
than the arithmetic. Plain floats are also deterministic (no BLAS).
"""
from __future__ import annotations


def cross(a, b) -> list:
    """a x b."""
    return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]


def add(a, b) -> list:
    """a + b."""
    return [a[0] + b[0], a[1] + b[1], a[2] + b[2]]


def mv(M, x) -> list:
    """M x."""
    return [M[0][0] * x[0] + M[0][1] * x[1] + M[0][2] * x[2],
            M[1][0] * x[0] + M[1][1] * x[1] + M[1][2] * x[2],
            M[2][0] * x[0] + M[2][1] * x[1] + M[2][2] * x[2]]


def mtv(M, x) -> list:
    """M^T x."""
    return [M[0][0] * x[0] + M[1][0] * x[1] + M[2][0] * x[2],
            M[0][1] * x[0] + M[1][1] * x[1] + M[2][1] * x[2],
            M[0][2] * x[0] + M[1][2] * x[1] + M[2][2] * x[2]]


def mm(M, N) -> list:
    """M N."""
    return [[M[i][0] * N[0][j] + M[i][1] * N[1][j] + M[i][2] * N[2][j] for j in range(3)]
            for i in range(3)]


def transpose(M) -> list:
    """M^T."""
    return [[M[j][i] for j in range(3)] for i in range(3)]


def skew(a) -> list:
    """[a]x: skew(a) x = a x x."""
    return [[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]]
