"""The identification's optimiser (washlab.pipeline.stages.identify_xi) on a model problem:
the simulation replaced by a residual that is linear in the log-parameters, so the minimum
and the Gauss-Newton covariance are known exactly. In process (workers=0), no Dask."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import washlab.machine.validation.compare as validation
from washlab.machine.model.machine_file import load_machine_toml
from washlab.pipeline.stages import identify_xi as stage

ROOT = Path(__file__).resolve().parents[2]
PAPER = ROOT / "data" / "machines" / "paper.toml"
FACTORS = (1.75, 1.5, 1.75, 1.5, 1.5, 0.667)     # the model problem's minimum / start
N_BLOCKS, N_ROWS = 14, 60


@pytest.fixture()
def model(monkeypatch):
    """r(x) = A (x - x_min) + e in 14 blocks; the K columns 20x weaker than the C columns."""
    spec = load_machine_toml(PAPER)
    x0 = np.log([validation.xi_of(spec)[n] for n in validation.XI_NAMES])
    x_min = x0 + np.log(FACTORS)
    rng = np.random.default_rng(3)
    A = rng.normal(size=(N_BLOCKS * N_ROWS, 6)) * np.array([1, 1, 1, 1, 0.05, 0.05]) * 1e-3
    e = 1e-5 * rng.normal(size=N_BLOCKS * N_ROWS)
    calls = []

    def evaluate(point):
        x = np.log([point["xi"][n] for n in validation.XI_NAMES])
        r = A @ (x - x_min) + e
        calls.append(point)
        e_m = float(sum(np.linalg.norm(b) for b in np.split(r, N_BLOCKS)))
        return {"E_D": e_m, "E_F": 0.0, "E_M": e_m, "sim_wall_s": 0.0, "sim_cpu_s": 0.0,
                "residual": r.tolist()}
    # replaced where the stage looks them up
    monkeypatch.setattr(stage, "evaluate_point", evaluate)
    monkeypatch.setattr(stage, "measured", lambda *a, **k: (None, {}))
    monkeypatch.setattr(stage, "residual_grid", lambda meas: ([0.0, 1.0, N_ROWS], 40 * N_BLOCKS))
    return spec, x_min, A, e, calls


def test_finds_the_minimum_of_the_model_and_its_uncertainty(model, tmp_path):
    spec, x_min, A, e, calls = model
    r = stage.run_identify_xi(spec, tmp_path / "run.mcap", db_path=None, variant=None,
                              machine_file=PAPER, scenario_file=None, step=1e-3, end=None,
                              max_sims=60, workers=0, scheduler=None,
                              out_dir=tmp_path / "identify", progress=False)
    assert r["simulations"] == len(calls) <= 60 and r["converged"]
    found = np.log([r["xi"][n] for n in validation.XI_NAMES])
    # the weak K directions too: Gauss-Newton steps use the poll's cross terms
    assert np.abs(found - x_min) == pytest.approx(np.zeros(6), abs=0.02)
    u = r["uncertainty"]
    assert u["at_xi_star"]
    sig = np.array([u["sigma_log"][n] for n in validation.XI_NAMES])
    assert sig[4:].min() > 5 * sig[:4].max()              # weak columns, wide uncertainty
    assert {h["role"] for h in r["history"]} == {"start", "poll", "model"}


def test_a_budget_below_one_poll_stops_without_a_gauss_newton_model(model, tmp_path):
    spec, *_ = model
    r = stage.run_identify_xi(spec, tmp_path / "run.mcap", db_path=None, variant=None,
                              machine_file=PAPER, scenario_file=None, step=1e-3, end=None,
                              max_sims=5, workers=0, scheduler=None,
                              out_dir=tmp_path / "identify", progress=False)
    assert r["simulations"] == 5 and r["uncertainty"] is None and not r["converged"]
    assert r["E_M"] == min(h["E_M"] for h in r["history"])
