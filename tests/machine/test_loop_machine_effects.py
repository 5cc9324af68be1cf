"""The machine-level loop on virtual machine-rig runs with one undeclared effect.

The virtual rig (rigs/virtual/machine/rig.py with data/campaigns/machine_effect_<name>.toml)
runs the paper machine's own component models, so the loop's model lacks only what the
campaign switches on; the loop gets only the ingested recording, never the truth manifest
(loop_machine_runs.py). Held out: the run-down of the short effect_ramp scenario.

Tolerances (stated here, seen on the first runs in the comments):
- sensor gain within 0.005 (1.0798 for 1.08), delay within 0.2 ms (4.002 ms for 4 ms),
  crosstalk within 0.01 (0.1499 for 0.15);
- extra unbalance: the resultant unbalance within 5 % in mass and 6 degrees in angle
  (0.261 kg at 26 deg for 0.260 kg at 30 deg, first runs); the extra mass and angle as
  stated in the test (from the method);
- housing corners: see HOUSING_TOL below (stated from the method before the run that
  the test checks; the earlier surrogate-based fit missed by 25 % and 3x, docs/notes/loop-machine-virtual-rig.md).
"""
import math
from pathlib import Path

import numpy as np
import pytest

from loop_machine_runs import effect_run, loop_result


@pytest.fixture(scope="session")
def lab(tmp_path_factory):
    return tmp_path_factory.mktemp("machine_effects")


def _truth(name, lab):
    return effect_run(name, lab)["truth"]["effects"]


def _only(result, effect):
    assert result["status"] == "accepted", result["message"]
    assert [e["effect"] for e in result["accepted"]] == [effect], result["message"]
    return result["accepted"][0]


def _falls(result, factor):
    b, a = result["before"]["held_out"]["E_M"], result["after"]["held_out"]["E_M"]
    assert a < factor * b, (a, b)


def test_clean_run_accepts_nothing(lab):
    r = loop_result("clean", lab)
    assert r["accepted"] == [] and r["after"] is None
    assert r["status"] == "noise floor", r["message"]
    assert r["noise_ratio"] < 1.5


def test_sensor_gain_named_and_recovered(lab):
    r = loop_result("gain", lab)
    e = _only(r, "sensor_gain")
    truth = _truth("gain", lab)["sensor_gain"]
    assert e["target"] == {"channel": truth["channel"]}
    assert e["params"]["gain"]["value"] == pytest.approx(truth["gain"], abs=0.005)
    _falls(r, 0.5)


def test_sensor_delay_named_and_recovered(lab):
    r = loop_result("delay", lab)
    e = _only(r, "sensor_delay")
    truth = _truth("delay", lab)["sensor_delay"]
    assert e["target"] == {"channel": truth["channel"]}
    assert e["params"]["delay"]["value"] == pytest.approx(truth["delay_s"], abs=2e-4)
    # the envelopes hardly see a delay; the held-out raw residual does
    assert e["held_out_gain"] > 0.8
    assert r["after"]["held_out"]["E_M"] <= 1.05 * r["before"]["held_out"]["E_M"]


def test_sensor_crosstalk_named_and_recovered(lab):
    r = loop_result("crosstalk", lab)
    e = _only(r, "sensor_crosstalk")
    truth = _truth("crosstalk", lab)["sensor_crosstalk"]
    assert e["target"] == {"channel": truth["channel"], "source": truth["source"]}
    assert e["params"]["coefficient"]["value"] == pytest.approx(truth["coefficient"], abs=0.01)
    _falls(r, 0.7)


def test_outside_the_registry_is_unexplained_with_its_signature(lab):
    """The hall sensor's pickup of the motor field (order 11) is no candidate of the registry."""
    r = loop_result("pickup", lab)
    assert r["status"] == "unexplained" and r["accepted"] == []
    sig = r["signature_before"]
    assert sig["orders"]["order_11"] > 0.5
    assert sig["group_share"]["displacement"] > 0.8
    assert "11" in r["message"] and "unexplained" in r["message"]


@pytest.mark.slow
def test_extra_unbalance_on_one_run_is_not_accepted(lab):
    """One declared unbalance: an extra mass cannot be told from a model error that scales
    with the declared unbalance, so the loop names the candidate and asks for a second run
    instead of accepting it (washlab.machine.loop.checks)."""
    r = loop_result("unbalance", lab)
    assert r["status"] == "unexplained" and r["accepted"] == [], r["message"]
    c = next(c for c in r["candidates"] if c["effect"] == "extra_unbalance")
    assert c["held_out_gain"] > 0.9                       # it would explain the run ...
    assert "second run" in c["objection"] and "second run" in r["message"]   # ... but is not identified


