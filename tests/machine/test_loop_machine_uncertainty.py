"""The machine-level loop's calibrated standard errors, its side-by-side simulations and the
joint refit's coordinates, and the virtual lab's flexible bottom plate (no spin run here:
synthetic residuals and single law steps)."""
import math

import numpy as np
import pytest

from washlab.machine.forces.corner import CornerFoot
from washlab.machine.loop.candidates import CANDIDATES
from washlab.machine.loop.housing import HousingSurrogate
from washlab.machine.loop.joint import SENSOR_UNIT, Stack
from washlab.machine.loop.parallel import run_all, will_fork
from washlab.machine.loop.uncertainty import block_covariance, calibrated
from washlab.machine.model.spec import ComponentChoice
from washlab.rigs.virtual.machine.housing import (FEET, PlateCornerFoot, housing_without_corners,
                                                   plate_modes, with_flexible_plate)

from machine_helpers import paper_spec

N_CH, N = 7, 3000


def _design(n=N_CH * N):
    t = np.tile(np.linspace(0.0, 3.0, N), N_CH)
    return np.stack([np.sin(2 * np.pi * 4 * t), np.cos(2 * np.pi * 3 * t) * t], axis=1)


def test_block_covariance_is_gauss_newton_for_white_noise():
    rng = np.random.default_rng(1)
    J = _design()
    sigma = 0.2
    ratios = []
    for _ in range(20):
        r = rng.normal(0.0, sigma, J.shape[0])
        cov, info = block_covariance(J, r, N_CH)
        ratios.append(np.sqrt(np.diag(cov)) / np.sqrt(np.diag(sigma ** 2 * np.linalg.inv(J.T @ J))))
    # the mean over 20 draws of an 11-degree-of-freedom scatter: within 15 % of the theory
    assert np.mean(ratios, axis=0) == pytest.approx([1.0, 1.0], rel=0.15)
    assert info["blocks"] >= 10


def test_block_covariance_sees_a_misfit_that_drifts_along_the_run():
    """A residual that asks for another parameter early in the run than late (model-form
    error changing along the run) is no white noise: the blocks' scatter shows it, the
    plain Gauss-Newton error does not."""
    rng = np.random.default_rng(2)
    J = _design()
    t = np.tile(np.linspace(0.0, 3.0, N), N_CH)
    r = 0.05 * np.sign(t - 1.5) * J[:, 0] + rng.normal(0.0, 0.01, t.size)   # +0.05 early, -0.05 late
    r = r - J @ np.linalg.lstsq(J, r, rcond=None)[0]                          # at the least-squares point
    cov, info = block_covariance(J, r, N_CH)
    white = np.sqrt(np.diag(info["s2"] * np.linalg.inv(J.T @ J)))
    assert np.sqrt(cov[0, 0]) > 5.0 * white[0]
    # a fit to the first half alone moves x0 by 0.05; one block's share of that is the scale
    assert 0.005 < np.sqrt(cov[0, 0]) < 0.1


def test_calibrated_adds_convergence_and_held_out_scatter():
    rng = np.random.default_rng(3)
    J = _design()
    noise = rng.normal(0.0, 0.01, J.shape[0])
    # linear model r(x) = noise + J (x - x_true); the optimiser stopped 0.02 short in x0
    r_tr = noise + J @ np.array([0.02, 0.0])
    cov0, _ = block_covariance(J, r_tr, N_CH)
    cov, info = calibrated(J, r_tr, N_CH)
    assert info["parts_sigma_internal"]["convergence"][0] == pytest.approx(0.02, rel=0.05)
    assert math.sqrt(cov[0, 0]) >= 0.02 > 10 * math.sqrt(cov0[0, 0])
    # the held-out data ask for 0.01 more in x1: half of the difference is added
    r_ho = noise + J @ np.array([0.02, -0.01])
    cov2, info2 = calibrated(J, r_tr, N_CH, J_ho=J, r_ho=r_ho)
    assert info2["parts_sigma_internal"]["held_out_scatter"][1] == pytest.approx(0.005, rel=0.1)
    assert cov2[1, 1] > cov[1, 1]


