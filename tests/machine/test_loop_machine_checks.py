"""Check runs of the machine-level loop, the parts that need no simulation: the geometry
that carries an extra mass from one run to another, the test for a moved declared
unbalance, the virtual rig's second-run campaign keys, and the unbalance's band test."""
import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from washlab.machine.loop.checks import CheckRuns
from washlab.machine.loop.unbalance import declared_moment, unbalance_rotation
from washlab.machine.loop.candidates import CANDIDATES
from washlab.machine.loop.objections import band_spread, objection
from washlab.machine.loop.context import Context, LoopMachineOptions, Model
from washlab.machine.solve.scenarios import load_scenario
from washlab.machine.parts.spinning import rotation_about

from machine_helpers import paper_spec

ROOT = Path(__file__).resolve().parents[2]


def _scenarios(turn_deg, mass=0.3, radius_factor=1.0):
    """effect_ramp and a copy whose declared unbalance is turned by `turn_deg` about the
    drum axis (and moved out radially by `radius_factor`)."""
    spec = paper_spec()
    sc = load_scenario(ROOT / "data" / "scenarios" / "effect_ramp.toml")
    c = np.asarray(spec.bodies["drum"].com, float)
    a = np.asarray(sc.axis, float)
    u = np.asarray(sc.unbalance_position, float) - c
    axial = (u @ a) * a
    R = np.array(rotation_about(sc.axis, math.radians(turn_deg)))
    pos = c + axial + radius_factor * (R @ (u - axial))
    return spec, sc, dataclasses.replace(sc, unbalance_mass=mass, unbalance_position=pos)


def _ctx(spec, sc):
    return Context(None, Model(spec, sc), {}, LoopMachineOptions(), None)


@pytest.mark.parametrize("turn", [180.0, 90.0, -45.0, 0.0])
def test_rotation_between_declared_unbalances(turn):
    spec, a, b = _scenarios(turn)
    theta, ratio = unbalance_rotation(a, b, spec.bodies["drum"].com)
    assert math.degrees(theta) % 360 == pytest.approx(turn % 360, abs=1e-9)
    assert ratio == pytest.approx(1.0, rel=1e-12)


def test_an_extra_mass_stays_where_it_is_on_the_drum():
    """Carried from run a to run b (declared mass turned 180 deg and moved out to 1.25x
    its radius) the extra mass gives the same resultant moment it adds in run a: its angle
    counted from b's declared mass, its mass at b's radius."""
    spec, a, b = _scenarios(180.0, radius_factor=1.25)
    cand = CANDIDATES["extra_unbalance"]
    ca, cb = _ctx(spec, a), _ctx(spec, b)
    params = {"mass": 0.15, "angle": math.radians(120.0)}
    moved = cand.transfer(ca, cb, params)
    assert math.degrees(moved["angle"]) == pytest.approx(-60.0, abs=1e-9)
    assert moved["mass"] == pytest.approx(0.15 / 1.25, rel=1e-12)
    centre = spec.bodies["drum"].com
    # the extra moment = resultant - declared, in each run; equal as vectors
    extra = []
    for ctx, p, sc in ((ca, params, a), (cb, moved, b)):
        _, res = cand.apply(ctx, p, {})
        extra.append(declared_moment(res, centre) - declared_moment(sc, centre))
    assert extra[1] == pytest.approx(extra[0], abs=1e-12)


def test_a_moved_or_heavier_declared_unbalance_counts_as_another_load_case():
    spec, a, b = _scenarios(180.0)
    centre = spec.bodies["drum"].com
    runs = lambda *scs: CheckRuns([(None, s) for s in scs], spec, LoopMachineOptions(), None)  # noqa: E731
    assert runs(b).moves_unbalance(a, centre)
    assert runs(dataclasses.replace(a, unbalance_mass=0.5)).moves_unbalance(a, centre)
    assert not runs(a).moves_unbalance(a, centre)
    assert not runs(_scenarios(1.0)[2]).moves_unbalance(a, centre)      # 1 deg: the same run
    assert not runs().moves_unbalance(a, centre)


def test_one_run_refuses_an_extra_unbalance_and_nothing_else():
    spec, a, _ = _scenarios(0.0)
    none = CheckRuns([], spec, LoopMachineOptions(), None)
    ctx = _ctx(spec, a)
    ub = {"cand": CANDIDATES["extra_unbalance"], "params": {"mass": 0.1, "angle": 1.0}, "target": {}}
    assert "second run" in none.objection(ub, ctx)
    gain = {"cand": CANDIDATES["sensor_gain"], "params": {"gain": 1.1}, "target": {"channel": "force_LF"}}
    assert none.objection(gain, ctx) is None
    lenient = CheckRuns([], spec, LoopMachineOptions(unbalance_needs_second_run=False), None)
    assert lenient.objection(ub, ctx) is None


