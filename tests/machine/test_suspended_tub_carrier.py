"""data/carriers/suspended_tub.toml, the hand-placed balancer test carrier (not condensed:
its suspension frequencies are chosen, docs/balancer/README.md). The entries it takes from
Table 4 are Table 4's as data/machines/paper.toml holds it, to the digits the file prints:
a change of the machine file's tub, motor rotor or drum fails here until the carrier is
edited with it."""
import re
from decimal import Decimal
from pathlib import Path

import numpy as np

from washlab.machine.model.machine_file import load_machine_toml

DATA = Path(__file__).resolve().parents[2] / "data"
CARRIER = DATA / "carriers" / "suspended_tub.toml"


def written(section: str, key: str) -> list[str]:
    """The numbers of `key = ...` in [section] of the carrier file as written (a TOML
    reader would turn 2.530 into 2.53 and lose a printed digit)."""
    text = CARRIER.read_text().split(f"[{section}]\n", 1)[1].split("\n[", 1)[0]
    (line,) = re.findall(rf"^{key}\s*=\s*(.*)$", text, re.M)
    return re.findall(r"-?\d+\.?\d*(?:[eE][-+]?\d+)?", line.split("#", 1)[0])


def assert_printed(section, key, computed):
    """Each number of `key` is `computed` rounded to the digits it is written with: within
    half a unit of its last digit."""
    numbers = written(section, key)
    assert len(numbers) == np.size(computed), (section, key, numbers)
    for text, want in zip(numbers, np.ravel(computed)):
        half_unit = 0.5 * 10.0 ** Decimal(text).as_tuple().exponent
        assert abs(float(text) - want) <= half_unit * (1 + 1e-9), (section, key, text, want)


def test_tub_system_is_table_4s_tub_with_the_motor_rotor_lumped():
    """[tub]: the Table 4 tub plus the motor rotor as a point mass; its centre of mass the
    mass-weighted one; its inertia Table 4's principal values (the file leaves Table 4's
    rotation of the inertia axes out) plus both parts' parallel-axis terms about that centre."""
    machine = load_machine_toml(DATA / "machines" / "paper.toml")
    tub, motor = machine.bodies["tub"], machine.bodies["motor_rotor"]
    mass = tub.mass + motor.mass
    com = (tub.mass * np.array(tub.com) + motor.mass * np.array(motor.com)) / mass

    def parallel_axis(m, at):
        d = np.array(at) - com
        return m * (d @ d * np.eye(3) - np.outer(d, d))

    inertia = np.diag(tub.inertia) + parallel_axis(tub.mass, tub.com) + parallel_axis(motor.mass, motor.com)
    assert_printed("tub", "mass", [mass])
    assert_printed("tub", "centre_of_mass", com)
    assert_printed("tub", "inertia", np.diag(inertia))


def test_drum_is_table_4s_drum():
    drum = load_machine_toml(DATA / "machines" / "paper.toml").bodies["drum"]
    assert_printed("drum", "mass", [drum.mass])
    assert_printed("drum", "centre", drum.com)
    assert_printed("drum", "inertia", drum.inertia)
