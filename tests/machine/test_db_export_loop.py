"""A loop-augmented variant through a machine file (machine/database/export.py, machine/model/effect_entries.py, machine/database/effect_records.py):
`db export` writes its loop effects as [[loop_effect]] entries, `db import` stores them
again as loop_effect records of the imported variant, and `load_machine_toml` gives the
machine the database resolves (the same effect records, applied alike). The variants are written through the database API
(washlab.machine.loop.variant.write_loop_variant), no loop is run."""
from __future__ import annotations

import dataclasses
import json
import tomllib
from pathlib import Path

import pytest

import test_loop_machine_variant as tv
from washlab.machine.database import connection as dbm
from washlab.machine.database.export import export_variant
from washlab.machine.database.records import get_record, get_run
from washlab.machine.database.variants import import_machine, resolve_variant, variant_effects
from washlab.machine.errors import MachineInputError
from washlab.machine.model.machine_file import load_machine_toml
from washlab.machine.loop.apply import applied
from washlab.rigs.fileio import sha256_file

HOUSING = tv._effect("housing_mode", {"k_c": 45e3, "c_c": 150.0})
GAIN = tv._effect("sensor_gain", {"gain": 1.08}, {"channel": "force_RF"}, level="sensor")
DELAY = tv._effect("sensor_delay", {"delay": 4e-3}, {"channel": "disp_z"}, level="sensor")


@pytest.fixture()
def source(tmp_path):
    """A database with the paper variant and a stand-in recording."""
    return tv.paper_db_and_recording(tmp_path, "source.db")


def _fresh(path: Path) -> Path:
    dbm.init_db(path)
    return path


def _machine(spec):
    """Everything of a spec but the law objects and record ids (a corner foot by family,
    model and parameters; an effect by all its fields)."""
    comps = {s: (c.family, c.model, dict(c.params), c.source) for s, c in spec.components.items()}
    effects = [dataclasses.replace(e, record_id=None) for e in spec.effects]
    return spec.name, spec.bodies, spec.points, spec.assumptions, comps, effects


@pytest.mark.parametrize("effects", [(HOUSING,), (GAIN, DELAY)], ids=["housing_mode", "gain+delay"])
def test_export_import_reproduces_the_variant_and_its_provenance(source, tmp_path, effects):
    db, rec = source
    w = tv._write(db, rec, *effects)
    original = applied(resolve_variant(db, w["variant"]))
    out = tmp_path / "variant.toml"
    s = export_variant(db, w["variant"], out)
    assert s["loop_effects"] == len(effects)
    doc = tomllib.loads(out.read_text())
    assert [e["effect"] for e in doc["loop_effect"]] == [e["effect"] for e in effects]

    imported = import_machine(_fresh(tmp_path / "fresh.db"), out)
    assert imported["variant"] == w["variant"] and len(imported["loop_effects"]) == len(effects)
    again = applied(resolve_variant(tmp_path / "fresh.db", w["variant"]))
    from_file = applied(load_machine_toml(out))
    assert again.augmentation is not None and from_file.augmentation is not None
    assert _machine(again) == _machine(original) == _machine(from_file)
    if effects == (HOUSING,):           # the machine itself changed: corners under every foot
        for spec in (again, from_file):
            assert {(spec.components[f"foot_{s}"].law.k_c, spec.components[f"foot_{s}"].law.c_c)
                    for s in ("LF", "LB", "RF", "RB")} == {(45e3, 150.0)}
    else:                               # sensor effects: the machine is the base's
        assert _machine(again)[1:5] == _machine(resolve_variant(db, "paper"))[1:5]

    # every parameter traceable: values, units, standard errors, provenance, the loop run
    with dbm.open_db(db) as conn:
        old = variant_effects(conn, w["variant"])
        old_runs = [get_run(conn, r.run_id) for r in old]
    with dbm.open_db(tmp_path / "fresh.db") as conn:
        new = variant_effects(conn, w["variant"])
        new_runs = [get_run(conn, r.run_id) for r in new]
    for a, b, ra, rb in zip(old, new, old_runs, new_runs):
        assert (b.family, b.model, b.label, b.provenance) == (a.family, a.model, a.label, a.provenance)
        assert b.params == a.params                  # value, unit, stderr of each
        assert (b.errors, b.extra) == (a.errors, a.extra)
        assert b.extra["recording_sha256"] == sha256_file(rec) == rb["source_sha256"]
        keep = ("kind", "source", "source_sha256", "created", "washlab_version", "inputs")
        assert {k: rb[k] for k in keep} == {k: ra[k] for k in keep} and rb["kind"] == "loop"
    assert len({r.run_id for r in new}) == 1                  # one loop run, as in the source
    # importing the same file again under its name changes nothing
    assert import_machine(tmp_path / "fresh.db", out)["unchanged"] is True


