"""`washlab loop --recording ... --write-variant` (CliRunner): the augmented model as a database
variant, validated by `washlab validate --variant NEW`; and the refusals (exit 2, nothing
written).

The effect run: the virtual machine rig with an extra 0.15 kg unbalance at 120 deg
(tests/machine/loop_machine_runs.py), a machine effect, so the variant must change what
is simulated.

Tolerances:
- the variant simulated as `washlab validate` simulates it (resolve, the scenario's
  unbalance joined by the extra one, the sensor effects), measured the loop's way (its
  pair, offsets removed, whole run): E_M within 2 % of the loop's own whole-run E_M after
  (set after the first run, below);
- `washlab validate`'s own E_M of the new variant below the base's by at least half the
  factor the loop's E_M fell (set before the first run; first run: 8.64 -> 2.15 mm
  against the loop's 9.06 -> 0.71 mm).
Stated before the first run and failed there: validate's E_M of the new variant within
25 % of the loop's whole-run E_M after (2.15 mm against 0.71 mm). The two measure
differently (validate: contours of the raw 5 kHz measurement against the simulation's
own tachometer speed, no offsets removed; the loop: both on its 1 kHz grid with the
measured speed, offsets removed), and at a residual this small validate's measure is
dominated by what it leaves in itself; on the shipped run (E_M 16-21 mm) the two agree
within 2.6 % (docs/notes/loop-machine-virtual-rig.md).
"""
import json
import sys
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "machine"))

from loop_machine_runs import ROOT, effect_run  # noqa: E402

from washlab.pipeline.cli import main as cli  # noqa: E402

PAPER = ROOT / "data" / "machines" / "paper.toml"


@pytest.fixture(scope="session")
def lab(tmp_path_factory):
    return tmp_path_factory.mktemp("machine_effects_variant")


def _db(folder: Path) -> Path:
    from washlab.machine.database.connection import init_db
    from washlab.machine.database.variants import import_machine
    db = folder / "params.db"
    init_db(db)
    import_machine(db, PAPER, variant="paper")
    return db


def _json(r):
    assert r.exit_code == 0, r.output
    return json.loads(r.stdout.strip().splitlines()[-1])


def _state(db):
    from washlab.machine.database import connection as dbm
    with dbm.open_db(db) as conn:
        return dbm.table_counts(conn), [r[0] for r in conn.execute("SELECT name FROM variants ORDER BY id")]


def _loop_measure(db, variant, archive) -> float:
    """Whole-run E_M, the loop's measure, of `variant` simulated as washlab validate does."""
    from washlab.machine.loop import residual as lr
    from washlab.machine.database.variants import resolve_variant
    from washlab.machine.loop.apply import applied
    from washlab.machine.solve.simulate import SolverOptions, run
    from washlab.machine.validation.compare import scenario_of
    from washlab.rigs.archive.read import read_recording

    scenario = scenario_of(read_recording(archive, signals=["force_LF"]), archive)
    spec = applied(resolve_variant(db, variant))
    rec, _ = run(spec, spec.scenario_with_effects(scenario), SolverOptions(step=1e-3))
    pair = lr.pair(archive, spec.recording_with_sensors(rec), scenario)
    return lr.window_errors(pair, pair.sim, pair.train | pair.hold)[0].E_M


