"""Calibrated standard errors of a loop fit (issue 18): what the least-squares fit alone
does not see.

The standard error lmfit reports is the Gauss-Newton one, s^2 (J^T J)^-1: it assumes the
residual is independent noise. The loop's residual is not. An averaged cycle's residual
is mostly model-form error (what neither the base law nor the effect describes), smooth
over the phase, and it differs from experiment to experiment, so a parameter fitted to
one set of experiments moves when another set is taken. `calibrated_errors` therefore
combines

- the Gauss-Newton covariance inflated by the residual's integrated autocorrelation time
  over the phase (`autocorrelation_time`: the number of neighbouring phase points that
  carry one independent value), the within-experiment part;
- the between-experiment part: the larger of the leave-one-experiment-out jackknife
  covariance ((M-1)/M sum_j (theta_(j) - theta_bar)(theta_(j) - theta_bar)^T, from the
  held-out fits the loop makes anyway) and the cluster sandwich with the experiments as
  clusters (B^-1 sum_j s_j s_j^T B^-1 M/(M-1), s_j = J_j^T r_j: how hard each experiment
  pulls on the parameters at the fit). Both rest on M experiments, i.e. on M-1 degrees
  of freedom, so this part is multiplied by (t_{M-1} / z)^2 at the two-sided 2-sigma
  level (t the Student quantile): +-2 standard errors is then the interval that has the
  2-sigma coverage with so few experiments, instead of one that covers 86 % at M = 4.

The reported standard error is the square root of the larger of the two parts, per
parameter; correlations come from the Gauss-Newton covariance (the problem's structure).
Coverage measured over repeated synthetic cases whose truths are other mechanisms than
the candidates' laws: docs/loop.md, tests/components/test_loop_coverage.py.
"""
from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.stats import norm, t as student_t

from washlab.components.fitting.global_start import bounded_lsq
from washlab.components.fitting.problem import Problem

# two-sided level of "2 sigma" under a normal law (95.45 %): the small-sample factor makes
# +-2 standard errors the Student interval of that level
TWO_SIGMA = 2.0 * norm.cdf(2.0) - 1.0
# relative finite-difference step of the covariance's Jacobian (central differences), the
# first of up to four tried (x 10 each, see `jacobian`): small against any curvature of the
# fit, large against the rounding of a force of many newtons
JACOBIAN_STEP = 1e-4
# a parameter this close to a bound (share of its value's magnitude or the bound's) is
# listed as at its bound (`Uncertainty.at_bound`), and its Jacobian column is one-sided.
# It stays in the covariance: a fit that rests on a bound has not determined its trade-off
# with the other parameters (a power-law rate term pushing a Coulomb friction to 0 that is
# 20-60 N in truth); holding it there claimed it had, and the intervals of the rate force
# covered the truth in 65 % of 20 cases instead of 100 % (docs/notes/loop-component.md)
AT_BOUND = 1e-6


@dataclass
class Uncertainty:
    """Calibrated standard errors of the varying parameters and their parts."""

    stderr: dict[str, float | None]
    within: dict[str, float | None]                  # noise and model-form, per experiment
    between: dict[str, float | None]                 # jackknife / cluster, t-corrected
    correlation: dict[tuple[str, str], float] = field(default_factory=dict)
    tau: float = 1.0                                 # residual autocorrelation time, points
    experiments: int = 0
    at_bound: list[str] = field(default_factory=list)   # at a bound (still in the covariance)
    units: dict[str, str] = field(default_factory=dict)


