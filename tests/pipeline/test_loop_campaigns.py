"""The loop on virtual-lab campaigns with one undeclared effect each (issue 9).

Each campaign goes through the real chain: lab generate -> ingest -> average -> fit (Iwan)
-> loop; the loop sees only the cycles and the fit, never the truth manifest, which only
the assertions read. Campaigns are small versions of data/campaigns/effect_*.toml
(8 steady periods, 128 phase points). Except for the rate-dependence campaign, the truth's
grease term is made linear (viscous_exponent = 1), so the library's Iwan model (with its
dashpot) lacks nothing but the one effect switched on; the default truth's shear-thinning
grease is the rate-dependence campaign's undeclared effect.

Tolerances on recovered parameters (stated per test) allow for what the Iwan base model
absorbs of an effect when fitted jointly with it.
"""
import re
from pathlib import Path

import numpy as np
import pytest
from nptdms import TdmsFile

from loop_campaign_chain import (CAMPAIGNS, accepted_param, chain_fixture, check_accepted,
                                 check_nothing_accepted, check_recovered)
from washlab.rigs.virtual.writers import RawChannel, write_tdms

LINEAR_GREASE = "[strut.truth]\nviscous_exponent = 1.0\nviscous_coefficient = 200.0\n"

pytestmark = pytest.mark.slow      # each campaign: generate, ingest, average, fit, loop


def _campaign(example: str, *, effect_params: str = "", experiments: str | None = None,
              linear_grease: bool = True, effects: bool = True) -> str:
    text = (CAMPAIGNS / f"{example}.toml").read_text()
    text = text.replace("steady_periods = 12", "steady_periods = 8")
    head, _, tail = text.partition("[[effects]]")
    if experiments is not None:
        head = re.sub(r"experiments = \[.*?\n\]", experiments, head, flags=re.S)
    if linear_grease:
        head += "\n" + LINEAR_GREASE
    if effects and tail:
        head += "\n[[effects]]" + tail + effect_params
    return head


def _fixture(name: str, toml, tamper=None):
    """The loop on the strut campaign text `toml()` (Iwan fitted), once per module."""
    return chain_fixture(name, scope="module", rig="strut", models="iwan", toml=toml,
                         tamper=tamper)


inertia = _fixture("inertia", lambda: _campaign("effect_inertia"))


def test_inertia_named_and_mass_recovered(inertia):
    check_recovered(inertia, "inertia", "moving_mass", "mass", rel=0.05)


backlash = _fixture("backlash", lambda: _campaign("effect_backlash"))


def test_backlash_named_and_play_recovered(backlash):
    check_recovered(backlash, "backlash", "backlash_play", "play", rel=0.15)


# the example's breakaway (10 N over 1 mm) is mostly absorbed by the Iwan model's stiff
# elements (named, but its parameters are not recovered); a stronger, longer one is the case
breakaway = _fixture("breakaway", lambda: _campaign(
    "effect_breakaway", effect_params="peak_force = 20.0\nslip_distance = 2.0e-3\n"))


def test_breakaway_named_and_parameters_recovered(breakaway):
    summary, truth = breakaway
    check_accepted(summary, "breakaway")
    p = truth["effects"][0]["params"]
    # Iwan takes part of the peak: +-50 % on both
    assert accepted_param(summary, "breakaway", "breakaway_force") == pytest.approx(p["peak_force"],
                                                                          rel=0.5)
    assert accepted_param(summary, "breakaway", "breakaway_distance") == pytest.approx(p["slip_distance"],
                                                                             rel=0.5)


# warm-up: a repeated condition (the way a drift is told from a rate or stroke dependence)
WARMUP_SERIES = """experiments = [
  { amplitude_mm = 10.0, frequency_hz = 2.0 },
  { amplitude_mm = 5.0,  frequency_hz = 7.5 },
  { amplitude_mm = 5.0,  frequency_hz = 7.5 },
  { amplitude_mm = 5.0,  frequency_hz = 7.5 },
  { amplitude_mm = 5.0,  frequency_hz = 7.5 },
]"""


warmup = _fixture("warmup", lambda: _campaign("effect_warmup", experiments=WARMUP_SERIES)
                  .replace("gap = 10.0", "gap = 5.0"))


