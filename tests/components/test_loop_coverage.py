"""Coverage of the loop's calibrated standard errors (issue 18): over repeated synthetic
cases with different seeds, the truth lies within the reported 2-sigma interval in at
least 90 % of them, per effect kind.

Each case draws its truth's parameters and its noise from its seed, writes averaged
cycles from a truth mechanism that differs from the candidate's law (tests/components/
loop_truths.py), fits the library's base model, then fits the candidate jointly with it
as the loop does (`fit_candidate`: the joint fit, the held-out fits, the calibrated
errors of washlab.components.loop.uncertainty) and checks the interval:

| kind | truth (mechanism) | candidate | quantity compared |
|---|---|---|---|
| inertia | a fixture mass on a stiff, damped mount (mode 150 Hz) | inertia, m zddot | the mass |
| play | Coulomb + dashpot behind a gap closed by a contact spring, its end massless, integrated in time | backlash, a play operator ahead of the law | the gap |
| rate | an Eyring grease F_e asinh(v / v_e) beside Coulomb friction | rate_dependence, c abs(v)^q, on Bingham (its dashpot C v) | the rate force C v + c v^q between the campaign's slower and faster peak rates (a difference: the friction absorbs any constant), its error from the joint covariance of C, c_rate, q_rate |
| stiffness | a gas spring pA ((L / (L - z))^gamma - 1) in a damper declared without a spring | missing_stiffness, k z | the stiffness at the rig's zero, pA gamma / L |
| friction | 8 slip contacts with travels spread over a factor 4 (Masing) in a foot with a progressive spring | rubber_friction, one Jenkins element | the total slip force |
| weakening | LuGre friction (Canudas de Wit et al. 1995) integrated in time: one bristle carrying the whole friction, Coulomb level 20-60 N, static/Coulomb 1.15-2, Stribeck speed 2-20 mm/s, bristle stiffness 1e5-2e6 N/m, bristle damping 10-300 N s/m, viscous 150-450 N s/m; a Stribeck campaign (peak rates 2.5-20 mm/s and two fast tests) | lugre, an undamped bristle carrying the excess alone, stepped in space, on Bouc-Wen (a base the fit stage would take; Iwan ties) | the excess Fs - Fc (bristle_force) |

Every truth carries model-form error the base law cannot follow (the contact's
compliance at each reversal, the foot's progressive spring, the grease's shape, the
bristle's damping and its presliding travel that weakens with the speed), so the
intervals must hold more than the noise. `COVERAGE_CASES` (environment) sets the cases
per kind (default 20, the issue's minimum; the measured figures in docs/loop.md are from
20: `python3 test_loop_coverage.py` in this folder prints them).
"""
from __future__ import annotations

import os

import numpy as np
import pytest

from loop_truths import (averaged, distributed_slip, eyring_grease, gap_damper, gas_spring,
                         lugre_friction, mounted_mass, sine)
from washlab.components.fitting.fit import FitOptions, fit_model
from washlab.components.loop.candidate import Candidate, LoopOptions, fit_candidate
from washlab.components.loop.effects import get_effect
from washlab.components.loop.scoring import score_effect

CASES = int(os.environ.get("COVERAGE_CASES", "20"))
N = 128
# (frequency Hz, half stroke m): the paper strut rig's range, six experiments
STRUT = [(2.0, 0.01), (2.0, 0.02), (4.0, 0.008), (7.5, 0.005), (7.5, 0.012), (13.0, 0.006)]
FOOT = [(5.0, 5e-5), (10.0, 1.2e-4), (20.0, 8e-5), (50.0, 5e-5), (100.0, 1.2e-4), (200.0, 8e-5)]
NO_SPRING = {"spring": "none"}
CONTACT = float(os.environ.get("CONTACT", "1e7"))


def _strut_cycles(rng, force, noise, conditions=None):
    cycles, sds = [], {}
    for k, (f, a) in enumerate(STRUT):
        z, zd, dt = sine(a, f, N, phase=0.5)
        c, sd = averaged(f"s{k:02d}", z, force(z, zd, dt, f, a), f, rng, noise=noise,
                         conditions=conditions)
        cycles.append(c)
        sds[c.name] = sd
    return cycles, sds


def _fit(component, model, cycles, sds, effect, estimate):
    """(values, calibrated stderr, uncertainty) of `effect` fitted jointly with `model`."""
    fit = fit_model(component, model, cycles, options=FitOptions(loo=False))
    cand = Candidate(get_effect(effect), 1.0, estimate)
    fit_candidate(component, fit.spec, cand, fit.values, fit.vary, cycles,
                  list(range(len(cycles))), LoopOptions())
    return cand


