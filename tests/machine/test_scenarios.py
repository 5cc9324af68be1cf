"""Spin scenarios: the drum angle of a piecewise-linear speed profile, and bad files."""
import numpy as np
import pytest

from washlab.machine.errors import MachineInputError
from washlab.machine.solve.scenarios import RPM, load_scenario

from pathlib import Path

DATA = Path(__file__).resolve().parents[2] / "data" / "scenarios"


def test_ramp_scenario_of_section_5_1():
    sc = load_scenario(DATA / "ramp_1000rpm.toml")
    assert sc.duration == 20.0
    assert sc.unbalance_mass == 0.5
    assert sc.spin(20.0)[1] == pytest.approx(1000 * RPM)
    # 0 -> 1000 rpm in 20 s: phi(20) = 1/2 * 1000 rpm * 20 s = 166.7 turns
    assert sc.spin(20.0)[0] / (2 * np.pi) == pytest.approx(1000 / 60 * 20 / 2)
    assert sc.axis == (0.0, -1.0, 0.0)      # anticlockwise seen from the front (door at -y)


def test_drum_angle_is_the_integral_of_the_speed():
    sc = load_scenario(DATA / "validation.toml")
    t = np.linspace(0.0, sc.duration, 200001)
    w = sc.speed(t)
    phi_num = np.concatenate([[0.0], np.cumsum(0.5 * (w[1:] + w[:-1]) * np.diff(t))])
    phi = sc.angle(t[::1000])
    assert phi == pytest.approx(phi_num[::1000], rel=1e-6, abs=1e-6)
    # acceleration is the slope of the speed on each segment
    assert sc.spin(10.0)[2] == pytest.approx((600 - 100) * RPM / 12.0)
    assert sc.spin(25.0)[2] == pytest.approx(-(600 - 100) * RPM / 9.0)


def test_profile_from_a_csv_file(tmp_path):
    (tmp_path / "p.csv").write_text("# t, rpm\n0,0\n2,120\n4,120\n")
    (tmp_path / "s.toml").write_text('[profile]\nfile = "p.csv"\n[unbalance]\nmass = 0.1\n')
    sc = load_scenario(tmp_path / "s.toml")
    assert sc.speed(3.0) == pytest.approx(120 * RPM)
    assert sc.unbalance_mass == 0.1


@pytest.mark.parametrize("text, message", [
    ("[profile]\ntime = [0, 1]\n", "rpm"),
    ("[profile]\ntime = [0, 1, 1]\nrpm = [0, 1, 2]\n", "increase"),
    ("[profile]\ntime = [0, 1]\nrpm = [0, -5]\n", ">= 0"),
    ("[scenario]\ndirection = 'sideways'\n[profile]\ntime = [0, 1]\nrpm = [0, 5]\n", "direction"),
    ("[profile\n", "TOML"),
])
def test_bad_scenario_files_name_the_file(tmp_path, text, message):
    p = tmp_path / "bad.toml"
    p.write_text(text)
    with pytest.raises(MachineInputError, match=message) as err:
        load_scenario(p)
    assert "bad.toml" in str(err.value)
