"""The signature of a fit's residual (issue 9): where in a cycle and across which
experiments the model misses the measured force.

`signature(cycles, model_forces, order)` analyses r = F_measured - F_model of each
experiment, normalised by the spread of its measured force (as Eq. 18):

- against the phase (32 bins) and, per stroke direction, against the normalised
  displacement u = (z - mean) / amplitude (16 bins): the part of r odd in the rate
  (dissipative: it changes sign with the stroke) and the part even in it (elastic);
- around reversals: the share of r's energy in the first 10 % of each stroke after a
  reversal, divided by that window's share of the cycle (1 = no concentration);
- correlations of r with the displacement, the rate, the acceleration and sign(rate);
- across experiments: Spearman rank correlations of E_j, of the residual's friction
  level (its projection on sign(rate)) and of its force scale (its projection on the
  model force, preload included, relative to it: a steady loss of force such as a
  warm-up shows there whatever the force's sign or preload) with the excitation
  frequency, the amplitude, the peak rate (`speed`: friction that weakens with sliding
  speed falls with it, whichever of frequency and stroke makes the speed) and the
  position in the recording sequence.

`describe` turns the strongest of these into sentences for the summary.
"""
from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from scipy.stats import spearmanr

from washlab.components.fitting.forward import CycleData, denoised_velocity


def _corr(a: np.ndarray, b: np.ndarray) -> float:
    a, b = a - a.mean(), b - b.mean()
    d = np.sqrt((a @ a) * (b @ b))
    return float(a @ b / d) if d > 0 else 0.0


def _scale(r: np.ndarray, f: np.ndarray) -> float:
    """The residual's projection on the model force, relative to it."""
    d = float(f @ f)
    return float(r @ f / d) if d > 0 else 0.0


def _rank(x: Sequence[float], y: Sequence[float]) -> float | None:
    if len(x) < 3 or np.ptp(x) == 0 or np.ptp(y) == 0:
        return None
    rho = spearmanr(x, y).statistic
    return float(rho) if np.isfinite(rho) else None


def signature(cycles: Sequence[CycleData], model_forces: Mapping[str, np.ndarray],
              order: Sequence[float]) -> dict[str, Any]:
    n_phase, n_u = 32, 16
    phase_prof = np.zeros(n_phase)
    odd, even = np.zeros(n_u), np.zeros(n_u)
    counts = np.zeros(n_u)
    conc, corr = [], {"displacement": [], "rate": [], "acceleration": [], "sign_rate": []}
    per_exp = []
    for c in cycles:
        r = (c.force - model_forces[c.name]) / np.std(c.force)
        v = c.v
        a = denoised_velocity(v, c.dt)
        n = c.n
        ph = np.arange(n) / n
        phase_prof += np.bincount((ph * n_phase).astype(int), r, n_phase) / np.maximum(
            np.bincount((ph * n_phase).astype(int), None, n_phase), 1)
        amp = 0.5 * np.ptp(c.z)
        u = np.clip((c.z - c.z.mean()) / amp, -1, 1 - 1e-9)
        b = ((u + 1) / 2 * n_u).astype(int)
        up = v > 0
        m_up = np.bincount(b[up], r[up], n_u) / np.maximum(np.bincount(b[up], None, n_u), 1)
        m_dn = np.bincount(b[~up], r[~up], n_u) / np.maximum(np.bincount(b[~up], None, n_u), 1)
        odd += 0.5 * (m_up - m_dn)
        even += 0.5 * (m_up + m_dn)
        counts += 1
        lo, hi = int(np.argmin(c.z)), int(np.argmax(c.z))
        win = np.zeros(n, bool)
        for start, stop in ((lo, hi), (hi, lo)):
            length = (stop - start) % n
            win[(start + np.arange(max(1, int(0.1 * length)))) % n] = True
        share = float(np.sum(r[win] ** 2) / max(np.sum(r ** 2), 1e-300))
        conc.append(share / win.mean())
        for key, x in (("displacement", c.z), ("rate", v), ("acceleration", a),
                       ("sign_rate", np.sign(v))):
            corr[key].append(_corr(r, x))
        s = np.sign(v)
        per_exp.append({"name": c.name, "E_j": float(np.sqrt(np.mean(r ** 2))),
                        "frequency": 1.0 / (n * c.dt), "amplitude": amp,
                        "speed": float(np.max(np.abs(v))),
                        "friction_level": float(np.mean(r * s)),
                        "force_scale": _scale(c.force - model_forces[c.name],
                                              model_forces[c.name])})
    m = max(len(cycles), 1)
    across = {}
    for key in ("frequency", "amplitude", "speed", "sequence"):
        xs = list(order) if key == "sequence" else [e[key] for e in per_exp]
        for what in ("E_j", "friction_level", "force_scale"):
            across[f"{what}~{key}"] = _rank(xs, [e[what] for e in per_exp])
    return {"phase_bins": n_phase, "phase_profile": (phase_prof / m).tolist(),
            "displacement_bins": n_u, "odd_in_rate": (odd / m).tolist(),
            "even_in_rate": (even / m).tolist(),
            "reversal_concentration": float(np.mean(conc)),
            "correlation": {k: float(np.mean(v)) for k, v in corr.items()},
            "across_experiments": across, "experiments": per_exp}


def describe(sig: Mapping[str, Any]) -> list[str]:
    """The strongest features of a signature, in words."""
    out = []
    rc = sig["reversal_concentration"]
    if rc > 1.5:
        out.append(f"residual concentrated after reversals ({rc:.1f}x its share of the cycle)")
    corr = sig["correlation"]
    key = max(corr, key=lambda k: abs(corr[k]))
    if abs(corr[key]) > 0.3:
        out.append(f"residual correlates with the {key.replace('_', ' ')} (r = {corr[key]:+.2f})")
    odd, even = np.asarray(sig["odd_in_rate"]), np.asarray(sig["even_in_rate"])
    n = odd.size
    for label, prof in (("even in the rate (elastic)", even),
                        ("odd in the rate (dissipative)", odd)):
        k = int(np.argmax(np.abs(prof)))
        if np.abs(prof[k]) > 2.0 * np.median(np.abs(prof)) + 1e-12 and np.abs(prof[k]) > 0.02:
            u = -1 + (k + 0.5) * 2 / n
            out.append(f"part {label} peaks at u = {u:+.2f} of the stroke "
                       f"({prof[k]:+.3f} of the force spread)")
    for k, rho in sig["across_experiments"].items():
        if rho is not None and abs(rho) >= 0.8:
            a, b = k.split("~")
            out.append(f"{a.replace('_', ' ')} rises with the {b}" if rho > 0
                       else f"{a.replace('_', ' ')} falls with the {b}")
    return out or ["no dominant feature: the residual is spread over the cycle"]
