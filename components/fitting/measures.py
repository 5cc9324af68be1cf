"""The paper's error measures, Eq. (18)-(20).

- `force_error` (Eq. 18): RMS of model minus measured force, normalised by the RMS
  deviation of the measured force from its mean, for one experiment.
- `mean_force_error` (Eq. 19): E_M, the mean of Eq. 18 over the experiments.
- `energy_error` (Eq. 20): E_E, the mean over the experiments of the relative error of the
  energy dissipated per cycle, the area enclosed by the force-displacement loop. The
  areas are absolute closed-contour integrals, so the direction in which the loop is
  traversed does not matter (docs/paper-readings.md).

All take plain arrays in SI; a result is a fraction (multiply by 100 for the paper's %).
"""
from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from washlab.components.errors import ModelInputError


def force_error(model, measured) -> float:
    """Eq. (18): E_j = RMS(F_model - F_exp) / RMS(F_exp - mean(F_exp)).

    >>> f = np.sin(np.linspace(0, 2 * np.pi, 400, endpoint=False))
    >>> round(force_error(f + 0.1, f), 4)       # offset 0.1 over an RMS of 1/sqrt(2)
    0.1414
    """
    model = np.asarray(model, dtype=float)
    measured = np.asarray(measured, dtype=float)
    if model.shape != measured.shape or measured.ndim != 1 or measured.size < 2:
        raise ModelInputError(f"force_error: model {model.shape} and measured "
                              f"{measured.shape} must be equal 1-D arrays")
    spread = np.sqrt(np.mean((measured - measured.mean()) ** 2))
    if not spread > 0:
        raise ModelInputError("force_error: the measured force is constant (Eq. 18 "
                              "normalises by its spread)")
    return float(np.sqrt(np.mean((model - measured) ** 2)) / spread)


def mean_force_error(errors: Sequence[float]) -> float:
    """Eq. (19): E_M = (1/M) sum_j E_j."""
    errors = np.asarray(errors, dtype=float)
    if errors.size == 0:
        raise ModelInputError("mean_force_error: no experiments")
    return float(errors.mean())


def loop_area(displacement, force) -> float:
    """|closed integral of F dz| over one periodic cycle (the loop closes from the last
    sample back to the first): the energy dissipated per cycle, J (N m; for a bushing,
    N m rad).

    >>> t = np.linspace(0, 2 * np.pi, 2000, endpoint=False)
    >>> round(loop_area(0.01 * np.cos(t), 30.0 * np.sin(t)), 4)   # ellipse: pi a b
    0.9425
    """
    z = np.asarray(displacement, dtype=float)
    f = np.asarray(force, dtype=float)
    if z.shape != f.shape or z.ndim != 1:
        raise ModelInputError("loop_area: displacement and force must be equal 1-D arrays")
    z_next, f_next = np.roll(z, -1), np.roll(f, -1)
    # trapezoidal contour integral of F dz around the closed loop
    return float(abs(np.sum(0.5 * (f + f_next) * (z_next - z))))


def energy_errors(displacements, models, measured) -> list[float]:
    """Per experiment: |A_model - A_exp| / A_exp with A the absolute loop areas (the term
    of Eq. 20). NaN where the measured loop encloses no area (less than 1e-9 of the
    bounding box of the loop: round-off)."""
    out = []
    for z, fm, fe in zip(displacements, models, measured):
        a_exp = loop_area(z, fe)
        a_mod = loop_area(z, fm)
        box = np.ptp(np.asarray(z, dtype=float)) * np.ptp(np.asarray(fe, dtype=float))
        out.append(abs(a_mod - a_exp) / a_exp if a_exp > 1e-9 * box else float("nan"))
    return out


def energy_error(displacements, models, measured) -> float:
    """Eq. (20): E_E, the mean of `energy_errors` (NaN if no experiment has a loop)."""
    errs = np.asarray(energy_errors(displacements, models, measured), dtype=float)
    return float(np.nanmean(errs)) if np.any(np.isfinite(errs)) else float("nan")


ERROR_MEASURES = {
    "E_j": force_error,
    "E_M": mean_force_error,
    "E_E": energy_error,
}
