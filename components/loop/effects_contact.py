"""Elastic backlash with contact stiffness on the strut rig (issue 24): the damper law
behind a gap closed by a contact spring, its end massless and solved each sample.

The rig drives the rod to x; between the rod and the damper's piston there is a gap of
total width g, closed on either side by a contact of stiffness k_c. The damper (the base
law) is driven by its own end y, which has no mass: at every sample the contact force
k_c DZ(x - y) (DZ the dead zone of half-width g/2) equals the damper's force at y. So
after a reversal the force first unloads elastically (the contact and the damper's own
elastic elements in series), crosses zero, stays at zero while the rod crosses the gap
(the damper end rests: no force moves it) and re-engages on the other side. In the
limit of a rigid contact and a law without elastic elements this is `backlash`'s play.

The per-sample equation is solved exactly for the Iwan law (piecewise linear in y: every
breakpoint evaluated, the bracketing pair interpolated) and by a bracketed Newton
iteration for the other laws (a Coulomb law's stick at the previous end position is its
root at the jump). Two periods are run and the second kept (periodic steady state).

The base law is taken from `aux["law"]` where the search provides it, else recognised
from the parameter names of the batch (the registry entry of the family whose parameters
are all present, the largest such).
"""
from __future__ import annotations

from collections.abc import Mapping
from functools import lru_cache

import numpy as np

from washlab.components.errors import ModelInputError
from washlab.components.loop.effect_base import Effect, grid_product
from washlab.components.params import ModelSpec, Param, scaled
from washlab.components.registry import FAMILIES

# iterations of the bracketed Newton solve per sample; each halves the bracket at worst
# and converges quadratically near the root, so 40 reach the rounding of any stroke
NEWTON_ITERATIONS = 40


def base_law(values: Mapping[str, np.ndarray], aux: Mapping, family: str) -> ModelSpec:
    """The base law the effect acts on: aux["law"], else recognised from the names."""
    law = aux.get("law") if hasattr(aux, "get") else None
    return law if law is not None else _recognise(frozenset(values), family)


@lru_cache(maxsize=64)
def _recognise(names: frozenset, family: str) -> ModelSpec:
    best = None
    for spec in FAMILIES[family].values():
        options = [spec]
        if "sized" in spec.extra:           # a law built of elements: each size present
            k = 1
            while set(spec.extra["sized"](k).param_names) <= names:
                options.append(spec.extra["sized"](k))
                k += 1
        for s in options:
            if set(s.param_names) <= names and (best is None or len(s.params) > len(best.params)):
                best = s
    if best is None:
        raise ModelInputError(f"contact backlash: no {family} law has all its parameters "
                              f"among {', '.join(sorted(names))}")
    return best


def contact_force(e: np.ndarray, half_gap: np.ndarray, k_c: np.ndarray):
    """(force, d force / d e) of a contact of stiffness k_c behind a dead zone of
    half-width half_gap, for the deflection e = x - y (rod minus damper end)."""
    over = np.abs(e) > half_gap
    return (np.where(over, k_c * (e - np.sign(e) * half_gap), 0.0),
            np.where(over, k_c, 0.0))


# ---------------------------------------------------------------- the law's steppers

class _Stateless:
    """A law of the rate (and position): no state but the end's previous position."""

    def __init__(self, spec: ModelSpec, p: dict[str, np.ndarray]):
        self.law, self.with_z = spec.law, spec.extra["inputs"] == "z,v"
        self.p = {k: p[k] for k in spec.param_names}

    def start(self, y0):
        return None

    def _f(self, y, v):
        return self.law(y, v, **self.p) if self.with_z else self.law(v, **self.p)

    def trial(self, state, y, y_prev, y_prev2, dt, corr, eps):
        v = rate(y, y_prev, y_prev2, dt, corr)
        f = self._f(y, v)
        return f, (self._f(y + eps, v + 1.5 * eps / dt) - f) / eps

    def commit(self, state, y, y_prev, dt):
        return None


