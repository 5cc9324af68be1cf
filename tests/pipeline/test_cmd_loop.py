"""`washlab loop` CLI (CliRunner): synthetic strut cycles with a moving mass on top of a
library law -> washlab fit -> washlab loop; bad input exits 2 naming the file."""
import json

import numpy as np
import pytest
from click.testing import CliRunner

from washlab.components.fitting.synthetic import STRUT_CAMPAIGN, synthetic_cycles
from washlab.pipeline.cli import main as cli
from washlab.rigs.signals.cycles import Cycle, save_cycle

MASS = 0.6          # kg


@pytest.fixture(scope="module")
def fitted(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("loopcli")
    campaign = [STRUT_CAMPAIGN[i] for i in (1, 3, 6, 8)]
    cycles = synthetic_cycles("strut", "bingham", {"F0": 20.0, "C": 300.0, "k_s": 2900.0},
                              campaign, n_phase=128, force_noise=0.005, seed=3)
    (tmp / "cyc").mkdir()
    for k, c in enumerate(cycles):
        f = 1.0 / (c.n * c.dt)
        phase = np.arange(c.n) / c.n
        acc = -(2 * np.pi * f) ** 2 * (c.z - c.z.mean())
        force = c.force + MASS * acc
        cyc = Cycle(c.name, "strut", f, 0.5 * np.ptp(c.z), phase, phase / f, c.z, force,
                    np.zeros(c.n), np.full(c.n, 0.005 * np.std(force) * np.sqrt(20)), 20,
                    dict(c.conditions), {"raw_source": f"strut_{k + 1:02d}.tdms"})
        save_cycle(cyc, tmp / "cyc" / f"{c.name}.cycle.json")
    r = CliRunner().invoke(cli, ["fit", str(tmp / "cyc"), "--component", "strut", "--models",
                                 "bingham,coulomb", "--out", str(tmp / "fits"), "--no-loo",
                                 "--no-figures"])
    assert r.exit_code == 0, r.output
    return tmp


def test_loop_cli_json_names_the_mass(fitted):
    r = CliRunner().invoke(cli, ["loop", str(fitted / "fits" / "strut.fit.json"), "--model",
                                 "bingham", "--out", str(fitted / "out"), "--json"])
    assert r.exit_code == 0, r.output
    s = json.loads(r.output.strip().splitlines()[-1])
    assert s["accepted"] == ["inertia"]
    inertia = next(c for c in s["candidates"] if c["effect"] == "inertia")
    assert inertia["params"]["moving_mass"]["value"] == pytest.approx(MASS, rel=0.05)
    assert inertia["params"]["moving_mass"]["stderr"] > 0
    assert s["after"]["held_out_E_M"] < s["before"]["held_out_E_M"]
    for fig in s["figures"]:
        assert open(fig, "rb").read(8) == b"\x89PNG\r\n\x1a\n"
    doc = json.loads((fitted / "out" / "loop" / "component_strut.json").read_text())
    assert doc["accepted"] == ["inertia"] and doc["level"] == "component"
    record = json.loads(open(s["augmented_model"]).read())
    assert record["model"] == "bingham+inertia"
    assert record["effect_params"]["moving_mass"]["value"] == pytest.approx(MASS, rel=0.05)


def test_loop_cli_text_summary(fitted):
    r = CliRunner().invoke(cli, ["loop", str(fitted / "fits" / "strut.fit.json"), "--model",
                                 "bingham", "--out", str(fitted / "out2"), "--no-figures"])
    assert r.exit_code == 0, r.output
    assert "accepted" in r.output and "inertia" in r.output and "E_M held out" in r.output


def test_loop_cli_bad_input_exits_2(fitted, tmp_path):
    bad = tmp_path / "strut.fit.json"
    bad.write_text("{not json")
    r = CliRunner().invoke(cli, ["loop", str(bad), "--out", str(tmp_path / "o")])
    assert r.exit_code == 2 and str(bad) in r.output
    r = CliRunner().invoke(cli, ["loop", str(fitted / "fits" / "strut.fit.json"), "--model",
                                 "iwan", "--out", str(tmp_path / "o")])
    assert r.exit_code == 2 and "no model 'iwan'" in r.output
    assert not (tmp_path / "o" / "loop" / "component_strut.json").exists()
