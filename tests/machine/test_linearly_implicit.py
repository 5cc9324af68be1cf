"""The linearly implicit force treatment: its affine models reproduce the laws, and it
simulates what the implicit (Python-load) treatment simulates, evaluating the strut and
foot laws once per step instead of at every Newton residual."""
import numpy as np
import pytest

from washlab.machine.assembly.build import Spin, assemble
from washlab.machine.assembly.equilibrium import solve_equilibrium
from washlab.machine.errors import MachineInputError
from washlab.machine.forces.linearly_implicit import LinearlyImplicitForces
from washlab.machine.solve.simulate import SolverOptions, run

from machine_helpers import paper_spec, spin_scenario, with_dampers


@pytest.fixture(scope="module")
def spec():
    return paper_spec()


@pytest.mark.parametrize("damper", ["haversine", "bouc_wen"])
def test_connectors_carry_the_laws_forces_at_the_predicted_state(spec, damper):
    # at rest the predicted state is the current one: there the native connectors' forces
    # must be the laws' own (strut along P-Q, foot vertical), whatever the damper model
    import exudyn as exu

    machine = assemble(with_dampers(spec, damper), Spin(None))
    solve_equilibrium(machine)
    forces = LinearlyImplicitForces(machine, 1e-3)
    forces.install(0.0)
    law = forces.exact(0.0, forces.kinematics())
    out = exu.OutputVariableType
    for i, conn in enumerate(machine.batch.strut_connectors):
        f = machine.mbs.GetObjectOutput(conn, out.Force)
        assert np.linalg.norm(f) == pytest.approx(abs(law["strut_force"][i]), rel=1e-6)
    for i, conn in enumerate(machine.batch.foot_connectors):
        f = machine.mbs.GetObjectOutput(conn, out.Force)
        assert -f[2] == pytest.approx(law["foot_force"][i], rel=1e-6)


def test_agrees_with_the_implicit_loads_evaluating_the_laws_once_per_step(spec, monkeypatch):
    from washlab.machine.forces import batch
    from washlab.machine.forces import linearly_implicit

    calls = {"implicit": 0, "linearised": 0}

    def counting(cls, name, key):
        fn = getattr(cls, name)

        def wrapped(self, *a, **k):
            calls[key] += 1
            return fn(self, *a, **k)
        monkeypatch.setattr(cls, name, wrapped)

    counting(batch.ForceBatch, "_evaluate", "implicit")
    counting(linearly_implicit.LinearlyImplicitForces, "strut_forces", "linearised")
    scenario = spin_scenario([0.0, 0.5, 0.8], [0.0, 600.0, 600.0])
    new, info_new = run(spec, scenario, SolverOptions(step=1e-3, forces="linearly_implicit"))
    n_new = dict(calls)
    old, info_old = run(spec, scenario, SolverOptions(step=1e-3, forces="implicit",
                                                      newton_contractivity=0.5))
    assert info_new["stats"]["forces"] == "linearly_implicit"
    for name in ("force_LF", "force_RB", "disp_x", "disp_z"):
        a, b = new[name].values, old[name].values
        assert np.max(np.abs(a - b)) <= 0.02 * np.ptp(b), name
    steps = info_new["stats"]["steps"]
    # the new treatment: the strut laws once per step (plus the first step's set-up);
    # the implicit one: the laws at every Newton residual, several per step
    assert n_new["linearised"] <= steps + 1
    assert calls["implicit"] - n_new["implicit"] > 1.5 * info_old["stats"]["steps"]


def test_unknown_force_treatment_is_refused(spec):
    with pytest.raises(MachineInputError, match="force treatment"):
        run(spec, spin_scenario([0.0, 0.1], [0.0, 10.0]), SolverOptions(forces="explicit"), end_time=0.01)
