"""The native force path: its compiled laws are made from the components/ laws (one body,
evaluated here by Exudyn from the compiled expression and over plain floats, against the
components/ function over numpy), and the machine it builds is the batch path's machine
(equilibrium, dynamics) with no Python law in Newton."""
import itertools

import numpy as np
import pytest

from washlab.components.laws.feet import MaxwellFoot, foot_lateral
from washlab.components.laws.ops import NUMPY
from washlab.components.laws.springs import strut_spring
from washlab.components.registry import FAMILIES, PER_STEP, get_model
from washlab.machine.native import laws as nl
from washlab.machine.assembly.build import AssemblyOptions, Spin, assemble
from washlab.machine.assembly.equilibrium import solve_equilibrium
from washlab.machine.errors import MachineInputError
from washlab.machine.native.forces import unsupported
from washlab.machine.solve.simulate import SolverOptions, run

from machine_helpers import library_record, paper_spec, spin_scenario, with_dampers

REL = 1e-12


@pytest.fixture(scope="module")
def spec():
    return paper_spec()


@pytest.fixture(scope="module")
def mbs():
    import exudyn as exu

    return exu.SystemContainer().AddSystem()


def compiled(mbs, function, name, item_type):
    from exudyn.utilities import CreateSymbolicUserFunction

    sym = CreateSymbolicUserFunction(mbs, function, name, itemTypeName=item_type)
    nl.keep_alive(sym)
    return sym


def close(a, b, scale):
    return abs(a - b) <= REL * max(abs(b), scale)


V = np.concatenate([np.linspace(-0.3, 0.3, 61), [0.0, 1e-9, -1e-9, 0.0125, -0.0125, 0.0365, 0.05]])


@pytest.mark.parametrize("model", ["haversine", "arctan", "coulomb", "bingham"])
def test_strut_expression_is_the_components_law(mbs, spec, model):
    # Eq. (2) + the damper on a grid of lengths (both sides of lift-off) and velocities,
    # as floats and compiled; the explicit laws pass the per-step force through unchanged
    spring = dict(spec.components["strut_LF.spring"].params)
    damper = library_record("strut_damper", model)
    L_ref, offset = 0.45, 0.33
    f_float = nl.strut_function(nl.FLOAT, spring, model, damper, L_ref, offset)
    f_sym = compiled(mbs, nl.strut_function(nl.symbolic_ops(), spring, model, damper, L_ref, offset),
                     "springForceUserFunction", "ObjectConnectorSpringDamper")
    spec_damper = get_model("strut_damper", model)
    law = None if spec_damper.extra["native"] == PER_STEP else spec_damper.law
    n = 0
    for dl, v in itertools.product(np.linspace(-0.08, 0.08, 17), V):
        F_spring = float(strut_spring(L_ref + dl - offset, **spring))
        if law is None:
            expected = -(F_spring + 7.5)         # the per-step force, set as `force`
        else:
            expected = -(F_spring + float(law(-v, **damper)))
        for f in (f_float, f_sym.Evaluate):
            got = f(mbs, 0.0, 0, float(dl), float(v), 0.0, 0.0, 7.5)
            assert close(got, expected, 1e-9 * abs(F_spring) + 1e-12), (model, dl, v, got, expected)
            n += 1
    assert n == 2 * 17 * len(V)


@pytest.mark.parametrize("model", ["foot_linear", "foot_maxwell"])
def test_foot_expression_is_the_components_law(mbs, model):
    p = library_record("foot", model)
    lateral = {k: p[k] for k in ("k_x", "k_y", "c_x", "c_y")}
    z_pre = 3.1e-4
    f_float = nl.foot_function(nl.FLOAT, model, p, z_pre, lateral)
    f_sym = compiled(mbs, nl.foot_function(nl.symbolic_ops(), model, p, z_pre, lateral),
                     "springForceUserFunction", "ObjectConnectorCartesianSpringDamper")
    spec = get_model("foot", model)
    for dz, dx, vz, vx in itertools.product(np.linspace(-3e-4, 2e-4, 11), (-1e-4, 2e-5),
                                            (-0.2, 0.0, 0.03), (0.01, -0.05)):
        z, zd = z_pre - dz, -vz
        if spec.stateful:                     # Eq. (14) with the Maxwell branch unloaded
            Fz = spec.law.force(spec.law.initial_state(p, z), z, zd, p)
        else:
            Fz = float(spec.law(z, zd, **p))
        Fx, Fy = (float(f) for f in foot_lateral(dx, -dx, vx, 2 * vx, **lateral))
        for f in (f_float, f_sym.Evaluate):
            got = f(mbs, 0.0, 0, [dx, -dx, dz], [vx, 2 * vx, vz], [0.0] * 3, [0.0] * 3, [0.0] * 3)
            for a, b in zip(got, (Fx, Fy, -Fz)):
                assert close(a, b, 1e-12 + 1e-9 * abs(Fz)), (model, dz, vz, got, (Fx, Fy, -Fz))


