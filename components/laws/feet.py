"""Rubber foot laws, Eq. (11)-(14).

Vertical laws take the foot compression z (m, positive compressing the foot, measured from
the unloaded foot) and its rate v (m/s) and return the vertical force (N, positive pushing
the machine up). The lateral part, Eq. (11), is linear in both models; the foot rig loads
only vertically, so a rig fit holds the lateral parameters.

The stateless parts are written over an `ops` namespace (numpy by default; see
`washlab.components.laws.ops`): the machine's compiled feet (`washlab.machine.native.laws`)
and the flexible housing corner's Newton step (`washlab.machine.forces.corner`) are made
from the same bodies.
"""
from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from washlab.components.laws.ops import FLOAT, NUMPY

_LATERAL = ("k_x", "k_y", "c_x", "c_y")


def foot_lateral(x, y, vx, vy, *, k_x, k_y, c_x, c_y, ops=NUMPY):
    """Lateral foot force, Eq. (11): (F_x, F_y) = (k_x x + c_x vx, k_y y + c_y vy).

    x, y: lateral deflections, m; vx, vy: m/s; k_x, k_y: N/m; c_x, c_y: N s/m. Returns N,
    positive resisting a positive deflection.

    >>> [float(f) for f in foot_lateral(0.001, 0.0, 0.0, 0.01, k_x=6.58e5, k_y=6.58e5,
    ...                                  c_x=1680.0, c_y=1680.0)]
    [658.0, 16.8]
    """
    return (k_x * ops.array(x) + c_x * ops.array(vx),
            k_y * ops.array(y) + c_y * ops.array(vy))


def foot_linear(z, v, *, k_z, c_z, f_z0=0.0, k_x, k_y, c_x, c_y, ops=NUMPY):
    """Linear foot, vertical part of Eq. (11) about the static point:
    F = f_z0 + k_z z + c_z v.

    z: compression, m; v: m/s; k_z: N/m; c_z: N s/m; f_z0: N, where the law's line meets
    z = 0 (default 0: through the unloaded foot). The lateral parameters belong to the
    same model (see `foot_lateral`) and do not enter the vertical force. Returns N.

    Notes: the paper's linear foot is identified on tests "around a preload force
    corresponding to the weight of the machine" (Section 4.2): it is the foot's tangent
    about its static point (z_s, F_s), F = F_s + k_z (z - z_s), i.e. f_z0 = F_s - k_z z_s.
    A progressive foot's tangent at the preload is stiffer than its secant F_s / z_s, so
    f_z0 < 0; with f_z0 = 0 the law would have to carry the preload and the stroke with
    one stiffness (docs/notes/linear-foot.md). In the machine f_z0 only sets the static
    compression; the stiffness and damping about it are k_z and c_z.

    >>> float(foot_linear(2e-4, 0.01, k_z=9.87e5, c_z=2520.0, f_z0=0.0, k_x=0, k_y=0,
    ...                   c_x=0, c_y=0))
    222.6
    >>> round(float(foot_linear(2.8e-4, 0.0, k_z=9.87e5, c_z=2520.0, f_z0=-96.36, k_x=0,
    ...                         k_y=0, c_x=0, c_y=0)), 6)       # 180 N at 0.28 mm
    180.0
    """
    return f_z0 + k_z * ops.array(z) + c_z * ops.array(v)


def foot_stiffness(z, *, k0, k1, k2, k3, ops=NUMPY):
    """K(z) = k0 + k1 z + k2 z^2 + k3 z^3 of Eq. (14) (z in m; N/m, N/m^2, N/m^3, N/m^4)."""
    z = ops.array(z)
    return k0 + z * (k1 + z * (k2 + z * k3))


def foot_elastic(z, *, k0, k1, k2, k3, ops=NUMPY):
    """The elastic force z K(z) of Eq. (14), N (z: compression, m; K as `foot_stiffness`).

    >>> round(float(foot_elastic(2e-4, k0=1.68e5, k1=1e9, k2=0.0, k3=0.0)), 6)
    73.6
    """
    z = ops.array(z)
    return z * foot_stiffness(z, k0=k0, k1=k1, k2=k2, k3=k3, ops=ops)