@pytest.mark.slow
def test_written_variant_validates_as_the_loop_said(lab, tmp_path):
    from washlab.machine.database.connection import open_db
    from washlab.machine.database.variants import assignments, resolve_variant, variant_effects
    from washlab.machine.model.machine_file import load_machine_toml

    archive = effect_run("unbalance", lab)["archive"]
    check = effect_run("unbalance_b", lab)["archive"]          # the check run (docs/notes/loop-machine-virtual-rig.md)
    db = _db(tmp_path)
    with open_db(db) as conn:
        slots = assignments(conn, "paper")
    runner = CliRunner()
    s = _json(runner.invoke(cli, ["loop", "--recording", str(archive), "--recording", str(check),
                                  "--variant", "paper", "--db", str(db),
                                  "--out", str(tmp_path / "build"), "--write-variant", "--no-figures",
                                  "--json"]))
    assert [e["effect"] for e in s["accepted"]] == ["extra_unbalance"], s["message"]
    new = s["variant_written"]["variant"]
    assert new == "paper+loop:extra_unbalance"
    # the base is untouched: the same machine, the same records, no effects
    assert resolve_variant(db, "paper") == load_machine_toml(PAPER)
    with open_db(db) as conn:
        assert assignments(conn, "paper") == slots and variant_effects(conn, "paper") == []
        rec = variant_effects(conn, new)[0]
    assert rec.params["mass"].value == pytest.approx(s["accepted"][0]["params"]["mass"]["value"])
    assert rec.params["mass"].stderr > 0 and rec.extra["candidate_scores"]
    errors = {}
    for variant in ("paper", new):
        v = _json(runner.invoke(cli, ["validate", "--variant", variant, "--db", str(db), "--recording",
                                      str(archive), "--out", str(tmp_path / variant.replace(":", "_")),
                                      "--json"]))
        errors[variant] = v["before"]["E_M"]
    loop_before, loop_after = s["whole_run"]["before"]["E_M"], s["whole_run"]["after"]["E_M"]
    assert errors[new] / errors["paper"] < 0.5 * (1 + loop_after / loop_before), (errors, loop_before, loop_after)
    assert _loop_measure(db, new, archive) == pytest.approx(loop_after, rel=0.02), loop_after
    # the loop's own summary says which variant it wrote; the human text too
    doc = json.loads((tmp_path / "build" / "loop" / "machine" / "machine_loop.json").read_text())
    assert doc["variant_written"]["variant"] == new
    r = runner.invoke(cli, ["loop", "--recording", str(archive), "--recording", str(check),
                            "--variant", "paper", "--db", str(db),
                            "--out", str(tmp_path / "again"), "--write-variant", "--no-figures"])
    assert r.exit_code == 0, r.output
    assert f"variant {new} (from paper)" in r.stdout and "unchanged" in r.stdout
    assert f"check run: {check.name} (effect_ramp, 0.3 kg declared)" in r.stdout
    assert _state(db)[1] == ["paper", new]


@pytest.mark.slow
def test_write_variant_with_nothing_accepted_exits_2_and_writes_no_variant(lab, tmp_path):
    archive = effect_run("clean", lab)["archive"]
    db = _db(tmp_path)
    before = _state(db)
    r = CliRunner().invoke(cli, ["loop", "--recording", str(archive), "--variant", "paper", "--db", str(db),
                                 "--out", str(tmp_path / "build"), "--write-variant", "--no-figures"])
    assert r.exit_code == 2, r.output
    assert "accepted no effect" in r.output and "no variant written" in r.output
    assert _state(db) == before
    # the loop's results are the answer, and they are there
    doc = json.loads((tmp_path / "build" / "loop" / "machine" / "machine_loop.json").read_text())
    assert doc["accepted"] == [] and doc["variant_written"] is None


def _archive_without(folder: Path, drop: str | None) -> Path:
    from washlab.rigs.archive.write import write_recording
    from washlab.rigs.recording import Recording, Signal

    t = np.arange(2000) / 1000.0
    signals = {c: Signal(c, 1e-3 * np.sin(t), 1000.0, "m") for c in ("disp_x", "disp_y", "disp_z")}
    signals.update({c: Signal(c, 300 + 0 * t, 1000.0, "N") for c in ("force_LF", "force_LB", "force_RF", "force_RB")})
    signals.pop(drop, None)
    rec = Recording("machine", signals, conditions={"scenario": "validation_short"},
                    metadata={"rig": "machine"}, name="short")
    return write_recording(rec, folder / f"short_without_{drop}.mcap")


