"""The contour residual vector (envelope_errors.residual_vector) and the residual grid of the
identification (validation.residual_grid), on hand-made contours."""
from __future__ import annotations

import numpy as np
import pytest

from washlab.machine.validation.contour import Contour
from washlab.machine.validation.envelope import (ChannelContours, envelope_errors, load_validation_settings,
                                             residual_vector)
from washlab.machine.errors import MachineInputError
from washlab.machine.validation.compare import residual_grid

DISP = ("disp_x", "disp_y", "disp_z")
FORCE = ("force_LF", "force_LB", "force_RF", "force_RB")


def _chan(name, t, up, lo):
    t = np.asarray(t, float)
    mk = (lambda v, low: Contour(t, np.asarray(v, float) * np.ones_like(t), np.arange(t.size),
                                 np.full(t.size, 50.0), low, t.size, 1, True))
    return ChannelContours(name, mk(up, False), mk(lo, True))


def _runs(t_meas, t_sim, ramp=0.0):
    sim, meas = {}, {}
    for i, name in enumerate(DISP + FORCE):
        a = 2e-3 if name in DISP else 100.0
        meas[name] = _chan(name, t_meas, a, -a)
        off = (1e-4 if name in DISP else 5.0) * (i + 1)
        sim[name] = _chan(name, t_sim, a + off + ramp * t_sim, -a - off)
    return sim, meas


def test_block_norms_are_the_contour_rms_errors_and_sum_to_E_M():
    s = load_validation_settings()
    t = np.linspace(0.0, 10.0, 501)
    sim, meas = _runs(t, t, ramp=1e-5)
    grid = np.linspace(0.0, 10.0, 2001)
    r = residual_vector(sim, meas, grid, settings=s)
    blocks = np.split(r, 14)
    assert r.size == 14 * grid.size
    e = envelope_errors(sim, meas, settings=s)
    norms = [np.linalg.norm(b) for b in blocks]
    assert norms[0] == pytest.approx(e.channels["disp_x"].rms_upper, rel=1e-3)
    assert norms[5] == pytest.approx(e.channels["disp_z"].rms_lower, rel=1e-3)
    assert norms[7] == pytest.approx(s.k_d * e.channels["force_LF"].rms_lower, rel=1e-3)
    assert sum(norms) == pytest.approx(e.E_M, rel=1e-3)             # combine = "sum"
    # signs: sim above meas on the upper contours, below on the lower ones
    assert blocks[0].min() > 0 and blocks[1].max() < 0


def test_residual_grid_lies_inside_every_measured_contour_and_counts_its_points():
    t = np.linspace(0.0, 10.0, 101)
    _, meas = _runs(t, t)
    late = np.linspace(1.0, 9.0, 81)
    meas["disp_y"] = _chan("disp_y", late, 2e-3, -2e-3)
    (t0, t1, n), n_eff = residual_grid(meas)
    assert t0 == pytest.approx(1.5) and t1 == pytest.approx(9.0)
    assert n == int(round(7.5 / 5e-3)) + 1
    inside = int(np.count_nonzero((t >= 1.5 - 1e-12) & (t <= 9.0 + 1e-12)))
    assert n_eff == 12 * inside + 2 * int(np.count_nonzero(late >= 1.5 - 1e-12))
    with pytest.raises(MachineInputError, match="too short"):
        residual_grid({"disp_x": _chan("disp_x", np.linspace(0, 0.52, 10), 1, -1)})
