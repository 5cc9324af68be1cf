"""Stateful strut friction-damper laws: Bouc-Wen, Eq. (8), and Iwan, Eq. (9)-(10).

As the stateless laws of `washlab.components.laws.friction`, they take the strut
compression `z` (m) and its velocity `v` (m/s, positive shortening the strut) and return
the damper force (N, positive resisting compression). Both are small classes offering

- a step interface for a time-stepping simulation (the Exudyn machine assembly uses it):
  `initial_state(params, z)`, `force(state, z, v, params)` and either
  `state_derivative(state, z, v, params)` (Bouc-Wen) or `update(state, z, params)`
  (Iwan: the play-operator update of the slider positions for a new z, applied once per
  accepted step);
- `periodic_force(z, v, dt, **params)`: the force over one period of a periodic
  displacement history, in periodic steady state (what the fit compares with a cycle).

Both are rate independent in their hysteretic part, so their state is a function of the
displacement path alone; this is what makes the exact updates below possible.
"""
from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from washlab.components.errors import ModelInputError


# ---------------------------------------------------------------- helpers

def periodic_velocity(z, dt):
    """d z / d t of one period sampled at a uniform step dt (central differences, wrapping)."""
    z = np.asarray(z, dtype=float)
    return (np.roll(z, -1, axis=-1) - np.roll(z, 1, axis=-1)) / (2.0 * np.asarray(dt)[..., None])


def _closing_steps(z):
    """Displacement increments z[i+1] - z[i] over one period, the last one wrapping to z[0]."""
    return np.roll(z, -1, axis=-1) - z


# ---------------------------------------------------------------- Bouc-Wen

class BoucWenDamper:
    """Bouc-Wen hysteresis with a parallel dashpot, Eq. (8).

        F = c v + alpha x
        dx/dt = A v - beta |v| x |x|^(n-1) - gamma v |x|^n

    This is Wen's standard form. The paper prints gamma on the |v| term and beta on the v
    term, but with its identified values (gamma = -1.90 1/mm, beta = 7.63 1/mm) that
    reading diverges on every load reversal (dx/dz = A + (gamma - beta) x drives x away
    on unloading); the values are those of the standard form, which is stable for
    beta + gamma > 0 and beta - gamma > 0 (see data/published/paper.toml).

    Units: c N s/m, alpha N/m, A 1, gamma and beta 1/m^n (1/m for the paper's n = 1),
    n 1; the hysteretic variable x is a length (m). Note the gauge freedom of Eq. (8):
    (alpha, A, gamma, beta) and (alpha / s, s A, gamma s^(1-n), beta s^(1-n)) give the
    same force, so a fit holds A fixed. The hysteretic force saturates at
    alpha A^(1/n) / (gamma + beta)^(1/n) during loading.

    State: x (one value). `state_derivative` gives dx/dt for a time stepper.

    >>> law = BoucWenDamper()
    >>> p = dict(c=79.1, alpha=10600.0, A=10.6, gamma=-1900.0, beta=7630.0, n=1.0)
    >>> float(law.state_derivative(np.array([0.0]), 0.0, 0.1, p)[0])
    1.06
    """

    param_names = ("c", "alpha", "A", "gamma", "beta", "n")
    state_names = ("x",)

    # -- step interface
    def initial_state(self, params: Mapping[str, float] | None = None, z: float = 0.0):
        """x = 0: no hysteretic force at rest."""
        return np.zeros(1)

    def force(self, state, z, v, params: Mapping[str, float]):
        return params["c"] * v + params["alpha"] * state[0]

    def state_derivative(self, state, z, v, params: Mapping[str, float]):
        x, n = state[0], params["n"]
        ax = abs(x)
        dx = params["A"] * v - params["beta"] * abs(v) * x * ax ** (n - 1.0) \
            - params["gamma"] * v * ax ** n
        return np.array([dx])

    # -- periodic steady state over one period
    def periodic_force(self, z, v, dt=None, *, c, alpha, A, gamma, beta, n,
                       tol=1e-7, max_cycles=50):
        """Force over one period of the periodic path z (..., N) with velocity v.

        The hysteretic variable is integrated along the displacement path (it does not
        depend on the rate), repeating the period until x changes by less than
        `tol` times its range over a cycle. For n = 1 each step is the exact solution for
        a straight displacement increment, including the zero crossing of x; for other n
        a 4th-order Runge-Kutta step in z is used. Parameters may be arrays broadcasting
        against z's leading (batch) axes.
        """
        z = np.asarray(z, dtype=float)
        x_hist = self.hysteretic_state(z, A=A, gamma=gamma, beta=beta, n=n, tol=tol,
                                       max_cycles=max_cycles)
        return _bcast(c, z) * np.asarray(v, dtype=float) + _bcast(alpha, z) * x_hist

    __call__ = periodic_force

    def hysteretic_state(self, z, *, A, gamma, beta, n, tol=1e-7, max_cycles=50):
        """x at each sample of the periodic path z (..., N), in periodic steady state."""
        z = np.asarray(z, dtype=float)
        if z.ndim == 1 and all(np.ndim(p) == 0 for p in (A, gamma, beta, n)):
            return self.hysteretic_state(z[None], A=A, gamma=gamma, beta=beta, n=n, tol=tol,
                                         max_cycles=max_cycles)[0]
        batch = np.broadcast_shapes(z.shape[:-1], *(np.shape(p) for p in (A, gamma, beta, n)))
        z = np.broadcast_to(z, batch + z.shape[-1:])
        dz = _closing_steps(z)
        A, gamma, beta, n = (np.broadcast_to(np.asarray(p, dtype=float), batch)
                             for p in (A, gamma, beta, n))
        if np.any(A <= 0):
            raise ModelInputError("Bouc-Wen: A must be positive")
        # start at the path's maximum, where a long loading has saturated x: the first
        # period is then usually periodic already and the second only confirms it
        start = np.argmax(z, axis=-1)
        order = (start[..., None] + np.arange(z.shape[-1])) % z.shape[-1]
        dz = np.take_along_axis(dz, order, axis=-1)
        if np.all(n == 1.0):
            sweep = _bw_sweep_exact(dz, A, gamma, beta)
        else:
            def sweep(x, hist):
                for i in range(dz.shape[-1]):
                    hist[..., i] = x
                    x = _bw_step_rk4(x, dz[..., i], A, gamma, beta, n)
                return x
        rate = beta + gamma
        with np.errstate(divide="ignore", invalid="ignore"):
            x = np.where(rate > 0, (A / np.where(rate > 0, rate, 1.0)) ** (1.0 / n), 0.0)
        hist = np.empty(z.shape)
        for _ in range(max_cycles):
            x_start = x
            x = sweep(x, hist)
            scale = np.maximum(np.ptp(hist, axis=-1), 1e-300)
            bad = ~np.isfinite(x)
            if np.all((np.abs(x - x_start) <= tol * scale) | bad):
                break
        out = np.empty(z.shape)
        np.put_along_axis(out, order, hist, axis=-1)
        return out


