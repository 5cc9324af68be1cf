"""Standard errors and correlations of the parameters the machine-level loop fits.

A Gauss-Newton standard error, s^2 (J^T J)^-1, holds only if the residual left at the fit
is white noise. On a spin run it is not: what the model cannot explain (model-form error:
a truth the candidate approximates, the base model's own misses) is coherent over whole
resonance passages, and the optimiser stops a finite step short of its minimum. Fitted
to the candidate's own law the Gauss-Newton errors were 1e-5 relative, the misses 1e-4
(docs/notes/loop-machine-virtual-rig.md, issue 18). The loop's standard error therefore
adds what the fit cannot see, each term in the candidate's internal coordinates:

1. **statistical** (`block_covariance`): the sandwich A^-1 S A^-1 with A = J^T J and S the
   scatter of the gradient J^T r summed over contiguous time blocks of the run (all
   channels of a block together). For white noise this is s^2 A^-1; a residual correlated
   over a block (its autocorrelation, a misfit that changes along the run) counts whole
   blocks, which is what a delete-one-block jackknife of the fit would show. Blocks:
   `BLOCKS` of the window, longer where the score's integrated autocorrelation time asks;
2. **held-out scatter** (`split`): half the difference between the parameters the
   training data ask for and those the held-out data ask for (each a Gauss-Newton step
   from the fitted point on that part's rows: the run-up and the run-down pass the same
   speeds with another history and noise), added as the rank-one term d d^T;
3. **convergence**: the Gauss-Newton step left at the fitted point on the training rows
   (where the optimiser's minimum still lies), added the same way;
4. **discretisation** (`step_shift`): what the fit would move by were the model simulated
   at half the solver step (a Gauss-Newton step on the half-step run's residual less the
   one on the run's own), doubled: for a first-order error e(h) = C h, the distance to the
   continuous-time model is twice the change from h to h/2 (the laws' backward-Euler rates
   are first order). A truth written independently of the model (another lab's machine,
   the virtual lab's plate at a finer step) differs from the model by about that much: on
   the joint case of issue 18 the housing's k_c moved 0.5 % from 1 to 0.5 ms, 80 times its
   statistical error.

The covariance is their sum; the standard errors and correlations of the parameters
follow by the delta method (`external`). Each part is reported (`parts`), so a reader
sees which dominates.
"""
from __future__ import annotations

import math

import numpy as np

# contiguous time blocks per window: about a tenth of a run-up each (a resonance passage
# on the effect runs lasts 0.2-0.4 s of a 2.5 s run-up); 12 blocks keep 11 degrees of
# freedom for the scatter (a Student t with 11 has 93 % inside +-2)
BLOCKS = 12


def autocorrelation_time(x: np.ndarray) -> float:
    """Integrated autocorrelation time (samples): 1 + 2 sum of rho_k up to the first lag
    where rho falls below 0.05."""
    x = np.asarray(x, float) - np.mean(x)
    n = x.size
    f = np.fft.rfft(x, 2 * n)
    ac = np.fft.irfft(f * np.conj(f))[:n]
    if ac[0] <= 0:
        return 1.0
    rho = ac / ac[0]
    below = np.flatnonzero(rho < 0.05)
    k = int(below[0]) if below.size else n
    return float(1.0 + 2.0 * np.sum(rho[1:k]))


def gauss_newton_step(J: np.ndarray, r: np.ndarray) -> np.ndarray:
    """The Gauss-Newton step at (J, r), J = d r / d x: the d that minimises |r + J d|, where
    the linearised least squares has its minimum."""
    return -np.linalg.lstsq(J, r, rcond=None)[0]


