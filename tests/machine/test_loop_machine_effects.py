"""The machine-level loop on virtual machine-rig runs with one undeclared effect.

The virtual rig (rigs/virtual/machine/rig.py with data/campaigns/machine_effect_<name>.toml)
runs the paper machine's own component models, so the loop's model lacks only what the
campaign switches on (the housing: a flexible bottom plate, another mechanism than the
loop's housing candidate); the loop gets only the ingested recording, never the truth manifest
(loop_machine_runs.py). Held out: the run-down of the short effect_ramp scenario.

Tolerances (stated here, seen on the first runs in the comments):
- sensor gain within 0.005 (1.0798 for 1.08), delay within 0.2 ms (4.002 ms for 4 ms),
  crosstalk within 0.01 (0.1499 for 0.15);
- extra unbalance: the resultant unbalance within 5 % in mass and 6 degrees in angle
  (0.261 kg at 26 deg for 0.260 kg at 30 deg, first runs); the extra mass and angle as
  stated in the test (from the method);
- housing: the truth is the virtual lab's flexible bottom plate, not the candidate's law;
  see BAND_MARGIN and HOUSING2 below (docs/notes/loop-machine-virtual-rig.md).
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
    # standard errors (issue 18: calibrated). The statistical term, what the Jacobian's
    # error was before, stays under 1 % of the mass; the whole error adds the
    # discretisation term (twice the change of the fit from the 1 ms to a 0.5 ms model,
    # 1.26 g on the first calibrated run, for a truth simulated at the loop's own step),
    # so it is held to cover the truth and, as HOUSING2's, to stay under 2 % of the mass
    u = e["uncertainty"]
    assert u["calibrated"]
    assert 0 < u["parts_external"]["statistical"]["mass"] < 0.01 * truth["mass"]
    se = e["params"]["mass"]["stderr"]
    assert 0 < se < 0.02 * truth["mass"]
    assert abs(e["params"]["mass"]["value"] - truth["mass"]) < 2.0 * se
    _falls(r, 0.6)


# The housing truth is the virtual lab's flexible bottom plate (rigs/virtual/machine/housing.py):
# corner masses of 0.8 kg, the front corners at 27 kN/m, the back ones at 40 kN/m: not the
# candidate's law (massless corners, one stiffness for all four), so no k_c is "the truth".
# What the candidate can get right is the modes. Tolerance, from the method: the truth's
# three housing modes (bounce, roll, pitch on feet and plate, plate_modes) each match
# massless equal corners of some stiffness (HousingSurrogate.frequencies); a single k_c
# fitted to a run that shows all three lies between the softest and the stiffest of those
# matches, widened by 5 % for the tub's coupling to the housing, which the housing-only
# modes leave out (the whole machine's linearised housing modes lie 1-3 % from them).
# (Stated after a run of the loop as it was before issue 18 on this plate simulated at
# the loop's own 1 ms step: k_c 36.3 kN/m, band 35.9-44.1 kN/m.)
BAND_MARGIN = 0.05


def _mode_band(truth) -> tuple[float, float]:
    """(softest, stiffest) equal massless corner stiffness matching one of the truth's modes."""
    from scipy.optimize import brentq

    from loop_machine_runs import paper_spec
    from washlab.machine.loop.housing import HousingSurrogate
    from washlab.rigs.virtual.machine.housing import plate_modes

    spec = paper_spec()
    modes = plate_modes(spec, **truth)["housing_hz"]
    h = HousingSurrogate.from_spec(spec)
    ks = [brentq(lambda k, i=i, f=f: h.frequencies(k)[i] - f, 1e3, 1e7) for i, f in enumerate(modes)]
    return min(ks), max(ks)


@pytest.mark.slow
def test_housing_mode_named_and_recovered(lab):
    r = loop_result("housing", lab)
    e = _only(r, "housing_mode")
    truth = _truth("housing", lab)["flexible_plate"]
    lo, hi = _mode_band(truth)
    k_c = e["params"]["k_c"]["value"]
    assert (1 - BAND_MARGIN) * lo < k_c < (1 + BAND_MARGIN) * hi, (k_c, lo, hi)
    _falls(r, 0.6)
    assert e["held_out_gain"] > 0.9
    # the softened housing's modes lie in the spin range the run covered (0-900 rpm)
    assert min(e["housing_frequencies_hz"]["fitted"]) < 15.0
    # what the candidate cannot represent is coherent along the run: the standard error
    # from blocks of the run is well above the white-noise one, and each term is reported
    u = e["uncertainty"]
    assert u["calibrated"] and set(u["parts_external"]) >= {"statistical", "convergence",
                                                            "held_out_scatter", "discretisation"}
    fit = next(c for c in r["candidates"] if c["effect"] == "housing_mode")
    white = fit["uncertainty"]["white_noise_sigma_internal"][0]
    assert fit["uncertainty"]["parts_sigma_internal"]["statistical"][0] > 3.0 * white


# A second housing truth whose parameters are the candidate's: the plate with massless
# corners, equal at the four feet, 30 kN/m and 300 N s/m, simulated at half the loop's step
# (the candidate's physics integrated finer than the loop integrates it). Tolerance: the
# reported standard error is calibrated to cover such a truth (docs/loop.md: coverage),
# so the truth lies within 3 of them (0.3 % of normal cases outside), and they are small
# enough to say something (under 2 %).
HOUSING2 = {"m_plate": 0.0, "k_front": 30000.0, "k_back": 30000.0, "c_plate": 300.0}


# 2-4 min; the first housing case above stays in the default suite: an acceptance run
@pytest.mark.slow
@pytest.mark.acceptance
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
    for p, truth in (("k_c", HOUSING2["k_front"]), ("c_c", HOUSING2["c_plate"])):
        got, se = e["params"][p]["value"], e["params"][p]["stderr"]
        assert abs(got - truth) < 3.0 * se, (p, got, se)
        assert 0 < se < 0.02 * got
    # a truth the candidate represents up to its discretisation: the held-out E_M falls
    # tenfold (0.20 of 41.8 mm when the truth was the candidate's law at the loop's step)
    _falls(r, 0.1)