def _bw_phi(c, d):
    """(1 - exp(-c d)) / c, tending to d as c -> 0."""
    small = np.abs(c * d) < 1e-8
    safe_c = np.where(small, 1.0, c)
    return np.where(small, d, -np.expm1(-safe_c * d) / safe_c)


def _bw_sweep_exact(dz, A, gamma, beta):
    """One period of exact steps for n = 1: a function (x0, hist) -> x at the period's end.

    Along the path, dx/dz = A - beta s x - gamma |x| with s = sgn(dz): linear in x on
    either side of x = 0, so each side has an exponential solution. Both sides' step maps
    are precomputed for the whole period; the loop only picks a side per step and, where
    x crosses zero inside a step, continues from zero on the other side.
    """
    s = np.where(dz >= 0.0, 1.0, -1.0)
    A_, g_, b_ = (np.asarray(p)[..., None] for p in (A, gamma, beta))
    c_pos, c_neg = b_ * s + g_, b_ * s - g_          # x > 0 and x < 0
    e_pos, e_neg = np.exp(-c_pos * dz), np.exp(-c_neg * dz)
    p_pos, p_neg = A_ * _bw_phi(c_pos, dz), A_ * _bw_phi(c_neg, dz)
    up = s > 0

    # time-major copies: the loop then walks contiguous rows
    tm = [np.ascontiguousarray(np.moveaxis(np.broadcast_to(a, dz.shape), -1, 0))
          for a in (e_pos, p_pos, e_neg, p_neg, up)]

    def sweep(x, hist):
        rows = np.empty((dz.shape[-1],) + x.shape)
        for i, (ep, pp, en, pn, u) in enumerate(zip(*tm)):
            rows[i] = x
            pos = (x > 0.0) | ((x == 0.0) & u)
            x1 = np.where(pos, x * ep + pp, x * en + pn)
            crossed = (x1 > 0.0) != pos
            crossed &= x != 0.0
            if crossed.any():
                x1 = _bw_cross(x, x1, crossed, pos, i, dz, s, c_pos, c_neg, A_, g_, b_)
            x = x1
        hist[...] = np.moveaxis(rows, 0, -1)
        return x

    return sweep