def test_maxwell_branch_is_the_exact_update(mbs):
    # the branch force at (t, z) from the committed (t_n, u_n, z_n) is k4 (z - u) with u the
    # components/ law's exact update over the step (and the committed state for no step)
    p = library_record("foot", "foot_maxwell")
    law = MaxwellFoot()
    z_pre = 3.1e-4
    f_float = nl.maxwell_function(nl.FLOAT, p["k4"], p["c1"], z_pre)
    f_sym = compiled(mbs, nl.maxwell_function(nl.symbolic_ops(), p["k4"], p["c1"], z_pre),
                     "springForceUserFunction", "ObjectConnectorCartesianSpringDamper")
    t_n = 0.37
    for z_n, u_n, dz, dt in itertools.product((2.9e-4, 3.3e-4), (2.8e-4, 3.4e-4),
                                              (-2e-5, 0.0, 4e-5), (0.0, 1e-4, 1e-3, 2e-3, 0.05)):
        z = z_pre - dz
        u = law.exact_update(np.array([u_n]), z_n, z, dt, p)[0] if dt > 0 else u_n
        expected = p["k4"] * (z - u)
        for f in (f_float, f_sym.Evaluate):
            got = f(mbs, t_n + dt, 0, [0.0, 0.0, dz], [0.0] * 3, [t_n, z_n - u_n, z_n], [0.0] * 3,
                    [0.0] * 3)
            # rounding scale: u and z are ~3e-4 m, k4 (z - u) cancels them
            assert close(-got[2], expected, p["k4"] * z_pre), (z_n, u_n, dz, dt, got, expected)


def test_the_native_forms_are_the_registrys_laws():
    # no second copy: what compiles is the components/ function the registry names, and the
    # symbolic namespace offers every operation the laws may use
    for family in ("strut_damper", "strut_spring", "foot"):
        for model, spec in FAMILIES[family].items():
            if "native" in spec.extra:
                assert nl.native_law(family, model) is spec.extra["native"]
                assert callable(spec.extra["native"]) or spec.extra["native"] == PER_STEP
            else:
                with pytest.raises(MachineInputError, match="has no native law; models with one"):
                    nl.native_law(family, model)
    assert nl.native_law("strut_damper", "arctan") is get_model("strut_damper", "arctan").law
    assert set(vars(nl.symbolic_ops())) == set(vars(NUMPY)) == set(vars(nl.FLOAT))
    assert nl.NATIVE_DAMPERS == ("coulomb", "bingham", "arctan", "haversine")
    assert nl.EXPLICIT_DAMPERS == ("coulomb", "bingham")
    assert nl.NATIVE_FEET == ("foot_linear", "foot_maxwell")


def test_spin_angle_is_the_scenarios_integral(mbs):
    scenario = spin_scenario([0.0, 0.5, 1.2, 2.0, 3.0], [30.0, 300.0, 300.0, 1000.0, 400.0])
    f_sym = compiled(mbs, nl.drive_offset_functions(nl.symbolic_ops(), scenario.time, scenario.omega)[0],
                     "offsetUserFunction", "ObjectJointGeneric")
    for t in np.linspace(0.0, 4.0, 401):
        phi, dphi, _ = scenario.spin(float(t))
        a, b = nl.spin_angle(nl.FLOAT, float(t), scenario.time, scenario.omega)
        assert close(a, phi, 1e-9) and close(b, dphi, 1e-9), t
        got = f_sym.Evaluate(mbs, float(t), 0, [0.5, 0.0, 0.0, 0.0, 0.0, 0.0])
        assert close(got[5], 0.5 * phi, 1e-9) and max(abs(x) for x in got[:5]) == 0.0


def test_stateful_dampers_are_left_to_the_batch_path(spec):
    bw = with_dampers(spec, "bouc_wen")
    assert sorted(unsupported(bw)) == [f"strut_{s}.damper" for s in ("LB", "LF", "RB", "RF")]
    assert unsupported(spec) == []
    with pytest.raises(MachineInputError, match="no native law"):
        assemble(bw, Spin(None), AssemblyOptions(forces="native"))


@pytest.mark.parametrize("spin_parts", ["compiled", "unbalance_body", "drum_body", "loads"])
def test_native_equilibrium_is_the_batch_equilibrium(spec, spin_parts):
    out = {}
    for forces in ("batch", "native"):
        m = assemble(spec, Spin(None), AssemblyOptions(forces=forces, spin_parts=spin_parts))
        out[forces] = solve_equilibrium(m)
    for s, f in out["batch"]["foot_forces_N"].items():
        assert out["native"]["foot_forces_N"][s] == pytest.approx(f, rel=1e-9)
    for s, f in out["batch"]["strut_forces_N"].items():
        assert out["native"]["strut_forces_N"][s] == pytest.approx(f, rel=1e-9)
    h_b, h_n = (out[k]["bodies"]["housing"]["dx_mm"] for k in ("batch", "native"))
    assert np.allclose(h_b, h_n, atol=1e-6)


def test_native_simulates_the_batch_machine_without_python_laws_in_newton(spec, monkeypatch):
    from washlab.machine.forces import batch

    calls = [0]
    fn = batch.ForceBatch._evaluate

    def counting(self, *a, **k):
        calls[0] += 1
        return fn(self, *a, **k)
    monkeypatch.setattr(batch.ForceBatch, "_evaluate", counting)
    scenario = spin_scenario([0.0, 0.5, 0.8], [0.0, 600.0, 600.0])
    new, info = run(spec, scenario, SolverOptions(step=1e-3))
    n_native = calls[0]
    old, _ = run(spec, scenario, SolverOptions(step=1e-3, forces="implicit"))
    assert info["stats"]["forces"] == "native"
    # the Python laws ran only for the equilibrium report and the start, never per step
    assert n_native <= 5 < info["stats"]["steps"]
    # (the accelerations, twice differentiated positions, carry the Newton tolerance at this
    # step: they are compared with the full formulation at 0.5 ms in test_dynamics.py)
    for name in ("force_LF", "force_RB", "disp_x", "disp_z"):
        a, b = new[name].values, old[name].values
        assert np.max(np.abs(a - b)) <= 0.01 * np.ptp(b), name
