"""Stateless strut friction-damper laws, Eq. (4)-(7) of the paper.

Every law takes the strut compression velocity `v` (m/s, positive shortening the strut) and
returns the damper force (N, positive resisting compression), so that a rig's measured
force is the law's output unchanged (see `washlab.rigs.canonical`). The stateful laws,
Bouc-Wen and Iwan (Eq. 8-10), are in `washlab.components.laws.hysteresis`.

Each law is written over an `ops` namespace (`washlab.components.laws.ops`): numpy by
default, and the same body builds the compiled expression of the machine's native path
(`washlab.machine.native.laws`).
"""
from __future__ import annotations

from washlab.components.laws.ops import NUMPY


def coulomb_damper(v, *, F0, ops=NUMPY):
    """Coulomb dry friction, Eq. (4): F = F0 sgn(v).

    v: compression velocity, m/s; F0: friction force, N. Returns N.

    >>> float(coulomb_damper(-0.1, F0=25.6))
    -25.6
    """
    return F0 * ops.sign(v)


def bingham_damper(v, *, F0, C, ops=NUMPY):
    """Bingham plastic, Eq. (5): F = F0 sgn(v) + C v.

    v: m/s; F0: N; C: N s/m. Returns N.

    >>> float(bingham_damper(0.1, F0=15.1, C=100.0))
    25.1
    """
    return F0 * ops.sign(v) + C * v


def arctan_damper(v, *, A, B, C, ops=NUMPY):
    """arctan-smoothed friction with a dashpot, Eq. (6): F = A arctan(B v) + C v.

    v: m/s; A: N; B: s/m; C: N s/m. Returns N.

    >>> round(float(arctan_damper(1.0 / 67.1, A=16.5, B=67.1, C=42.9)), 4)
    13.5984
    """
    return A * ops.atan(B * v) + C * v


def haversine_sign(v, v_sat, *, ops=NUMPY):
    """The haversine smooth sign y_h* of Eq. (7), with the saturation of docs/paper-readings.md.

    A half cosine from -1 at v = -v_sat to +1 at v = +v_sat, saturated at +-1 outside:
    cos(pi clip((v - v_sat) / (2 v_sat), -1, 0)). (The paper prints an upper clip at +1,
    which makes the function fall again above v_sat.)

    >>> [float(haversine_sign(x, 0.01)) for x in (-0.02, 0.0, 0.01, 0.05)]
    [-1.0, 0.0, 1.0, 1.0]
    """
    v = ops.array(v)
    arg = ops.min(ops.max((v - v_sat) / (2.0 * v_sat), -1.0), 0.0)
    out = ops.cos(ops.pi * arg)
    # cos(pi/2) is 6e-17, not 0: keep the law odd in v
    return ops.ite(ops.abs(arg + 0.5) < 1e-15, 0.0, out)


def haversine_damper(v, *, F0, C, v_sat, ops=NUMPY):
    """Haversine-smoothed friction with a dashpot, Eq. (7): F = F0 y_h*(v, v_sat) + C v.

    v: m/s; F0: N; C: N s/m; v_sat: saturation velocity, m/s. Returns N.

    >>> float(haversine_damper(0.05, F0=20.0, C=67.7, v_sat=0.0365))
    23.385
    """
    return F0 * haversine_sign(v, v_sat, ops=ops) + C * v