def block_covariance(J: np.ndarray, r: np.ndarray, n_channels: int, blocks: int = BLOCKS) -> tuple[np.ndarray, dict]:
    """Statistical covariance of the internal coordinates (module docstring, term 1).
    J, r: rows stacked channel after channel (n_channels equal parts of one time window)."""
    p = J.shape[1]
    n = r.size // n_channels
    score = np.einsum("ctp,ct->tp", J.reshape(n_channels, n, p), r.reshape(n_channels, n))
    tau = max(autocorrelation_time(score[:, i]) for i in range(p)) if n > 2 else 1.0
    length = max(int(math.ceil(n / blocks)), int(math.ceil(4.0 * tau)))
    n_b = max(n // length, 2)
    edges = np.linspace(0, n, n_b + 1).astype(int)
    g = np.array([score[a:b].sum(axis=0) for a, b in zip(edges[:-1], edges[1:])])
    g = g - g.mean(axis=0)
    S = g.T @ g * n_b / max(n_b - 1, 1)
    A = J.T @ J
    s2 = float(r @ r) / max(r.size - p, 1)
    try:
        Ai = np.linalg.inv(A)
    except np.linalg.LinAlgError:
        inf = np.full((p, p), np.inf)
        return inf, {"blocks": n_b, "block_samples": length, "score_tau_samples": tau, "s2": s2}
    cov = Ai @ S @ Ai
    white = s2 * Ai
    return cov, {"blocks": int(n_b), "block_samples": int(length), "score_tau_samples": float(tau),
                 "s2": s2, "white_noise_sigma_internal": np.sqrt(np.clip(np.diag(white), 0, None)).tolist()}


def calibrated(J_tr, r_tr, n_channels, *, J_ho=None, r_ho=None, converge=True,
               step_shift=None) -> tuple[np.ndarray, dict]:
    """The loop's covariance of the internal coordinates (module docstring): statistical +
    held-out scatter (when the held-out rows are given) + convergence (`converge`: the
    Gauss-Newton step left on the training rows; off for an exact fit) + discretisation
    (`step_shift`: the internal coordinates' change from the solver step to half of it)."""
    cov, info = block_covariance(J_tr, r_tr, n_channels)
    p = J_tr.shape[1]
    parts = {"statistical": np.sqrt(np.clip(np.diag(cov), 0, None)).tolist()}
    # the statistical term's own correlations: the rank-one terms below (one shift each)
    # correlate the parameters they move together, whatever the data say about them
    info["correlation_statistical"] = correlation(cov)
    d_tr = gauss_newton_step(J_tr, r_tr)
    left = d_tr if converge else np.zeros(p)
    total = cov + np.outer(left, left)
    parts["convergence"] = np.abs(left).tolist()
    if J_ho is not None and r_ho is not None:
        d_ho = gauss_newton_step(J_ho, r_ho)
        half = 0.5 * (d_tr - d_ho)
        total = total + np.outer(half, half)
        parts["held_out_scatter"] = np.abs(half).tolist()
        info["held_out_step_internal"] = d_ho.tolist()
    if step_shift is not None:
        shift = 2.0 * np.asarray(step_shift, float)
        total = total + np.outer(shift, shift)
        parts["discretisation"] = np.abs(shift).tolist()
    info["training_step_internal"] = d_tr.tolist()
    info["parts_sigma_internal"] = parts
    sd = np.sqrt(np.clip(np.diag(total), 0.0, None))
    info["sigma_internal"] = sd.tolist()
    info["correlation"] = correlation(total)
    return total, info


def correlation(cov: np.ndarray) -> list | None:
    sd = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    if not (np.all(sd > 0) and np.all(np.isfinite(sd))):
        return None
    return (cov / np.outer(sd, sd)).tolist()


def forward_differences(f, x: np.ndarray, rel_step: float, f0: np.ndarray | None = None) -> np.ndarray:
    """The Jacobian of the vector function `f` at `x` by forward differences (columns: the
    coordinates of `x`), each step `rel_step` (1 + |x_i|); `f0` is f at x where the caller
    has it from elsewhere (it is then the differences' base)."""
    x = np.asarray(x, float)
    base = np.asarray(f(x) if f0 is None else f0, float)
    cols = []
    for i in range(x.size):
        h = rel_step * (1.0 + abs(x[i]))
        xp = x.copy()
        xp[i] += h
        cols.append((np.asarray(f(xp), float) - base) / h)
    return np.stack(cols, axis=1) if cols else np.zeros((base.size, 0))


def external_jacobian(to_external, names, x: np.ndarray) -> np.ndarray:
    """d(external parameters)/d(internal coordinates) by forward differences (rows: `names`)."""
    return forward_differences(lambda xi: [to_external(xi)[n] for n in names], x, 1e-6)


def external(to_external, names, x, cov) -> tuple[dict, list | None]:
    """(standard errors by name, correlation matrix in `names` order) of the external
    parameters from the internal covariance (delta method)."""
    E = external_jacobian(to_external, names, x)
    C = E @ cov @ E.T
    sd = np.sqrt(np.clip(np.diag(C), 0.0, None))
    return {n: float(v) for n, v in zip(names, sd)}, correlation(C)


def split_stderr(a: dict, b: dict, params) -> dict:
    """Half the difference between two estimates (training and held-out), per parameter
    (an angle taken the short way round)."""
    out = {}
    for p in params:
        d = a[p.name] - b[p.name]
        if p.name == "angle":
            d = (d + math.pi) % (2 * math.pi) - math.pi
        out[p.name] = abs(d) / 2.0
    return out


def surrogate_rows(ctx, cand, target, params: dict, mask) -> tuple[np.ndarray, np.ndarray]:
    """(r, J) of a candidate's surrogate at `params` on the samples `mask`: the residual
    (E_M-weighted, offsets free) and its Jacobian in the candidate's internal coordinates
    (forward differences on the surrogate: no simulation)."""
    pair = ctx.pair

    def vec(p):
        pred = cand.surrogate(ctx, p, target)
        out = []
        for c in pair.channels:
            r = (pair.meas[c] - pred[c])[mask]
            out.append(pair.weights[c] * (r - r.mean()))
        return np.concatenate(out)

    r0 = vec(params)
    J = forward_differences(lambda x: vec(cand.to_external(ctx, x)), cand.to_internal(ctx, params),
                            1e-3, f0=r0)
    return r0, J


def surrogate_stderr(ctx, cand, target, params: dict, hold_params: dict | None = None,
                     half_step_params: dict | None = None) -> tuple[dict, dict]:
    """(standard errors, record) of a candidate fitted through an exact surrogate (the
    sensor candidates): the statistical term on the training rows plus the held-out
    scatter (half the difference to the fit on the held-out data alone, `hold_params`) and
    the discretisation term (twice the difference to the fit on the base model simulated
    at half the step, `half_step_params`); no convergence term (the fit is exact)."""
    pair = ctx.pair
    r_tr, J_tr = surrogate_rows(ctx, cand, target, params, pair.train)
    cov, info = calibrated(J_tr, r_tr, len(pair.channels), converge=False)
    x = cand.to_internal(ctx, params)
    names = [p.name for p in cand.params]
    if hold_params is not None:
        half = 0.5 * (x - cand.to_internal(ctx, hold_params))
        cov = cov + np.outer(half, half)
        info["parts_sigma_internal"]["held_out_scatter"] = np.abs(half).tolist()
    if half_step_params is not None:
        shift = 2.0 * (cand.to_internal(ctx, half_step_params) - x)
        cov = cov + np.outer(shift, shift)
        info["parts_sigma_internal"]["discretisation"] = np.abs(shift).tolist()
    info["correlation"] = correlation(cov)
    info["sigma_internal"] = np.sqrt(np.clip(np.diag(cov), 0.0, None)).tolist()
    sd, corr = external(lambda z: cand.to_external(ctx, z), names, x, cov)
    info["correlation_external"] = corr
    return sd, info
