"""The machine-rig chain on a foreign lab's file: `washlab ingest --rig machine --map` of
its TDMS (other names, units, signs, rate, tachometer), then `washlab validate` of the
archive (tests/machine/foreign_machine_data.py writes the file)."""
from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "machine"))
from foreign_machine_data import Chain, foreign_map, write_foreign_tdms  # noqa: E402

from scenario_text import scenario_toml  # noqa: E402
from washlab.pipeline.cli import main  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
PAPER = ROOT / "data" / "machines" / "paper.toml"
RPM = (0.0, 240.0, 240.0, 480.0)
SCENARIO_RATES = {"unbalance_mass": 0.3, "rate": 2000.0, "tacho_rate": 5000.0,
                  "tacho_pulses_per_rev": 24}
# a short spin of its own: 10 revolutions in 2.4 s, a plateau between two ramps
SCENARIO = scenario_toml("foreign_short", (0.0, 0.6, 1.2, 2.4), RPM, **SCENARIO_RATES)


@pytest.fixture(scope="module")
def truth(tmp_path_factory):
    """The paper machine's simulated response (the "true machine") and its scenario file."""
    from washlab.machine.model.machine_file import load_machine_toml
    from washlab.machine.solve.scenarios import load_scenario
    from washlab.machine.solve.simulate import run

    folder = tmp_path_factory.mktemp("truth")
    path = folder / "foreign_short.toml"
    path.write_text(SCENARIO, encoding="utf-8")
    sc = load_scenario(path)
    rec, _ = run(load_machine_toml(PAPER), sc)
    return rec, sc, path


def _chain(tmp_path, truth, chain: Chain, name: str):
    rec, sc, _ = truth
    raw = write_foreign_tdms(tmp_path / f"{name}.tdms", rec, sc, chain)
    cmap = foreign_map(tmp_path / "lab_b.toml", chain)
    r = CliRunner().invoke(main, ["ingest", str(raw), "--rig", "machine", "--map", str(cmap),
                                  "--out", str(tmp_path / "rec"), "--json"])
    assert r.exit_code == 0, r.output
    return tmp_path / "rec" / f"{name}.mcap"


def _validate(archive, out, scenario):
    return CliRunner().invoke(main, ["validate", "--machine", str(PAPER), "--recording", str(archive),
                                     "--scenario", str(scenario), "--out", str(out), "--quiet", "--json"])


def test_ingest_converts_the_foreign_units_and_signs(tmp_path, truth):
    from washlab.rigs.archive.read import read_recording
    rec, _, _ = truth
    got = read_recording(_chain(tmp_path, truth, Chain(rate=2048.0), "b01"))
    for name in ("force_LF", "acc_a2y", "disp_x", "disp_z", "motor_speed"):
        g, want = got[name], rec[name]
        assert g.rate == 2048.0
        ref = np.interp(g.time, want.time, want.values)
        assert np.max(np.abs(g.values - ref)) <= 1e-9 * max(1.0, np.max(np.abs(ref))), name


def test_a_recording_started_before_the_motor_is_lined_up(tmp_path, truth):
    """A lab starts its DAQ 1.7 s before the motor: validate finds the motor start from the
    tachometer and compares on the scenario's time base. Before, the contours were
    compared 1.7 s apart: E_M 27 mm against 0.9 mm for the same data recorded from the
    motor start."""
    scenario = truth[2]
    base = _json(_validate(_chain(tmp_path, truth, Chain(), "b02"), tmp_path / "v0", scenario))
    late = _validate(_chain(tmp_path, truth, Chain(lead_in=1.7), "b03"), tmp_path / "v1", scenario)
    s = _json(late)
    # the same data: E_M as from the motor start (both near zero: the paper machine's own
    # response), up to sampling the run at another phase of the 2048 Hz grid
    assert s["before"]["E_M"] < 2.0 * base["before"]["E_M"] + 2e-5
    assert s["alignment"]["time_shift_s"] == pytest.approx(1.7, abs=2e-3)
    text = CliRunner().invoke(main, ["validate", "--machine", str(PAPER), "--recording",
                                     str(tmp_path / "rec" / "b03.mcap"), "--scenario", str(scenario),
                                     "--out", str(tmp_path / "v2"), "--quiet"])
    assert text.exit_code == 0 and "motor starts 1.70" in text.output


def test_the_machine_level_loop_lines_up_a_recording_started_before_the_motor(tmp_path, truth):
    """The machine-level loop pairs the recording with the simulation on the scenario's time
    base, as validate does: with a 1.7 s lead-in the pair of the machine's own response and
    its simulation leaves no residual beyond the sampling (before, the pair was 1.7 s
    apart)."""
    from washlab.machine.loop.residual import pair, residual

    rec, sc, _ = truth
    for lead, name in ((1.7, "b07"), (-0.5, "b10")):     # -0.5: started after the motor
        archive = _chain(tmp_path, truth, Chain(lead_in=lead), name)
        p = pair(archive, rec, sc)
        assert p.info["time_shift_s"] == pytest.approx(lead, abs=2e-3)
        assert p.t[0] == pytest.approx(max(0.0, -lead), abs=1e-3)
        res = residual(p, p.sim)
        for c in p.channels:
            spread = np.std(p.sim[c])
            assert np.sqrt(np.mean(res[c] ** 2)) < 0.1 * spread, (lead, c)
            # a candidate's simulation (from t = 0) is taken onto the same grid
            np.testing.assert_array_equal(p.on_grid(rec[c].values), p.sim[c])