def _bw_cross(x, x1, crossed, pos, i, dz, s, c_pos, c_neg, A_, g_, b_):
    """Steps in which x reaches zero: first side up to zero, then the other side."""
    idx = np.nonzero(crossed)
    shape = x.shape
    A = np.broadcast_to(A_[..., 0], shape)[idx]
    g = np.broadcast_to(g_[..., 0], shape)[idx]
    b = np.broadcast_to(b_[..., 0], shape)[idx]
    xc = x[idx]
    c = np.where(pos[idx], np.broadcast_to(c_pos[..., i], shape)[idx],
                 np.broadcast_to(c_neg[..., i], shape)[idx])
    d = np.broadcast_to(dz[..., i], shape)[idx]
    with np.errstate(divide="ignore", invalid="ignore"):
        d0 = np.where(np.abs(c * xc / A) < 1e-8, -xc / A, -np.log(A / (A - c * xc)) / c)
    x1 = x1.copy()
    x1[idx] = A * _bw_phi((b + g) * np.broadcast_to(s[..., i], shape)[idx], d - d0)
    return x1


def _bw_step_rk4(x, dz, A, gamma, beta, n, substeps=4):
    s = np.where(dz >= 0.0, 1.0, -1.0)
    h = dz / substeps

    def f(xx):
        ax = np.abs(xx)
        return A - beta * s * xx * ax ** (n - 1.0) - gamma * ax ** n

    for _ in range(substeps):
        k1 = f(x)
        k2 = f(x + 0.5 * h * k1)
        k3 = f(x + 0.5 * h * k2)
        k4 = f(x + h * k3)
        x = x + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


def _bcast(p, z):
    """A parameter (scalar or batch array) shaped to multiply a (..., N) history."""
    return np.asarray(p, dtype=float)[..., None] if np.ndim(p) else float(p)


# ---------------------------------------------------------------- Iwan

class IwanDamper:
    """Iwan model: n parallel Jenkins elements and a parallel dashpot, Eq. (9)-(10).

    Jenkins element k: a spring k_k (N/m) in series with a Coulomb slider F_fk (N). With
    s_k the slider position (the z_k of Eq. 9), the element force is k_k (z - s_k),
    written here positive resisting compression, and the slider moves only when that force
    would exceed F_fk in magnitude. Total force F = sum_k k_k (z - s_k) + c0 v (c0 in
    N s/m).

    Step interface: the state is the slider positions (n,). `update(state, z, params)` is
    the play operator: elastic predictor (the sliders stay), slip corrector (a slider
    that would carry more than F_fk is moved until it carries exactly F_fk):
    s_k <- clip(s_k, z - F_fk / k_k, z + F_fk / k_k). Apply it once per accepted time step
    with the step's final z, then `force(state, z, v, params)`.

    >>> law = IwanDamper(n=1)
    >>> p = dict(F_f1=3.0, k_1=1000.0, c0=0.0)
    >>> s = law.update(law.initial_state(p, 0.0), 0.01, p)   # 10 mm: the slider slips
    >>> float(law.force(s, 0.01, 0.0, p))
    3.0
    """

    state_names = ("s",)

    def __init__(self, n: int = 5):
        if int(n) != n or n < 1:
            raise ModelInputError(f"Iwan model: the number of Jenkins elements must be a "
                                  f"positive integer, got {n}")
        self.n = int(n)
        self.param_names = (tuple(f"F_f{k}" for k in range(1, self.n + 1))
                            + tuple(f"k_{k}" for k in range(1, self.n + 1)) + ("c0",))

    def _split(self, params: Mapping[str, float]):
        F = np.array([params[f"F_f{k}"] for k in range(1, self.n + 1)], dtype=float)
        K = np.array([params[f"k_{k}"] for k in range(1, self.n + 1)], dtype=float)
        return F, K, float(params["c0"])

    # -- step interface
    def initial_state(self, params: Mapping[str, float] | None = None, z: float = 0.0):
        """Sliders at z: every element unloaded."""
        return np.full(self.n, float(z))

    def update(self, state, z, params: Mapping[str, float]):
        F, K, _ = self._split(params)
        delta = np.divide(F, K, out=np.zeros_like(F), where=K > 0)
        return np.clip(state, z - delta, z + delta)

    def force(self, state, z, v, params: Mapping[str, float]):
        F, K, c0 = self._split(params)
        return float(np.sum(K * (z - np.asarray(state)))) + c0 * v

    # -- periodic steady state over one period
    def periodic_force(self, z, v, dt=None, **params):
        """Force over one period of the periodic path z (..., N), in periodic steady state.

        Parameters F_f1..F_fn, k_1..k_n, c0 (scalars or batch arrays). The sliders start
        unloaded at the mean of z; after one period that contains the path's maximum and
        minimum every play operator has forgotten its start, so the second period is the
        periodic steady state (exactly: the end state of the second period equals its
        start). The sequential clip recursion is evaluated as a parallel prefix
        composition of clamps, vectorised over elements, batch and time.
        """
        missing = [p for p in self.param_names if p not in params]
        unknown = sorted(set(params) - set(self.param_names))
        if missing or unknown:
            raise ModelInputError(f"Iwan(n={self.n}): missing {missing}, unknown {unknown}")
        z = np.asarray(z, dtype=float)
        F = np.stack([np.asarray(params[f"F_f{k}"], dtype=float)
                      for k in range(1, self.n + 1)], axis=-1)
        K = np.stack([np.asarray(params[f"k_{k}"], dtype=float)
                      for k in range(1, self.n + 1)], axis=-1)
        delta = np.divide(F, K, out=np.zeros(np.broadcast(F, K).shape), where=K > 0)
        elastic = _iwan_elastic(z, K, delta)
        return elastic + _bcast(params["c0"], z) * np.asarray(v, dtype=float)

    __call__ = periodic_force


