"""The loop stage on bushing fits (issue 9): a bushing entry covers one bushing type, so the
loop starts from the best entry it can hold experiments out of; with fewer than 3
experiments of every type it is bad input (exit 2, nothing written), which `washlab run`
records as the loop not run. Synthetic triangle sweeps of a linear bushing behind a play."""
import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from washlab.components.loop.effects import dead_zone
from washlab.pipeline.cli import main as cli
from washlab.pipeline.stages.loop_component import TooFewExperiments, run_loop_component
from washlab.rigs.signals.cycles import Cycle, load_cycle, save_cycle

DEG = np.pi / 180
PLAY = 0.6 * DEG


def _write(folder, specs, seed=4):
    """specs: (bushing type, axis, amplitude deg, stiffness N m/rad) per recording."""
    rng = np.random.default_rng(seed)
    folder.mkdir(parents=True)
    n = 128
    phase = np.arange(n) / n
    tri = np.where(phase < 0.25, 4 * phase, np.where(phase < 0.75, 2 - 4 * phase, 4 * phase - 4))
    for k, (kind, axis, amp, K) in enumerate(specs):
        z = amp * DEG * tri
        f = 3.0 * DEG / (4 * amp * DEG)
        torque = K * dead_zone(z[None], 0.5 * PLAY)[0][0] + 0.3
        torque = torque + 1e-3 * np.std(torque) * rng.standard_normal(n)
        name = f"bushing_{k + 1:02d}_{kind}_{axis}"
        cyc = Cycle(name, "bushing", f, amp * DEG, phase, phase / f, z, torque, np.zeros(n),
                    np.full(n, 1e-3 * np.std(torque) * np.sqrt(8)), 8,
                    {"bushing_type": kind, "bushing_axis": f"{axis}'"},
                    {"raw_source": f"{name}.tdms"})
        save_cycle(cyc, folder / f"{name}.cycle.json")


def _fit(tmp):
    r = CliRunner().invoke(cli, ["fit", str(tmp / "cyc"), "--component", "bushing",
                                 "--models", "bushing", "--out", str(tmp / "fits"), "--no-loo",
                                 "--no-figures"])
    assert r.exit_code == 0, r.output
    return tmp / "fits" / "bushing.fit.json"


def test_loop_starts_from_the_bushing_type_it_can_hold_out(tmp_path):
    # the upper type fits better (no play) but has only 2 experiments
    _write(tmp_path / "cyc", [("lower", "x", 3.0, 1600.0), ("lower", "y", 5.0, 160.0),
                              ("lower", "x", 6.0, 1600.0), ("upper", "x", 5.0, 115.0),
                              ("upper", "y", 5.0, 137.0)])
    fit = _fit(tmp_path)
    doc = json.loads(fit.read_text())
    assert set(doc["models"]) == {"bushing_lower", "bushing_upper"}
    s = run_loop_component(fit, tmp_path / "out", progress=False, plots=False)
    assert s["model"] == "bushing_lower"
    assert s["accepted"] == ["elastic_backlash"], s["message"]
    assert s["accepted_params"]["elastic_backlash"]["elastic_play"]["value"] == pytest.approx(
        PLAY, rel=0.05)
    assert set(s["before"]["E_j"]) == {"bushing_01_lower_x", "bushing_02_lower_y",
                                       "bushing_03_lower_x"}


def test_too_few_experiments_of_every_type_is_bad_input(tmp_path):
    _write(tmp_path / "cyc", [("lower", "x", 3.0, 1600.0), ("lower", "y", 5.0, 160.0),
                              ("upper", "x", 5.0, 115.0), ("upper", "y", 5.0, 137.0)])
    fit = _fit(tmp_path)
    with pytest.raises(TooFewExperiments, match="at least 3 cycles of 'bushing_"):
        run_loop_component(fit, tmp_path / "out", progress=False, plots=False)
    r = CliRunner().invoke(cli, ["loop", str(fit), "--out", str(tmp_path / "out2")])
    assert r.exit_code == 2 and "bushing.fit.json" in r.output
    left = tmp_path / "out2" / "loop"
    assert not left.exists() or not any(left.iterdir())


