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


# ---------------------------------------------------------------- the feet's internal states (issue 22)

from washlab.components.laws.feet import MaxwellFoot                      # noqa: E402
from washlab.machine.forces.elements import preload_compression           # noqa: E402
from washlab.machine.linear.internal import state_block                   # noqa: E402
from washlab.machine.linear.addresses import apply_setting                # noqa: E402


def _branch_from_the_law(p: dict, f_hz: float, n: int = 4000) -> complex:
    """The Maxwell branch's complex stiffness (N/m) from the law's own periodic steady state
    (MaxwellFoot.periodic_force, the elastic part and c0 set to zero) under z = a cos(wt)."""
    a, w = 1e-6, 2 * np.pi * f_hz
    t = np.arange(n) / (n * f_hz)
    z, v = a * np.cos(w * t), -a * w * np.sin(w * t)
    q = {**p, "k0": 0.0, "k1": 0.0, "k2": 0.0, "k3": 0.0, "c0": 0.0}
    F = MaxwellFoot().periodic_force(z, v, t[1] - t[0], **q)
    return complex(2 / (n * a) * np.sum(F * np.cos(w * t)), -2 / (n * a) * np.sum(F * np.sin(w * t)))


def test_maxwell_block_has_the_branchs_complex_stiffness():
    # Table 7's foot at its static compression under a quarter of the machine's weight:
    # the linearised state block (from the law's force and state_derivative) against the
    # law's periodic steady state, and the figures of issue 22 (about 680 N/mm storage and
    # 570 N/mm loss at 100 Hz: k4 (wt)^2 / (1 + (wt)^2) and k4 wt / (1 + (wt)^2), tau = c1 / k4)
    choice = paper_spec().components["foot_LF"]
    p = dict(choice.params)
    z0 = preload_compression(choice, 180.0)
    law = MaxwellFoot()
    block = state_block(law, law.initial_state(p, z0), z0, 0.0, p)
    elastic = block.f_z - p["k4"]                         # the frozen slope: z K(z)' + k4
    for f_hz in (5.0, 20.0, 100.0, 200.0):
        w = 2 * np.pi * f_hz
        k_block = block.dynamic_stiffness(w)[0] - elastic - 1j * w * p["c0"]
        assert k_block == pytest.approx(_branch_from_the_law(p, f_hz), rel=2e-3), f_hz
    k100 = block.dynamic_stiffness(2 * np.pi * 100.0)[0] - elastic - 1j * 2 * np.pi * 100.0 * p["c0"]
    assert k100.real / 1e3 == pytest.approx(675.0, abs=5.0)
    assert k100.imag / 1e3 == pytest.approx(572.0, abs=5.0)


def test_relaxed_internal_states_give_the_undamped_stiffness(lin):
    # the block's coupling rows: with the states relaxed (omega -> 0) the frozen-state
    # stiffness loses each branch's k4 c c^T and must be the machine without the branch
    lin_d = linearise(paper_spec(), damping=True)
    assert lin_d.internal.feet == ["LF", "LB", "RF", "RB"] and not lin_d.internal.held
    relaxed = lin_d.K + lin_d.internal.static_correction()
    assert np.abs(relaxed - lin.K).max() < 1e-5 * np.abs(lin.K).max()
    assert np.abs(lin_d.K - lin.K).max() > 0.1 * np.abs(lin.K).max()     # the frozen branch is stiff


def test_the_feet_loss_is_in_the_damping_ratios():
    # every dashpot and friction damper zeroed but the feet's Maxwell dashpot c1: held
    # fixed, the branch is a loss-free spring (every ratio ~0); as a state it damps the
    # housing's vertical modes
    spec = paper_spec()
    zero = {f"strut_{s}.{part}.{q}": 0.0 for s in ("LF", "LB", "RF", "RB")
            for part, qs in (("damper", ("F0", "C")), ("bushing_lower", ("C_x", "C_y")),
                             ("bushing_upper", ("C_x", "C_y"))) for q in qs}
    zero.update({f"foot_{s}.{q}": 0.0 for s in ("LF", "LB", "RF", "RB") for q in ("c0", "c_x", "c_y")})
    spec = apply_setting(spec, None, zero)[0]
    lin_d = linearise(spec, damping=True)
    f, z, _ = natural_frequencies(lin_d, 0.0, damping=lin_d.D)
    held = linearise(spec, damping=True)
    held.internal = None
    f_h, z_h, _ = natural_frequencies(held, 0.0, damping=held.D)
    assert np.all(np.abs(z_h) < 1e-3)
    assert z[f > 15.0].max() > 0.1


def test_the_drums_inertia_reading_and_what_it_moves(lin):
    # data/machines/paper.toml [assumptions.drum_inertia_axes]: Table 4 as printed, the
    # polar moment about y the smallest; what its note says of it
    spec = paper_spec()
    assert spec.assumption("drum_inertia_axes") == "as printed"
    drum = spec.bodies["drum"]
    I1, I2, I3 = drum.inertia
    assert I2 < min(I1, I3) and abs(I1 / I3 - 1.0) < 0.05         # symmetric about y, polar smallest
    spread = np.sqrt((0.5 * (I1 + I3) - 0.5 * I2) / drum.mass)     # I_t - I_p / 2 = m <a^2>
    assert spread * 1e3 == pytest.approx(134.0, abs=1.0)
    # the gyroscopic shift of modes 3 and 6 at 1000 rpm as the note gives it
    f0 = natural_frequencies(lin, 0.0)[0][:6]
    f1 = natural_frequencies(lin, 1000.0)[0][:6]
    assert 100 * (f1[2] / f0[2] - 1) == pytest.approx(-1.88, abs=0.05)
    assert 100 * (f1[5] / f0[5] - 1) == pytest.approx(1.69, abs=0.05)