def inertia_case(seed):
    rng = np.random.default_rng(seed)
    mass, F0, C = rng.uniform(0.1, 0.5), rng.uniform(20, 60), rng.uniform(150, 450)

    def force(z, zd, dt, f, a):
        return (gap_damper(a, f, N, friction=F0, viscous=C, gap=0.0, contact=CONTACT, sub=16,
                           phase=0.5)
                + 2900.0 * z + mounted_mass(z, dt, mass, 150.0, 0.1))
    cycles, sds = _strut_cycles(rng, force, 0.01 * F0)
    c = _fit("strut", "bingham", cycles, sds, "inertia", {"moving_mass": 0.2})
    return c.values["moving_mass"], c.stderr["moving_mass"], mass


def play_case(seed):
    rng = np.random.default_rng(seed)
    gap, F0, C = rng.uniform(0.3e-3, 1.2e-3), rng.uniform(20, 60), rng.uniform(150, 450)

    def force(z, zd, dt, f, a):
        return gap_damper(a, f, N, friction=F0, viscous=C, gap=gap, contact=2e7, sub=16,
                          phase=0.5) + 2900.0 * z
    cycles, sds = _strut_cycles(rng, force, 0.01 * F0)
    c = _fit("strut", "bingham", cycles, sds, "backlash", {"backlash_play": 0.6e-3})
    return c.values["backlash_play"], c.stderr["backlash_play"], gap


def _covariance(cand, names):
    """The calibrated covariance of `names`: calibrated standard errors, the fit's
    correlations (a parameter at a bound, C at 0, included: the covariance keeps it)."""
    unc = cand.uncertainty
    s = np.array([unc.stderr[n] for n in names])
    corr = np.eye(len(names))
    for i, a in enumerate(names):
        for j, b in enumerate(names):
            if i != j:
                corr[i, j] = cand.uncertainty.correlation.get(
                    (a, b), cand.uncertainty.correlation.get((b, a), 0.0))
    return corr * np.outer(s, s)


def rate_case(seed):
    rng = np.random.default_rng(seed)
    Fe, ve, F0 = rng.uniform(20, 60), rng.uniform(0.02, 0.1), rng.uniform(20, 60)

    def force(z, zd, dt, f, a):
        return F0 * np.sign(zd) + eyring_grease(zd, force=Fe, rate=ve) + 2900.0 * z
    cycles, sds = _strut_cycles(rng, force, 0.01 * F0)
    cand = _fit("strut", "bingham", cycles, sds, "rate_dependence",
                {"c_rate": 50.0, "q_rate": 0.5})
    peaks = np.array([2 * np.pi * f * a for f, a in STRUT])
    v1, v2 = np.quantile(peaks, [0.25, 0.75])
    C, c, q = (cand.values[n] for n in ("C", "c_rate", "q_rate"))
    got = C * (v2 - v1) + c * (v2 ** q - v1 ** q)
    grad = np.array([v2 - v1, v2 ** q - v1 ** q,
                     c * (np.log(v2) * v2 ** q - np.log(v1) * v1 ** q)])
    cov = _covariance(cand, ("C", "c_rate", "q_rate"))
    truth = Fe * (np.arcsinh(v2 / ve) - np.arcsinh(v1 / ve))
    return got, float(np.sqrt(grad @ cov @ grad)), truth


def stiffness_case(seed):
    rng = np.random.default_rng(seed)
    pA, L, F0, C = rng.uniform(100, 300), rng.uniform(0.15, 0.3), rng.uniform(20, 60), 200.0

    def force(z, zd, dt, f, a):
        return (gap_damper(a, f, N, friction=F0, viscous=C, gap=0.0, contact=CONTACT, sub=16,
                           phase=0.5) + gas_spring(z, pA=pA, length=L, gamma=1.4))
    cycles, sds = _strut_cycles(rng, force, 0.01 * F0, NO_SPRING)
    c = _fit("strut", "bingham", cycles, sds, "missing_stiffness", {"k_extra": 1000.0})
    return c.values["k_extra"], c.stderr["k_extra"], pA * 1.4 / L


def friction_case(seed):
    rng = np.random.default_rng(seed)
    total, d0 = rng.uniform(3.0, 10.0), rng.uniform(1e-6, 4e-6)
    k1, k3, c = rng.uniform(5e5, 1.5e6), 5e11, 300.0
    travels = d0 * np.geomspace(0.5, 2.0, 8)
    cycles, sds = [], {}
    for j, (f, a) in enumerate(FOOT):
        z, zd, dt = sine(a, f, N, phase=0.5)
        z = z + 2.8e-4
        F = k1 * z + k3 * z ** 3 + c * zd + distributed_slip(z, total=total, travels=travels)
        cyc, sd = averaged(f"f{j:02d}", z, F, f, rng, noise=0.02 * total)
        cycles.append(cyc)
        sds[cyc.name] = sd
    cand = _fit("foot", "foot_linear", cycles, sds, "rubber_friction",
                {"slip_force": 5.0, "slip_travel": 2e-6})
    return cand.values["slip_force"], cand.stderr["slip_force"], total


