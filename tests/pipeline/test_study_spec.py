"""Study specs: one-at-a-time and grid expansion, groups, ranges, units, and bad specs."""
import math
from pathlib import Path

import numpy as np
import pytest

from washlab.machine.model.spec import PAPER_MACHINE
from washlab.machine.model.machine_file import load_machine_toml
from washlab.pipeline.errors import PipelineInputError
from washlab.pipeline.study.spec import expand, load_study, read_toml, study_kind

SCENARIO = PAPER_MACHINE.parents[1] / "scenarios" / "ramp_1000rpm.toml"
HEAD = f"""
[study]
name = "t"
design = "{{design}}"
[base]
machine = "{PAPER_MACHINE}"
"""
EIGEN = """
[responses]
eigenfrequencies = true
"""


def write(tmp_path, text, name="spec.toml"):
    path = tmp_path / name
    path.write_text(text)
    return path


def study(tmp_path, params, design="one_at_a_time", responses=EIGEN):
    return load_study(write(tmp_path, HEAD.format(design=design) + params + responses))


def test_one_at_a_time_around_the_base(tmp_path):
    s = study(tmp_path, """
[[parameters]]
label = "C"
target = "strut_*.damper.C"
factors = [0.5, 1.0, 2.0]
[[parameters]]
label = "k_t front"
target = "top_spring_front.k_t"
unit = "N/mm"
values = [1.0, 3.0]
""")
    spec = load_machine_toml(PAPER_MACHINE)
    points = expand(s)
    # the base, then each parameter's values; factor 1 is the base point itself
    assert [p.varied for p in points] == ["base", "C", "C", "k_t front", "k_t front"]
    assert points[0].setting == {}
    half = points[1].setting
    assert sorted(half) == [f"strut_{x}.damper.C" for x in ("LB", "LF", "RB", "RF")]
    for slot in ("LF", "LB", "RF", "RB"):   # the four dampers differ: each is scaled
        base = spec.components[f"strut_{slot}.damper"].params["C"]
        assert half[f"strut_{slot}.damper.C"] == pytest.approx(0.5 * base)
    assert points[3].setting == {"top_spring_front.k_t": pytest.approx(1000.0)}   # 1 N/mm in SI
    assert points[3].index == {"C": None, "k_t front": 0}


def test_grid_is_every_combination_once(tmp_path):
    s = study(tmp_path, """
[[parameters]]
target = "foot_*.k_x"
factors = [0.5, 2.0]
[[parameters]]
target = "tub.mass"
range = [20.0, 30.0]
num = 3
""", design="grid")
    points = expand(s)
    assert len(points) == 6
    combos = {(p.index["foot_*.k_x"], p.index["tub.mass"]) for p in points}
    assert combos == {(i, j) for i in range(2) for j in range(3)}
    masses = sorted({p.setting["tub.mass"] for p in points})
    assert masses == pytest.approx([20.0, 25.0, 30.0])


def test_log_range_of_factors_and_points_and_bodies(tmp_path):
    s = study(tmp_path, """
[[parameters]]
target = "points.R_*.z"
values = [-50.0, -30.0]
unit = "mm"
[[parameters]]
target = "strut_LF.bushing_lower.K_y"
range = [0.25, 4.0]
num = 5
spacing = "log"
relative = true
""")
    p_points, p_bush = s.parameters
    assert len(p_points.targets) == 4 and p_points.values[0] == (-0.05,) * 4
    assert p_points.unit == "m"
    factors = [p_bush.factor(k) for k in range(5)]
    assert factors == pytest.approx([0.25, 0.5, 1.0, 2.0, 4.0])
    assert p_bush.unit == "N m/rad"


def test_scenario_parameter_takes_the_scenario_base(tmp_path):
    s = study(tmp_path, """
[[parameters]]
target = "scenario.unbalance_mass"
values = [0.5, 1.0]
""", responses=f"""
[responses]
scenario = "{SCENARIO}"
objectives = ["F_D"]
""")
    assert s.parameters[0].base == (0.5,)          # data/scenarios/ramp_1000rpm.toml
    assert [p.setting for p in expand(s)] == [{}, {"scenario.unbalance_mass": 1.0}]