def test_an_extra_unbalance_is_exported_as_an_effect_not_folded_into_the_body(source, tmp_path):
    db, rec = source
    w = tv._write(db, rec, tv._effect("extra_unbalance", {"mass": 0.13, "angle": 2.09}))
    out = tmp_path / "ub.toml"
    export_variant(db, w["variant"], out)
    doc = tomllib.loads(out.read_text())
    # the body is the base's 0.3 kg; the resultant is made once, on loading
    assert doc["bodies"]["unbalance"]["mass"]["value"] == resolve_variant(db, "paper").bodies["unbalance"].mass
    original = applied(resolve_variant(db, w["variant"]))
    import_machine(_fresh(tmp_path / "fresh.db"), out)
    for spec in (applied(load_machine_toml(out)), applied(resolve_variant(tmp_path / "fresh.db", w["variant"]))):
        assert spec.bodies["unbalance"] == original.bodies["unbalance"]
        assert _machine(spec) == _machine(original)


def test_a_machine_file_without_effects_imports_as_before(source, tmp_path):
    db, rec = source
    tv._write(db, rec, HOUSING)                   # a loop variant beside it changes nothing here
    out = tmp_path / "paper.toml"
    s = export_variant(db, "paper", out)
    assert s["loop_effects"] == 0 and "loop_effect" not in out.read_text()
    spec = load_machine_toml(out)
    assert spec.effects == () and spec == load_machine_toml(tv.PAPER)
    r = import_machine(_fresh(tmp_path / "fresh.db"), out, variant="paper")
    assert r["loop_effects"] == [] and resolve_variant(tmp_path / "fresh.db", "paper") == spec
    with dbm.open_db(tmp_path / "fresh.db") as conn:
        assert conn.execute("SELECT COUNT(*) FROM variant_effects").fetchone()[0] == 0
        assert conn.execute("SELECT COUNT(*) FROM runs WHERE kind = 'loop'").fetchone()[0] == 0


def test_json_export_lists_the_effect_records_with_their_run(source, tmp_path):
    db, rec = source
    w = tv._write(db, rec, GAIN)
    out = tmp_path / "v.json"
    export_variant(db, w["variant"], out)
    doc = json.loads(out.read_text())
    (effect,) = doc["loop_effects"]
    assert effect["model"] == "sensor_gain" and effect["params"]["gain"]["value"] == 1.08
    assert doc["runs"][str(effect["run"])]["source_sha256"] == sha256_file(rec)


def test_nulls_come_back_where_they_were(source, tmp_path):
    """TOML has no null: the file lists where the record holds one (a candidate without a
    held-out score, the loop's summary file not given)."""
    db, rec = source
    w = tv._write(db, rec, HOUSING)
    with dbm.open_db(db) as conn:
        extra = get_record(conn, w["records"][0]).extra
    assert extra["loop_summary"] is None and extra["candidate_scores"][1]["held_out_gain"] is None
    out = tmp_path / "v.toml"
    export_variant(db, w["variant"], out)
    assert ["extra", "loop_summary"] in tomllib.loads(out.read_text())["loop_effect"][0]["nulls"]
    assert load_machine_toml(out).effects[0].extra == extra


def _exported(source, tmp_path) -> str:
    db, rec = source
    w = tv._write(db, rec, HOUSING, GAIN)
    out = tmp_path / "good.toml"
    export_variant(db, w["variant"], out)
    return out.read_text()


