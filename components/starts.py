"""Global starting points for the fits: grids over the parameters a model is nonlinear in.

Every model here is affine in most of its parameters once a few others are fixed (the
arctan sharpness B, the haversine saturation v_sat, the Bouc-Wen rates beta and gamma, the
Iwan slip displacements F_fk / k_k, the Maxwell relaxation time c1 / k4). The fitter
(`washlab.components.fitting.fit`) scans a grid over those, solves the bounded linear least
squares problem for the rest at each grid point, and polishes the best few points with
lmfit. This finds the global minimum of multi-modal problems (Iwan, Bouc-Wen) without a
costly stochastic search.

A grid function takes the data scales of the campaign (`amp_min`, `amp_max`: smallest and
largest half stroke, m; `v_min`, `v_max`: smallest and largest peak rate, m/s; `f_min`,
`f_max`: Hz) and the held values, and returns a list of dicts: values of nonlinear
parameters, or of pseudo-parameters (names starting with "_") that a `derive` function
turns into model parameters once the linear ones are known.
"""
from __future__ import annotations

import itertools
from collections.abc import Mapping

import numpy as np


def _logspace(lo: float, hi: float, num: int) -> np.ndarray:
    return np.logspace(np.log10(lo), np.log10(hi), num)


def arctan_grid(scales: Mapping[str, float], held: Mapping[str, float]) -> list[dict]:
    """B (s/m) from well below 1/v_max to well above 1/v_min."""
    return [{"B": b} for b in _logspace(0.3 / scales["v_max"], 300.0 / scales["v_min"], 30)]


def haversine_grid(scales: Mapping[str, float], held: Mapping[str, float]) -> list[dict]:
    """v_sat (m/s) from far below the smallest peak rate up to the largest."""
    return [{"v_sat": v} for v in _logspace(scales["v_min"] / 300.0, scales["v_max"], 30)]


def bouc_wen_grid(scales: Mapping[str, float], held: Mapping[str, float]) -> list[dict]:
    """(beta, gamma) through the loading rate u = beta + gamma (the hysteretic variable
    approaches A / u over a displacement of order A / u, set from the strokes) and the
    ratio r = (beta - gamma) / (beta + gamma) of unloading to loading rate."""
    A = float(held.get("A", 1.0))
    out = []
    for g, r in itertools.product(_logspace(0.3 / scales["amp_max"],
                                            300.0 / scales["amp_min"], 12),
                                  (0.5, 1.0, 1.7, 3.0)):
        u = A * g
        out.append({"beta": u * (1.0 + r) / 2.0, "gamma": u * (1.0 - r) / 2.0})
    return out


def iwan_grid(n: int):
    """Slip displacements delta_k = F_fk / k_k, log-spaced below the smallest stroke
    (see `iwan_reparam`), several spans."""

    def grid(scales: Mapping[str, float], held: Mapping[str, float]) -> list[dict]:
        out = []
        for lo, hi in itertools.product((1e-4, 1e-3, 1e-2), (0.1, 0.3, 1.0)):
            deltas = _logspace(lo * scales["amp_min"], hi * scales["amp_min"], n)
            out.append({f"_delta_{k + 1}": d for k, d in enumerate(deltas)})
        return out

    return grid


def iwan_derive(n: int):
    """k_k = F_fk / delta_k (an element without friction force carries nothing)."""

    def derive(values: dict, grid_point: Mapping[str, float]) -> dict:
        for k in range(1, n + 1):
            values[f"k_{k}"] = values[f"F_f{k}"] / grid_point[f"_delta_{k}"]
        return values

    return derive


def maxwell_grid(scales: Mapping[str, float], held: Mapping[str, float]) -> list[dict]:
    """Relaxation time tau = c1 / k4 (s) around the excitation periods."""
    taus = _logspace(0.01 / (2 * np.pi * scales["f_max"]), 100.0 / (2 * np.pi * scales["f_min"]), 30)
    return [{"_tau": t} for t in taus]


def maxwell_derive(values: dict, grid_point: Mapping[str, float]) -> dict:
    values["c1"] = grid_point["_tau"] * values["k4"]
    return values


def iwan_reparam(n: int):
    """Fit an Iwan model through its slip displacements delta_k = F_fk / k_k, from 1e-9 of
    the smallest half stroke (a rigid slider) to the largest half stroke: every Jenkins
    element slips in at least one experiment. An element that slipped in none would act as
    a plain spring, which the data cannot tell from the strut spring fitted with it (a fit
    trades k_s for it, and a machine model would then lose the spring's static preload);
    one that slips in the largest experiments only is told apart by those. (Bounded by the
    smallest half stroke instead, a damper whose force builds over more travel than its
    smallest test, as one behind a gap of a few mm, put its softest elements on that bound
    and moved the rest into a spring it does not have: docs/notes/fitting-choices.md.)
    k_k = F_fk / slip_k is a derived (lmfit expression) parameter."""

    def reparam(values, scales):
        pseudo, exprs = {}, {}
        for k in range(1, n + 1):
            F, K = values[f"F_f{k}"], values[f"k_{k}"]
            hi = scales["amp_max"]
            lo = 1e-9 * scales["amp_min"]
            d = F / K if K > 0 and F > 0 else lo
            pseudo[f"slip_{k}"] = (min(max(d, lo), hi), lo, hi)
            exprs[f"k_{k}"] = f"F_f{k} / slip_{k}"
        return pseudo, exprs

    def derive(values):
        for k in range(1, n + 1):
            values[f"k_{k}"] = values[f"F_f{k}"] / values[f"slip_{k}"]
        return values

    return reparam, derive
