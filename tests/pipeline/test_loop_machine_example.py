"""The worked example of the machine-level loop (data/examples/housing/, docs/loop.md): two
machine-rig runs of a machine whose housing has a flexible bottom plate (the paper's
suspected cause of its 800 rpm foot-force peak), the second with the test mass turned half
a revolution. The loop gets the raw files as a user would; the tests read the truth
manifests beside them to check what it found.

Tolerance on the housing, from the method (as tests/machine/test_loop_machine_effects.py,
stated before the loop first ran on these files): the truth is no candidate law, so k_c
is checked against the band of equal massless corners that match one of the truth's
three housing modes, widened by 5 % for the tub's coupling."""
import json
import shutil
import sys
from pathlib import Path

import pytest
from click.testing import CliRunner
from scipy.optimize import brentq

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "machine"))

from loop_machine_runs import ROOT, paper_spec  # noqa: E402

from washlab.machine.loop.housing import HousingSurrogate  # noqa: E402
from washlab.pipeline.chain import load_settings, plan_run  # noqa: E402
from washlab.pipeline.cli import main as cli  # noqa: E402
from washlab.rigs.virtual.machine.housing import plate_modes  # noqa: E402

EXAMPLE = ROOT / "data" / "examples" / "housing"
RAW = sorted((EXAMPLE / "raw" / "machine").glob("*.tdms"))
BAND_MARGIN = 0.05


def _truth(i: int) -> dict:
    return json.loads((EXAMPLE / "truth" / f"machine_0{i}.json").read_text())


def test_example_folder_is_a_data_folder_of_two_small_runs(tmp_path):
    assert [p.name for p in RAW] == ["machine_01_housing_1000rpm.tdms", "machine_02_housing_1000rpm.tdms"]
    assert all(p.stat().st_size < 3e6 for p in RAW)               # the wheel carries them
    t1, t2 = _truth(1), _truth(2)
    assert t1["effects"] == t2["effects"] and "flexible_plate" in t1["effects"]
    modes = plate_modes(paper_spec(), **t1["effects"]["flexible_plate"])["housing_hz"]
    assert 700.0 / 60.0 < max(modes) < 900.0 / 60.0               # the paper's peak near 800 rpm
    positions = [t["recordings"][0]["conditions"] for t in (t1, t2)]
    assert positions[0] != positions[1]                           # the test mass moved
    stages, left_out = plan_run(load_settings(EXAMPLE / "pipeline.toml"), EXAMPLE, tmp_path, progress=False)
    names = [s.name for s in stages]
    assert names[0] == "ingest:machine" and "loop:machine" in names and names[-1] == "report"
    assert not any(n.startswith(("fit:", "simulate:", "study:")) for n in names)
    assert all(Path(p).exists() for s in stages for p in s.inputs if not str(p).startswith(str(tmp_path)))


# the worked example's whole washlab run (3-4.5 min): an acceptance run of issue 18,
# outside the default suite (the folder's shape is checked in it by the test above)
@pytest.mark.slow
@pytest.mark.acceptance
def test_loop_names_the_housing_mode_on_the_example(tmp_path):
    data = tmp_path / "raw"
    data.mkdir()
    for p in RAW:
        shutil.copy(p, data / p.name)
    r = CliRunner().invoke(cli, ["loop", "--recording", str(data / RAW[0].name), "--recording",
                                 str(data / RAW[1].name), "--machine", str(ROOT / "data" / "machines" / "paper.toml"),
                                 "--out", str(tmp_path / "out"), "--json", "--no-figures"])
    assert r.exit_code == 0, r.output
    s = json.loads(r.output.strip().splitlines()[-1])
    assert s["status"] == "accepted", s["message"]
    (e,) = s["accepted"]
    assert e["effect"] == "housing_mode"
    before, after = s["before"]["held_out"], s["after"]["held_out"]
    assert after["E_F"] < 0.5 * before["E_F"]
    (check,) = e["check_runs"]
    assert check["gain"] > 0.5                                    # it carries over to the second run
    truth = _truth(1)["effects"]["flexible_plate"]
    modes = plate_modes(paper_spec(), **truth)["housing_hz"]
    h = HousingSurrogate.from_spec(paper_spec())
    ks = [brentq(lambda k, i=i, f=f: h.frequencies(k)[i] - f, 1e3, 1e7) for i, f in enumerate(modes)]
    k_c = e["params"]["k_c"]["value"]
    assert (1 - BAND_MARGIN) * min(ks) < k_c < (1 + BAND_MARGIN) * max(ks), (k_c, ks)
    assert e["params"]["k_c"]["stderr"] > 0 and e["uncertainty"]["calibrated"]