def foot_elastic_tangent(z, *, k0, k1, k2, k3, ops=NUMPY):
    """d (z K(z)) / dz = k0 + 2 k1 z + 3 k2 z^2 + 4 k3 z^3, N/m: the tangent stiffness of
    `foot_elastic` (what a Newton step on the foot compression needs).

    >>> round(float(foot_elastic_tangent(2e-4, k0=1.68e5, k1=1e9, k2=0.0, k3=0.0)), 6)
    568000.0
    """
    z = ops.array(z)
    return k0 + z * (2.0 * k1 + z * (3.0 * k2 + 4.0 * k3 * z))


def foot_maxwell_unloaded(z, v, *, k0, k1, k2, k3, k4, c1, c0, k_x=0.0, k_y=0.0, c_x=0.0,
                          c_y=0.0, ops=NUMPY):
    """The Maxwell foot's vertical force with its branch unloaded (u = z), Eq. (14):
    F = z K(z) + c0 v.

    z: compression, m; v: its rate, m/s; k0..k3 as `foot_stiffness`; c0: N s/m. The
    branch (k4, N/m; c1, N s/m) and the lateral parameters belong to the same model and do
    not enter here: `MaxwellFoot.force` adds the branch force k4 (z - u), the machine's
    compiled feet carry it as a connector of its own (`maxwell_branch_deflection`).
    Returns N.

    >>> float(foot_maxwell_unloaded(1e-4, 0.01, k0=1.68e5, k1=0.0, k2=0.0, k3=0.0,
    ...                             k4=1.16e6, c1=2180.0, c0=100.0))
    17.8
    """
    return foot_elastic(z, k0=k0, k1=k1, k2=k2, k3=k3, ops=ops) + c0 * ops.array(v)


def maxwell_branch_deflection(w, dz, dt, *, k4, c1, ops=NUMPY):
    """The Maxwell branch's deflection w = z - u (m) after a step of dt (s) over which the
    compression z changes linearly by dz (m), exactly, Eq. (13): dw/dt = dz/dt - w / tau
    with tau = c1 / k4 (N s/m over N/m).

    For no elapsed time (dt <= 1e-12 s) the dashpot has not moved: w + dz. The branch
    force is k4 w. A 10 um ramp over 1 ms with tau = 1.9 ms leaves 7.75 um in the branch:

    >>> round(float(maxwell_branch_deflection(0.0, 1e-5, 1e-3, k4=1.16e6, c1=2180.0)) * 1e6, 4)
    7.7547
    """
    tau = c1 / k4
    a = ops.exp(-dt / tau)
    moved = a * w + dz / ops.max(dt, 1e-12) * tau * (1.0 - a)
    return ops.ite(dt > 1e-12, moved, w + dz)


