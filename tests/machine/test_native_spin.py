"""The spinning parts in C++ (spin_parts="compiled"): the tub body's per-step inertia plus
the compiled spin connector are the Python spin loads (washlab.machine.parts.spinning) exactly,
on any state, and they run the same discrete solution with fewer Newton iterations."""
import warnings

import numpy as np
import pytest

from washlab.machine.native import forces as native
from washlab.machine.assembly.build import AssemblyOptions, Spin, assemble
from washlab.machine.solve.simulate import SolverOptions, run

from machine_helpers import paper_spec, spin_scenario


@pytest.fixture(scope="module")
def spec():
    return paper_spec()


@pytest.fixture(scope="module")
def scenario():
    return spin_scenario([0.0, 0.3, 0.6, 2.0], [0.0, 400.0, 400.0, 1000.0])


def machine(spec, scenario, spin_parts):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return assemble(spec, Spin(scenario.spin, scenario.axis, scenario.unbalance_mass,
                                   scenario.unbalance_position, profile=(scenario.time, scenario.omega)),
                        AssemblyOptions(forces="native", spin_parts=spin_parts))


def residual(m, q, v, a, t):
    """M(q) a - f(q, v, t) of the ODE2 equations (constraint forces at zero multipliers)."""
    import exudyn as exu

    mbs = m.mbs
    solver = exu.MainSolverImplicitSecondOrder()
    settings = exu.SimulationSettings()
    settings.solutionSettings.writeSolutionToFile = False     # no solution/ folder in the cwd
    solver.InitializeSolver(mbs, settings)
    sd = mbs.systemData
    sd.SetODE2Coordinates(q)
    sd.SetODE2Coordinates_t(v)
    sd.SetODE2Coordinates_tt(a)
    sd.SetTime(t)
    if m.batch.spin_tub is not None:
        m.batch.spin_tub.update(t)
    solver.ComputeMassMatrix(mbs)
    M = np.array(solver.GetSystemMassMatrix())
    solver.ComputeODE2RHS(mbs)
    f = np.array(solver.GetSystemResidual())[:len(q)]
    return M @ a - f


def test_connector_and_tub_inertia_are_the_python_spin_loads(spec, scenario):
    import exudyn as exu

    loads, compiled = machine(spec, scenario, "loads"), machine(spec, scenario, "compiled")
    n = loads.mbs.systemData.ODE2Size()
    assert compiled.mbs.systemData.ODE2Size() == n       # the unbalance is no body here
    rng = np.random.default_rng(7)
    out = exu.OutputVariableType
    for _ in range(6):
        q = rng.normal(0.0, 2e-3, n)
        v = rng.normal(0.0, 0.2, n)
        a = rng.normal(0.0, 20.0, n)
        t = float(rng.uniform(0.05, 1.95))
        r_loads = residual(loads, q, v, a, t)
        r_comp = residual(compiled, q, v, a, t)
        get, tub = loads.mbs.GetNodeOutput, loads.nodes["tub"]
        F, T = loads.spin_loads.loads(t, get(tub, out.RotationMatrix), None, get(tub, out.Acceleration),
                                      get(tub, out.AngularVelocity), get(tub, out.AngularAcceleration))
        scale = np.linalg.norm(F) + np.linalg.norm(T)
        assert scale > 1.0                                # the spin loads matter at these states
        assert np.max(np.abs(r_comp - r_loads)) <= 1e-10 * scale, t
    # and the check can fail: without the connector the residuals differ by its loads
    compiled.mbs.SetObjectParameter(compiled.batch.spin_tub.connector, "activeConnector", False)
    assert np.max(np.abs(residual(compiled, q, v, a, t) - r_loads)) > 0.01 * scale


def test_fourier_terms_are_the_model_terms(spec, scenario):
    from washlab.machine.native.spin import FourierTerms

    model = machine(spec, scenario, "compiled").batch.spin_tub.model
    fast = FourierTerms(model)
    assert fast.ok
    rng = np.random.default_rng(11)
    for phi, dphi, ddphi in zip(rng.uniform(-50, 50, 20), rng.uniform(-120, 120, 20), rng.uniform(-9, 9, 20)):
        for a, b in zip(fast(phi, dphi, ddphi), model.terms(phi, dphi, ddphi)):
            a, b = np.asarray(a, float), np.asarray(b, float)
            assert np.max(np.abs(a - b)) <= 1e-11 * max(1.0, np.abs(b).max())