def test_run_all_keeps_order_and_results():
    tasks = [lambda k=k: {"k": k, "sq": np.arange(3) * k} for k in range(5)]
    seq = run_all(tasks, 1)
    par = run_all(tasks, 2)
    assert [r["k"] for r in par] == list(range(5))
    assert all(np.array_equal(a["sq"], b["sq"]) for a, b in zip(seq, par))
    assert will_fork(5, 2) in (True, False) and not will_fork(1, 2) and not will_fork(5, 1)


class _Ctx:
    """What a Stack needs of a loop context: the declared unbalance for the unbalance's
    coordinates (q)."""

    def __init__(self):
        from types import SimpleNamespace
        self.scenario = SimpleNamespace(unbalance_mass=0.3)


def test_joint_stack_round_trips_and_scales_sensor_parameters():
    winners = [{"cand": CANDIDATES["housing_mode"], "label": "housing_mode", "target": {}},
               {"cand": CANDIDATES["sensor_delay"], "label": "sensor_delay[force_RF]",
                "target": {"channel": "force_RF"}}]
    st = Stack(_Ctx(), winners)
    params = [{"k_c": 38000.0, "c_c": 220.0}, {"delay": 0.003}]
    x = st.internal(params)
    assert x[:2] == pytest.approx([math.log(38000.0), math.log(220.0)])
    assert x[2] == pytest.approx(0.003 / (SENSOR_UNIT * 0.04))        # delay range [-0.02, 0.02]
    back = st.external(x)
    assert back[0]["k_c"] == pytest.approx(38000.0) and back[1]["delay"] == pytest.approx(0.003)
    assert st.names == ["housing_mode:k_c", "housing_mode:c_c", "sensor_delay[force_RF]:delay"]
    assert st.lower[2] == pytest.approx(-0.02 / 0.004) and st.upper[0] == pytest.approx(math.log(5e6))


# -- the virtual lab's flexible bottom plate (rigs/virtual/machine/housing.py)

LINEAR = ComponentChoice("foot", "foot_linear", dict(k_z=2e6, c_z=0.0, k_x=0.0, k_y=0.0, c_x=0.0, c_y=0.0), "")


def test_massless_plate_corner_is_the_candidates_series_law():
    """With no corner mass the plate law is the loop's corner law (the same physics, the
    same backward-Euler rates): the two agree to their Newton tolerance, so a campaign with
    massless equal corners has the candidate's own k_c, c_c as its truth (simulated at a
    finer step than the loop's)."""
    plate, corner = PlateCornerFoot(LINEAR, m=0.0, k=5e5, c=2e3), CornerFoot(LINEAR, k_c=5e5, c_c=2e3)
    z = 1e-3
    a, b = plate.initial_state(None, z), corner.initial_state(None, z)
    assert plate.force(a, z, 0.0) == pytest.approx(corner.force(b, z, 0.0), rel=1e-9)
    for k in range(200):
        zn = 1e-3 + 2e-4 * math.sin(2 * math.pi * 13.0 * k * 1e-3)
        a, b = plate.exact_update(a, z, zn, 1e-3), corner.exact_update(b, z, zn, 1e-3)
        z = zn
        fa, fb = plate.force(a, z, 0.0), corner.force(b, z, 0.0)
        assert fa == pytest.approx(fb, rel=1e-7, abs=1e-7)
        assert plate.cell_force(a) == pytest.approx(fa, rel=1e-7, abs=1e-7)   # massless: one force


