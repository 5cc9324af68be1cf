"""Identification of component models from averaged cycles (Section 4.2).

`fit_model(component, model, cycles)` minimises Eq. (19), the mean over all experiments of
the normalised RMS force error Eq. (18), jointly over every cycle of a component, with
lmfit within the bounds of the model's parameter table:

1. Global start. The measured force is affine in most parameters once a few are fixed
   (see `starts.py`). For every point of a grid over those few, the bounded linear least
   squares problem is solved exactly (scipy `lsq_linear`); the best points are kept.
   For models without nonlinear parameters this is the answer already.
2. Polish. lmfit's `least_squares` (trust-region reflective) from the best few grid points,
   with a finite-difference Jacobian whose columns are evaluated in one batched call.
3. Eq. (19), not its square. Least squares minimises sum E_j^2; re-weighting each
   experiment by 1 / E_j (iteratively re-weighted least squares) moves the optimum to a
   stationary point of sum E_j = M E_M.
4. Leave-one-experiment-out: each experiment is predicted by a fit to the others (polished
   from the full fit), giving `loo_E_M`, a measure of how well the model generalises.

Parameters: the model's table, the companions' tables (the strut spring for a damper) and
the rig's nuisance parameters; held (`vary=False`) parameters keep their start values.
The raw lmfit results are kept on the returned `ModelFit`.
"""
from __future__ import annotations

import tomllib
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import lmfit
import numpy as np
from scipy.optimize import lsq_linear

from washlab.components.fitting.forward import (COMPONENTS, Component, CycleData, evaluate_law,
                                         get_component, make_groups)
from washlab.components.fitting.measures import (energy_errors, force_error,
                                               mean_force_error)
from washlab.components.errors import ModelInputError
from washlab.components.params import ModelSpec, Param
from washlab.components.registry import get_model
from washlab.data import shipped

RIG_DEFAULTS_TOML = shipped("fit", "rigs.toml")
_BAD = 1e3          # residual (in units of the measured spread) of a non-finite model force


@dataclass
class FitOptions:
    n_starts: int = 3              # grid points polished (best first)
    irls_passes: int = 3           # re-weighting passes towards Eq. (19)
    max_nfev: int = 400            # per polish pass
    loo: bool = True               # leave-one-experiment-out error
    loo_max_nfev: int = 100


@dataclass
class ModelFit:
    """The identified parameters of one model on one component, with its errors."""

    component: str
    spec: ModelSpec
    param_rows: list[tuple[str, str, Param]]      # (owner, name, table row): owner "model",
    values: dict[str, float]                      # a companion model name, or "rig"
    stderr: dict[str, float | None]
    vary: dict[str, bool]
    correlations: dict[str, float]
    E_j: dict[str, float]
    E_E_j: dict[str, float]
    E_M: float
    E_E: float
    loo_E_j: dict[str, float | None]
    loo_E_M: float | None
    nfev: int
    success: bool
    message: str
    model_force: dict[str, np.ndarray]            # per cycle, the fitted model's force
    raw: list[Any] = field(default_factory=list)  # lmfit MinimizerResult of every pass
    starts: list[dict] = field(default_factory=list)   # the best grid points and their E_M
    notes: list[str] = field(default_factory=list)


# ---------------------------------------------------------------- the problem