# (frequency Hz, half stroke m): a Stribeck campaign, four slow experiments whose peak
# rates (2.5, 5, 10, 20 mm/s) double from one to the next over two strokes, and two of
# the paper rig's fast ones (0.25, 0.57 m/s) that set the Coulomb level and the dashpot.
# Wherever the Stribeck speed falls in the truth's range (2-20 mm/s) two or three of the
# slow peak rates lie within 0.5-3 v_s: only there does the friction level show the
# weakening (at 0.25 m/s the rate is below v_s within 0.3-3 phase steps of a reversal)
STRIBECK = [(0.1, 0.004), (0.1, 0.008), (0.4, 0.004), (0.4, 0.008), (2.0, 0.02), (7.5, 0.012)]


def weakening_case(seed):
    rng = np.random.default_rng(seed)
    Fc, ratio = rng.uniform(20, 60), rng.uniform(1.15, 2.0)
    v_s, sigma0, sigma1 = np.exp(rng.uniform(np.log([2e-3, 1e5, 10.0]),
                                             np.log([2e-2, 2e6, 300.0])))
    C = rng.uniform(150, 450)
    cycles = []
    for k, (f, a) in enumerate(STRIBECK):
        z, zd, dt = sine(a, f, N, phase=0.5)
        F = lugre_friction(a, f, N, coulomb=Fc, static=ratio * Fc, stribeck_speed=v_s,
                           stiffness=sigma0, damping=sigma1, viscous=C, phase=0.5) + 2900.0 * z
        cycles.append(averaged(f"w{k:02d}", z, F, f, rng, noise=0.01 * Fc)[0])
    # the base is a law the fit stage would take: the truth's whole friction rises over a
    # presliding travel after each reversal, which Bouc-Wen (n = 1: Dahl's model) follows
    # and Bingham's jump does not (E_M 0.05-0.15 against 0.21-0.42 on seeds 0-5; Iwan
    # within 0.001 of Bouc-Wen at 2-7 times the time). On Bingham the candidate's bristle
    # carries the whole friction instead of the excess (docs/loop.md)
    fit = fit_model("strut", "bouc_wen", cycles, options=FitOptions(loo=False))
    effect, order = get_effect("lugre"), list(range(len(cycles)))
    # the first estimate as the loop takes it: the signature score's best grid point
    score, estimate = score_effect("strut", fit.spec, effect, fit.values, fit.vary, cycles, order)
    cand = Candidate(effect, score, estimate)
    fit_candidate("strut", fit.spec, cand, fit.values, fit.vary, cycles, order, LoopOptions())
    return cand.values["bristle_force"], cand.stderr["bristle_force"], (ratio - 1.0) * Fc


KINDS = {"inertia": inertia_case, "play": play_case, "rate": rate_case,
         "stiffness": stiffness_case, "friction": friction_case,
         "weakening": weakening_case}


def coverage(kind: str, cases: int = CASES) -> tuple[float, list]:
    rows = [KINDS[kind](seed) for seed in range(cases)]
    inside = [s is not None and abs(v - t) <= 2.0 * s for v, s, t in rows]
    return float(np.mean(inside)), rows


@pytest.mark.slow
@pytest.mark.parametrize("kind", list(KINDS))
def test_truth_within_two_standard_errors_in_nine_cases_of_ten(kind):
    share, rows = coverage(kind)
    # every standard error reported: a case without one would count as not covered
    assert all(s is not None and s > 0 for _, s, _ in rows), rows
    assert share >= 0.9, [(round(v, 6), round(s, 6), round(t, 6)) for v, s, t in rows]


if __name__ == "__main__":      # the measurement behind docs/loop.md's coverage figures
    import sys
    import time
    for kind in sys.argv[1:] or KINDS:
        t0 = time.time()
        share, rows = coverage(kind)
        err = np.array([(v - t) / s if s else np.inf for v, s, t in rows])
        rel = np.array([abs(v - t) / abs(t) for v, s, t in rows])
        print(f"{kind}: coverage {100 * share:.0f} % of {len(rows)}; |error|/stderr median "
              f"{np.median(np.abs(err)):.2f}, max {np.max(np.abs(err)):.2f}; relative error "
              f"median {100 * np.median(rel):.2f} %; {time.time() - t0:.0f} s")
