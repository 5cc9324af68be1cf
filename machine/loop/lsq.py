"""Least squares by simulation for a machine candidate of the machine-level loop.

The housing corners (k_c, c_c) are fitted by Levenberg-Marquardt on the simulated model
itself, not through a surrogate: the housing surrogate (washlab.machine.loop.housing)
leaves out the tub's coupling to the housing and reads a simulated corner 4.3x softer
than it is (the truth run of tests/machine/test_loop_machine_effects.py: 45 kN/m read as
10.5 kN/m; the corners move the tub's P_TC motion at 800 rpm from 1.4 to 0.5 mm, which a
housing driven by the base run's foot loads cannot show), so a surrogate-based search
stops where the surrogate's bias puts it.

The residual is the one the loop ranks by: measured - simulated on the training samples,
E_M-weighted (displacements in m, forces times k_d), each channel's offset free (centred).
Parameters are fitted in the candidate's internal coordinates (log k_c, log c_c).

`levenberg_marquardt(evaluate, x0, lower, upper)`:
- the Jacobian by forward differences (step `h` in internal coordinates) at the start,
  Broyden's rank-one update after every further simulation, a fresh finite-difference
  Jacobian after two rejected steps in a row;
- the step (J^T J + lam diag(J^T J)) d = -J^T r, each component limited to `max_step`
  and to the bounds;
- stops when the step falls below `xtol` in every coordinate (converged); when the
  linearised model (Gauss-Newton, undamped) promises to remove less than `ftol` (1 %) of
  the residual left and the last accepted step removed less than that too (MINPACK's
  ftol; a candidate that cannot explain the rest: on the housing run the unbalance
  candidate crept from 0.0586 to 0.0560 over ten simulations; the promise alone stopped
  a far start on a flat stretch of a resonance); or when the simulation budget is spent. The result says which (`stopped`), and `converged`
  only for the first.

`covariance(J, r, n_channels)`: the Gauss-Newton covariance of the internal coordinates,
s^2 tau (J^T J)^-1 with s^2 = r^T r / (n - p) and tau the residual's integrated
autocorrelation time (neighbouring samples of a spin run need not be independent).

Simulations run only over the training window when the training samples come first
(the run-up): about 55 % of a whole run's cost on the effect runs.
"""
from __future__ import annotations

import math

import numpy as np
from washlab.machine.errors import MachineInputError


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


def covariance(J: np.ndarray, r: np.ndarray, n_channels: int) -> tuple[np.ndarray, dict]:
    """Gauss-Newton covariance of the internal coordinates (module docstring)."""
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


def _fd_jacobian(evaluate, x, r, h, lower, upper):
    cols = []
    for i in range(x.size):
        hi = h if x[i] + h <= upper[i] else -h          # step inward at an upper bound
        xp = x.copy()
        xp[i] += hi
        ri = evaluate(xp)
        if ri is None:                                   # the other side, then give up
            xp[i] -= 2 * hi
            ri = evaluate(xp)
            hi = -hi
            if ri is None:
                raise RuntimeError(f"no simulation at either side of x[{i}] = {x[i]:.4g}")
        cols.append((ri - r) / hi)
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


def levenberg_marquardt(evaluate, x0, lower, upper, *, h: float = 0.03, xtol: float = 2e-3,
                        max_sims: int = 16, max_step: float = 1.0, lam0: float = 1e-3,
                        fallback=None, ftol: float = 1e-2) -> dict:
    """Minimise |evaluate(x)|^2 (module docstring). `evaluate(x)` simulates and returns the
    residual vector, or None when the model cannot be simulated there (a step to such a
    point is rejected; a start there moves halfway to `fallback`, e.g. the parameters'
    defaults, until it simulates). Returns x, r, J (finite-difference or Broyden-updated
    at x), the history of (x, sse), the number of simulations, whether the step fell below
    xtol, and that last step (below xtol: the caller may take it, `polished`)."""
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
    J = _fd_jacobian(ev, x, r, h, lower, upper)
    j_kind = "finite differences"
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
                J = _fd_jacobian(ev, x, r, h, lower, upper)
                j_kind, rejected = "finite differences", 0
    return {"x": x, "r": r, "J": J, "jacobian": j_kind, "history": history, "n_sims": n_sims[0],
            "converged": converged, "stopped": reason, "last_step": d.tolist(), "xtol": xtol,
            "failed": failed,
            "polished": x + d if converged else x}


def refine_jacobian(evaluate, x, r, h, lower, upper) -> np.ndarray:
    """A finite-difference Jacobian at the final point (for its covariance)."""
    return _fd_jacobian(evaluate, np.asarray(x, float), r, h, np.asarray(lower, float),
                        np.asarray(upper, float))


