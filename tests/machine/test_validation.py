"""Validation of a variant against a machine-rig recording (washlab.machine.validation.compare)."""
from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from washlab.machine.errors import MachineInputError
from washlab.machine.model.machine_file import load_machine_toml
from washlab.machine.solve.scenarios import load_scenario
from washlab.machine.solve.simulate import run
from washlab.machine.validation.compare import XI_NAMES, compare, scenario_of, with_xi, xi_of
from washlab.pipeline.machines import evaluate_point
from washlab.rigs.archive.read import read_recording
from washlab.rigs.archive.write import write_recording

ROOT = Path(__file__).resolve().parents[2]
PAPER = ROOT / "data" / "machines" / "paper.toml"
END = 2.5


@pytest.fixture(scope="module")
def spec():
    return load_machine_toml(PAPER)


@pytest.fixture(scope="module")
def own_run(spec, tmp_path_factory):
    """The paper machine's own simulated run of validation_short, as a recording archive."""
    sc = load_scenario(ROOT / "data" / "scenarios" / "validation_short.toml")
    sc = dataclasses.replace(sc, rate=1000.0, tacho_rate=5000.0)
    rec, _ = run(spec, sc, end_time=END)
    return write_recording(rec, tmp_path_factory.mktemp("own") / "own.mcap")


def test_xi_round_trip_on_all_struts(spec):
    xi = {n: 1.7 * v for n, v in xi_of(spec).items()}
    other = with_xi(spec, xi)
    assert xi_of(other) == pytest.approx(xi)
    for s in ("LF", "LB", "RF", "RB"):
        assert other.components[f"strut_{s}.bushing_lower"].params["K_x"] == \
            spec.components[f"strut_{s}.bushing_lower"].params["K_x"]      # not a xi parameter
    assert xi_of(spec) != pytest.approx(xi)                               # the original is untouched
    with pytest.raises(MachineInputError, match="K_z_upper"):
        with_xi(spec, {"K_z_upper": 1.0})


def test_scenario_takes_the_recordings_unbalance(own_run):
    rec = read_recording(own_run)
    rec.conditions.update(unbalance_mass=0.7, unbalance_z=-0.2)
    sc = scenario_of(rec, own_run)
    assert sc.name == "validation_short"
    assert sc.unbalance_mass == 0.7 and sc.unbalance_position[2] == -0.2
    rec.conditions.pop("scenario")
    with pytest.raises(MachineInputError, match="names no scenario"):
        scenario_of(rec, own_run)


def test_own_run_validates_to_zero_and_other_xi_does_not(spec, own_run):
    same = compare(spec, own_run, end=END)["errors"]
    assert same.E_D < 1e-6 and same.E_F < 0.05
    stiffer = with_xi(spec, {**xi_of(spec), "K_x_upper": 4 * xi_of(spec)["K_x_upper"],
                             "C_x_lower": 4 * xi_of(spec)["C_x_lower"]})
    r = evaluate_point({"xi": xi_of(stiffer), "machine_file": str(PAPER), "recording": str(own_run),
                        "step": 1e-3, "end": END})
    assert r["E_M"] > 20 * same.E_M and r["E_M"] > 1e-5
    assert set(r) >= {"E_D", "E_F", "E_M", "sim_wall_s"} and len(XI_NAMES) == 6