def test_corner_mass_loads_the_cell_by_its_weight_and_inertia():
    """The load cell under a corner mass reads the plate's force on the housing plus the
    corner's weight less its inertia (m a), at rest and over a fast oscillation."""
    m, g, dt = 2.0, 9.80665, 1e-3
    law = PlateCornerFoot(LINEAR, m=m, k=5e5, c=300.0)
    z = 1e-3
    s = law.initial_state(None, z)
    assert law.cell_force(s) - law.force(s, z, 0.0) == pytest.approx(m * g, rel=1e-9)
    inertia = []
    for k in range(1, 40):
        zn = 1e-3 + 1e-4 * math.sin(2 * math.pi * 40.0 * k * dt)
        old = s
        s = law.exact_update(s, z, zn, dt)
        z = zn
        a_p = (float(s[1]) - float(old[1])) / dt
        assert law.cell_force(s) == pytest.approx(law.force(s, z, 0.0) + m * g - m * a_p, rel=1e-9, abs=1e-7)
        inertia.append(abs(m * a_p))
    assert max(inertia) > 0.1                                 # the corner did accelerate


def test_housing_less_corner_masses_keeps_the_housing_and_corners_together():
    spec = paper_spec()
    h = spec.bodies["housing"]
    corners = [spec.point(f"R_{s}") for s in FEET]
    rest = housing_without_corners(h, corners, 0.8)
    assert rest.mass == pytest.approx(h.mass - 3.2)
    com = (rest.mass * np.asarray(rest.com) + 0.8 * sum(corners)) / h.mass
    assert com == pytest.approx(np.asarray(h.com), abs=1e-12)
    E = np.eye(3)

    def about(mass, r, I=0.0):
        r = np.asarray(r, float)
        return I + mass * (float(r @ r) * E - np.outer(r, r))
    total = about(rest.mass, rest.com, rest.inertia_tensor()) + sum(about(0.8, r) for r in corners)
    assert total == pytest.approx(about(h.mass, h.com, h.inertia_tensor()), rel=1e-9, abs=1e-12)


def test_plate_modes_without_mass_are_the_surrogates_and_a_softer_front_lowers_them():
    spec = paper_spec()
    same = plate_modes(spec, m_plate=0.0, k_front=45e3, k_back=45e3, c_plate=150.0)
    assert same["housing_hz"] == pytest.approx(HousingSurrogate.from_spec(spec).frequencies(45e3), rel=1e-9)
    soft = plate_modes(spec, m_plate=0.8, k_front=27e3, k_back=40e3, c_plate=150.0)
    assert 13.0 < soft["housing_hz"][2] < 13.6          # the shipped housing campaign's bounce
    assert min(soft["corner_masses_hz"]) > 200.0        # the corner masses ride on the stiff feet
    flex = with_flexible_plate(spec, m_plate=0.8, k_front=27e3, k_back=40e3, c_plate=150.0)
    assert flex.components["foot_LF"].params["k_plate"] == 27e3
    assert flex.components["foot_RB"].params["k_plate"] == 40e3


def test_box_equaliser_matches_the_measured_box_average():
    """The measured channels are the mean of 5 samples at 5 kHz (a centred box); a
    simulated 15 Hz component seen through the equaliser is lowered alike (by 3.2e-4),
    where the plain point samples would leave that as a gain error."""
    from washlab.machine.loop.residual import box_equaliser, box_width
    f, dt = 15.0, 1e-3
    t = np.arange(0.0, 2.0, dt)
    fine = np.arange(0.0, 2.0, 2e-4)
    x_fine = np.sin(2 * np.pi * f * fine)
    box = np.convolve(x_fine, np.ones(5) / 5, mode="same")          # the measured side
    measured = np.interp(t, fine, box)[10:-10]
    simulated = np.sin(2 * np.pi * f * t)
    seen = box_equaliser(simulated, (25 - 1) / 12.0 * 2e-4 ** 2, dt)[10:-10]
    assert np.max(np.abs(measured - simulated[10:-10])) > 3e-4
    assert np.max(np.abs(measured - seen)) < 2e-6
    assert (box_width(5000.0, 1000.0), box_width(2500.0, 1000.0), box_width(2000.0, 1000.0)) == (5, 3, 3)