def test_a_step_of_another_size_is_solved_again_with_its_inertia(spec, scenario, monkeypatch):
    # the tub's inertia is set for the next step's end from a guess of its size; a wrong
    # guess makes the commit set it for the actual end and Exudyn solve the step again,
    # so the run equals the one with the right guesses
    options = SolverOptions(step=2e-3, newton_relative_tolerance=1e-9, newton_absolute_tolerance=1e-9,
                            spin_parts="compiled")
    right, _ = run(spec, scenario, options, end_time=0.5)
    monkeypatch.setattr(native.NativeForces, "_step_size", lambda self: 0.7 * self.step)
    wrong, _ = run(spec, scenario, options, end_time=0.5)
    for name in ("force_LF", "disp_z"):
        a, b = wrong[name].values, right[name].values
        assert np.max(np.abs(a - b)) <= 1e-6 * np.ptp(b), name


def test_same_solution_as_the_python_loads_with_fewer_newton_iterations(spec, scenario):
    # a fresh Newton matrix every step: with the spin loads in it Newton converges in
    # fewer iterations than with them as loads outside it
    recs, stats = {}, {}
    for spin_parts in ("loads", "compiled"):
        options = SolverOptions(step=1e-3, newton_relative_tolerance=1e-9, newton_absolute_tolerance=1e-9,
                                jacobian_every_step=True, spin_parts=spin_parts)
        recs[spin_parts], info = run(spec, scenario, options, end_time=1.0)
        stats[spin_parts] = info["stats"]
    # the same discrete equations (the loads are equal on every state)
    for name in ("force_LF", "force_RB", "disp_x", "disp_z"):
        a, b = recs["compiled"][name].values, recs["loads"][name].values
        assert np.max(np.abs(a - b)) <= 1e-4 * np.ptp(b), name
    # in Newton's matrix: fewer iterations per step
    assert stats["compiled"]["newton_iterations_per_step"] < 0.8 * stats["loads"]["newton_iterations_per_step"]


def test_tabulated_terms_are_the_terms_computed_one_by_one(spec, scenario):
    # SpinParameters.tabulate: the step ends' terms by blocks (FourierTerms.table) set the
    # same parameters as FourierTerms one time at a time, on the grid and across a block's
    # end; off the grid the terms are computed
    from washlab.machine.native.spin import BLOCK

    m = machine(spec, scenario, "compiled")
    p = m.batch.spin_tub
    names = ((p.body, "physicsCenterOfMass"), (p.body, "physicsInertia"),
             (p.connector, "offset"), (p.connector, "damping"))

    def parameters(t, step):
        p.t = float("nan")
        if step is None:
            p._table = None
        else:
            p.tabulate(step, 2.0)
        p.update(t)
        return [np.asarray(m.mbs.GetObjectParameter(item, name), float) for item, name in names]

    step = 2.0 / 2667
    for t in (0.0, 3 * step, (BLOCK - 1) * step, BLOCK * step, 2667 * step, 2668 * step, 0.31234):
        got, want = parameters(t, step), parameters(t, None)
        for a, b in zip(got, want):
            assert np.max(np.abs(a - b)) <= 1e-12 * max(1.0, np.abs(b).max()), t
    p.tabulate(step, 2.0)
    assert p._row(0.31234) is None and p._row(3 * step) is not None and p._row(2669 * step) is None


def test_maxwell_commit_reads_the_feet_compressions_of_their_connectors(spec, scenario):
    # NativeForces._commit_maxwell takes the feet's compressions from the housing node
    # (one output for all feet), not from each foot connector: the same numbers
    import exudyn as exu

    options = SolverOptions(step=1e-3, spin_parts="compiled")
    captured = {}
    rec, _ = run(spec, scenario, options, end_time=0.8,
                 on_assembled=lambda machine: captured.setdefault("m", machine))
    b = captured["m"].batch
    assert b._maxwell_index
    D = exu.OutputVariableType.Displacement
    for k, i in enumerate(b._maxwell_index):
        z = b.feet[i].z_pre - b.mbs.GetObjectOutput(b.foot_connectors[i], D)[2]
        assert abs(b._z[k] - z) <= 1e-12 * max(1e-3, abs(z))
        t_n, _, _ = b.mbs.GetObjectParameter(b.maxwell[i], "stiffness")
        assert t_n == pytest.approx(0.8)
    # the commit's affine update w' = a w + b dz is the exact Maxwell step of the laws
    from washlab.components.laws.feet import maxwell_branch_deflection
    for (a, bb), (k4, c1) in zip(b._maxwell_ab, b._k4c1):
        for w, dz in ((0.0, 1e-5), (3e-5, -2e-6), (-1e-4, 4e-5)):
            exact = maxwell_branch_deflection(w, dz, b._maxwell_dt, k4=k4, c1=c1)
            assert a * w + bb * dz == pytest.approx(float(exact), rel=1e-12, abs=1e-18)