BAD = [
    ("unknown candidate", ('effect = "housing_mode"', 'effect = "housing_flex"'),
     "loop_effect[0] (housing_flex): unknown machine-level loop effect"),
    ("missing value", ('params.k_c = { value = 45000.0, unit = "N/m"', 'params.k_c = { unit = "N/m"'),
     "loop_effect[0] (housing_mode): params.k_c: expected { value"),
    ("wrong unit", ('params.k_c = { value = 45000.0, unit = "N/m"', 'params.k_c = { value = 45000.0, unit = "N s/m"'),
     "loop_effect[0] (housing_mode): params.k_c: unit 'N s/m' is not a unit of 'N/m'"),
    ("missing parameter", ('params.c_c = {', 'params.c_x = {'),
     "loop_effect[0] (housing_mode): unknown parameter(s) c_x; lacks parameter(s) c_c"),
    ("out of bounds", ('params.gain = { value = 1.08', 'params.gain = { value = 7.0'),
     "loop_effect[1] (sensor_gain[force_RF]): parameter gain = 7.0 1 outside its bounds"),
    ("unknown channel", ('target = { channel = "force_RF" }', 'target = { channel = "force_XX" }'),
     "loop_effect[1] (sensor_gain): target.channel: 'force_XX' is not a machine-rig channel"),
    ("wrong level", ('level = "sensor"', 'level = "machine"'),
     "loop_effect[1] (sensor_gain): level 'machine': sensor_gain is a sensor-level effect"),
]


@pytest.mark.parametrize("what,edit,message", BAD, ids=[b[0] for b in BAD])
def test_a_malformed_loop_effect_is_refused_naming_the_file_and_the_effect(source, tmp_path, what, edit, message):
    text = _exported(source, tmp_path)
    assert text.count(edit[0]) == 1, edit[0]
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace(edit[0], edit[1]))
    with pytest.raises(MachineInputError) as err:
        load_machine_toml(bad)
    assert str(err.value).startswith(f"{bad}: ") and message in str(err.value), str(err.value)
    db = _fresh(tmp_path / "fresh.db")
    with pytest.raises(MachineInputError, match="loop_effect"):
        import_machine(db, bad)
    with dbm.open_db(db) as conn:                                   # nothing half-imported
        assert dbm.table_counts(conn)["records"] == 0


def test_an_edited_extra_unbalance_mass_is_refused(source, tmp_path):
    """The mass applied is the stored extra mass: a file whose parameter says otherwise is
    inconsistent, not silently one or the other."""
    db, rec = source
    w = tv._write(db, rec, tv._effect("extra_unbalance", {"mass": 0.13, "angle": 2.09}))
    out = tmp_path / "ub.toml"
    export_variant(db, w["variant"], out)
    bad = tmp_path / "bad.toml"
    bad.write_text(out.read_text().replace("params.mass = { value = 0.13", "params.mass = { value = 0.2"))
    with pytest.raises(MachineInputError, match=r"loop_effect\[0\] \(extra_unbalance\): extra.extra_mass_kg"):
        load_machine_toml(bad)


def test_a_loop_on_a_loop_variant_keeps_each_effect_under_its_own_run(source, tmp_path):
    from washlab.machine.loop.variant import write_loop_variant

    db, rec = source
    first = tv._write(db, rec, HOUSING)["variant"]
    rec2 = tmp_path / "second.mcap"
    rec2.write_bytes(b"another recording")
    second = write_loop_variant(db, base=first, summary=tv._summary(GAIN), scenario=tv._scenario(),
                                spec=resolve_variant(db, first), recording=rec2)["variant"]
    out = tmp_path / "second.toml"
    export_variant(db, second, out)
    import_machine(_fresh(tmp_path / "fresh.db"), out)
    with dbm.open_db(tmp_path / "fresh.db") as conn:
        effects = variant_effects(conn, second)
        shas = [get_run(conn, r.run_id)["source_sha256"] for r in effects]
    assert [r.model for r in effects] == ["housing_mode", "sensor_gain"]
    assert shas == [sha256_file(rec), sha256_file(rec2)]
    assert _machine(resolve_variant(tmp_path / "fresh.db", second)) == _machine(resolve_variant(db, second))
