"""A spin profile that starts at speed: the native path's unbalance body starts on its
path (not at rest), so the native and the implicit-load treatments agree from t = 0."""
import warnings
from pathlib import Path

import numpy as np
import pytest

from washlab.machine.errors import MachineInputError
from washlab.machine.model.machine_file import load_machine_toml
from washlab.machine.solve.scenarios import load_scenario
from washlab.machine.solve.simulate import SolverOptions, run

DATA = Path(__file__).resolve().parents[2] / "data"


@pytest.fixture(scope="module")
def at_speed(tmp_path_factory):
    text = (DATA / "scenarios" / "ramp_1000rpm.toml").read_text()
    text = text.replace("time = [0.0, 20.0]", "time = [0.0, 1.0]")
    text = text.replace("rpm = [0.0, 1000.0]", "rpm = [600.0, 600.0]")
    assert "600.0" in text
    path = tmp_path_factory.mktemp("scenario") / "at_speed.toml"
    path.write_text(text)
    return load_scenario(path)


def test_native_and_implicit_agree_from_the_first_step(at_speed):
    spec = load_machine_toml(DATA / "machines" / "paper.toml")
    recs = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for forces in ("native", "implicit"):
            recs[forces], info = run(spec, at_speed, SolverOptions(forces=forces), end_time=0.3)
            assert info["stats"]["forces"] == forces
    for name in ("force_LF", "force_RB", "disp_x", "disp_z"):
        a, b = recs["native"][name].values, recs["implicit"][name].values
        span = np.ptp(b)
        assert span > 0
        # before the fix the native run started with the unbalance at rest: 57 N of 412 N
        # off in the first 0.1 s (force_LF), 9 mm of 24 mm (disp_x)
        assert np.max(np.abs(a - b)) < 0.01 * span, name


def test_full_formulation_refuses_a_start_at_speed(at_speed):
    spec = load_machine_toml(DATA / "machines" / "paper.toml")
    with pytest.raises(MachineInputError, match="starts at speed"):
        run(spec, at_speed, SolverOptions(formulation="full", forces="implicit"), end_time=0.01)