class Problem:
    """The parameters and the forward model of one model on one component's cycles."""

    def __init__(self, component: Component, spec: ModelSpec, cycles: Sequence[CycleData],
                 start: Mapping[str, float] | None = None):
        if spec.family != component.family:
            raise ModelInputError(f"model '{spec.name}' is a {spec.family} model; component "
                                  f"'{component.name}' identifies {component.family} models")
        if not cycles:
            raise ModelInputError(f"component '{component.name}': no cycles to fit")
        self.component, self.spec, self.cycles = component, spec, list(cycles)
        if spec.extra.get("inputs") == "axis":
            for c in self.cycles:
                axis = str(c.conditions.get("bushing_axis", "")).strip().lower().rstrip("'")
                if axis not in ("x", "y"):
                    raise ModelInputError(f"cycle '{c.name}': condition bushing_axis must be "
                                          f"x' or y' for a bushing fit, got "
                                          f"{c.conditions.get('bushing_axis')!r}")
        self.groups = make_groups(self.cycles)
        rows: list[tuple[str, str, Param]] = [("model", p.name, p) for p in spec.params]
        for cspec in component.companion_specs():
            rows += [(cspec.name, p.name, p) for p in cspec.params]
        rows += [("rig", p.name, p) for p in component.rig_params]
        names = [r[1] for r in rows]
        if len(set(names)) != len(names):
            raise ModelInputError(f"parameter names of {spec.name} and its companions clash")
        self.rows = rows
        self.values = {n: p.default for _, n, p in rows}
        self.values.update(rig_defaults(component.name))
        self.vary = {n: p.vary for _, n, p in rows}
        for name, value in (start or {}).items():
            if name not in self.values:
                raise ModelInputError(f"start value for unknown parameter '{name}'; "
                                      f"parameters: {', '.join(self.values)}")
            self.values[name] = float(value)
        self.linear = tuple(spec.extra.get("linear", ())) + component.linear_extra()
        # per-cycle normalisation of Eq. (18): sqrt(N_j) times the spread of F_exp
        self.norm = np.array([np.sqrt(c.n) * np.std(c.force) for c in self.cycles])
        if np.any(self.norm <= 0):
            bad = [c.name for c, s in zip(self.cycles, self.norm) if s <= 0]
            raise ModelInputError(f"cycle(s) {', '.join(bad)}: constant force, nothing to fit")
        self.weights = np.ones(len(self.cycles))

    # -- evaluation
    def forces(self, batch: Mapping[str, np.ndarray]) -> list[np.ndarray]:
        """Model force per group, (B, M_g, N_g), for batched values (arrays of shape (B,))."""
        out = []
        for g in self.groups:
            with np.errstate(over="ignore", invalid="ignore"):
                f = evaluate_law(self.spec, batch, g) + self.component.extra_force(batch, g)
            out.append(f)
        return out

    def residuals(self, batch: Mapping[str, np.ndarray]) -> np.ndarray:
        """Weighted residuals (B, n_data): sum of squares = sum_j w_j E_j^2."""
        parts = []
        for g, f in zip(self.groups, self.forces(batch)):
            scale = np.sqrt(self.weights[g.index]) / self.norm[g.index]
            r = (f - g.force[None]) * scale[None, :, None]
            parts.append(r.reshape(r.shape[0], -1))
        r = np.concatenate(parts, axis=1)
        return np.where(np.isfinite(r), r, _BAD)

    def batch_of(self, list_of_values: Sequence[Mapping[str, float]]) -> dict[str, np.ndarray]:
        return {n: np.array([v[n] for v in list_of_values], dtype=float) for n in self.values}

    def cycle_forces(self, values: Mapping[str, float]) -> list[np.ndarray]:
        """Model force of every cycle (campaign order) for one parameter set."""
        out: list[np.ndarray | None] = [None] * len(self.cycles)
        for g, f in zip(self.groups, self.forces(self.batch_of([values]))):
            for k, i in enumerate(g.index):
                out[i] = f[0, k]
        return out  # type: ignore[return-value]

    def errors(self, values: Mapping[str, float]) -> np.ndarray:
        """E_j (Eq. 18) of every cycle for one parameter set."""
        return self.errors_batch([values])[0]

    def errors_batch(self, list_of_values: Sequence[Mapping[str, float]]) -> np.ndarray:
        """E_j of every cycle for several parameter sets at once, (B, M); inf where the
        model force is not finite."""
        out = np.empty((len(list_of_values), len(self.cycles)))
        for g, f in zip(self.groups, self.forces(self.batch_of(list_of_values))):
            meas = g.force[None]
            spread = np.sqrt(np.mean((meas - meas.mean(axis=-1, keepdims=True)) ** 2, axis=-1))
            with np.errstate(invalid="ignore", over="ignore"):
                e = np.sqrt(np.mean((f - meas) ** 2, axis=-1)) / spread
            out[:, g.index] = np.where(np.isfinite(e), e, np.inf)
        return out

    def probes(self, names: Sequence[str]) -> np.ndarray:
        """A value per linear parameter at which its effect on the force is measured: the
        magnitude of its widest bound (1 if unbounded). A unit value would not do: the
        foot's k3 (N/m^4) times z^4 at a compression of 0.3 mm is 1e-14 N, below the
        rounding of a force of a hundred newtons, and looked like no effect at all."""
        out = []
        for n in names:
            p = next(p for _, name, p in self.rows if name == n)
            mag = max(abs(p.lower), abs(p.upper))
            out.append(mag if np.isfinite(mag) and mag > 0 else 1.0)
        return np.array(out, dtype=float)

    def scales(self) -> dict[str, float]:
        amps = np.array([0.5 * np.ptp(c.z) for c in self.cycles])
        vmax = np.array([np.max(np.abs(c.v)) for c in self.cycles])
        freq = np.array([1.0 / (c.n * c.dt) for c in self.cycles])
        if np.any(amps <= 0):
            raise ModelInputError("a cycle has no displacement amplitude")
        return {"amp_min": amps.min(), "amp_max": amps.max(), "v_min": vmax.min(),
                "v_max": vmax.max(), "f_min": freq.min(), "f_max": freq.max()}


