"""Free vibration against the linearisation, energy sanity, every damper model running,
and the fast formulation against the full one."""
import numpy as np
import pytest

from washlab.machine.assembly.build import AssemblyOptions, Spin, assemble
from washlab.machine.linear.linearise import linearise, undamped_modes
from washlab.machine.solve.simulate import SolverOptions, run

from machine_helpers import free_run, paper_spec, spin_scenario, with_dampers


@pytest.fixture(scope="module")
def spec():
    return paper_spec()


def _zero_crossing_frequency(t, x):
    x = x - x.mean()
    i = np.flatnonzero((x[:-1] < 0) & (x[1:] >= 0))
    tc = t[i] - x[i] * (t[i + 1] - t[i]) / (x[i + 1] - x[i])
    return (len(tc) - 1) / (tc[-1] - tc[0])


@pytest.mark.parametrize("mode", [1, 2, 5])
def test_free_vibration_matches_the_linearisation(spec, mode):
    # undamped machine started with the velocity of one linear mode: the nonlinear
    # simulation must oscillate at that mode's frequency
    lin = linearise(spec)
    f, Phi = undamped_modes(lin)
    machine = assemble(spec, Spin(None), AssemblyOptions(damping=False, unbalance="rigid"))
    v0 = lin.N.T @ Phi[:, mode - 1]
    v0 *= 2e-3 / np.max(np.abs(v0[:12]))          # a few mm/s at the tub and housing
    t, qt, _, _, _ = free_run(machine, 3.0, 2e-3, v0)
    # the tub coordinate that moves most in this mode
    shape = lin.T @ Phi[:, mode - 1]
    k = int(np.argmax(np.abs(shape[:6]) * np.array([1, 1, 1, 0.3, 0.3, 0.3])))
    assert _zero_crossing_frequency(t, qt[:, k]) == pytest.approx(f[mode - 1], rel=0.01)


def test_no_energy_gain_without_input(spec):
    # damped machine at standstill, kicked: its mechanical energy (linearised quadratic
    # form about the equilibrium) must never exceed the initial one, and must decay
    lin = linearise(spec)
    f, Phi = undamped_modes(lin)
    machine = assemble(spec, Spin(None), AssemblyOptions(damping=True, unbalance="rigid"))
    eta0 = Phi[:, :6].sum(axis=1)
    v0 = lin.N.T @ eta0
    v0 *= 5e-3 / np.max(np.abs(v0[:12]))
    t, qt, vt, qh, vh = free_run(machine, 2.0, 2e-3, v0)
    Tinv = np.linalg.inv(lin.T)
    x = np.hstack([qt - qt[0], qh - qh[0]])     # Rxyz angles ~ rotation vector here
    v = np.hstack([vt, vh])
    eta, etad = x @ Tinv.T, v @ Tinv.T
    E = 0.5 * np.einsum("ni,ij,nj->n", etad, lin.M, etad) + 0.5 * np.einsum("ni,ij,nj->n", eta, lin.K, eta)
    E0 = 0.5 * (lin.N @ v0) @ lin.M @ (lin.N @ v0)
    assert E[0] == pytest.approx(E0, rel=0.02)           # the quadratic form is the right energy
    assert np.max(E) <= 1.02 * E0
    assert E[-1] < 0.2 * E0


@pytest.mark.parametrize("model", ["coulomb", "bingham", "arctan", "haversine", "bouc_wen", "iwan"])
def test_every_damper_model_assembles_and_runs(spec, model):
    # Section 4.2's identified parameters of each model on all four struts; a short spin-up
    scenario = spin_scenario([0.0, 0.6], [0.0, 400.0])
    rec, info = run(with_dampers(spec, model), scenario, SolverOptions(step=2e-3))
    weight = sum(b.mass for b in spec.bodies.values()) * 9.80665 - 0.3 * 9.80665 + 0.5 * 9.80665
    total = sum(rec[f"force_{s}"].values for s in ("LF", "LB", "RF", "RB"))
    assert np.all(np.isfinite(total))
    # the feet carry the weight on average, and the tub moves (mm, not metres)
    assert total.mean() == pytest.approx(weight, rel=0.02)
    disp = np.abs(rec["disp_x"].values).max()
    assert 1e-6 < disp < 0.02


@pytest.mark.slow
def test_fast_formulation_agrees_with_full(spec):
    # the same short spin-up with the drum and motor rotor as spinning bodies (full) and as
    # exact loads (fast); small step so that the full formulation's rotor (11x) is resolved
    scenario = spin_scenario([0.0, 0.8], [0.0, 400.0])
    full, _ = run(spec, scenario, SolverOptions(step=5e-4, formulation="full", forces="implicit"))
    # both fast treatments: the spinning parts as Python loads (implicit), and the drum as a
    # body on a compiled drive with compiled laws (native)
    for forces in ("implicit", "native"):
        fast, info = run(spec, scenario, SolverOptions(step=5e-4, formulation="fast", forces=forces))
        assert info["stats"]["forces"] == forces
        for name in ("force_LF", "force_RB", "disp_x", "disp_z", "acc_a1z"):
            a, b = fast[name].values, full[name].values
            assert np.max(np.abs(a - b)) <= 0.01 * np.ptp(b), (forces, name)
