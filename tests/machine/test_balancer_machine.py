"""The Section 5.2 balancer on the full machine model (machine/balancer_machine.py)."""
import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from washlab.machine.balancer import load_balancer_toml
from washlab.machine.balancer_machine import run_machine_case, spin_scenario
from washlab.machine.balancer_rig import load_scenario_toml, peak_to_peak
from washlab.machine.geometry import load_machine_toml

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
