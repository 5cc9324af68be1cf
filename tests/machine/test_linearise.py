"""Linearisation: the standstill modes and Section 5.1's damping constructions."""
import numpy as np
import pytest

from washlab.machine.linear.linearise import (APPENDIX_A_HZ, linearise, modal_damping, natural_frequencies,
                                       rayleigh_damping, undamped_modes)

from machine_helpers import paper_spec


@pytest.fixture(scope="module")
def lin():
    return linearise(paper_spec())


def test_twelve_modes_suspension_below_housing(lin):
    f, Phi = undamped_modes(lin)
    assert f.shape == (12,)
    # Appendix A's structure: six soft suspension modes, then the housing on its stiff feet
    assert np.all(f[:6] < 10.0) and np.all(f[6:] > 15.0)
    assert f[8] == pytest.approx(APPENDIX_A_HZ[8], rel=0.05)      # housing yaw on the feet
    # mass-normalised: Phi^T M Phi = I
    assert np.allclose(Phi.T @ lin.M @ Phi, np.eye(12), atol=1e-8)


def test_modal_damping_reproduces_the_modal_damping_ratios(lin):
    zeta = np.linspace(0.02, 0.2, 12)
    f0, _ = undamped_modes(lin)
    f, z, _ = natural_frequencies(lin, 0.0, damping=modal_damping(lin, zeta))
    assert f == pytest.approx(f0, rel=1e-6)
    assert z == pytest.approx(zeta, rel=1e-6)


def test_rayleigh_damping_hits_its_two_target_frequencies(lin):
    f0, _ = undamped_modes(lin)
    C, a, b = rayleigh_damping(lin, 0.1, f0[0], f0[5])
    f, z, _ = natural_frequencies(lin, 0.0, damping=C)
    assert z[0] == pytest.approx(0.1, rel=1e-6)
    assert z[5] == pytest.approx(0.1, rel=1e-6)
    # between the two it is lower, outside higher (zeta = a / 2w + b w / 2)
    assert z[2] < 0.1 < z[8]
