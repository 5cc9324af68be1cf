"""The loop on foot-rig and bushing-rig campaigns with one undeclared effect each (issue 9).

Each campaign (data/campaigns/effect_foot_*.toml, effect_bushing_*.toml) goes through the
real chain into tmp_path: lab generate -> ingest -> average -> fit (every model of the
family; the loop starts from the best) -> loop. The loop sees only the cycles and the fit;
the truth manifest is written apart and read only by the assertions. The campaigns' truths
are made representable by the library's laws (one relaxation branch in the foot, a linear
hysteresis-free bushing), as the strut tests make the grease linear, so that the base model
lacks nothing but the effect switched on. Clean campaigns are the same files with their
[[effects]] table removed.

Candidates per rig (components/loop/effects.py): foot: inertia, warm-up, missing stiffness
and viscous term (structurally not identifiable beside the foot law's own k0 z and c0 zdot);
bushing: elastic backlash, warm-up, missing stiffness (not identifiable beside K).

Tolerances, stated before the runs and why:
- foot inertia mass, 10 %: the Maxwell foot misses the one-branch QLV truth by ~3 % E_M
  (the clean campaign's residual), and the mass term is ~30 % of the force at the 200 Hz
  point that identifies it, so the base's own mismatch can move the mass by ~0.03 / 0.3.
- warm-up drift, against the drift the manifest implies (heating rate x softening x the
  running time, averaged over each recording's steady window, regressed on the recording
  index as the loop's 1 - d j law is): foot 10 % (the laser's per-recording zero errors of
  ~1-3 um move the preload force by a few N, ~1 % of it, against ~2 % drift per
  recording), bushing 5 % (equal recordings, drift 2.2 % per recording, sensor drift
  ~0.05 % of the torque).
- bushing play, 5 %: the law is the truth's (a dead zone about zero angle); the angle
  encoder's resolution (0.01 deg = 2 % of the 0.5 deg play) and offset (0.02 deg) remain.
"""

import numpy as np
import pytest

from loop_campaign_chain import (CAMPAIGNS, accepted_param, chain_fixture, check_accepted,
                                 check_nothing_accepted, check_recovered)

pytestmark = pytest.mark.slow      # each campaign: generate, ingest, average, fit, loop


def _campaign(name: str, effects: bool = True) -> str:
    text = (CAMPAIGNS / f"{name}.toml").read_text()
    return text if effects else text.partition("[[effects]]")[0]


def _fixture(name: str, rig: str, campaign: str, effects: bool = True):
    """The loop on `campaign` (without its effects if not `effects`), every model of the
    rig's family fitted, once per session."""
    return chain_fixture(name, scope="session", rig=rig, models="all",
                         toml=lambda: _campaign(campaign, effects))


def _expected_drift(truth) -> float:
    """The loop's d (force x (1 - d j) for the j-th recording) that the manifest implies:
    T = heating_rate x rig running time, force x (1 - softening T), averaged over each
    recording's steady window, regressed on the recording index."""
    p = truth["effects"][0]["params"]
    k = p["heating_rate"] * p["softening_coefficient"]
    elapsed, levels = 0.0, []
    for rec in truth["recordings"]:           # in recording order, as the loop orders them
        s = rec["schedule"]
        t = np.linspace(s["steady_start"], s["steady_end"], 200)
        levels.append(np.mean(1.0 - k * (elapsed + t)))
        elapsed += s["end"]
    slope, level = np.polyfit(np.arange(len(levels)), levels, 1)
    return -slope / level


def _check_warmup(run, model: str, *, rel: float) -> dict:
    """Warm-up alone accepted on `model`, its drift within `rel` of what the manifest
    implies, and the signature before: the force scale (residual on the model force) falls
    along the series. Returns the summary."""
    summary, truth = run
    check_accepted(summary, "warmup", model)
    assert accepted_param(summary, "warmup", "drift_per_experiment") == pytest.approx(
        _expected_drift(truth), rel=rel)
    assert summary["signature"]["before"]["across_experiments"]["force_scale~sequence"] <= -0.8
    return summary


def _check_clean(run, candidates: set[str]) -> None:
    """A campaign without effects: nothing accepted, the candidates tried `candidates`."""
    summary, truth = run
    assert not truth["effects"]
    check_nothing_accepted(summary)
    assert {c["effect"] for c in summary["candidates"]} == candidates


# ---------------------------------------------------------------- foot rig