BAD = [
    ("[study]\ndesing = 'grid'", "[study]"),
    ("[[parameters]]\ntarget = 'strut_*.dumper.C'\nfactors = [2.0]", "parameters[0].target"),
    ("[[parameters]]\ntarget = 'strut_LF.damper.Q'\nfactors = [2.0]", "has no parameter 'Q'"),
    ("[[parameters]]\ntarget = 'tub.mass'\nfactors = [2.0]\nvalues = [3.0]", "parameters[0]"),
    ("[[parameters]]\ntarget = 'tub.mass'\nrange = [0.0, 2.0]\nspacing = 'log'", "parameters[0].range"),
    ("[[parameters]]\ntarget = 'strut_LF.spring.k_s'\nvalues = [2.0]\nunit = 'N s/mm'", "parameters[0].unit"),
    ("[[parameters]]\ntarget = 'scenario.unbalance_mass'\nvalues = [1.0]", "parameters[0].target"),
    ("[[parameters]]\ntarget = 'tub.mass'\nfactors = []", "parameters[0].factors"),
    ("[[parameters]]\ntarget = 'tub.mass'\nfactors = [2.0]\n[[parameters]]\ntarget = 'tub.mass'\n"
     "label = 'again'\nfactors = [3.0]", "set by both"),
    # TOML's true is a Python int and a string is truthy: neither may pass for a number or a flag
    ("[[parameters]]\ntarget = 'tub.mass'\nrange = [0.5, 2.0]\nrelative = 'no'", "parameters[0].relative"),
    ("[[parameters]]\ntarget = 'tub.mass'\nrange = [true, 30.0]", "parameters[0].range"),
    ("[[parameters]]\ntarget = 'tub.mass'\nlabel = 'm'\nfactors = [2.0]\n[[parameters]]\n"
     "target = 'drum.mass'\nlabel = 'm / base'\nfactors = [2.0]", "factor column"),
    # a value the machine refuses stops at load, not at its point after the others ran
    ("[[parameters]]\ntarget = 'tub.mass'\nfactors = [0.5, -1.0]", "mass must be positive"),
]


@pytest.mark.parametrize("text, key", BAD)
def test_bad_spec_names_file_and_key(tmp_path, text, key):
    head = HEAD.format(design="one_at_a_time")
    if text.startswith("[study]"):
        head = head.replace('design = "one_at_a_time"', text.splitlines()[1])
        text = "[[parameters]]\ntarget = 'tub.mass'\nfactors = [2.0]"
    path = write(tmp_path, head + text + EIGEN)
    with pytest.raises(PipelineInputError) as err:
        load_study(path)
    assert str(path) in str(err.value) and key in str(err.value)


@pytest.mark.parametrize("responses, key", [
    ("[responses]\n", "responses"),
    ("[responses]\nobjectives = ['F_D']\n", "responses.scenario"),
    (f"[responses]\nscenario = '{SCENARIO}'\nobjectives = ['F_X']\n", "responses.objectives"),
    (f"[responses]\nscenario = '{SCENARIO}'\n[[responses.outputs]]\nsignal = 'disp_q'\n",
     "responses.outputs[0].signal"),
    (f"[responses]\nscenario = '{SCENARIO}'\n[[responses.outputs]]\nsignal = 'disp_x'\n"
     "window = [2.0, 1.0]\n", "responses.outputs[0].window"),
    ("[responses]\neigenfrequencies = true\nmodes = [0, 13]\n", "responses.modes"),
    ("[responses]\neigenfrequencies = true\nscenario = 'nowhere.toml'\n", "responses.scenario"),
    ("[responses]\neigenfrequencies = true\nmodes = [true]\n", "responses.modes"),
    # the 20 s ramp: an end past it, or a window after the simulated span, is refused before
    # any simulation runs
    (f"[responses]\nscenario = '{SCENARIO}'\nend = 30.0\n", "responses.end"),
    (f"[responses]\nscenario = '{SCENARIO}'\nend = 8.0\n[[responses.outputs]]\nsignal = 'disp_x'\n"
     "window = [9.0, 10.0]\n", "responses.outputs[0].window"),
])
def test_bad_responses(tmp_path, responses, key):
    path = write(tmp_path, HEAD.format(design="grid")
                 + "[[parameters]]\ntarget = 'tub.mass'\nfactors = [2.0]\n" + responses)
    with pytest.raises(PipelineInputError) as err:
        load_study(path)
    assert str(path) in str(err.value) and key in str(err.value)


