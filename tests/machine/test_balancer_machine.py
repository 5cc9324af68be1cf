"""The Section 5.2 balancer on the full machine model (machine/balancer/machine_case.py)."""
import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from washlab.machine.balancer.case import load_scenario_toml, peak_to_peak
from washlab.machine.balancer.machine_case import run_machine_case, spin_scenario
from washlab.machine.balancer.spec import load_balancer_toml
from washlab.machine.model.machine_file import load_machine_toml

DATA = Path(__file__).resolve().parents[2] / "data"


@pytest.fixture(scope="module")
def paper():
    return load_machine_toml(DATA / "machines" / "paper.toml")


@pytest.fixture(scope="module")
def scenario():
    return load_scenario_toml(DATA / "scenarios" / "balancer.toml")


def test_spin_scenario_is_section_5_2(paper, scenario):
    """80 rpm/s to 800 rpm, then the hold; 0.5 kg at its lowest point, R_u = 252 mm below the
    drum axis and d_u = 136 mm in front of the drum centre; anticlockwise from the front."""
    sc = spin_scenario(paper, scenario, unbalance_offset=scenario.unbalance_offset,
                       unbalance_mass=scenario.unbalance_mass, end_time=scenario.end_time)
    rpm = 60 / (2 * math.pi)
    assert sc.duration == pytest.approx(15.0)
    assert sc.spin(5.0)[1] * rpm == pytest.approx(400.0) and sc.spin(12.0)[1] * rpm == pytest.approx(800.0)
    assert sc.spin(5.0)[2] * rpm == pytest.approx(80.0)
    drum = np.asarray(paper.bodies["drum"].com)
    assert sc.unbalance_position - drum == pytest.approx([0.0, -0.136, -0.252])
    assert sc.unbalance_mass == 0.5 and sc.axis == (0.0, -1.0, 0.0)
    short = spin_scenario(paper, scenario, unbalance_offset=0.0, unbalance_mass=0.1, end_time=2.0)
    assert short.duration == 2.0 and short.spin(2.0)[1] == pytest.approx(2.0 * scenario.ramp_rate)


def test_balls_settle_opposite_an_in_plane_unbalance_on_the_machine(paper, scenario):
    """The supercritical in-plane case on the full machine: 0.3 kg at R_u = 252 mm in the
    front balancer's own plane (half the ring's capacity), ramp at 40 rad/s^2 to 80 rad/s
    (764 rpm, above the machine's suspension modes, 1.9-8.8 Hz at standstill), then 3 s at
    that speed; one ring (5 balls), C_B = 50 N mm s/rad. The balls' mass centre ends opposite
    the unbalance with its moment, and the peak-to-peak motion of the rotating system's CoM
    over the last second drops by at least 10x, as on the carrier (measured: 38x in x, 32x in
    z, balls 178.9 deg from the unbalance with 1.8 % more moment; 9 s of CPU for both runs)."""
    sc = dataclasses.replace(scenario, ramp_rate=40.0, top_speed=80.0, hold=3.0)
    front = dataclasses.replace(load_balancer_toml(DATA / "balancer.toml"), plane_offsets=(0.15,))
    common = dict(unbalance_offset=-0.15, unbalance_mass=0.3)  # the front plane: 150 mm along -y
    bare = run_machine_case(paper, sc, None, **common)
    balanced = run_machine_case(paper, sc, front, c_b=0.05, **common)
    start = sc.end_time - 1.0
    ratio = peak_to_peak(bare, start=start) / peak_to_peak(balanced, start=start)
    assert ratio[0] > 10 and ratio[2] > 10
    assert peak_to_peak(bare, start=start)[0] > 0.015  # the unbalance does move the machine
    balls = np.exp(1j * balanced.ball_angles[-1, 0]).sum() * front.ball_mass * front.track_radius
    relative = math.degrees(np.angle(balls * np.exp(-1j * balanced.unbalance_angle[-1]))) % 360
    assert relative == pytest.approx(180.0, abs=5.0)
    assert abs(balls) == pytest.approx(0.3 * 0.252, rel=0.05)
    assert balanced.stats["forces"] in ("native", "implicit")