class _BoucWen:
    """A law with a hysteretic variable (state_derivative along the path, Eq. 8). For
    n = 1 the variable's increment over a straight step is exact (dx/dz is linear in x on
    either side of x = 0); otherwise 4th-order Runge-Kutta steps in the increment."""

    substeps = 4

    def __init__(self, spec: ModelSpec, p: dict[str, np.ndarray]):
        self.law, self.p = spec.law, {k: p[k] for k in spec.param_names}
        self.exact = bool(np.all(np.asarray(p["n"]) == 1.0))

    def start(self, y0):
        return np.zeros((1,) + y0.shape)

    def _advance(self, state, y_prev, dz):
        if self.exact:
            return exact_hysteretic_step(state, dz, self.p["A"], self.p["beta"],
                                         self.p["gamma"])
        h = dz / self.substeps
        x, z = state, y_prev
        d = self.law.state_derivative
        for _ in range(self.substeps):
            k1 = d(x, z, h, self.p)
            k2 = d(x + 0.5 * k1, z, h, self.p)
            k3 = d(x + 0.5 * k2, z, h, self.p)
            k4 = d(x + k3, z, h, self.p)
            x = x + (k1 + 2 * k2 + 2 * k3 + k4) / 6.0
            z = z + h
        return x

    def trial(self, state, y, y_prev, y_prev2, dt, corr, eps):
        v = rate(y, y_prev, y_prev2, dt, corr)
        f = self.law.force(self._advance(state, y_prev, y - y_prev), y, v, self.p)
        f2 = self.law.force(self._advance(state, y_prev, y + eps - y_prev), y + eps,
                            v + 1.5 * eps / dt, self.p)
        return f, (f2 - f) / eps

    def commit(self, state, y, y_prev, dt):
        return self._advance(state, y_prev, y - y_prev)


def rate(y, y_prev, y_prev2, dt, corr=0.0):
    """The end's rate at the new sample by second-order backward differences (BDF2; a
    first-order one lags by half a sample, 2.5 % of a period's phase at 128 points)."""
    return (3.0 * y - 4.0 * y_prev + y_prev2) / (2.0 * dt) + corr


def smooth_rod(z: np.ndarray, v: np.ndarray, dt: np.ndarray) -> np.ndarray:
    """The rod positions (M, N) whose spectral rate is the cycles' denoised rate v: the
    mean of z plus the integral of v over its harmonics. Differencing z itself would
    differentiate the noise an averaged cycle keeps."""
    n = z.shape[-1]
    V = np.fft.rfft(v, axis=-1)
    w = 2.0 * np.pi * np.arange(V.shape[-1])[None, :] / (n * np.asarray(dt)[:, None])
    X = np.where(w > 0, V / np.where(w > 0, 1j * w, 1.0), 0.0)
    return np.fft.irfft(X, n, axis=-1) + np.mean(z, axis=-1, keepdims=True)


def exact_hysteretic_step(state, dz, A, beta, gamma):
    """Wen's hysteretic variable x (Eq. 8, n = 1) after a straight increment dz: along
    the path dx/dz = A - beta s x - gamma |x| (s the sign of dz), linear in x on either
    side of x = 0, solved exactly, continuing from zero on the other side where x
    crosses it inside the step."""
    x = state[0]
    s = np.where(dz >= 0, 1.0, -1.0)
    u = np.abs(dz)
    side = np.where(x != 0, np.sign(x), s)
    c = beta + gamma * s * side                    # dx/du = s A - c x on this side
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        x_inf = np.where(c != 0, s * A / c, np.inf)
        x1 = np.where(c != 0, x_inf + (x - x_inf) * np.exp(-c * u), x + s * A * u)
        crossed = (np.sign(x1) != side) & (x != 0)
        u0 = np.where(c != 0, -np.log(np.where(crossed, x_inf / (x_inf - x), 1.0)) / c,
                      -x / (s * A))
        c2 = beta + gamma
        rest = np.maximum(u - u0, 0.0)
        x2 = np.where(c2 != 0, s * A / c2 * -np.expm1(-c2 * rest), s * A * rest)
    return np.where(crossed, x2, x1)[None]


def _stepper(spec: ModelSpec):
    """The per-sample form of a law, by its step interface: a hysteretic variable with a
    derivative along the path (Bouc-Wen), else a law of the rate (and position)."""
    if hasattr(spec.law, "state_derivative"):
        return _BoucWen
    if spec.extra["inputs"] in ("v", "z,v"):
        return _Stateless
    raise ModelInputError(f"contact backlash: no per-sample solve for the law "
                          f"'{spec.name}' (inputs {spec.extra['inputs']})")