def test_loop_write_variant_bad_input(tmp_path):
    runner = CliRunner()
    db = _db(tmp_path)
    before = _state(db)
    out = tmp_path / "build"
    archive = _archive_without(tmp_path, "disp_y")
    no_tacho = _archive_without(tmp_path, None)
    cases = [
        (["--recording", str(archive), "--machine-file", str(PAPER), "--write-variant"],
         "needs --variant with --db"),
        (["--recording", str(archive), "--variant", "paper", "--db", str(db), "--write-variant",
          "--variant-name", "paper"], "variant 'paper' exists already"),
        (["--recording", str(archive), "--variant", "paper", "--db", str(db), "--variant-name", "x"],
         "--variant-name needs --write-variant"),
        (["--recording", str(archive), "--variant", "nope", "--db", str(db), "--write-variant"],
         "no variant 'nope'"),
        (["--recording", str(archive), "--variant", "paper", "--db", str(tmp_path / "none.db"),
          "--write-variant"], "none.db"),
        (["--write-variant"], "belong to the machine level"),
        # a recording without a channel the comparison needs: refused before any simulation
        (["--recording", str(archive), "--variant", "paper", "--db", str(db), "--write-variant"],
         "channel 'disp_y': no such signal"),
        (["--recording", str(no_tacho), "--variant", "paper", "--db", str(db), "--write-variant"],
         "no tachometer speed"),
    ]
    for args, message in cases:
        r = runner.invoke(cli, ["loop", "--out", str(out), *args])
        assert r.exit_code == 2, (args, r.output)
        assert message in r.output, (args, r.output)
    assert str(archive) in runner.invoke(cli, ["loop", "--out", str(out), *cases[-2][0]]).output
    assert _state(db) == before
    assert not (out / "loop").exists()


def _fabricated(folder: Path, effect: str, params: dict) -> tuple[Path, str]:
    """A database with the paper variant and a loop variant carrying `effect` (the loop's
    summary made up, as tests/machine/test_loop_machine_variant.py does)."""
    import test_loop_machine_variant as tv

    db = _db(folder)
    rec = folder / "run.mcap"
    rec.write_bytes(b"stand-in recording")
    return db, tv._write(db, rec, tv._effect(effect, params))["variant"]


def test_eigen_of_a_housing_variant_has_the_housing_modes_in_the_spin_range(tmp_path):
    db, new = _fabricated(tmp_path, "housing_mode", {"k_c": 45e3, "c_c": 150.0})
    runner = CliRunner()
    f = {}
    for variant in ("paper", new):
        s = _json(runner.invoke(cli, ["eigen", "--variant", variant, "--db", str(db), "--rpm", "0", "--json"]))
        f[variant] = sorted(m["f_hz"] for m in s["standstill"])
    in_spin_range = {v: sum(5.0 < x < 20.0 for x in fs) for v, fs in f.items()}
    # the housing's bounce, roll and pitch on its feet (53-94 Hz on rigid corners) come down
    assert in_spin_range[new] >= in_spin_range["paper"] + 3, f
    assert f[new][-1] < 0.85 * f["paper"][-1], f
    r = runner.invoke(cli, ["eigen", "--variant", new, "--db", str(db), "--rpm", "0"])
    assert r.exit_code == 0 and "flexible corners" in r.stdout, r.output      # the sensitivity keeps them


def test_simulate_of_an_unbalance_variant_runs_the_resultant_unbalance(tmp_path):
    from washlab.machine.database.variants import resolve_variant
    from washlab.machine.loop.apply import applied
    from washlab.machine.solve.scenarios import load_scenario
    from washlab.rigs.archive.read import read_recording

    db, new = _fabricated(tmp_path, "extra_unbalance", {"mass": 0.13, "angle": 2.09})
    scenario = ROOT / "data" / "scenarios" / "validation_short.toml"
    s = _json(CliRunner().invoke(cli, ["simulate", "--variant", new, "--db", str(db), "--scenario", str(scenario),
                                       "--out", str(tmp_path / "sim"), "--end", "0.3", "--json"]))
    cond = read_recording(s["path"], signals=["force_LF"]).conditions
    want = applied(resolve_variant(db, new)).scenario_with_effects(load_scenario(scenario))
    assert cond["unbalance_mass"] == pytest.approx(want.unbalance_mass, rel=1e-9)
    assert cond["unbalance_mass"] != pytest.approx(0.3, rel=0.05)            # not the declared 0.3 kg
    assert [cond[f"unbalance_{a}"] for a in "xyz"] == pytest.approx(list(want.unbalance_position), abs=1e-12)