def test_warmup_named_and_drift_matches_the_temperatures(warmup):
    summary, truth = warmup
    check_accepted(summary, "warmup")
    p = truth["effects"][0]["params"]
    temps = np.array([np.mean(list(r["realised"]["damper_temperature_K"].values()))
                      for r in truth["recordings"]])
    j = np.arange(temps.size)
    # the expected relative loss per recording, for friction alone and for grease alone:
    # the damper's mix lies between (10 % margin)
    bounds = []
    for alpha in (p["friction_coefficient"], p["viscous_coefficient"]):
        slope, level = np.polyfit(j, 1 - alpha * temps, 1)
        bounds.append(-slope / level)
    got = accepted_param(summary, "warmup", "drift_per_experiment")
    assert 0.9 * min(bounds) <= got <= 1.1 * max(bounds), (got, bounds)


grease = _fixture("grease", lambda: _campaign("effect_inertia", linear_grease=False,
                                               effects=False))


def test_default_truth_shear_thinning_grease_found_as_rate_dependence(grease):
    summary, truth = grease
    check_accepted(summary, "rate_dependence")
    t = truth["truth_models"]["strut"]["specimen"]
    assert accepted_param(summary, "rate_dependence", "q_rate") == pytest.approx(t["viscous_exponent"],
                                                                        abs=0.05)
    assert accepted_param(summary, "rate_dependence", "c_rate") == pytest.approx(
        t["viscous_coefficient"], rel=0.15)


grease_and_mass = _fixture("grease_and_mass",
                           lambda: _campaign("effect_inertia", linear_grease=False))


def test_two_undeclared_effects_are_both_named_in_two_rounds(grease_and_mass):
    summary, truth = grease_and_mass
    assert summary["status"] == "accepted"
    assert sorted(summary["accepted"]) == ["inertia", "rate_dependence"], [
        (c["round"], c["effect"], c["reason"]) for c in summary["candidates"]]
    assert accepted_param(summary, "inertia", "moving_mass") == pytest.approx(
        truth["effects"][0]["params"]["mass"], rel=0.05)
    t = truth["truth_models"]["strut"]["specimen"]
    assert accepted_param(summary, "rate_dependence", "q_rate") == pytest.approx(t["viscous_exponent"],
                                                                        abs=0.05)
    assert summary["after"]["held_out_E_M"] < 0.3 * summary["before"]["held_out_E_M"]


clean = _fixture("clean", lambda: _campaign("effect_inertia", effects=False))


def test_clean_campaign_accepts_no_effect(clean):
    summary, truth = clean
    assert not truth["effects"]
    check_nothing_accepted(summary)


def _detent(path: Path, height=6.0, centre=1.0e-3, width=0.5e-3):
    """A made-up effect outside the registry: a detent (a notch in the bore) pushing back
    with a bump of force localised at one position of the piston, the same either way."""
    tdms = TdmsFile.read(path)
    group = tdms.groups()[0]
    chans = {c.name: c for c in group.channels()}
    x = np.asarray(chans["LVDT"][:], dtype=float) * 1e-3
    x = x - np.median(x)
    force = np.asarray(chans["Load_Cell"][:], dtype=float)
    force = force + height * np.exp(-((x - centre) / width) ** 2)
    out = []
    for c in group.channels():
        values = force if c.name == "Load_Cell" else np.asarray(c[:], dtype=float)
        out.append(RawChannel(c.name, values, c.properties["unit_string"],
                              1.0 / c.properties["wf_increment"]))
    start = next(iter(group.channels())).properties["wf_start_time"]
    write_tdms(path, group=group.name, channels=out, file_properties=dict(tdms.properties),
               start_time=start, group_properties=dict(group.properties))


detent = _fixture("detent", lambda: _campaign("effect_inertia", effects=False), tamper=_detent)


def test_effect_outside_the_registry_is_unexplained_with_its_signature(detent, clean):
    summary, _ = detent
    assert summary["status"] == "unexplained", summary["message"]
    assert summary["accepted"] == []
    assert "unexplained" in summary["message"]
    feats = summary["signature"]["features"]
    # a bump the same in both stroke directions: the residual's part even in the rate peaks
    assert any("even in the rate" in f for f in feats), feats
    even = np.abs(summary["signature"]["before"]["even_in_rate"])
    even_clean = np.abs(clean[0]["signature"]["before"]["even_in_rate"])
    assert even.max() > 2 * even_clean.max()
