"""Sensitivities and the Gauss-Newton approximation of identifiability (machine/validation/identifiability.py)."""
from __future__ import annotations

import numpy as np
import pytest

from washlab.machine.errors import MachineInputError
from washlab.machine.validation.identifiability import block_weights, gauss_newton

NAMES = ("a", "b")


def _linear_problem(noise, rng, n=400, offset=(0.0, 0.0)):
    """r(x) = A (x - x_true) + e on 4 blocks of n rows; parameter b only moves block 0 slightly."""
    A = np.zeros((4 * n, 2))
    A[:, 0] = rng.normal(size=4 * n)
    A[:n, 1] = 0.05 * rng.normal(size=n)
    e = noise * rng.normal(size=4 * n)
    x_true = np.array(offset)

    def r(x):
        return A @ (np.asarray(x) - x_true) + e
    return r, A, e


def _run(r, h, x0, n_eff, combine="rms", **kw):
    x0 = np.asarray(x0, float)
    plus = [r(x0 + h * np.eye(2)[i]) for i in range(2)]
    minus = [r(x0 - h * np.eye(2)[i]) for i in range(2)]
    return gauss_newton(NAMES, r(x0), plus, minus, h, n_blocks=4, n_eff=n_eff, combine=combine, **kw)


def test_step_reaches_the_least_squares_minimum_and_sigma_follows_the_columns():
    rng = np.random.default_rng(1)
    r, A, e = _linear_problem(0.01, rng, offset=(0.3, -0.2))
    g = _run(r, 0.1, (0.0, 0.0), n_eff=1600)
    x_ls = np.linalg.lstsq(A, A @ np.array([0.3, -0.2]) - e, rcond=None)[0]
    assert [g["gauss_newton_step_log"][n] for n in NAMES] == pytest.approx(x_ls, abs=1e-9)
    # at the minimum: sigma = sqrt(s^2 diag((A^T A)^-1)), the weakly moved parameter far less sure
    g = _run(r, 0.1, x_ls, n_eff=1600)
    s2 = float(r(x_ls) @ r(x_ls)) / (1600 - 2)
    expect = np.sqrt(s2 * np.diag(np.linalg.inv(A.T @ A)))
    assert [g["sigma_log"][n] for n in NAMES] == pytest.approx(expect, rel=1e-6)
    assert g["sigma_log"]["b"] > 10 * g["sigma_log"]["a"]
    assert g["sensitivity"]["a"]["plus"] > g["sensitivity"]["b"]["plus"] > 0


def test_fewer_independent_points_widen_sigma_and_a_window_uses_only_its_rows():
    rng = np.random.default_rng(2)
    r, _, _ = _linear_problem(0.01, rng)
    full, coarse = _run(r, 0.1, (0, 0), n_eff=1600), _run(r, 0.1, (0, 0), n_eff=102)
    assert coarse["sigma_log"]["a"] == pytest.approx(full["sigma_log"]["a"] * np.sqrt(1598 / 100), rel=1e-9)
    keep = np.tile(np.arange(400) >= 200, 4)          # block 0's b-sensitive rows: half are dropped
    half = _run(r, 0.1, (0, 0), n_eff=1600, mask=keep)
    assert half["singular_values"][1] < full["singular_values"][1]


def test_sum_weights_each_block_by_its_norm_and_bad_input_is_refused():
    r = np.concatenate([np.full(10, 1.0), np.full(10, 4.0)])
    w = block_weights(r, 2, "sum")
    assert w[:10] == pytest.approx(1 / np.sqrt(10)) and w[10:] == pytest.approx(1 / (4 * np.sqrt(10)))
    assert block_weights(r, 2, "rms") == pytest.approx(np.ones(20))
    with pytest.raises(MachineInputError, match="blocks"):
        block_weights(r[:-1], 2, "sum")
    with pytest.raises(MachineInputError, match="cannot determine"):
        gauss_newton(NAMES, r, [r, r], [r, r], 0.1, n_blocks=2, n_eff=2)