def gauss_newton_step(J: np.ndarray, r: np.ndarray) -> np.ndarray:
    """The Gauss-Newton step at (J, r): where the linearised least squares has its minimum."""
    return -np.linalg.lstsq(J, r, rcond=None)[0]


def log_bounds(params) -> tuple[np.ndarray, np.ndarray]:
    """Internal (log) bounds of positive parameters (components.params.Param)."""
    return (np.array([math.log(p.lower) for p in params]), np.array([math.log(p.upper) for p in params]))


def training_end(pair, margin: float = 0.02) -> float | None:
    """Where a training-window run may stop (s): after the last training sample when the
    training samples come first (the run-up), else None (the whole run is needed)."""
    idx = np.flatnonzero(pair.train)
    if idx.size == 0 or not np.all(pair.train[: idx[-1] + 1]) or idx[-1] >= pair.t.size - 1:
        return None
    return float(pair.t[idx[-1]]) + margin


def external_stderr(cand, ctx, x, cov) -> dict:
    """Standard errors of the external parameters from the internal covariance (delta method)."""
    pf = cand.to_external(ctx, x)
    E = []
    for i in range(x.size):
        h = 1e-6 * (1.0 + abs(x[i]))
        xp = x.copy()
        xp[i] += h
        q = cand.to_external(ctx, xp)
        E.append([(q[p.name] - pf[p.name]) / h for p in cand.params])
    E = np.array(E).T
    var = np.diag(E @ cov @ E.T)
    return {p.name: float(math.sqrt(max(v, 0.0))) for p, v in zip(cand.params, var)}


def fit_candidate(ctx, b: dict, options) -> bool:
    """Fit machine candidate b["cand"] by least squares on simulations (module docstring);
    fills b as washlab.machine.loop.space_mapping.fit_machine does (params, signals,
    fit_history) plus stderr_fit (the simulations' Jacobian) and "least_squares" (the
    optimiser's record). False when no simulation of the candidate ran."""

    cand, target, pair = b["cand"], b["target"], ctx.pair
    # training-window runs only when no accepted sensor effect needs the whole grid
    end = training_end(pair) if not ctx.model.sensors else None
    if cand.bounds is not None:
        lower, upper = cand.bounds(ctx)
    else:
        lower = cand.to_internal(ctx, {p.name: p.lower for p in cand.params})
        upper = cand.to_internal(ctx, {p.name: p.upper for p in cand.params})
    home = cand.to_internal(ctx, {p.name: p.default for p in cand.params})
    history = []

    def evaluate(x):
        params = cand.to_external(ctx, x)
        spec_, scenario_ = cand.apply(ctx, params, target)
        try:
            sig = ctx.model.with_sensors(ctx, ctx.simulate(spec_, scenario_, end=end))
        except (MachineInputError, RuntimeError) as exc:
            history.append({"params": params, "training_sse": None, "failed": str(exc)})
            return None
        r = residual_vector(pair, sig, pair.train)
        history.append({"params": params, "training_sse": float(r @ r)})
        return r

    x0 = cand.to_internal(ctx, b["estimate"])
    res = levenberg_marquardt(evaluate, x0, lower, upper, h=options.lsq_h, xtol=options.lsq_xtol,
                              max_sims=options.lsq_max_sims, fallback=home)
    if res["r"] is None:
        b.update(fit_history=history, least_squares=_record(res, None))
        return False
    x = np.clip(res["polished"], lower, upper)
    params = cand.to_external(ctx, x)
    spec_, scenario_ = cand.apply(ctx, params, target)
    try:
        sig = ctx.model.with_sensors(ctx, ctx.simulate(spec_, scenario_))
    except (MachineInputError, RuntimeError):                # the polished step: fall back to x
        x = res["x"]
        params = cand.to_external(ctx, x)
        spec_, scenario_ = cand.apply(ctx, params, target)
        sig = ctx.model.with_sensors(ctx, ctx.simulate(spec_, scenario_))
    r = residual_vector(pair, sig, pair.train)
    history.append({"params": params, "training_sse": float(r @ r), "whole_run": True})
    J = res["J"]
    if options.lsq_final_jacobian:
        J = refine_jacobian(evaluate, x, r, options.lsq_h, lower, upper)
    cov, info = covariance(J, r, len(pair.channels))
    sd = external_stderr(cand, ctx, x, cov)
    b.update(params=params, signals=sig, fit_history=history, stderr_fit=sd,
             least_squares=_record(res, info))
    return True


def _record(res: dict, info: dict | None) -> dict:
    return {"method": "Levenberg-Marquardt on simulations (training window)",
            "converged": bool(res["converged"]), "simulations": int(res["n_sims"]),
            "jacobian": res["jacobian"], "stopped": res.get("stopped"), "xtol_internal": res["xtol"],
            "last_step_internal": res["last_step"], "failed_simulations": len(res["failed"]),
            "covariance": info}