def test_a_recording_of_another_speed_profile_is_refused(tmp_path, truth):
    """The file names a scenario it did not run (here: its ramps twice as steep)."""
    other = tmp_path / "steeper.toml"
    other.write_text(scenario_toml("foreign_short", (0.0, 0.3, 0.9, 1.5), RPM, **SCENARIO_RATES),
                     encoding="utf-8")
    archive = _chain(tmp_path, truth, Chain(lead_in=0.5), "b04")
    r = _validate(archive, tmp_path / "v", other)
    assert r.exit_code == 2
    assert "b04.mcap" in r.output and "does not follow scenario foreign_short" in r.output
    assert "--scenario" in r.output
    assert not (tmp_path / "v" / "validation").exists()


def _json(r):
    assert r.exit_code == 0, r.output
    return json.loads(r.output.strip().splitlines()[-1])


def test_ingested_speed_of_a_bouncing_once_per_revolution_mark(tmp_path, truth):
    """One pulse per revolution at 2048 Hz, 8 % duty, the 5th pulse bouncing and the 8th
    missed: the archive's /speed still follows the drum (before: the bounce read as a
    speed many times the drum's, the missed pulse as half of it)."""
    from foreign_machine_data import true_speed
    from washlab.rigs.archive.read import read_speed

    archive = _chain(tmp_path, truth, Chain(ppr=1, duty=0.08, bounce_pulses=(5,), missing_pulses=(8,),
                                            lead_in=0.4, tacho_noise=0.5), "b05")
    t, w = read_speed(archive)
    want = true_speed(truth[1], t - 0.4)
    assert t.size >= 7
    # a revolution's mean speed against the speed at its middle: 4 % off across the knee of
    # the first ramp, within 0.3 % elsewhere
    err = np.abs(w / want - 1.0)
    assert np.max(err) < 0.05 and np.median(err) < 3e-3


def test_validate_takes_a_foreign_raw_file_with_its_map(tmp_path, truth):
    rec, sc, scenario = truth
    chain = Chain(lead_in=0.8)
    raw = write_foreign_tdms(tmp_path / "b06.tdms", rec, sc, chain)
    cmap = foreign_map(tmp_path / "lab_b.toml", chain)
    args = ["validate", "--machine", str(PAPER), "--recording", str(raw), "--scenario", str(scenario),
            "--quiet", "--json"]
    s = _json(CliRunner().invoke(main, args + ["--map", str(cmap), "--out", str(tmp_path / "a")]))
    assert s["alignment"]["time_shift_s"] == pytest.approx(0.8, abs=2e-3)
    # without the map: the project rig's map does not fit; the refusal says what to do
    r = CliRunner().invoke(main, args + ["--out", str(tmp_path / "b")])
    assert r.exit_code == 2 and "b06.tdms" in r.stderr and "--map FILE" in r.stderr
    assert r.stderr.count(str(raw)) == 1          # the message names the file once
    assert json.loads(r.stdout)["error"] in r.stderr   # --json: the same message as one object
    assert not (tmp_path / "b" / "validation").exists()


@pytest.mark.parametrize("ppr", [1, 6, 24])
def test_the_machines_own_response_validates_to_near_zero(tmp_path, truth, ppr):
    """The paper machine's simulated response through lab B's chain (2048 Hz, its own
    tacho with its teeth 0.37 pitch off the simulation's) against the paper machine:
    E_M 0.02-0.04 mm. Before, the contours' revolutions were counted from a speed held
    at its first value (the end of the first revolution, which depends on where the teeth
    sit) back to t = 0: E_M 2.1, 0.90, 0.35 mm with 1, 6, 24 pulses per revolution."""
    s = _json(_validate(_chain(tmp_path, truth, Chain(ppr=ppr, duty=0.2), f"own{ppr}"), tmp_path / "v",
                        truth[2]))
    assert s["before"]["E_D_mm"] < 0.05 and s["before"]["E_F"] < 0.5
    assert s["before"]["E_M_mm"] < 0.1


def test_an_undersampled_tachometer_is_refused_at_ingest(tmp_path, truth):
    """60 teeth recorded at 2048 Hz with a 20 % duty cycle: at 480 rpm a pulse is 0.68
    samples wide and many fall between samples. Before, ingest wrote a /speed up to
    hundreds of rpm wrong without a word; now the file is refused, naming the rate."""
    rec, sc, _ = truth
    chain = Chain(ppr=60, rate=2048.0, duty=0.2)
    raw = write_foreign_tdms(tmp_path / "b08.tdms", rec, sc, chain)
    cmap = foreign_map(tmp_path / "lab_b.toml", chain)
    r = CliRunner().invoke(main, ["ingest", str(raw), "--rig", "machine", "--map", str(cmap),
                                  "--out", str(tmp_path / "rec")])
    assert r.exit_code == 2, r.output
    assert "b08.tdms" in r.output and "one sample wide at 2048 Hz and" in r.output
    assert not list((tmp_path / "rec").glob("*"))
    fine = Chain(ppr=60, rate=5120.0, duty=0.2)          # the same wheel at 5120 Hz: kept
    raw = write_foreign_tdms(tmp_path / "b09.tdms", rec, sc, fine)
    r = CliRunner().invoke(main, ["ingest", str(raw), "--rig", "machine", "--map",
                                  str(foreign_map(tmp_path / "lab_b2.toml", fine)),
                                  "--out", str(tmp_path / "rec")])
    assert r.exit_code == 0, r.output
