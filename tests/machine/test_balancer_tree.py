"""The balancer carrier in minimal coordinates (machine/balancer/tree.py) against Eq. 28-29
and against the rigid-body formulation (balls on revolute joints, machine/balancer/balls.py)."""
import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from washlab.machine.balancer.carrier import load_carrier_toml
from washlab.machine.balancer.carrier_case import run_balancer_case
from washlab.machine.balancer.case import load_scenario_toml, peak_to_peak
from washlab.machine.balancer.spec import hertz_force, hertz_stiffness, load_balancer_toml
from washlab.machine.balancer.tree import python_contact, symbolic_contact
from washlab.machine.errors import MachineInputError

DATA = Path(__file__).resolve().parents[2] / "data"


@pytest.fixture(scope="module")
def spec():
    return load_balancer_toml(DATA / "balancer.toml")


@pytest.mark.parametrize("depth", [1e-7, 2e-6, 1e-5])
def test_contact_torque_is_the_hertz_force_on_the_chord(spec, depth):
    """Two balls on one track, angle u apart: the centres are 2 R sin(u/2) apart, so an
    indentation d = 2 r - 2 R sin(u/2) carries the Hertz force of Eq. 28 along the chord,
    and the generalised torque on the angle difference is F_H dD/du = F_H R cos(u/2)."""
    import exudyn as exu
    import exudyn.itemInterface as ei
    from exudyn.utilities import CreateSymbolicUserFunction

    r, big_r = spec.ball_radius, spec.track_radius
    u = 2 * math.asin((2 * r - depth) / (2 * big_r))
    f_h = float(hertz_force(depth, youngs_modulus=spec.youngs_modulus, poisson_ratio=spec.poisson_ratio,
                            ball_radius=r))
    expected = -f_h * big_r * math.cos(u / 2)   # connector force, positive in tension
    k_h = hertz_stiffness(youngs_modulus=spec.youngs_modulus, poisson_ratio=spec.poisson_ratio, ball_radius=r)
    python = python_contact(k_h, 0.0, big_r, r, 0.0)
    assert python(None, 0.0, 0, u, 0.0, 0.0, 0.0, 0.0) == pytest.approx(expected, rel=1e-9)
    # the pair closing the ring measures u - 2 pi
    closing = python_contact(k_h, 0.0, big_r, r, 2 * math.pi)
    # (rounding in u - 2 pi + 2 pi: 1e-16 rad of 3e-7 rad of overlap angle)
    assert closing(None, 0.0, 0, u - 2 * math.pi, 0.0, 0.0, 0.0, 0.0) == pytest.approx(expected, rel=1e-6)
    assert python(None, 0.0, 0, 2 * math.asin(r / big_r) * 1.01, 0.0, 0.0, 0.0, 0.0) == 0.0  # apart
    # the symbolic (C++) law the solver uses gives the same number
    sc = exu.SystemContainer()
    mbs = sc.AddSystem()
    g = mbs.AddNode(ei.NodePointGround())
    m = mbs.AddMarker(ei.MarkerNodeCoordinate(nodeNumber=g, coordinate=0))
    item = mbs.AddObject(ei.ObjectConnectorCoordinateSpringDamper(markerNumbers=[m, m],
                                                                  springForceUserFunction=python))
    sym = CreateSymbolicUserFunction(mbs, symbolic_contact(exu.symbolic, k_h, 0.0, big_r, r, 0.0),
                                     "springForceUserFunction", item)
    assert sym.Evaluate(mbs, 0.0, int(item), u, 0.0, 0.0, 0.0, 0.0) == pytest.approx(expected, rel=1e-9)


def test_minimal_coordinates_reproduce_the_rigid_body_balls(spec):
    """Same carrier, balancer and spin-up in both formulations (C_B = 50 N mm s/rad, 60 rad/s^2
    to 30 rad/s, 0.7 s: the balls leave the bottom and spread): the rotating system's CoM
    agrees within 3 % of its peak-to-peak and the balls' final angles within 5 deg (measured:
    1.0 % and 1.8 deg). The two differ in coordinates only (redundant bodies + constraints
    against joint angles), so what is left is the integrator's discretisation error."""
    carrier = load_carrier_toml(DATA / "carriers" / "suspended_tub.toml")
    scenario = dataclasses.replace(load_scenario_toml(DATA / "scenarios" / "balancer.toml"),
                                   ramp_rate=60.0, top_speed=30.0, hold=0.2)
    runs = [run_balancer_case(carrier, scenario, spec, c_b=0.05, formulation=f) for f in ("tree", "bodies")]
    tree, bodies = runs
    assert tree.time[-1] == pytest.approx(bodies.time[-1])
    # the sensors sample at the end of (adaptive) steps: compare on one time grid
    com = np.column_stack([np.interp(bodies.time, tree.time, tree.com[:, k]) for k in range(3)])
    scale = peak_to_peak(bodies).max()
    assert scale > 1e-3  # the case moves
    assert np.abs(com - bodies.com).max() < 0.03 * scale
    moved = np.abs(tree.ball_angles[-1] - tree.ball_angles[0]).max()
    assert moved > 0.5  # rad: the balls did move on their tracks
    diff = np.angle(np.exp(1j * (tree.ball_angles[-1] - bodies.ball_angles[-1])))
    assert np.degrees(np.abs(diff)).max() < 5.0


def test_unknown_formulation_is_bad_input(spec):
    carrier = load_carrier_toml(DATA / "carriers" / "suspended_tub.toml")
    scenario = load_scenario_toml(DATA / "scenarios" / "balancer.toml")
    with pytest.raises(MachineInputError, match="formulation"):
        run_balancer_case(carrier, scenario, spec, end_time=0.01, formulation="reduced")