def _newton(stepper, state, x, y_prev, y_prev2, dt, corr, half, k_c, scale):
    """The end position y where the law's force equals the contact force, per (B, M).

    h(y) = law force - contact force rises with y. Two points are special: the end at
    rest (rate zero, where a friction law jumps: its root there is a stick) and the
    previous position (where a hysteretic variable's increment changes sign: a kink).
    Both are tested first; between them h is smooth and a Newton step that leaves the
    bracket is replaced by bisection."""
    eps = 1e-10 * scale

    def h(y):
        f, df = stepper.trial(state, y, y_prev, y_prev2, dt, corr, eps)
        c, dc = contact_force(x - y, half, k_c)
        return f - c, df + dc

    rest = (4.0 * y_prev - y_prev2 - 2.0 * dt * corr) / 3.0      # rate zero
    h_lo, _ = h(rest - eps)
    h_hi, _ = h(rest + eps)
    stuck = (h_lo <= 0) & (h_hi >= 0)
    f0, _ = stepper.trial(state, rest, y_prev, y_prev2, dt, corr, eps)
    reach = np.abs(x - rest) + half + np.abs(f0) / k_c + np.abs(rest - y_prev) + eps
    lo = np.where(h_hi < 0, rest, rest - reach)
    hi = np.where(h_lo > 0, rest, rest + reach)
    h_p, _ = h(y_prev)
    inside = (y_prev > lo) & (y_prev < hi)
    lo = np.where(inside & (h_p < 0), y_prev, lo)
    hi = np.where(inside & (h_p >= 0), y_prev, hi)
    y = 0.5 * (lo + hi)
    tol = 1e-12 * scale
    for _ in range(NEWTON_ITERATIONS):
        hv, dh = h(y)
        lo, hi = np.where(hv < 0, y, lo), np.where(hv >= 0, y, hi)
        with np.errstate(divide="ignore", invalid="ignore"):
            step = y - hv / dh
        ok = np.isfinite(step) & (step >= lo) & (step <= hi)
        new = np.where(ok, step, 0.5 * (lo + hi))
        done = np.all((np.abs(new - y) <= tol) | stuck)
        y = new
        if done:
            break
    return np.where(stuck, rest, y)


# ---------------------------------------------------------------- Iwan: exact
def _iwan_solve(F, K, c0, s, x, y_prev, y_prev2, dt, corr, half, k_c):
    """Exact end position for the Iwan law (sliders s (n, B, M), slip forces F and
    stiffnesses K (n, B, 1), dashpot c0 (B, 1)): h(y) is piecewise linear with
    breakpoints at s +- F/K and x -+ half; evaluated at all of them and interpolated."""
    delta = F / np.maximum(K, 1e-300)
    pts = np.concatenate([s - delta, s + delta, (x - half)[None], (x + half)[None]])
    pts = np.sort(pts, axis=0)                                    # (P, B, M)

    def h(y):
        el = np.clip(K[None] * (y[:, None] - s[None]), -F[None], F[None]).sum(axis=1)
        c, _ = contact_force(x[None] - y, half[None], k_c[None])
        return el + c0[None] * rate(y, y_prev[None], y_prev2[None], dt, corr) - c

    hp = h(pts)
    above = hp >= 0
    j = np.argmax(above, axis=0)                                  # first breakpoint with h >= 0
    any_above = above.any(axis=0)
    j = np.where(any_above, j, pts.shape[0])
    # outside every breakpoint all elements slip and the contact is engaged: slope c0/dt + k_c
    slope_out = 1.5 * c0 / dt + k_c
    lo_i, hi_i = np.clip(j - 1, 0, pts.shape[0] - 1), np.clip(j, 0, pts.shape[0] - 1)
    y0, y1 = (np.take_along_axis(pts, i[None], 0)[0] for i in (lo_i, hi_i))
    h0, h1 = (np.take_along_axis(hp, i[None], 0)[0] for i in (lo_i, hi_i))
    with np.errstate(divide="ignore", invalid="ignore"):
        inner = np.where(h1 > h0, y0 - h0 * (y1 - y0) / (h1 - h0), y1)
    below = pts[0] - hp[0] / slope_out
    beyond = pts[-1] - hp[-1] / slope_out
    return np.where(j == 0, below, np.where(j >= pts.shape[0], beyond, inner))


def _run_iwan(spec, p, x, corr, dt, half, k_c, periods):
    # IwanDamper.param_names: the n slip forces, the n stiffnesses, the dashpot
    names = spec.law.param_names
    n = spec.law.n
    F = np.stack([p[k] for k in names[:n]])                      # (n, B, 1)
    K = np.stack([p[k] for k in names[n:2 * n]])
    c0 = p[names[-1]]
    B, (M, N) = half.shape[0], x.shape
    y = np.broadcast_to(x[:, 0], (B, M)).copy()
    y2 = y.copy()
    s = np.broadcast_to(np.mean(x, axis=1), (n, B, M)).copy()
    delta = F / np.maximum(K, 1e-300)
    out = np.empty((B, M, N))
    for rep in range(periods):
        for i in range(N):
            xi = x[None, :, i]
            y_new = _iwan_solve(F, K, c0, s, xi, y, y2, dt, corr[None, :, i], half, k_c)
            s = np.clip(s, y_new - delta, y_new + delta)
            y, y2 = y_new, y
            if rep == periods - 1:
                out[:, :, i] = contact_force(xi - y, half, k_c)[0]
    return out


