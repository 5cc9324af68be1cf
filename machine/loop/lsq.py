"""Levenberg-Marquardt on simulations: the least squares the machine-level loop fits by.

The residual is the one the loop ranks by: measured - simulated on the training samples,
E_M-weighted (displacements in m, forces times k_d), each channel's offset free (centred)
(`residual_vector`). Parameters are fitted in the candidate's internal coordinates (log
k_c, log c_c for the housing; Re q, Im q for the unbalance). Fitting a candidate with it:
washlab.machine.loop.simfit.

`levenberg_marquardt(evaluate, x0, lower, upper)`:
- the Jacobian by forward differences (step `h` in internal coordinates; the columns
  simulated side by side where `evaluate_many` is given) at the start;
- Broyden's rank-one update after every further simulation, a fresh finite-difference
  Jacobian after two rejected steps in a row;
- the step (J^T J + lam diag(J^T J)) d = -J^T r, each component limited to `max_step` and
  to the bounds;
- stops when the step falls below `xtol` in every coordinate (converged); when the
  linearised model (Gauss-Newton, undamped) promises to remove less than `ftol` (1 %) of
  the residual left and the last accepted step removed less than that too (MINPACK's
  ftol; a candidate that cannot explain the rest: on the housing run the unbalance
  candidate crept from 0.0586 to 0.0560 over ten simulations; the promise alone stopped a
  far start on a flat stretch of a resonance); or when the simulation budget is spent.
  The result says which (`stopped`), and `converged` only for the first.

`covariance(J, r, n_channels)`: the plain Gauss-Newton covariance s^2 tau (J^T J)^-1 (tau
the residual's integrated autocorrelation time), which the loop reports beside its
calibrated one (washlab.machine.loop.uncertainty) to show what the latter adds.
"""
from __future__ import annotations

import math

import numpy as np

from washlab.machine.loop.uncertainty import autocorrelation_time, gauss_newton_step  # noqa: F401 (re-exported)


def residual_vector(pair, sig: dict, mask: np.ndarray) -> np.ndarray:
    """E_M-weighted measured - simulated on `mask`, each channel centred (free offset).
    `sig`'s arrays may be shorter than the pair's grid (a training-window run): `mask`
    is cut to their length."""
    n = min(len(next(iter(sig.values()))), pair.t.size)
    m = mask[:n]
    out = []
    for c in pair.channels:
        r = (pair.meas[c][:n] - sig[c][:n])[m]
        out.append(pair.weights[c] * (r - r.mean()))
    return np.concatenate(out)


def covariance(J: np.ndarray, r: np.ndarray, n_channels: int) -> tuple[np.ndarray, dict]:
    """Gauss-Newton covariance of the internal coordinates, s^2 tau (J^T J)^-1 (module
    docstring)."""
    p = J.shape[1]
    tau = float(np.mean([autocorrelation_time(seg) for seg in np.split(r, n_channels)]))
    s2 = float(r @ r) / max(r.size - p, 1)
    try:
        cov = s2 * tau * np.linalg.inv(J.T @ J)
    except np.linalg.LinAlgError:
        cov = np.full((p, p), np.inf)
    sd = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    corr = (cov / np.outer(sd, sd)).tolist() if np.all(sd > 0) and np.all(np.isfinite(sd)) else None
    return cov, {"tau_samples": tau, "s2": s2, "sigma_internal": sd.tolist(), "correlation": corr}


def fd_jacobian(evaluate, x, r, h, lower, upper, evaluate_many=None):
    """Forward-difference Jacobian at x (residual r there), each step inward at a bound;
    the columns evaluated together by `evaluate_many` (a list of points -> a list of
    residuals or None). A column that cannot be simulated is tried on the other side."""
    x = np.asarray(x, float)
    steps = np.array([h if x[i] + h <= upper[i] else -h for i in range(x.size)])
    points = []
    for i in range(x.size):
        xp = x.copy()
        xp[i] += steps[i]
        points.append(xp)
    many = evaluate_many or (lambda xs: [evaluate(z) for z in xs])
    results = many(points)
    cols = []
    for i, ri in enumerate(results):
        hi = steps[i]
        if ri is None:                                   # the other side, then give up
            xp = x.copy()
            xp[i] -= hi
            ri = evaluate(xp)
            hi = -hi
            if ri is None:
                raise RuntimeError(f"no simulation at either side of x[{i}] = {x[i]:.4g}")
        cols.append((np.asarray(ri, float) - r) / hi)
    return np.stack(cols, axis=1)


def _step(J, r, lam, x, lower, upper, max_step):
    A = J.T @ J
    g = J.T @ r
    D = np.diag(np.diag(A)) if lam > 0 else 0.0
    try:
        d = -np.linalg.solve(A + lam * D, g)
    except np.linalg.LinAlgError:
        d = -np.linalg.lstsq(A + lam * D + 1e-12 * np.eye(x.size), g, rcond=None)[0]
    big = float(np.max(np.abs(d)))
    if big > max_step:
        d = d * (max_step / big)
    return np.clip(x + d, lower, upper) - x


def _counted(evaluate_many, zs, n_sims, failed) -> list:
    n_sims[0] += len(zs)
    outs = evaluate_many(zs)
    failed.extend(z.tolist() for z, o in zip(zs, outs) if o is None)
    return [None if o is None else np.asarray(o, float) for o in outs]


