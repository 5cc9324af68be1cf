"""The local part of a fit: lmfit least squares from a start, re-weighted towards Eq. (19).

- `polish`: one lmfit `least_squares` pass (trust-region reflective) within the bounds of
  the problem's parameter table, with a forward-difference Jacobian whose columns are
  evaluated in one batched call of the forward model.
- `irls`: least squares minimises sum E_j^2; re-weighting each experiment by 1 / E_j
  (iteratively re-weighted least squares) moves the optimum to a stationary point of
  sum E_j = M E_M, the paper's Eq. (19).
"""
from __future__ import annotations

import warnings
from collections.abc import Mapping

import lmfit
import numpy as np

from washlab.components.errors import ModelInputError
from washlab.components.fitting.problem import Problem


def _fd_step(x: float, lower: float, upper: float) -> float:
    """Forward-difference step: relative to the value, or at zero to the scale of the
    bounds (which scale with the data), 1 only for a parameter without finite ones."""
    finite = [abs(b) for b in (lower, upper) if np.isfinite(b) and b != 0]
    typical = max(abs(x), 1e-9 * (max(finite) if finite else 1.0))
    return 1.5e-8 * typical


def polish(problem: Problem, values: Mapping[str, float], max_nfev: int,
           tr_solver: str = "exact"):
    """One lmfit least_squares pass from `values`; returns (MinimizerResult, values).
    tr_solver "exact" (SVD per iteration, robust) or "lsmr" (iterative, for short
    polishes from a good start: much cheaper where threaded BLAS is oversubscribed)."""
    params = lmfit.Parameters()
    for _, n, p in problem.rows:
        params.add(n, value=float(np.clip(values[n], p.lower, p.upper)), min=p.lower,
                   max=p.upper, vary=problem.vary[n])
    reparam, rederive = problem.spec.extra.get("reparam") or (None, None)
    if reparam is not None:
        pseudo, exprs = reparam(values, problem.scales())
        for n, (v, lo, hi) in pseudo.items():
            params.add(n, value=v, min=lo, max=hi, vary=True)
        for n, expr in exprs.items():
            if problem.vary[n]:
                params[n].set(expr=expr)
    var_names = [n for n in params if params[n].vary]
    if not var_names:
        raise ModelInputError(f"model '{problem.spec.name}': no parameter left to fit")

    def current(pars):
        return {n: pars[n].value for n in pars}

    def fcn(pars):
        return problem.residuals(problem.batch_of([current(pars)]))[0]

    def jac(pars):
        base = current(pars)
        batch, steps = [base], []
        for n in var_names:
            h = _fd_step(base[n], pars[n].min, pars[n].max)
            if base[n] + h > pars[n].max:
                h = -h
            v = dict(base)
            v[n] = base[n] + h
            batch.append(rederive(v) if rederive is not None else v)
            steps.append(h)
        r = problem.residuals(problem.batch_of(batch))
        return ((r[1:] - r[0]) / np.array(steps)[:, None]).T

    mini = lmfit.Minimizer(fcn, params)
    # a nearly singular curvature (e.g. traded Iwan elements) makes lmfit take the square
    # root of a negative variance; those standard errors come out NaN and are reported null
    with np.errstate(invalid="ignore"), warnings.catch_warnings():
        warnings.filterwarnings("ignore", "invalid value encountered in sqrt", RuntimeWarning)
        res = mini.minimize(method="least_squares", jac=jac, x_scale="jac", max_nfev=max_nfev,
                            tr_solver=tr_solver)
    return res, {n: float(res.params[n].value) for n in problem.values}


def irls(problem: Problem, values: dict[str, float], passes: int, max_nfev: int):
    """Polish passes re-weighting each experiment by 1 / E_j (towards min sum E_j).
    Returns (values, the MinimizerResult of every pass, their function evaluations);
    `problem.weights` is left at the last pass's weights."""
    raws, nfev = [], 0
    for k in range(passes):
        e = problem.errors(values)
        problem.weights = (np.ones_like(e) if k == 0
                           else np.mean(e) / np.maximum(e, 1e-9 * np.mean(e) + 1e-300))
        res, new = polish(problem, values, max_nfev)
        raws.append(res)
        nfev += res.nfev
        if np.mean(problem.errors(new)) <= np.mean(problem.errors(values)) + 1e-12 or k == 0:
            values = new
        if k > 0 and abs(np.mean(problem.errors(values)) - np.mean(e)) < 1e-5 * np.mean(e):
            break
    return values, raws, nfev
