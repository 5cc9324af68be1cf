"""How well a run determines xi (Eq. 23): sensitivities and the Gauss-Newton approximation.

Given the contour residual vector r(x) (`envelope_errors.residual_vector`: blocks of sim -
meas per channel and contour, each block's norm that contour's RMS error in m) at a point
x of the log-parameters and at x +- h e_i, `gauss_newton` forms the central-difference
Jacobian J = dr/dx and from it:

- the Fisher / Gauss-Newton covariance of the log-parameters, cov = s^2 (J^T W J)^-1 with
  s^2 = r^T W r / (n_eff - p). The residual is sampled on a fine grid, but a contour has
  only one point per segment (one per drum revolution), with straight lines between: the
  independent residuals are the contour points, n_eff = their number over the blocks;
- the weights W: for E_M with combine = "sum" (a sum of block norms, not of squares) each
  block is weighted by 1/|r_b(x)| (the Gauss-Newton Hessian of a sum of norms, without its
  projection term); W = I for a plain least-squares reading (combine = "rms");
- the Gauss-Newton step dx = -(J^T W J)^-1 J^T W r: where the linearised objective has its
  minimum. Taken at the truth, it is how far the minimum of E_M lies from the truth because
  the variant's models differ from the truth machine's (the bias no optimiser removes);
- the singular values and the correlation matrix of (J^T W J)^-1, and the relative change
  of E_M per +-h in each parameter (the plain sensitivity).

Pure numpy; the simulations are run by the caller (pipeline/stages/identifiability.py).
"""
from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from washlab.machine.errors import MachineInputError


def blocks_of(r: np.ndarray, n_blocks: int) -> list[np.ndarray]:
    """The residual vector cut into its `n_blocks` equal blocks (channel x contour)."""
    r = np.asarray(r, dtype=float)
    if r.size % n_blocks:
        raise MachineInputError(f"a residual of {r.size} values does not split into {n_blocks} blocks")
    return np.split(r, n_blocks)


def block_weights(r: np.ndarray, n_blocks: int, combine: str) -> np.ndarray:
    """Per-row weights W (see the module docstring) at residual r."""
    if combine == "rms":
        return np.ones(np.asarray(r).size)
    if combine != "sum":
        raise MachineInputError(f"combine {combine!r}; valid: sum, rms")
    norms = [float(np.linalg.norm(b)) for b in blocks_of(r, n_blocks)]
    floor = 1e-6 * max(max(norms), 1e-300)
    return np.concatenate([np.full(r.size // n_blocks, 1.0 / max(n, floor)) for n in norms])


def gauss_newton(names: Sequence[str], r0: np.ndarray, r_plus: Sequence[np.ndarray],
                 r_minus: Sequence[np.ndarray], h: float, *, n_blocks: int, n_eff: int,
                 combine: str = "sum", mask: np.ndarray | None = None) -> dict:
    """The identifiability of the log-parameters `names` at residual r0 (module docstring).

    r_plus[i], r_minus[i]: residuals at x +- h e_i (h in log-parameters). mask: rows to
    use (e.g. a time window), applied to every vector; n_eff counts the independent
    residuals (contour points) in those rows. Returns plain JSON-ready data.
    """
    p = len(names)
    if len(r_plus) != p or len(r_minus) != p:
        raise MachineInputError("one residual at +h and one at -h per parameter are needed")
    if n_eff <= p:
        raise MachineInputError(f"{n_eff} independent residuals cannot determine {p} parameters")
    r0 = r_full = np.asarray(r0, dtype=float)
    J = np.column_stack([(np.asarray(a, float) - np.asarray(b, float)) / (2.0 * h)
                         for a, b in zip(r_plus, r_minus)])
    if mask is not None:
        r0, J = r0[mask], J[mask]
    w = block_weights(r0, n_blocks, combine)
    H = J.T @ (w[:, None] * J)
    g = J.T @ (w * r0)
    s2 = float(r0 @ (w * r0)) / (n_eff - p)
    Hinv = np.linalg.pinv(H)
    cov = s2 * Hinv
    sigma = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    d = np.sqrt(np.clip(np.diag(Hinv), 1e-300, None))
    corr = Hinv / np.outer(d, d)
    step = -Hinv @ g
    sv = np.linalg.svd(J * np.sqrt(w)[:, None], compute_uv=False)

    def objective(r):
        r = np.asarray(r, float)
        r = r if mask is None else r[mask]
        if combine == "rms":
            return float(np.sqrt(r @ r))
        return float(sum(np.linalg.norm(b) for b in np.split(r, n_blocks)))
    f0 = objective(r_full)
    return {
        "names": list(names), "h_log": h, "combine": combine, "n_eff": int(n_eff),
        "sigma_log": dict(zip(names, sigma.tolist())),
        "sigma_factor": {n: float(np.exp(s)) for n, s in zip(names, sigma)},
        "gauss_newton_step_log": dict(zip(names, step.tolist())),
        "gauss_newton_factor": {n: float(np.exp(s)) for n, s in zip(names, step)},
        "correlation": {f"{a}|{b}": float(corr[i, j]) for i, a in enumerate(names)
                        for j, b in enumerate(names) if j > i},
        "singular_values": sv.tolist(),
        "hessian": H.tolist(), "gradient": g.tolist(),    # J^T W J and J^T W r (in `names` order)
        "condition": float(sv[0] / sv[-1]) if sv[-1] > 0 else float("inf"),
        "objective": f0,
        "sensitivity": {n: {"plus": (objective(a) - f0) / f0, "minus": (objective(b) - f0) / f0}
                        for n, a, b in zip(names, r_plus, r_minus)},
    }