# ---------------------------------------------------------------- global start

def coarse(problem: Problem, n_max: int = 64) -> Problem:
    """The same problem on cycles decimated to at most `n_max` samples per period: the
    global start of a stateful model ranks its grid points on it (the laws are exact for
    any step along a straight path, so decimation only shortens the path description)."""
    cycles = []
    for c in problem.cycles:
        k = max(1, c.n // n_max)
        cycles.append(CycleData(c.name, c.z[::k], c.force[::k], c.dt * k, c.conditions))
    sub = Problem(problem.component, problem.spec, cycles, problem.values)
    sub.vary = dict(problem.vary)
    return sub


def linear_starts(problem: Problem) -> list[tuple[float, dict[str, float]]]:
    """Grid over the nonlinear parameters, exact bounded linear solve for the rest.
    Returns (E_M, values) sorted best first. A stateful model's grid is ranked on the
    coarse problem, the best few points again on the full one."""
    if problem.spec.stateful and problem.spec.extra.get("grid"):
        ranked = _linear_starts(coarse(problem))
        keep = [v for _, v in ranked[:max(6, len(ranked) // 8)]]
        e_m = problem.errors_batch(keep).mean(axis=1)
        return sorted(zip(e_m.tolist(), keep), key=lambda t: t[0])
    return _linear_starts(problem)


def _linear_starts(problem: Problem) -> list[tuple[float, dict[str, float]]]:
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
        for j in range(len(lin) + 1):
            vals = dict(base)
            for k, name in enumerate(lin):
                vals[name] = probe[k] if k + 1 == j else 0.0
            if derive:
                vals = derive(vals, gp)
            batch_vals.append(vals)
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
            colnorm = np.linalg.norm(cols, axis=0)
            live = colnorm > 0
            theta = np.zeros(len(lin))
            if np.any(live):
                sol = lsq_linear(cols[:, live] / colnorm[live], -const,
                                 bounds=(lo[live] * colnorm[live], hi[live] * colnorm[live]))
                theta[live] = sol.x / colnorm[live]
            values.update({n: float(t * p) for n, t, p in zip(lin, theta, probe)})
            if derive:
                values = derive(values, gp)
        for _, n, p in problem.rows:                 # derived values into their bounds
            values[n] = float(np.clip(values[n], p.lower, p.upper))
        results.append(values)
    e_m = problem.errors_batch(results).mean(axis=1)
    order = np.argsort(e_m, kind="stable")
    return [(float(e_m[i]), results[i]) for i in order]


def unidentifiable(problem: Problem) -> list[str]:
    """Varying linear parameters whose column is zero: the cycles carry no information on
    them (e.g. a bushing stiffness about an axis no cycle turns about)."""
    lin = [n for n in problem.linear if problem.vary[n]]
    probe = problem.probes(lin)
    base = dict(problem.values)
    batch = []
    for j in range(len(lin) + 1):
        v = dict(base)
        for k, name in enumerate(lin):
            v[name] = probe[k] if k + 1 == j else 0.0
        batch.append(v)
    r = problem.residuals(problem.batch_of(batch))
    # exactly no effect: parameter scales differ by many decades, so no relative threshold
    return [n for k, n in enumerate(lin) if np.array_equal(r[k + 1], r[0])]


# ---------------------------------------------------------------- polish

def _fd_step(x: float, lower: float, upper: float) -> float:
    """Forward-difference step: relative to the value, or to the bounds' scale at zero."""
    typical = max(abs(x), 1e-9 * max(abs(lower), abs(upper), 1.0))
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


def _irls(problem: Problem, values: dict[str, float], passes: int, max_nfev: int):
    """Polish passes re-weighting each experiment by 1 / E_j (towards min sum E_j)."""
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


# ---------------------------------------------------------------- the fit

def fit_model(component: str, model: str | ModelSpec, cycles: Sequence[CycleData], *,
              start: Mapping[str, float] | None = None, options: FitOptions | None = None,
              progress: Callable[[str], None] | None = None) -> ModelFit:
    """Identify `model` (a registry name of the component's family, or a spec) from the
    component's cycles; see the module docstring. `start` overrides table defaults (for
    varying parameters only where the model has no global start)."""
    opts = options or FitOptions()
    comp = get_component(component)
    spec = model if isinstance(model, ModelSpec) else get_model(comp.family, model)
    problem = Problem(comp, spec, cycles, start)
    notes = []
    dead = unidentifiable(problem)
    for n in dead:
        problem.vary[n] = False
        notes.append(f"{n}: the cycles do not depend on it; held at {problem.values[n]:.6g}")
    candidates = linear_starts(problem)
    if start:       # an explicit start competes with the grid
        candidates.append((float(np.mean(problem.errors(problem.values))), dict(problem.values)))
        candidates.sort(key=lambda t: t[0])
    starts = [{"E_M": e, **v} for e, v in candidates[:opts.n_starts]]
    n_polish = opts.n_starts if spec.extra.get("grid") else 1
    best, raws, nfev = None, [], 0
    for e0, v0 in candidates[:n_polish]:
        problem.weights = np.ones(len(problem.cycles))
        res, v1 = polish(problem, v0, opts.max_nfev)
        raws.append(res)
        nfev += res.nfev
        e1 = float(np.mean(problem.errors(v1)))
        if best is None or e1 < best[0]:
            best = (e1, v1)
    values, more, n_more = _irls(problem, best[1], opts.irls_passes, opts.max_nfev)
    raws += more
    nfev += n_more
    final = raws[-1]
    forces = problem.cycle_forces(values)
    e_j = problem.errors(values)
    ee_j = energy_errors([c.z for c in problem.cycles], forces, [c.force for c in problem.cycles])
    loo_e, loo_m = _leave_one_out(problem, values, opts, notes) if opts.loo else ({}, None)
    stderr = {n: (None if final.params[n].stderr is None or not np.isfinite(final.params[n].stderr)
                  or not problem.vary[n] else float(final.params[n].stderr))
              for n in values}
    correl = {}
    var_names = [n for n in values if problem.vary[n]]
    for i, a in enumerate(var_names):
        for b in var_names[i + 1:]:
            c = (final.params[a].correl or {}).get(b)
            if c is not None and np.isfinite(c):
                correl[f"{a}|{b}"] = float(c)
    finite_ee = [x for x in ee_j if np.isfinite(x)]
    return ModelFit(
        component=comp.name, spec=spec, param_rows=problem.rows, values=values,
        stderr=stderr, vary=dict(problem.vary), correlations=correl,
        E_j={c.name: float(e) for c, e in zip(problem.cycles, e_j)},
        E_E_j={c.name: float(e) for c, e in zip(problem.cycles, ee_j)},
        E_M=mean_force_error(e_j), E_E=float(np.mean(finite_ee)) if finite_ee else float("nan"),
        loo_E_j=loo_e, loo_E_M=loo_m, nfev=int(nfev), success=bool(final.success),
        message=str(final.message), model_force={c.name: f for c, f in zip(problem.cycles, forces)},
        raw=raws, starts=starts, notes=notes)


def _leave_one_out(problem: Problem, values: dict[str, float], opts: FitOptions,
                   notes: list[str]) -> tuple[dict[str, float | None], float | None]:
    cycles = problem.cycles
    full_weights = problem.weights.copy()
    if len(cycles) < 3:
        notes.append("leave-one-out error needs at least 3 experiments")
        return {c.name: None for c in cycles}, None
    out: dict[str, float | None] = {}
    for j, held_out in enumerate(cycles):
        rest = cycles[:j] + cycles[j + 1:]
        sub = Problem(problem.component, problem.spec, rest, values)
        sub.vary = dict(problem.vary)
        lost = [n for n in unidentifiable(sub)]
        if lost:
            # without this cycle a parameter has no support: no honest prediction
            out[held_out.name] = None
            continue
        # one pass with the full fit's Eq. (19) weights: the re-weighting has converged
        sub.weights = np.delete(full_weights, j)
        _, v = polish(sub, dict(values), opts.loo_max_nfev, tr_solver="lsmr")
        check = Problem(problem.component, problem.spec, [held_out], v)
        out[held_out.name] = float(force_error(check.cycle_forces(v)[0], held_out.force))
    got = [e for e in out.values() if e is not None]
    return out, (float(np.mean(got)) if got else None)


def rig_defaults(component: str, path: Path = RIG_DEFAULTS_TOML) -> dict[str, float]:
    """Values of rig parameters recorded as assumptions in data/fit/rigs.toml (SI)."""
    if not path.exists():
        return {}
    doc = tomllib.loads(path.read_text(encoding="utf-8"))
    section = doc.get(component, {})
    names = {p.name for p in COMPONENTS[component].rig_params}
    unknown = sorted(set(section) - names)
    if unknown:
        raise ModelInputError(f"{path}: [{component}] has unknown rig parameter(s) "
                              f"{', '.join(unknown)}; known: {', '.join(sorted(names))}")
    return {k: float(v["value"]) for k, v in section.items()}
