"""The global start of a fit: a grid over the nonlinear parameters, the rest solved exactly.

The measured force is affine in most parameters once a few are fixed (the grids and the
`derive` functions of `starts.py`, named in each model's spec). For every point of the
grid the bounded linear least squares problem in the varying linear parameters is solved
exactly (scipy `lsq_linear`), and the points are ranked by E_M (Eq. 19). For a model
without nonlinear parameters the best point is the answer already; otherwise the fit
(`fit.py`) polishes the best few, and the loop (`washlab.components.loop.candidate`)
lets the best compete with its estimate.
"""
from __future__ import annotations

from collections.abc import Callable

import numpy as np
from scipy.optimize import lsq_linear

from washlab.components.fitting.forward import CycleData
from washlab.components.fitting.problem import Problem, probe_batch


def bounded_lsq(A: np.ndarray, b: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """theta minimising |A theta - b| within lo <= theta <= hi, solved on the columns
    normalised to unit length (their scales differ by many decades); a zero column's
    parameter stays 0."""
    if A.shape[1] == 0:
        return np.zeros(0)
    norm = np.linalg.norm(A, axis=0)
    live = norm > 0
    theta = np.zeros(A.shape[1])
    if np.any(live):
        sol = lsq_linear(A[:, live] / norm[live], b, bounds=(lo[live] * norm[live],
                                                               hi[live] * norm[live]))
        theta[live] = sol.x / norm[live]
    return theta


def coarse(problem: Problem, n_max: int = 64) -> Problem:
    """The same problem on cycles decimated to at most `n_max` samples per period: the
    global start of a stateful model ranks its grid points on it (the laws are exact for
    any step along a straight path, so decimation only shortens the path description)."""
    cycles = []
    for c in problem.cycles:
        k = max(1, c.n // n_max)
        cycles.append(CycleData(c.name, c.z[::k], c.force[::k], c.dt * k, c.conditions))
    sub = Problem(problem.component, problem.spec, cycles, problem.values,
                  scales=problem.scales())
    sub.vary = dict(problem.vary)
    return sub


def linear_starts(problem: Problem) -> list[tuple[float, dict[str, float]]]:
    """Grid over the nonlinear parameters, exact bounded linear solve for the rest.
    Returns (E_M, values) sorted best first. A stateful model's grid is ranked on the
    coarse problem, the best few points again on the full one."""
    if problem.spec.stateful and problem.spec.extra.get("grid"):
        ranked = grid_starts(coarse(problem))
        keep = [v for _, v in ranked[:max(6, len(ranked) // 8)]]
        e_m = problem.errors_batch(keep).mean(axis=1)
        return sorted(zip(e_m.tolist(), keep), key=lambda t: t[0])
    return grid_starts(problem)


def grid_starts(problem: Problem) -> list[tuple[float, dict[str, float]]]:
    """Every point of the model's grid with its varying linear parameters solved on
    `problem` itself (no coarse ranking: a problem whose forces are not its spec's law
    alone, as the loop's augmented one, cannot be rebuilt on decimated cycles), as
    (E_M, values) best first."""
    spec = problem.spec
    grid_fn: Callable | None = spec.extra.get("grid")
    derive: Callable | None = spec.extra.get("derive")
    held = {n: v for n, v in problem.values.items() if not problem.vary[n]}
    grid = grid_fn(problem.scales(), held) if grid_fn else [{}]
    grid = [gp for gp in grid if all(problem.vary.get(k, True) for k in gp)] or [{}]
    lin = [n for n in problem.linear if problem.vary[n]]
    bounds = {n: (p.lower, p.upper) for _, n, p in problem.rows}
    probe = problem.probes(lin)
    # batch: per grid point, the constant part (all varying linear = 0), then one column
    # per linear parameter at its probe value
    batch_vals = []
    for gp in grid:
        base = dict(problem.values)
        base.update({k: v for k, v in gp.items() if not k.startswith("_")})
        for vals in probe_batch(base, lin, probe):
            batch_vals.append(derive(vals, gp) if derive else vals)
    r = problem.residuals(problem.batch_of(batch_vals))
    r = r.reshape(len(grid), len(lin) + 1, -1)
    results = []
    lo = np.array([bounds[n][0] for n in lin]) / probe
    hi = np.array([bounds[n][1] for n in lin]) / probe
    for gi, gp in enumerate(grid):
        const, cols = r[gi, 0], (r[gi, 1:] - r[gi, 0]).T       # residual = const + cols @ theta
        values = dict(problem.values)
        values.update({k: v for k, v in gp.items() if not k.startswith("_")})
        if lin:
            theta = bounded_lsq(cols, -const, lo, hi)
            values.update({n: float(t * p) for n, t, p in zip(lin, theta, probe)})
            if derive:
                values = derive(values, gp)
        for _, n, p in problem.rows:                 # derived values into their bounds
            values[n] = float(np.clip(values[n], p.lower, p.upper))
        results.append(values)
    e_m = problem.errors_batch(results).mean(axis=1)
    order = np.argsort(e_m, kind="stable")
    return [(float(e_m[i]), results[i]) for i in order]