def test_band_test_compares_the_extra_mass_as_a_vector():
    """Two halves of the run asking for 0.10 kg at +170 and -170 deg: as angles they look
    far apart, as masses on the drum they are 0.035 kg apart."""
    cand = CANDIDATES["extra_unbalance"]
    bands = {"split_rad_s": 30.0, "low": {"mass": 0.10, "angle": math.radians(170.0)},
             "high": {"mass": 0.10, "angle": math.radians(-170.0)}}
    spread, departure, _ = band_spread(cand, bands, {"mass": 0.1, "angle": math.pi})
    assert spread == pytest.approx(2 * 0.10 * math.sin(math.radians(10.0)), rel=1e-9)
    assert departure == pytest.approx(0.1)
    base = {"held_out": {"E_D": 1.0, "E_F": 1.0, "E_M": 1.0}}
    b = {"cand": cand, "params": {"mass": 0.1, "angle": math.pi}, "errors": base, "target": {},
         "band_params": bands, "screening_gain": 0.5}
    assert objection(b, base, LoopMachineOptions()) is None
    b["band_params"] = dict(bands, high={"mass": 0.02, "angle": math.pi})       # 0.10 below, 0.02 above
    assert "not the same at every speed" in objection(b, base, LoopMachineOptions())


def test_second_run_campaign_keys(tmp_path):
    from washlab.rigs.errors import RecordingError
    from washlab.rigs.virtual.machine.rig import declared_scenario, load_machine_campaign

    _, cmp = load_machine_campaign("machine_validation_b")
    assert cmp["run"] == 2 and cmp["declared_unbalance"]["angle_deg"] == 180.0
    spec, a, b = _scenarios(180.0)
    turned = declared_scenario(a, cmp, spec.bodies["drum"].com)
    assert np.asarray(turned.unbalance_position) == pytest.approx(np.asarray(b.unbalance_position), abs=1e-12)
    assert declared_scenario(a, {}, spec.bodies["drum"].com) is a
    text = (ROOT / "data" / "campaigns" / "machine_validation_b.toml").read_text()
    for bad, message in (("run = 2", "run = 0"), ("angle_deg = 180.0", "angle_deg = \"half\""),
                         ("[declared_unbalance]", "[declared_unbalance]\nradius = 0.2")):
        path = tmp_path / "bad.toml"
        path.write_text(text.replace(bad, message, 1))
        with pytest.raises(RecordingError, match="bad.toml"):
            load_machine_campaign(path)


def test_a_housing_mode_above_the_run_is_no_mode_of_the_run():
    """Corners so stiff that the housing's lowest mode lies far above the run's top drum
    frequency act as a compliance in series with the feet: refused. A mode the run nearly
    reaches passes (the housing truths of the effect runs: modes below their 15 Hz top)."""
    cand = CANDIDATES["housing_mode"]
    base = {"held_out": {"E_D": 1.0, "E_F": 1.0, "E_M": 1.0}}
    b = {"cand": cand, "params": {"k_c": 7.3e5, "c_c": 8.0e3}, "errors": base, "target": {},
         "screening_gain": 0.3, "housing_frequencies_hz": [25.9, 33.6, 45.7], "top_drum_hz": 10.0}
    assert "no mode of this run" in objection(b, base, LoopMachineOptions())
    b.update(housing_frequencies_hz=[13.5, 17.0, 22.0], top_drum_hz=15.0)
    assert objection(b, base, LoopMachineOptions()) is None
    b.update(top_drum_hz=10.0)                                  # 13.5 Hz: within 1.25 x 10 Hz? no
    assert "no mode of this run" in objection(b, base, LoopMachineOptions())
    assert objection(b, base, LoopMachineOptions(housing_mode_margin=1.5)) is None


def test_a_delay_its_kind_shares_is_not_one_channels():
    """The xi* variant's case (docs/notes/loop-machine-shipped-run.md): a 4.6 ms delay fits force_RB, but fitted on
    force_LF the same fault gives 3.3 ms: a phase error of the model's foot forces."""
    cand = CANDIDATES["sensor_delay"]
    base = {"held_out": {"E_D": 1.0, "E_F": 1.0, "E_M": 1.0}}
    b = {"cand": cand, "params": {"delay": 4.6e-3}, "errors": base, "target": {"channel": "force_RB"},
         "screening_gain": 0.24, "same_kind_params": {"force_LF": {"delay": 3.3e-3}, "force_RF": {"delay": 4e-4}}}
    assert "fitted on force_LF" in objection(b, base, LoopMachineOptions())
    b["same_kind_params"] = {"force_LF": {"delay": 2e-4}, "force_RF": {"delay": -1e-4}}
    assert objection(b, base, LoopMachineOptions()) is None


def test_a_run_without_a_test_mass_is_no_second_unbalance_run():
    """The extra mass is fitted in shares of the declared one: on a run without a test
    mass the candidate has nothing to act on, and such a check run does not count as the
    second run it needs (nor can it be carried there)."""
    spec, a, _ = _scenarios(0.0)
    empty = dataclasses.replace(a, unbalance_mass=0.0)
    assert CANDIDATES["extra_unbalance"].targets(_ctx(spec, empty)) == []
    assert CANDIDATES["extra_unbalance"].targets(_ctx(spec, a)) == [{}]
    runs = CheckRuns([(None, empty)], spec, LoopMachineOptions(), None)
    assert not runs.moves_unbalance(a, spec.bodies["drum"].com)
    ub = {"cand": CANDIDATES["extra_unbalance"], "params": {"mass": 0.1, "angle": 1.0}, "target": {}}
    assert "second run" in runs.objection(ub, _ctx(spec, a))
    (skipped,) = runs.evaluate(ub, _ctx(spec, a))
    assert "no declared unbalance" in skipped["skipped"]