def autocorrelation_time(residual: np.ndarray) -> float:
    """Integrated autocorrelation time of one periodic residual, in samples:
    1 + 2 sum_l rho(l) over the initial positive sequence of its circular
    autocorrelation (1 for white noise; the width of the features of a smooth one)."""
    r = np.asarray(residual, dtype=float) - np.mean(residual)
    e = float(r @ r)
    if e <= 0 or r.size < 4:
        return 1.0
    spec = np.fft.rfft(r)
    rho = np.fft.irfft(np.abs(spec) ** 2, r.size)[: r.size // 2] / e
    tau = 1.0
    for x in rho[1:]:
        if x <= 0:
            break
        tau += 2.0 * x
    return float(min(tau, r.size / 2))


def jacobian(problem: Problem, values: Mapping[str, float], names: Sequence[str]
             ) -> tuple[np.ndarray, np.ndarray]:
    """(J, r): the weighted residual vector at `values` and its derivatives by `names`
    (central differences). A column that comes out exactly zero is taken again with a
    step ten times larger, up to a tenth of the value: a play ahead of a rate law moves
    the force only where a grid point changes side, and its slope is the secant over
    such changes. A column still zero is left zero (the parameter is not identified)."""
    bounds = {n: (p.lower, p.upper) for _, n, p in problem.rows}
    r0 = problem.residuals(problem.batch_of([dict(values)]))[0]
    cols = []
    for n in names:
        x = float(values[n])
        lo, hi = bounds[n]
        scale = max(abs(x), 1e-6 * max(abs(lo) if np.isfinite(lo) else 0.0,
                                       abs(hi) if np.isfinite(hi) else 0.0, 1e-300))
        col = np.zeros(r0.size)
        for step in JACOBIAN_STEP * 10.0 ** np.arange(4):
            h = step * scale
            up, down = dict(values), dict(values)
            up[n], down[n] = min(x + h, hi), max(x - h, lo)
            if not up[n] > down[n]:
                break
            r = problem.residuals(problem.batch_of([up, down]))
            col = (r[0] - r[1]) / (up[n] - down[n])
            if np.any(col != 0):
                break
        cols.append(col)
    return (np.stack(cols, axis=1) if cols else np.zeros((r0.size, 0))), r0


def _inverse(B: np.ndarray) -> np.ndarray:
    """Pseudo-inverse of a normal matrix, its columns scaled to unit diagonal first (the
    parameters span decades of units)."""
    d = np.sqrt(np.maximum(np.diag(B), 1e-300))
    return np.linalg.pinv(B / np.outer(d, d), rcond=1e-12) / np.outer(d, d)


def _segments(problem: Problem) -> list[slice]:
    """Where each cycle's points lie in the residual vector (group order)."""
    out, start = [None] * len(problem.cycles), 0
    for g in problem.groups:
        n = g.z.shape[1]
        for i in g.index:
            out[i] = slice(start, start + n)
            start += n
    return out  # type: ignore[return-value]


def spectral_parts(J, r, segs, Binv):
    """(noise variance, coherent model-form variance) per parameter: the residual of each
    cycle read as a stationary periodic process with its own power spectrum, split into a
    white floor (the median power of the upper half of the spectrum) independent from
    experiment to experiment, and the rest (model-form error), whose contributions to the
    parameters add coherently over the experiments."""
    p = J.shape[1]
    noise_meat = np.zeros((p, p))
    mf_sd = np.zeros(p)
    for sl in segs:
        rj, Jj = r[sl], J[sl]
        n = rj.size
        R = np.fft.fft(rj)
        P = np.abs(R) ** 2 / n                     # circular autocovariance's spectrum
        half = P[1:n // 2]
        floor = float(np.median(half[half.size // 2:])) if half.size >= 4 else float(np.mean(P))
        Jh = np.fft.fft(Jj, axis=0)
        noise_meat += floor * (Jj.T @ Jj)
        mf = np.maximum(P - floor, 0.0)
        meat = np.real(np.conj(Jh).T @ (mf[:, None] * Jh)) / n
        mf_sd += np.sqrt(np.maximum(np.diag(Binv @ meat @ Binv), 0.0))
    return np.maximum(np.diag(Binv @ noise_meat @ Binv), 0.0), mf_sd ** 2


def small_sample_factor(m: int) -> float:
    """(t_{m-1} / z)^2 at the 2-sigma level: the variance factor that makes +-2 standard
    errors of an estimate resting on m experiments cover as often as 2 sigma should."""
    if m < 2:
        return float("inf")
    q = 0.5 + TWO_SIGMA / 2.0
    return float((student_t.ppf(q, m - 1) / norm.ppf(q)) ** 2)


def profile(problem: Problem, values: Mapping[str, float], name: str,
            trials: np.ndarray) -> tuple[np.ndarray, list[dict[str, float]]]:
    """(sum of squares, values) at each trial value of `name`, the problem's free linear
    parameters solved afresh at each (bounded least squares, within their table's
    bounds).

    The solve is one Gauss-Newton step on columns measured over each parameter's probe:
    exact for a truly linear term (a dashpot, a spring), not for one linear only
    piecewise (an Iwan slider's F_fk, linear while its element slips and inert once it
    sticks: a probe of its bound's size sticks every element and the column is wrong).
    So each solved point's sum of squares is evaluated, not predicted, and where the solve
    does worse than the trial value with the linear parameters held, the held point is
    returned: the sum of squares is always that of the values returned."""
    lin = [n for n in problem.linear if problem.vary.get(n) and n != name]
    bounds = {n: (float(p.lower), float(p.upper)) for _, n, p in problem.rows}
    probe = problem.probes(lin) if lin else np.zeros(0)
    batch = []
    for t in trials:
        v = dict(values, **{name: float(t)})
        batch.append(v)
        batch += [dict(v, **{n: v[n] + h}) for n, h in zip(lin, probe)]
    r = problem.residuals(problem.batch_of(batch)).reshape(len(trials), len(lin) + 1, -1)
    held = [dict(values, **{name: float(t)}) for t in trials]
    ss = np.array([float(r[k, 0] @ r[k, 0]) for k in range(len(trials))])
    if not lin:
        return ss, held
    solved = []
    for k, v in enumerate(held):
        cols = ((r[k, 1:] - r[k, 0]) / probe[:, None]).T
        theta = bounded_lsq(cols, -r[k, 0], np.array([bounds[n][0] - v[n] for n in lin]),
                            np.array([bounds[n][1] - v[n] for n in lin]))
        solved.append(dict(v, **{n: v[n] + float(d) for n, d in zip(lin, theta)}))
    rs = problem.residuals(problem.batch_of(solved))
    ss_solved = np.einsum("ij,ij->i", rs, rs)
    better = np.isfinite(ss_solved) & (ss_solved < ss)
    out = [s if b else h for s, h, b in zip(solved, held, better)]
    return np.where(better, ss_solved, ss), out


def profile_error(problem: Problem, values: Mapping[str, float], name: str,
                  level: float) -> float | None:
    """Half the extent of the values of `name` (about the fitted one, within a factor
    PROFILE_SPAN either way) at which the profile's sum of squares rises by no more than
    `level` above its least: a likelihood interval, which for a force that moves by steps
    (a play ahead of a rate law) holds the whole plateau the fit cannot tell apart. Where
    even the neighbouring points rise beyond `level`, the crossing is read off the
    parabola through the three. None if the parameter is not positive."""
    x = float(values[name])
    if not x > 0:
        return None
    lo, hi = next((float(p.lower), float(p.upper)) for _, n, p in problem.rows if n == name)
    trials = np.unique(np.append(np.geomspace(max(x / PROFILE_SPAN, lo, 1e-300),
                                              min(x * PROFILE_SPAN, hi), PROFILE_POINTS), x))
    ss, _ = profile(problem, values, name, trials)
    i0 = int(np.argmin(np.abs(trials - x)))
    ok = ss - min(ss[i0], ss.min()) <= level
    a = b = i0
    while a > 0 and ok[a - 1]:
        a -= 1
    while b < trials.size - 1 and ok[b + 1]:
        b += 1
    if b > a:
        return 0.5 * float(trials[b] - trials[a])
    if 0 < i0 < trials.size - 1:
        c2 = np.polyfit(trials[i0 - 1:i0 + 2], ss[i0 - 1:i0 + 2], 2)[0]
        if c2 > 0:
            return float(np.sqrt(level / c2))
    return 0.5 * float(np.diff(trials[max(i0 - 1, 0):i0 + 2]).mean())


# the profile's scan: a factor 2 either way on 81 log-spaced points (0.9 % apart)
PROFILE_SPAN, PROFILE_POINTS = 2.0, 81


def calibrated_errors(problem: Problem, values: Mapping[str, float],
                      loo_values: Mapping[str, Mapping[str, float]] | None = None,
                      stepwise: Sequence[str] = ()) -> Uncertainty:
    """See the module docstring. `problem` carries the fit's weights (Eq. 19 passes);
    `loo_values` the leave-one-experiment-out fits' values by the experiment left out;
    `stepwise` the parameters the force moves by steps only (their within-experiment part
    is the profile's, `profile_error`)."""
    bounds = {n: (p.lower, p.upper) for _, n, p in problem.rows}
    free = [n for n, v in problem.vary.items() if v]
    at_bound = []
    for n in free:
        lo, hi = bounds[n]
        tol = AT_BOUND * max(abs(values[n]), abs(lo) if np.isfinite(lo) else 0.0,
                             abs(hi) if np.isfinite(hi) else 0.0, 1e-300)
        if min(values[n] - lo, hi - values[n]) <= tol:
            at_bound.append(n)
    smooth = [n for n in free if n not in stepwise]
    J, r = jacobian(problem, values, smooth)
    blind = [n for k, n in enumerate(smooth) if not np.any(J[:, k])]
    if blind:                    # no slope at all: not identified, no standard error
        keep = [k for k, n in enumerate(smooth) if n not in blind]
        J, smooth = J[:, keep], [smooth[k] for k in keep]
    n_pts, p = J.shape
    Binv = _inverse(J.T @ J)
    segs = _segments(problem)
    taus = [autocorrelation_time(r[s]) for s in segs]
    energy = np.array([float(r[s] @ r[s]) for s in segs])
    tau = float(np.sum(energy * taus) / max(np.sum(energy), 1e-300))
    s2 = float(r @ r) / max(n_pts - p, 1)
    m = len(problem.cycles)
    v_noise, v_mf = spectral_parts(J, r, segs, Binv)
    # the spectral sandwich projects the fit's residual on the Jacobian's columns, and at
    # a least-squares optimum the residual is orthogonal to them: the model-form error
    # along the parameters' own directions has been absorbed into the values (the bias)
    # and is the one part the sandwich cannot see. The residual's level over its
    # effective number of points (n / tau) does not rest on that projection: the
    # Gauss-Newton covariance inflated by tau bounds the within part from below. Measured
    # (docs/notes/loop-component.md): a foot's unmodelled cubic spring biases the slip
    # force by 0.04-0.16 N, which the sandwich's 0.05-0.08 N missed and s^2 tau (J^T J)^-1
    # (0.21-0.24 N, tau 17-20 points of 128) covers
    within = dict(zip(smooth, np.maximum(v_noise + v_mf, s2 * tau * np.diag(Binv))))
    for n in stepwise:
        if n in free:
            prof = profile_error(problem, values, n, s2 * tau)
            within[n] = np.inf if prof is None else prof ** 2
    names = smooth + [n for n in stepwise if n in free]
    between = dict.fromkeys(names, 0.0)
    if m >= 2 and p:
        S = np.stack([J[s].T @ r[s] for s in segs])
        between.update(zip(smooth, np.diag(Binv @ (S.T @ S) @ Binv) * m / (m - 1)))
    if loo_values and len(loo_values) >= 2:
        th = np.array([[float(v[n]) for n in names] for v in loo_values.values()])
        jack = (len(th) - 1) / len(th) * np.sum((th - th.mean(axis=0)) ** 2, axis=0)
        between = {n: max(between[n], float(j)) for n, j in zip(names, jack)}
    factor = small_sample_factor(m)
    between = {n: b * factor for n, b in between.items()}
    d = np.sqrt(np.maximum(np.diag(Binv), 1e-300))
    corr = Binv / np.outer(d, d)

    def named(x):
        return {n: (float(np.sqrt(v)) if np.isfinite(v) and v >= 0 else None)
                for n, v in x.items()}
    out = Uncertainty(named({n: max(within[n], between[n]) for n in names}), named(within),
                      named(between), {}, tau, m, at_bound,
                      {n: p.unit for _, n, p in problem.rows})
    for i, a in enumerate(smooth):
        for j in range(i + 1, p):
            if np.isfinite(corr[i, j]):
                out.correlation[(a, smooth[j])] = float(np.clip(corr[i, j], -1.0, 1.0))
    for n in blind:
        out.stderr[n] = out.within[n] = out.between[n] = None
    return out