def test_bad_base_and_bad_toml(tmp_path):
    path = write(tmp_path, "[study]\nname = 't'\n[base]\nmachine = 'missing.toml'\n"
                 "[[parameters]]\ntarget = 'tub.mass'\nfactors = [2.0]\n" + EIGEN)
    with pytest.raises(PipelineInputError, match="base.machine"):
        load_study(path)
    broken = write(tmp_path, "[study\nname = 1", "broken.toml")
    with pytest.raises(PipelineInputError, match="broken.toml"):
        load_study(broken)


def test_shipped_specs_load(tmp_path):
    folder = Path(PAPER_MACHINE).parents[1] / "studies"
    specs = sorted(folder.glob("*.toml"))
    assert specs
    for path in specs:
        if study_kind(read_toml(path), path) != "parameters":
            continue                      # the balancer's specs belong to its sweep
        s = load_study(path)
        assert len(expand(s)) >= 2
        assert all(math.isfinite(v) for p in s.parameters for row in p.values for v in row)
        assert not np.any([p.base[0] == 0 for p in s.parameters])


def test_a_grid_too_large_is_refused_before_it_is_expanded(tmp_path):
    # 1e9 points: refused by counting, not by building a list of them
    params = "".join(f"[[parameters]]\ntarget = '{body}.mass'\nrange = [10.0, 30.0]\nnum = 1000\n"
                     for body in ("tub", "drum", "housing"))
    with pytest.raises(PipelineInputError, match="1000000000 points, more than 10000"):
        study(tmp_path, params, design="grid")


def test_iwan_damper_units_follow_its_own_element_count():
    from washlab.components.errors import ModelInputError
    from washlab.machine.linear.addresses import unit_of

    three = {f"F_f{k}": 10.0 for k in (1, 2, 3)} | {f"k_{k}": 1e5 for k in (1, 2, 3)} | {"c0": 5.0}
    assert unit_of("strut_damper", "iwan", "F_f3", three) == "N"
    assert unit_of("strut_damper", "iwan", "k_3", three) == "N/m"
    assert unit_of("strut_damper", "iwan", "c0", three) == "N s/m"
    with pytest.raises(ModelInputError, match="k_4"):
        unit_of("strut_damper", "iwan", "k_4", three)     # the registry's 5-element table has it
    seven = {f"F_f{k}": 10.0 for k in range(1, 8)} | {f"k_{k}": 1e5 for k in range(1, 8)} | {"c0": 5.0}
    assert unit_of("strut_damper", "iwan", "k_7", seven) == "N/m"   # unknown to the 5-element table


@pytest.mark.parametrize("unit, value, si", [
    ("g", 250.0, (0.25, "kg")), ("kN", 1.5, (1500.0, "N")), ("kN/m", 45.0, (45e3, "N/m")),
    ("N mm/deg", 1000.0, (180.0 / math.pi, "N m/rad")), ("N mm s/rad", 80.0, (0.08, "N m s/rad")),
])
def test_parameter_units_of_lab_sheets(unit, value, si):
    from washlab.machine.model.quantities import to_si

    got, name = to_si(value, unit)
    assert name == si[1] and got == pytest.approx(si[0], rel=1e-12)