def _run_stepper(spec, p, x, corr, dt, half, k_c, periods):
    stepper = _stepper(spec)(spec, p)
    B, (M, N) = half.shape[0], x.shape
    y = np.broadcast_to(x[:, 0], (B, M)).copy()
    y2 = y.copy()
    state = stepper.start(y)
    scale = float(np.max(np.ptp(x, axis=1))) or 1.0
    out = np.empty((B, M, N))
    for rep in range(periods):
        for i in range(N):
            xi = np.broadcast_to(x[None, :, i], (B, M))
            y_new = _newton(stepper, state, xi, y, y2, dt, corr[None, :, i], half, k_c, scale)
            state = stepper.commit(state, y_new, y, dt)
            y, y2 = y_new, y
            if rep == periods - 1:
                out[:, :, i] = contact_force(xi - y, half, k_c)[0]
    return out


def behind_contact(spec: ModelSpec, values: Mapping[str, np.ndarray], z: np.ndarray,
                   v: np.ndarray, dt: np.ndarray, gap: np.ndarray, k_c: np.ndarray,
                   periods: int = 2) -> np.ndarray:
    """The force (B, M, N) of the law `spec` behind a gap of total width `gap` (B,) closed
    by contact stiffness `k_c` (B,), driven by the periodic rod positions z (M, N) with
    rates v (M, N) at steps dt (M,), in periodic steady state. Values: the law's
    parameters, (B,) each."""
    p = {k: np.asarray(values[k], dtype=float)[:, None] for k in spec.param_names}
    half = np.broadcast_to(0.5 * np.asarray(gap, dtype=float)[:, None], (gap.size, z.shape[0]))
    k = np.broadcast_to(np.asarray(k_c, dtype=float)[:, None], half.shape)
    z = smooth_rod(z, v, np.asarray(dt, dtype=float))
    corr = np.zeros_like(z)
    dt = np.asarray(dt, dtype=float)[None, :]
    if hasattr(spec.law, "update"):        # sliders of play operators: exact per sample
        return _run_iwan(spec, p, z, corr, dt, half, k, periods)
    return _run_stepper(spec, p, z, corr, dt, half, k, periods)


def contact_backlash(damper, values, g, aux):
    """The `contact_backlash` candidate's law (see the module docstring)."""
    spec = base_law(values, aux, "strut_damper")
    return behind_contact(spec, values, g.z, g.v, g.dt, np.asarray(values["contact_gap"], float),
                          np.asarray(values["contact_stiffness"], float))


def _gaps(s):
    return np.geomspace(0.02, 0.8, 8) * s["amp_min"]


def _contact_stiffnesses(s):
    # the contact's deflection at the force amplitude from a third of the smallest half
    # stroke down to a ten-thousandth of it: soft rubber stops to steel on steel
    return s["force"] / (np.geomspace(3e-1, 1e-4, 5) * s["amp_min"])


CONTACT_EFFECTS = (
    Effect("contact_backlash",
           "elastic backlash: a gap of total width contact_gap between the rig's rod and the "
           "damper, closed on either side by a contact of stiffness contact_stiffness; the "
           "damper's end is massless, solved each sample, so after a reversal the force "
           "unloads elastically, crosses zero, stays near zero across the gap and "
           "re-engages",
           "after each reversal the force falls through zero along a slope softer than the "
           "model's, a flat part near zero force over the same travel in every experiment, "
           "then a steep re-engagement: a residual concentrated after reversals, even in "
           "the rate at the ends of the stroke",
           (Param("contact_gap", "m", 1e-3, 0.0, scaled(2.0, amp_min=1),
                  doc="total free travel (within the smallest stroke: a wider gap never "
                      "closes in that experiment)"),
            Param("contact_stiffness", "N/m", 1e6, scaled(1e-3, force=1, amp_max=-1),
                  scaled(1e7, force=1, amp_min=-1),
                  doc="stiffness of the contact closing the gap")),
           contact_backlash,
           grid=grid_product(contact_gap=_gaps, contact_stiffness=_contact_stiffnesses),
           families=("strut_damper",), neutral={"contact_gap": 0.0},
           notes=("the base law's end is solved each sample: exactly for Iwan, by a "
                  "bracketed Newton iteration for the other laws",),
           steps_base_law=True),
)