def levenberg_marquardt(evaluate, x0, lower, upper, *, h: float = 0.03, xtol: float = 2e-3,
                        max_sims: int = 16, max_step: float = 1.0, lam0: float = 1e-3,
                        fallback=None, ftol: float = 1e-2, evaluate_many=None, J0=None) -> dict:
    """Minimise |evaluate(x)|^2 (module docstring). `evaluate(x)` simulates and returns the
    residual vector, or None when the model cannot be simulated there (a step to such a
    point is rejected; a start there moves halfway to `fallback`, e.g. the parameters'
    defaults, until it simulates). `evaluate_many(points)`: the residuals at several
    points at once (finite-difference columns). `J0`: the Jacobian at x0 if simulated
    before (used when x0 simulates). Returns x, r, J (finite-difference or
    Broyden-updated at x), the history of (x, sse), the
    number of simulations, whether the step fell below xtol, and that last step (below
    xtol: the caller may take it, `polished`)."""
    lower, upper = np.asarray(lower, float), np.asarray(upper, float)
    x = np.clip(np.asarray(x0, float), lower, upper)
    home = x if fallback is None else np.clip(np.asarray(fallback, float), lower, upper)
    n_sims = [0]
    failed = []

    def ev(z):
        n_sims[0] += 1
        out = evaluate(z)
        if out is None:
            failed.append(z.tolist())
        return None if out is None else np.asarray(out, float)

    def ev_many(zs):
        return [ev(z) for z in zs] if evaluate_many is None else _counted(evaluate_many, zs, n_sims, failed)

    def fd(z, rz):
        return fd_jacobian(ev, z, rz, h, lower, upper, ev_many)

    r = ev(x)
    history = []
    while r is None and n_sims[0] < max_sims:       # a start that does not simulate: halfway home
        history.append({"x": x.tolist(), "sse": None, "kind": "failed"})
        x = 0.5 * (x + home)
        r = ev(x)
    if r is None:
        return {"x": x, "r": None, "J": None, "jacobian": None, "history": history, "n_sims": n_sims[0],
                "converged": False, "last_step": None, "xtol": xtol, "failed": failed}
    history.append({"x": x.tolist(), "sse": float(r @ r), "kind": "start"})
    given = J0 is not None and not failed and np.shape(J0) == (r.size, x.size)
    J, j_kind = (np.asarray(J0, float), "given") if given else (fd(x, r), "finite differences")
    j_start = j_kind
    lam, rejected, converged = lam0, 0, False
    reason, last_gain = "budget", math.inf
    while True:
        d = _step(J, r, lam, x, lower, upper, max_step)
        if float(np.max(np.abs(d))) < xtol:
            converged, reason = True, "step below xtol"
            break
        sse = float(r @ r)
        d_gn = _step(J, r, 0.0, x, lower, upper, max_step)          # undamped: what the model promises
        predicted = sse - float(np.sum((r + J @ d_gn) ** 2))
        if predicted < ftol * sse and last_gain < ftol:
            # the linearised model promises less than ftol of what is left and the last
            # accepted step removed less than that too (as MINPACK's ftol): the residual
            # left is what this model cannot explain (far below the ranking's resolution,
            # a penalty of 0.05 per parameter on the share removed)
            reason = "reduction below ftol"
            break
        if n_sims[0] >= max_sims:
            break
        r_new = ev(x + d)
        if r_new is not None:
            # Broyden's update from every simulation, accepted or not
            J = J + np.outer(r_new - r - J @ d, d) / float(d @ d)
            j_kind = "Broyden"
        sse, sse_new = float(r @ r), (float(r_new @ r_new) if r_new is not None else math.inf)
        ok = sse_new < sse
        history.append({"x": (x + d).tolist(), "sse": sse_new if r_new is not None else None,
                        "kind": "accepted" if ok else ("rejected" if r_new is not None else "failed")})
        if ok:
            x, r = x + d, r_new
            lam, rejected = lam / 3.0, 0
            last_gain = (sse - sse_new) / sse
        else:
            lam, rejected = max(4.0 * lam, 1e-2), rejected + 1
            if rejected >= 2 and n_sims[0] + x.size <= max_sims:
                J = fd(x, r)
                j_kind, rejected = "finite differences", 0
    return {"x": x, "r": r, "J": J, "jacobian": j_kind, "history": history, "n_sims": n_sims[0],
            "converged": converged, "stopped": reason, "last_step": d.tolist(), "xtol": xtol,
            "jacobian_start": j_start,
            "failed": failed,
            "polished": x + d if converged else x}


def refine_jacobian(evaluate, x, r, h, lower, upper, evaluate_many=None) -> np.ndarray:
    """A finite-difference Jacobian at the final point (for its covariance)."""
    return fd_jacobian(evaluate, np.asarray(x, float), r, h, np.asarray(lower, float),
                       np.asarray(upper, float), evaluate_many)


def log_bounds(params) -> tuple[np.ndarray, np.ndarray]:
    """Internal (log) bounds of positive parameters (components.params.Param)."""
    return (np.array([math.log(p.lower) for p in params]), np.array([math.log(p.upper) for p in params]))


def training_end(pair, margin: float = 0.02) -> float | None:
    """Where a training-window run may stop (s): after the last training sample when the
    training samples come first (the run-up), else None (the whole run is needed). The
    margin (20 ms) is the largest sensor delay a candidate may have (DELAY's bound): a
    delayed channel still has samples to shift in at the window's end."""
    idx = np.flatnonzero(pair.train)
    if idx.size == 0 or not np.all(pair.train[: idx[-1] + 1]) or idx[-1] >= pair.t.size - 1:
        return None
    return float(pair.t[idx[-1]]) + margin