def _iwan_elastic(z, K, delta):
    """sum_k K_k (z - s_k) over the elements, (..., N).

    When z is an (M, N) set of cycles shared by a batch of parameter sets whose delta does
    not vary over the cycles (shape (B, 1, n)), as in a fit's Jacobian where each column
    changes one element, the play operator is evaluated once per distinct delta and
    gathered.
    """
    if z.ndim == 2 and delta.ndim == 3 and delta.shape[1] == 1:
        B, n = delta.shape[0], delta.shape[2]
        uniq, inverse = np.unique(delta.reshape(-1), return_inverse=True)
        s_u = play_operator_periodic(z, np.broadcast_to(uniq, (z.shape[0], uniq.size)))
        s = s_u[:, inverse, :].reshape(z.shape[0], B, n, z.shape[1])     # (M, B, n, N)
        Kb = np.broadcast_to(K, delta.shape)[:, 0, :]                     # (B, n)
        return np.einsum("bk,mbkn->bmn", Kb, z[:, None, None, :] - s)
    s = play_operator_periodic(z, delta)                                  # (..., n, N)
    Kb = np.broadcast_to(K, np.broadcast_shapes(K.shape, z.shape[:-1] + (K.shape[-1],)))
    return np.einsum("...k,...kn->...n", Kb, z[..., None, :] - s)


def play_operator_periodic(z, delta):
    """Slider positions of play operators of half-widths delta (..., n) driven by the
    periodic path z (..., N), in periodic steady state: shape (..., n, N).

    s[i] = clip(s[i-1], z[i] - delta, z[i] + delta). A clamp composed with a clamp is a
    clamp, C2(C1(x)) = clip(x, C2(lo1), C2(hi1)), so the prefix compositions are found in
    log2(N) vectorised doubling steps.
    """
    z = np.asarray(z, dtype=float)
    delta = np.asarray(delta, dtype=float)
    zz = z[..., None, :]
    dd = delta[..., :, None]
    lo = np.array(np.broadcast_to(zz - dd, np.broadcast_shapes(zz.shape, dd.shape)))
    hi = np.array(np.broadcast_to(zz + dd, lo.shape))
    N = z.shape[-1]
    d = 1
    while d < N:
        # element i composes with the earlier prefix ending at i - d
        new_lo = np.clip(lo[..., :-d], lo[..., d:], hi[..., d:])
        new_hi = np.clip(hi[..., :-d], lo[..., d:], hi[..., d:])
        lo[..., d:] = new_lo
        hi[..., d:] = new_hi
        d *= 2
    s0 = np.broadcast_to(np.mean(z, axis=-1)[..., None, None], lo.shape[:-1] + (1,))
    first = np.clip(s0, lo, hi)                   # first period from the unloaded start
    start = first[..., -1:]
    return np.clip(start, lo, hi)                 # second period: periodic steady state