def test_run_chain_records_the_bushing_loop_as_not_run(tmp_path):
    """`washlab run`'s loop stage on the shipped layout (2 experiments per bushing type):
    the loop is recorded as not run, with the reason, instead of failing the run."""
    from washlab.pipeline.chain import _loop_stage

    out = tmp_path / "build"
    _write(out / "cycles" / "bushing", [("lower", "x", 3.0, 1600.0), ("lower", "y", 5.0, 160.0),
                                        ("upper", "x", 5.0, 115.0), ("upper", "y", 5.0, 137.0)])
    r = CliRunner().invoke(cli, ["fit", str(out / "cycles" / "bushing"), "--component",
                                 "bushing", "--models", "bushing", "--out", str(out / "fits"),
                                 "--no-loo", "--no-figures"])
    assert r.exit_code == 0, r.output
    stage = _loop_stage("bushing", out, progress=False)
    assert stage.run() == {"status": "not run"}
    doc = json.loads((out / "loop" / "component_bushing.json").read_text())
    assert doc["status"] == "not run" and "at least 3 cycles" in doc["message"]
    assert stage.outputs() == [out / "loop" / "component_bushing.json"]


def test_recording_sequence_reads_running_numbers_as_numbers():
    """The warm-up's sequence: a lab's unpadded running numbers (run_9 before run_10)."""
    from washlab.pipeline.stages.loop_component import _running

    names = ["/lab/day2/run_10.tdms", "/lab/day2/run_9.tdms", "/lab/day2/run_1.tdms",
             "/lab/day2/run_100.tdms"]
    assert sorted(names, key=_running) == ["/lab/day2/run_1.tdms", "/lab/day2/run_9.tdms",
                                           "/lab/day2/run_10.tdms", "/lab/day2/run_100.tdms"]
    padded = ["bushing_02_lower_y", "bushing_01_lower_x", "bushing_03_lower_x"]
    assert sorted(padded, key=_running) == sorted(padded)


def test_a_flat_cycle_is_bad_input_naming_it(tmp_path):
    """A dead force channel gives a cycle with no force spread: the residual cannot be
    normalised, so the loop refuses it before any work, naming the cycle."""
    specs = [("lower", "x", 3.0, 1600.0), ("lower", "y", 5.0, 160.0), ("lower", "x", 6.0, 1600.0)]
    _write(tmp_path / "cyc", specs)
    fit = _fit(tmp_path)
    paths = sorted((tmp_path / "cyc").glob("*.cycle.json"))
    flat = load_cycle(paths[1])         # written again by washlab: its checksum holds
    flat.force = np.full_like(flat.force, 0.25)
    save_cycle(flat, paths[1])
    r = CliRunner().invoke(cli, ["loop", str(fit), "--out", str(tmp_path / "out")])
    assert r.exit_code == 2, r.output
    assert "bushing_02_lower_y" in r.output and "flat" in r.output
    left = tmp_path / "out" / "loop"
    assert not left.exists() or not any(left.iterdir())


def test_a_rerun_removes_the_earlier_augmented_model(tmp_path):
    _write(tmp_path / "cyc", [("lower", "x", 3.0, 1600.0), ("lower", "y", 5.0, 160.0),
                              ("lower", "x", 6.0, 1600.0)])
    fit = _fit(tmp_path)
    stale = tmp_path / "out" / "loop" / "bushing.bushing_lower+warmup.model.json"
    stale.parent.mkdir(parents=True)
    stale.write_text("{}")
    s = run_loop_component(fit, tmp_path / "out", progress=False, plots=False)
    assert not stale.exists()
    models = sorted(p.name for p in stale.parent.glob("*.model.json"))
    assert models == ([Path(s["augmented_model"]).name] if "augmented_model" in s else [])


def test_the_saved_augmented_model_holds_exactly_the_accepted_effects(tmp_path):
    """The model file names the accepted effects and no other (issue 24: it once kept a
    term the report called dropped); its effect parameters are those effects' own, with
    the final joint fit's values, which the summary's joint fit reports with errors."""
    _write(tmp_path / "cyc", [("lower", "x", 3.0, 1600.0), ("lower", "y", 5.0, 160.0),
                              ("lower", "x", 6.0, 1600.0)])
    s = run_loop_component(_fit(tmp_path), tmp_path / "out", progress=False, plots=False)
    assert s["accepted"], s["message"]
    record = json.loads(Path(s["augmented_model"]).read_text())
    assert [e["name"] for e in record["effects"]] == s["accepted"]
    own = {n for e in record["effects"] for n in e["params"]}
    assert set(record["effect_params"]) == own
    assert not set(s["dropped"]) & set(s["accepted"])
    joint = s["joint_fit"]
    assert joint["effects"] == s["accepted"]
    for e in record["effects"]:
        for n in e["params"]:
            value = record["effect_params"][n]["value"]
            assert joint["params"][n]["value"] == pytest.approx(value)
            assert joint["params"][n]["of"] == "effect"
            assert s["accepted_params"][e["name"]][n]["value"] == pytest.approx(value)