@pytest.mark.slow
def test_extra_unbalance_named_and_recovered(lab):
    """Two runs, the declared test mass turned half a revolution in the second: the extra
    mass fitted on the first carries over to the second (the check run)."""
    r = loop_result("unbalance", lab, checks=("unbalance_b",))
    e = _only(r, "extra_unbalance")
    (check,) = e["check_runs"]
    assert check["gain"] > 0.9, check
    # the same place on the drum, counted from the second run's declared mass
    assert math.degrees(abs(check["params"]["angle"] - math.radians(-60.0))) < 1.0
    assert check["params"]["mass"] == pytest.approx(e["params"]["mass"]["value"], rel=1e-9)
    truth = _truth("unbalance", lab)["extra_unbalance"]
    declared = 0.3
    t = declared + truth["mass"] * np.exp(1j * math.radians(truth["angle_deg"]))
    got = e["resultant_unbalance"]
    assert got["mass_kg"] == pytest.approx(abs(t), rel=0.05)
    assert math.degrees(abs(got["angle_rad"] - np.angle(t))) < 6.0
    # extra mass and angle: tolerance derived from the method before the least-squares fit
    # was first run on this campaign (as HOUSING_TOL): in q = 1 + (m/m_u) e^{i angle},
    # |bias at the truth| + 2 sigma + lsq_xtol per coordinate, Re q 7.3e-5 + 6.0e-5 + 2e-3,
    # Im q 1.76e-4 + 7.7e-5 + 2e-3, so |dq| < 3.1e-3: mass within 0.3 kg x 3.1e-3 = 0.93 g,
    # angle within 3.1e-3 / (0.15 / 0.3) = 6.2e-3 rad. (The earlier space mapping, three
    # simulations, stopped 11 % short in mass; tolerance then 15 % and 10 degrees.)
    assert abs(e["params"]["mass"]["value"] - truth["mass"]) < 0.93e-3
    assert abs(e["params"]["angle"]["value"] - math.radians(truth["angle_deg"])) < 6.2e-3
    assert 0 < e["params"]["mass"]["stderr"] < 0.01 * truth["mass"]
    _falls(r, 0.6)


# Housing corners, tolerance in log units, derived from the method BEFORE the
# least-squares fit was first run (the run-up of this campaign, simulations at the truth
# and at +5 % in each parameter, tests' model = the truth's structure):
#   tol = |bias at the truth| + 2 sigma + the optimiser's stopping step (lsq_xtol, 2e-3)
#   bias = the Gauss-Newton step at the truth (where the training minimum lies):
#          log k_c -1.8e-5, log c_c +5.9e-4;
#   sigma = Jacobian standard error (residual at the truth 1.00x the sensor noise, tau 1):
#          log k_c 3.9e-5, log c_c 2.0e-4.
#   k_c: 1.8e-5 + 7.7e-5 + 2e-3 = 2.1e-3 (0.21 %); c_c: 5.9e-4 + 3.9e-4 + 2e-3 = 3.0e-3 (0.30 %).
HOUSING_TOL = {"k_c": 2.1e-3, "c_c": 3.0e-3}


@pytest.mark.slow
def test_housing_mode_named_and_recovered(lab):
    r = loop_result("housing", lab)
    e = _only(r, "housing_mode")
    truth = _truth("housing", lab)["housing_corner"]
    for p, tol in HOUSING_TOL.items():
        got = e["params"][p]["value"]
        assert abs(math.log(got / truth[p])) < tol, (p, got, truth[p])
        assert 0 < e["params"][p]["stderr"] < 0.01 * got       # the simulations' Jacobian
    fit = next(c for c in r["candidates"] if c["effect"] == "housing_mode")
    assert fit["least_squares"]["converged"], fit["least_squares"]
    _falls(r, 0.6)
    # within the stopping step of the truth the held-out residual is at the sensor noise:
    # the base model's is 4.8e4 times that
    assert e["held_out_gain"] > 0.99
    # the softened housing's modes lie in the spin range the run covered (0-900 rpm)
    assert min(e["housing_frequencies_hz"]["fitted"]) < 15.0


# A second housing truth, so that the fit is not tuned to one case: 30 kN/m, 300 N s/m
# (the housing surrogate's first estimate, 5.46 kN/m, cannot even carry the housing; it
# screens below the extra unbalance, 0.522 against 0.560). Tolerance as HOUSING_TOL, from
# this truth's own figures, computed before its least-squares fit first ran: bias
# log k_c -1.5e-4, log c_c +2.2e-4; sigma 8.4e-5 and 1.5e-4 (residual at the truth 1.00x
# the noise): k_c 1.5e-4 + 1.7e-4 + 2e-3 = 2.3e-3, c_c 2.2e-4 + 3.0e-4 + 2e-3 = 2.5e-3.
HOUSING2 = {"k_c": 30000.0, "c_c": 300.0}
HOUSING2_TOL = {"k_c": 2.3e-3, "c_c": 2.5e-3}


@pytest.mark.slow
def test_second_housing_truth_named_and_recovered(lab):
    from loop_machine_runs import ROOT, paper_spec
    from washlab.machine.loop.search import run
    from washlab.machine.validation.compare import scenario_of
    from washlab.rigs.archive.read import read_recording
    from washlab.rigs.ingest.stage import run_ingest
    from washlab.rigs.virtual.machine.rig import generate

    text = (ROOT / "data" / "campaigns" / "machine_effect_housing.toml").read_text()
    lines = []
    for line in text.splitlines():
        key = line.split("=")[0].strip()
        if key in HOUSING2:
            line = f"{key} = {HOUSING2[key]}"
        elif key == "name":
            line = 'name = "machine_effect_housing2"'
        elif key == "seed":
            line = "seed = 37"
        lines.append(line)
    out = lab / "housing2"
    out.mkdir()
    campaign = out / "machine_effect_housing2.toml"
    campaign.write_text("\n".join(lines) + "\n")
    s = generate(campaign, out, truth_path=out / "truth.json")
    ing = run_ingest([Path(s["file"])], "machine", ROOT / "data" / "maps" / "machine.toml", out / "rec")
    arch = Path(ing["ingested"][0]["output"])
    r = run(arch, paper_spec(), scenario_of(read_recording(arch, signals=["force_LF"]), arch))
    e = _only(r, "housing_mode")
    for p, tol in HOUSING2_TOL.items():
        got = e["params"][p]["value"]
        assert abs(math.log(got / HOUSING2[p])) < tol, (p, got)
    _falls(r, 0.05)         # factor set after a script run of the same case (41.8 -> 0.20 mm)
