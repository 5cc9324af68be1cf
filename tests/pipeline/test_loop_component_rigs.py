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
import json
from pathlib import Path

import numpy as np
import pytest

from washlab.pipeline.stages.loop_component import run_loop_component
from washlab.pipeline.stages.fit import run_fit
from washlab.rigs.signals.averaging import run_average
from washlab.rigs.ingest.stage import run_ingest
from washlab.rigs.virtual.campaign import generate

ROOT = Path(__file__).resolve().parents[2]
CAMPAIGNS = ROOT / "data" / "campaigns"

pytestmark = pytest.mark.slow      # each campaign: generate, ingest, average, fit, loop


def _campaign(name: str, effects: bool = True) -> str:
    text = (CAMPAIGNS / f"{name}.toml").read_text()
    return text if effects else text.partition("[[effects]]")[0]


def _chain(tmp: Path, rig: str, toml: str) -> tuple[dict, dict]:
    (tmp / "campaign.toml").write_text(toml)
    truth_path = tmp / "truth" / "truth.json"          # outside everything the loop reads
    generate(tmp / "campaign.toml", tmp / "raw", truth_path=truth_path, progress=False)
    ing = run_ingest([tmp / "raw" / rig], rig, ROOT / "data" / "maps" / f"{rig}.toml",
                     tmp / "rec")
    assert not ing["failed"], ing["failed"]
    avg = run_average([tmp / "rec"], tmp / "cyc", n_phase=128)
    assert not avg["failed"], avg["failed"]
    run_fit([tmp / "cyc"], rig, "all", tmp / "fits", plots=False, progress=False, loo=False)
    summary = run_loop_component(tmp / "fits" / f"{rig}.fit.json", tmp / "out", progress=False)
    return summary, json.loads(truth_path.read_text())


def _run(factory, label: str, rig: str, name: str, effects: bool = True):
    return _chain(factory.mktemp(label), rig, _campaign(name, effects))


def _param(summary, effect, name):
    return summary["accepted_params"][effect][name]["value"]


def _check_accepted(summary, effect, model):
    assert summary["model"] == model
    assert summary["status"] == "accepted", summary["message"]
    assert summary["accepted"] == [effect], [(c["round"], c["effect"], c["reason"])
                                             for c in summary["candidates"]]
    assert summary["after"]["held_out_E_M"] < 0.8 * summary["before"]["held_out_E_M"]
    assert summary["after"]["E_M"] < summary["before"]["E_M"]
    assert Path(summary["augmented_model"]).exists()
    disk = json.loads(Path(summary["summary_file"]).read_text())
    assert disk["accepted"] == [effect]


def _check_nothing_accepted(summary):
    assert summary["accepted"] == [] and summary["after"] is None, summary["message"]
    assert summary["status"] in ("unexplained", "noise floor")
    assert not list(Path(summary["summary_file"]).parent.glob("*.model.json"))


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


# ---------------------------------------------------------------- foot rig

@pytest.fixture(scope="session")
def foot_inertia(tmp_path_factory):
    return _run(tmp_path_factory, "foot_inertia", "foot", "effect_foot_inertia")


def test_foot_plate_inertia_named_and_mass_recovered(foot_inertia):
    summary, truth = foot_inertia
    _check_accepted(summary, "inertia", "foot_maxwell")
    mass = truth["effects"][0]["params"]["mass"]
    assert _param(summary, "inertia", "moving_mass") == pytest.approx(mass, rel=0.10)


@pytest.fixture(scope="session")
def foot_warmup(tmp_path_factory):
    return _run(tmp_path_factory, "foot_warmup", "foot", "effect_foot_warmup")


def test_foot_warmup_named_and_drift_matches_the_manifest(foot_warmup):
    summary, truth = foot_warmup
    _check_accepted(summary, "warmup", "foot_maxwell")
    assert _param(summary, "warmup", "drift_per_experiment") == pytest.approx(
        _expected_drift(truth), rel=0.10)
    # the signature before: the force scale (residual on the model force) falls along the
    # series
    assert summary["signature"]["before"]["across_experiments"]["force_scale~sequence"] <= -0.8
    assert "force scale falls with the sequence" in summary["signature"]["features"]


@pytest.fixture(scope="session")
def foot_clean(tmp_path_factory):
    return _run(tmp_path_factory, "foot_clean", "foot", "effect_foot_inertia", effects=False)


def test_clean_foot_campaign_accepts_no_effect(foot_clean):
    summary, truth = foot_clean
    assert not truth["effects"]
    _check_nothing_accepted(summary)
    # the candidates that the foot law already carries are never what explains it
    assert {c["effect"] for c in summary["candidates"]} == {
        "inertia", "missing_stiffness", "missing_viscous", "rubber_friction", "warmup"}


@pytest.fixture(scope="session")
def foot_fixture(tmp_path_factory):
    return _run(tmp_path_factory, "foot_fixture", "foot", "effect_foot_fixture_mode")


def test_foot_fixture_mode_outside_the_registry_is_unexplained(foot_fixture, foot_clean):
    summary, _ = foot_fixture
    assert summary["status"] == "unexplained", summary["message"]
    assert summary["accepted"] == [] and "unexplained" in summary["message"]
    # the mode's apparent stiffening grows with frequency: so does the residual
    assert summary["signature"]["before"]["across_experiments"]["E_j~frequency"] >= 0.8
    assert "E j rises with the frequency" in summary["signature"]["features"]
    assert summary["before"]["E_M"] > 1.3 * foot_clean[0]["before"]["E_M"]


# ---------------------------------------------------------------- bushing static rig

@pytest.fixture(scope="session")
def bushing_play(tmp_path_factory):
    return _run(tmp_path_factory, "bushing_play", "bushing", "effect_bushing_play")


def test_bushing_sleeve_play_named_as_backlash_and_play_recovered(bushing_play):
    summary, truth = bushing_play
    _check_accepted(summary, "elastic_backlash", "bushing_lower")
    play = truth["effects"][0]["params"]["play"]
    assert _param(summary, "elastic_backlash", "elastic_play") == pytest.approx(play, rel=0.05)
    row = [c for c in summary["candidates"] if c["accepted"]][0]
    assert row["held_out_param_spread"]["elastic_play"] < 0.25


@pytest.fixture(scope="session")
def bushing_warmup(tmp_path_factory):
    return _run(tmp_path_factory, "bushing_warmup", "bushing", "effect_bushing_warmup")


def test_bushing_warmup_named_and_drift_matches_the_manifest(bushing_warmup):
    summary, truth = bushing_warmup
    _check_accepted(summary, "warmup", "bushing_lower")
    assert _param(summary, "warmup", "drift_per_experiment") == pytest.approx(
        _expected_drift(truth), rel=0.05)
    assert summary["signature"]["before"]["across_experiments"]["force_scale~sequence"] <= -0.8


@pytest.fixture(scope="session")
def bushing_clean(tmp_path_factory):
    return _run(tmp_path_factory, "bushing_clean", "bushing", "effect_bushing_play",
                effects=False)


def test_clean_bushing_campaign_accepts_no_effect(bushing_clean):
    summary, truth = bushing_clean
    assert not truth["effects"]
    _check_nothing_accepted(summary)
    assert {c["effect"] for c in summary["candidates"]} == {
        "elastic_backlash", "missing_stiffness", "warmup"}


@pytest.fixture(scope="session")
def bushing_progressive(tmp_path_factory):
    return _run(tmp_path_factory, "bushing_prog", "bushing", "effect_bushing_progressive")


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