foot_inertia = _fixture("foot_inertia", "foot", "effect_foot_inertia")


def test_foot_plate_inertia_named_and_mass_recovered(foot_inertia):
    check_recovered(foot_inertia, "inertia", "moving_mass", "mass", rel=0.10, model="foot_maxwell")


foot_warmup = _fixture("foot_warmup", "foot", "effect_foot_warmup")


@pytest.mark.xfail(strict=True, reason=(
    "issue 18/24's evidence rule (components/loop/evidence.py) refuses the fitted warm-up "
    "(drift 0.0198 +- 0.0019 against 0.02, held-out E_M 5.75 -> 2.38 %) as not consistent: "
    "its own force is zero in the first recording, so that one does not count as acting, and "
    "the best-predicted recording counts as harmed at z = -4 (2.08 -> 2.28 %) against the "
    "averaged cycles' small scatter; open, docs/loop.md 'How it decides'"))
def test_foot_warmup_named_and_drift_matches_the_manifest(foot_warmup):
    summary = _check_warmup(foot_warmup, "foot_maxwell", rel=0.10)
    assert "force scale falls with the sequence" in summary["signature"]["features"]


foot_clean = _fixture("foot_clean", "foot", "effect_foot_inertia", effects=False)


def test_clean_foot_campaign_accepts_no_effect(foot_clean):
    # the candidates that the foot law already carries are never what explains it
    _check_clean(foot_clean, {"inertia", "missing_stiffness", "missing_viscous",
                              "rubber_friction", "warmup"})


foot_fixture = _fixture("foot_fixture", "foot", "effect_foot_fixture_mode")


def test_foot_fixture_mode_outside_the_registry_is_unexplained(foot_fixture, foot_clean):
    summary, _ = foot_fixture
    assert summary["status"] == "unexplained", summary["message"]
    assert summary["accepted"] == [] and "unexplained" in summary["message"]
    # the mode's apparent stiffening grows with frequency: so does the residual
    assert summary["signature"]["before"]["across_experiments"]["E_j~frequency"] >= 0.8
    assert "E j rises with the frequency" in summary["signature"]["features"]
    assert summary["before"]["E_M"] > 1.3 * foot_clean[0]["before"]["E_M"]


# ---------------------------------------------------------------- bushing static rig

bushing_play = _fixture("bushing_play", "bushing", "effect_bushing_play")


def test_bushing_sleeve_play_named_as_backlash_and_play_recovered(bushing_play):
    summary = check_recovered(bushing_play, "elastic_backlash", "elastic_play", "play", rel=0.05,
                              model="bushing_lower")
    row = [c for c in summary["candidates"] if c["accepted"]][0]
    assert row["held_out_param_spread"]["elastic_play"] < 0.25


bushing_warmup = _fixture("bushing_warmup", "bushing", "effect_bushing_warmup")


def test_bushing_warmup_named_and_drift_matches_the_manifest(bushing_warmup):
    _check_warmup(bushing_warmup, "bushing_lower", rel=0.05)


bushing_clean = _fixture("bushing_clean", "bushing", "effect_bushing_play", effects=False)


def test_clean_bushing_campaign_accepts_no_effect(bushing_clean):
    _check_clean(bushing_clean, {"elastic_backlash", "missing_stiffness", "warmup"})


bushing_progressive = _fixture("bushing_progressive", "bushing", "effect_bushing_progressive")


def test_bushing_progressive_stiffness_outside_the_registry_is_unexplained(bushing_progressive):
    summary, _ = bushing_progressive
    assert summary["status"] == "unexplained", summary["message"]
    assert summary["accepted"] == []
    # a dead zone can flatten the curve near zero as the sinh does, but only with a play
    # that follows each experiment's amplitude: rejected for it, not for lack of gain
    play = [c for c in summary["candidates"] if c["effect"] == "elastic_backlash"][0]
    assert play["fitted"] and play["held_out_gain"] > 0.05
    assert "shape parameter elastic_play moves" in play["reason"], play["reason"]
    assert play["held_out_param_spread"]["elastic_play"] > 0.25
    # the signature: a part even in the rate, at the ends of the sweep
    sig = summary["signature"]
    even = np.abs(sig["before"]["even_in_rate"])
    u = -1 + (np.argmax(even) + 0.5) * 2 / even.size
    assert abs(u) > 0.7, u
    assert any("even in the rate" in f for f in sig["features"]), sig["features"]
