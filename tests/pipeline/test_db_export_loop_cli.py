"""`washlab db export` / `washlab db import` of a loop-augmented variant through click's
CliRunner: the loop effects travel in the machine file, and a malformed one exits 2
naming the file and the effect (the variant written through the database API, no loop run)."""
from __future__ import annotations

import json
import sys
from pathlib import Path

from click.testing import CliRunner

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "machine"))

import test_loop_machine_variant as tv  # noqa: E402

from washlab.machine.database import connection as dbm
from washlab.machine.database.variants import import_machine, variant_table  # noqa: E402
from washlab.pipeline.cli import main  # noqa: E402


def _loop_variant(folder: Path) -> tuple[Path, str]:
    db = folder / "source.db"
    dbm.init_db(db)
    import_machine(db, tv.PAPER, variant="paper")
    rec = folder / "run.mcap"
    rec.write_bytes(b"stand-in recording")
    effects = (tv._effect("housing_mode", {"k_c": 45e3, "c_c": 150.0}),
               tv._effect("sensor_delay", {"delay": 4e-3}, {"channel": "disp_z"}, level="sensor"))
    return db, tv._write(db, rec, *effects)["variant"]


def test_export_then_import_carries_the_loop_effects(tmp_path):
    db, name = _loop_variant(tmp_path)
    out = tmp_path / "variant.toml"
    runner = CliRunner()
    r = runner.invoke(main, ["db", "export", name, "--out", str(out), "--db", str(db)])
    assert r.exit_code == 0 and "2 loop effect(s)" in r.stdout, r.output
    fresh = tmp_path / "fresh.db"
    r = runner.invoke(main, ["db", "import", str(out), "--db", str(fresh), "--json"])
    assert r.exit_code == 0, r.output
    s = json.loads(r.stdout)
    assert s["variant"] == name and len(s["loop_effects"]) == 2
    want = [(e["effect"], e["label"], e["params"]) for e in variant_table(db, name)["loop_effects"]]
    got = [(e["effect"], e["label"], e["params"]) for e in variant_table(fresh, name)["loop_effects"]]
    assert got == want and want[1] == ("sensor_delay", "sensor_delay[disp_z]", {"delay": [4e-3, "s", 4e-5]})
    r = runner.invoke(main, ["db", "import", str(out), "--db", str(fresh)])
    assert r.exit_code == 0 and "nothing changed" in r.stdout, r.output


def test_a_malformed_loop_effect_exits_2_naming_the_file_and_the_effect(tmp_path):
    db, name = _loop_variant(tmp_path)
    out = tmp_path / "variant.toml"
    assert CliRunner().invoke(main, ["db", "export", name, "--out", str(out), "--db", str(db)]).exit_code == 0
    text = out.read_text()
    cases = {"unknown.toml": ('effect = "sensor_delay"', 'effect = "sensor_lag"', "(sensor_lag)"),
             "novalue.toml": ("params.delay = { value = 0.004, ", "params.delay = { ", "(sensor_delay[disp_z])"),
             "unit.toml": ('unit = "s"', 'unit = "m"', "(sensor_delay[disp_z]): params.delay: unit 'm'")}
    for file, (old, new, effect) in cases.items():
        assert text.count(old) == 1, old
        bad = tmp_path / file
        bad.write_text(text.replace(old, new))
        fresh = tmp_path / f"{file}.db"
        for args in (["db", "import", str(bad), "--db", str(fresh)],
                     ["simulate", "--machine", str(bad), "--scenario", str(tv.ROOT / "data" / "scenarios"
                                                                           / "validation_short.toml"),
                      "--out", str(tmp_path / "sim"), "--end", "0.01"]):
            r = CliRunner().invoke(main, args)
            assert r.exit_code == 2, (file, args, r.output)
            assert str(bad) in r.output and "loop_effect[1] " + effect in r.output, (file, r.output)
        with dbm.open_db(fresh) as conn:
            assert dbm.table_counts(conn)["records"] == 0
    assert not (tmp_path / "sim").exists()
