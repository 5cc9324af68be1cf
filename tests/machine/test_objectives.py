"""Design objectives of Section 5.1 (Eq. 26, Eq. 27, walking margin) on hand-made signals."""
import math
from dataclasses import replace

import numpy as np
import pytest

from washlab.machine.errors import MachineInputError
from washlab.machine.objectives import (
    FRONT_TOP, kinematic_objective, load_objective_settings, transmitted_force, walking_margin)

FEET = ("LF", "LB", "RF", "RB")


def test_F_D_of_sines_and_ramps_eq26():
    # Eq. 26 term of a sine about the static force over whole periods: amplitude / sqrt 2;
    # of a ramp F(0) + c t over [0, T]: c T / sqrt 3 (non-uniform time steps)
    t = np.sort(np.concatenate(([0.0, 2.0], np.random.default_rng(1).uniform(0, 2, 40000))))
    forces = {
        "LF": 180.0 + 30.0 * np.sin(2 * np.pi * 4 * t),
        "LB": 175.0 + 10.0 * np.sin(2 * np.pi * 9 * t),
        "RF": 185.0 + 6.0 * t,
        "RB": np.full(t.size, 170.0),
    }
    fd = transmitted_force(t, forces)
    want = {"LF": 30 / math.sqrt(2), "LB": 10 / math.sqrt(2), "RF": 12 / math.sqrt(3), "RB": 0.0}
    for foot in FEET:
        assert fd.per_foot[foot] == pytest.approx(want[foot], rel=2e-3, abs=1e-9)
    assert fd.F_D == pytest.approx(sum(want.values()), rel=2e-3)


def test_F_D_measures_from_the_initial_force_not_the_mean():
    # a step of 40 N halfway: the change from F(0) has RMS 40 / sqrt 2; about its mean it
    # would be 20
    t = np.linspace(0.0, 1.0, 100001)
    f = np.where(t < 0.5, 200.0, 240.0)
    assert transmitted_force(t, np.stack([f])).F_D == pytest.approx(40 / math.sqrt(2), rel=1e-3)


def test_F_Kp_default_point_moves_towards_minus_y_eq27():
    assert FRONT_TOP.point == "T_F" and FRONT_TOP.direction == (0.0, -1.0, 0.0)
    t = np.linspace(0.0, 4.0, 4001)
    y = 1e-3 + 4e-3 * np.sin(2 * np.pi * t) * np.exp(-0.2 * t)   # starts at +1 mm
    k = kinematic_objective(t, y)
    # the largest move to -y from y(0) = 1 mm is the first trough of sin(2 pi t) e^{-0.2 t},
    # where tan(2 pi t) = 2 pi / 0.2
    t_min = (math.pi + math.atan(10 * math.pi)) / (2 * math.pi)
    depth = -4e-3 * math.sin(2 * math.pi * t_min) * math.exp(-0.2 * t_min)
    assert k.F_Kp == pytest.approx(depth, rel=1e-5)
    assert k.time == pytest.approx(t_min, abs=1.5e-3)


def test_F_Kp_projects_a_3d_motion_on_the_direction():
    t = np.linspace(0.0, 1.0, 1001)
    xyz = np.stack([5e-3 * t, -3e-3 * np.sin(np.pi * t), 2e-3 * t], axis=1)
    diag = replace(FRONT_TOP, direction=(1 / math.sqrt(2), -1 / math.sqrt(2), 0.0))
    k = kinematic_objective(t, xyz, point=diag)
    s = (5e-3 * t + 3e-3 * np.sin(np.pi * t)) / math.sqrt(2)
    assert k.F_Kp == pytest.approx(s.max(), rel=1e-9)
    with pytest.raises(MachineInputError, match="not along one axis"):
        kinematic_objective(t, xyz[:, 1], point=diag)


def _forces(t, fz, fx, fy):
    return ({f: fz for f in FEET}, {f: fx for f in FEET}, {f: fy for f in FEET})


def test_walking_margin_of_a_known_ratio():
    t = np.linspace(0.0, 1.0, 1001)
    s = np.sin(2 * np.pi * 3 * t)
    fz, fx, fy = _forces(t, np.full(t.size, 200.0), 60.0 * s, 80.0 * s)
    fx["RB"] = 90.0 * s
    fy["RB"] = 120.0 * s             # |F_lat| = 150 N on RB: ratio 0.75
    w = walking_margin(t, fz, fx, fy, friction_coefficient=0.6)
    assert w.ratio_max["LF"] == pytest.approx(0.5, rel=1e-5)
    assert w.ratio_max["RB"] == pytest.approx(0.75, rel=1e-5)
    assert w.margin == pytest.approx(0.6 - 0.75, rel=1e-5) and w.walks
    # the machine as a whole: (3 x 100 + 150) / 800
    assert w.machine_ratio_max == pytest.approx(450.0 / 800.0, rel=1e-5)
    assert not w.lift_off
    held = walking_margin(t, fz, fx, fy, friction_coefficient=0.8)
    assert held.margin == pytest.approx(0.05, rel=1e-4) and not held.walks


def test_a_lifting_foot_has_no_margin():
    t = np.linspace(0.0, 1.0, 101)
    fz, fx, fy = _forces(t, 150.0 + 160.0 * np.sin(2 * np.pi * t), np.full(t.size, 1.0),
                         np.zeros(t.size))
    w = walking_margin(t, fz, fx, fy, friction_coefficient=0.5)
    assert set(w.lift_off) == set(FEET) and math.isinf(w.ratio_max["LF"]) and w.walks


def test_the_friction_coefficient_is_a_named_assumption():
    s = load_objective_settings()
    assert 0.2 < s.friction_coefficient < 1.2
    assert s.source.endswith("objectives.toml")


def test_bad_signals_are_refused():
    t = np.linspace(0.0, 1.0, 11)
    with pytest.raises(MachineInputError, match="foot force LF: shape"):
        transmitted_force(t, {"LF": np.ones(10)})
    with pytest.raises(MachineInputError, match="non-finite"):
        transmitted_force(t, {"LF": np.r_[np.ones(10), np.nan]})
    with pytest.raises(MachineInputError, match="feet differ"):
        walking_margin(t, {"LF": np.ones(11)}, {"LB": np.ones(11)}, {"LF": np.ones(11)},
                       friction_coefficient=0.5)
    with pytest.raises(MachineInputError, match="increasing"):
        kinematic_objective(t[::-1], np.ones(11))