class MaxwellFoot:
    """Nonlinear Maxwell foot, Eq. (12)-(14):

        F = z K(z) + c0 v + c1 du/dt,   du/dt = (k4 / c1) (z - u)

    K(z) the cubic of `foot_stiffness` (z K(z): `foot_elastic`); a Maxwell element (spring
    k4, N/m, in series with a dashpot c1, N s/m) whose internal displacement is u; c0
    (N s/m) a parallel dashpot.
    The branch force is k4 (z - u) = c1 du/dt. At low frequency the branch relaxes and
    F tends to the elastic curve z K(z); at high frequency it stiffens by k4.

    Step interface: state (u,); `state_derivative` gives du/dt; `exact_update` advances u
    exactly over a step in which z changes linearly (the branch is linear).

    >>> law = MaxwellFoot()
    >>> p = dict(k0=1.68e5, k1=0.0, k2=0.0, k3=0.0, k4=1.16e6, c1=2180.0, c0=0.0,
    ...          k_x=0.0, k_y=0.0, c_x=0.0, c_y=0.0)
    >>> float(law.force(law.initial_state(p, 1e-4), 1e-4, 0.0, p))   # branch unloaded
    16.8
    """

    param_names = ("k0", "k1", "k2", "k3", "k4", "c1", "c0") + _LATERAL
    state_names = ("u",)

    # -- step interface
    def initial_state(self, params: Mapping[str, float] | None = None, z: float = 0.0):
        """u = z: the Maxwell branch carries no force."""
        return np.array([float(z)])

    def force(self, state, z, v, params: Mapping[str, float]):
        return float(foot_maxwell_unloaded(z, v, **params) + params["k4"] * (z - state[0]))

    def state_derivative(self, state, z, v, params: Mapping[str, float]):
        return np.array([params["k4"] / params["c1"] * (z - state[0])])

    def exact_update(self, state, z_old, z_new, dt, params: Mapping[str, float]):
        """u after a step dt over which z goes linearly from z_old to z_new."""
        # plain floats: a time stepper calls this on scalars per residual, where the numpy
        # ops cost 12 us a call against 2 us
        w = maxwell_branch_deflection(z_old - state[0], z_new - z_old, dt, k4=params["k4"],
                                      c1=params["c1"], ops=FLOAT)
        return np.array([z_new - w])

    # -- periodic steady state over one period
    def periodic_force(self, z, v, dt, *, k0, k1, k2, k3, k4, c1, c0,
                       k_x=0.0, k_y=0.0, c_x=0.0, c_y=0.0):
        """Vertical force over one period of the periodic path z (..., N) sampled at the
        uniform step dt (s, scalar or per batch row).

        The branch deflection w = z - u obeys dw/dt = v - w / tau (tau = c1 / k4). With z
        linear between samples each step is the exact affine map w -> a w + b
        (a = exp(-dt / tau)); the periodic steady state is the fixed point of the period's
        composed map, found exactly (no repetition needed) by a prefix composition.
        """
        z = np.asarray(z, dtype=float)
        k4_, c1_ = np.broadcast_arrays(np.asarray(k4, dtype=float), np.asarray(c1, dtype=float))
        # a branch without a spring carries no force; give it any finite relaxation time
        tau = np.divide(c1_, k4_, out=np.ones(k4_.shape), where=(k4_ > 0) & (c1_ > 0))
        batch = np.broadcast_shapes(z.shape[:-1], np.shape(tau), np.shape(dt))
        z = np.broadcast_to(z, batch + z.shape[-1:])
        tau = np.broadcast_to(tau, batch)[..., None]
        h = np.broadcast_to(np.asarray(dt, dtype=float), batch)[..., None]
        a = np.exp(-h / tau)
        slope = (np.roll(z, -1, axis=-1) - z) / h
        b = slope * tau * (1.0 - a)
        w = maxwell_branch_periodic(np.broadcast_to(a, z.shape), b)
        elastic = foot_elastic(z, k0=_col(k0), k1=_col(k1), k2=_col(k2), k3=_col(k3))
        return elastic + _col(c0) * np.asarray(v, dtype=float) + _col(k4) * w

    __call__ = periodic_force


def maxwell_branch_periodic(a, b):
    """Periodic solution of w[i+1] = a[i] w[i] + b[i] (index wrapping), shape (..., N).

    Affine maps compose as (a2, b2) o (a1, b1) = (a2 a1, a2 b1 + b2); inclusive prefix
    compositions come from log2(N) vectorised doubling steps, and the period's fixed point
    is w[0] = B / (1 - A) of the full composition.
    """
    A = np.array(a, dtype=float)
    B = np.array(b, dtype=float)
    N = A.shape[-1]
    d = 1
    while d < N:
        new_A = A[..., d:] * A[..., :-d]
        new_B = A[..., d:] * B[..., :-d] + B[..., d:]
        A[..., d:] = new_A
        B[..., d:] = new_B
        d *= 2
    w0 = B[..., -1:] / (1.0 - A[..., -1:])
    # w[i] for i >= 1 is the prefix of steps 0..i-1 applied to w0
    w = np.empty_like(B)
    w[..., :1] = w0
    w[..., 1:] = A[..., :-1] * w0 + B[..., :-1]
    return w


def _col(p):
    return np.asarray(p, dtype=float)[..., None] if np.ndim(p) else float(p)
