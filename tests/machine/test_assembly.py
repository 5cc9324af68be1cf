"""Assembly of the paper's machine: degrees of freedom and static equilibrium."""
import numpy as np
import pytest

from washlab.machine.assembly.build import AssemblyOptions, Spin, assemble, degrees_of_freedom, start
from washlab.machine.assembly.spin_parts import merged_loads
from washlab.machine.assembly.suspension import add_strut
from washlab.machine.assembly.equilibrium import solve_equilibrium
from washlab.machine.errors import MachineInputError

from machine_helpers import paper_spec, with_dampers


@pytest.fixture(scope="module")
def spec():
    return paper_spec()


@pytest.mark.parametrize("formulation", ["fast", "full"])
def test_twelve_mechanical_degrees_of_freedom(spec, formulation):
    # Section 3.2: 13 rigid bodies, constraints removing 66 DOF -> 12; plus the Maxwell
    # state of each foot (Eq. 14)
    dof = degrees_of_freedom(assemble(spec, options=AssemblyOptions(formulation=formulation)))
    assert dof["mechanical"] == 12
    assert dof["redundant_constraints"] == 0
    assert dof["internal_states"] == 4


@pytest.mark.parametrize("model, extra", [("bouc_wen", 4), ("iwan", 20), ("haversine", 0)])
def test_internal_states_of_stateful_dampers_are_counted(spec, model, extra):
    dof = degrees_of_freedom(assemble(with_dampers(spec, model)))
    assert dof["mechanical"] == 12
    assert dof["internal_states"] == 4 + extra


def test_equilibrium_close_to_table4_and_feet_carry_the_weight(spec):
    machine = assemble(spec)
    report = solve_equilibrium(machine)
    # the preloads (strut spring offset, foot compression) put the equilibrium at Table 4
    assert report["max_translation_mm"] < 1.0
    assert report["max_rotation_deg"] < 0.5
    total = sum(b.mass for b in spec.bodies.values())
    g = float(np.linalg.norm(spec.assumption("gravity")))
    assert sum(report["foot_forces_N"].values()) == pytest.approx(total * g, rel=1e-6)
    # the front feet carry more: the centre of mass is in front of the feet's centre
    f = report["foot_forces_N"]
    assert f["LF"] > f["LB"] and f["RF"] > f["RB"]


def test_fast_and_full_formulations_share_the_equilibrium(spec):
    a = solve_equilibrium(assemble(spec, options=AssemblyOptions(formulation="fast")))
    b = solve_equilibrium(assemble(spec, options=AssemblyOptions(formulation="full")))
    for s in a["foot_forces_N"]:
        assert a["foot_forces_N"][s] == pytest.approx(b["foot_forces_N"][s], rel=1e-6)
    assert a["bodies"]["housing"]["dx_mm"] == pytest.approx(b["bodies"]["housing"]["dx_mm"], abs=1e-4)


def test_unknown_formulation_is_refused(spec):
    with pytest.raises(MachineInputError, match="formulation"):
        assemble(spec, options=AssemblyOptions(formulation="adams"))


def test_a_strut_step_alone_adds_its_bodies_joints_bushings_and_force_element(spec):
    # the steps of assemble run on their own: the tub and the housing, then one strut
    b = start(spec, Spin(), AssemblyOptions())
    merged_loads(b)
    b.add_body("housing", b.parts["housing"])
    first = b.mbs.systemData.NumberOfObjects()
    add_strut(b, "LF", float(spec.assumption("strut_spring_length_offset")))
    names = [b.mbs.GetObject(i)["name"] for i in range(first, b.mbs.systemData.NumberOfObjects())]
    assert names == ["piston_LF", "cylinder_LF", "hooke_upper_LF", "hooke_lower_LF", "cylindrical_LF",
                     "strut_LF.bushing_upper", "strut_LF.bushing_lower", "strut_LF_tangent"]
    P, Q = spec.point("P_LF"), spec.point("Q_LF")
    assert b.machine.struts["LF"].length_ref == pytest.approx(float(np.linalg.norm(Q - P)), rel=1e-15)


def test_unknown_spin_part_treatment_is_refused_with_the_valid_names(spec):
    with pytest.raises(MachineInputError, match="compiled, unbalance_body, drum_body, loads"):
        assemble(spec, options=AssemblyOptions(forces="native", spin_parts="wheel"))
