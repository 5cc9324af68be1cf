"""The machine-level loop's augmented model as a database variant (machine/loop/variant.py,
schema migration 6): records of family "loop_effect", the derived variant, what resolve
makes of it, and the refusals. No simulation here (tests/pipeline/test_loop_machine_variant_cli.py
runs the loop and validates the variant it wrote)."""
from __future__ import annotations

import math
import sqlite3
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from washlab.machine.database import connection as dbm
from washlab.machine.database.records import get_record
from washlab.machine.database.variants import (assignments, create_variant, diff_variants, import_machine,
                                         list_variants, resolve_variant, variant_table)
from washlab.machine.errors import MachineInputError
from washlab.machine.loop.candidates import CANDIDATES
from washlab.machine.loop.apply import applied
from washlab.machine.loop.variant import write_loop_variant

ROOT = Path(__file__).resolve().parents[2]
PAPER = ROOT / "data" / "machines" / "paper.toml"


@pytest.fixture()
def paper_db(tmp_path):
    return paper_db_and_recording(tmp_path)[0]


@pytest.fixture()
def recording(tmp_path, paper_db):
    return tmp_path / "run.mcap"          # written with the database by paper_db_and_recording


def _scenario():
    from washlab.machine.solve.scenarios import load_scenario
    return load_scenario(ROOT / "data" / "scenarios" / "validation_short.toml")


def _effect(effect, params, target=None, level="machine", rnd=1):
    cand = CANDIDATES[effect]
    label = effect + (f"[{target['channel']}]" if target and "source" not in target else "")
    if target and "source" in target:
        label = f"{effect}[{target['channel']}<-{target['source']}]"
    return {"effect": effect, "label": label, "level": level, "target": target or {}, "round": rnd,
            "params": {p.name: {"value": params[p.name], "unit": p.unit, "stderr": 0.01 * abs(params[p.name])}
                       for p in cand.params},
            "augments": cand.augments, "held_out_gain": 0.9, "held_out_E_M_gain": 0.5,
            "errors_after": {"held_out": {"E_D": 1e-4, "E_F": 2.0, "E_M": 3e-4}}}


def _summary(*effects):
    return {"status": "accepted", "holdout": "run-up / run-down",
            "before": {"held_out": {"E_D": 1e-3, "E_F": 20.0, "E_M": 3e-3}},
            "accepted": list(effects),
            "candidates": [{"label": e["label"], "round": e["round"], "screening_gain": 0.8,
                            "screening_score": 0.7, "held_out_gain": 0.9, "held_out_E_M_gain": 0.5,
                            "rank_score": 0.8, "reason": "accepted"} for e in effects]
            + [{"label": "sensor_delay[disp_z]", "round": 1, "screening_gain": -0.01,
                "screening_score": -0.06, "reason": "rejected: does not pay"}]}


def paper_db_and_recording(folder: Path, name: str = "params.db"):
    """(database with the paper variant, a stand-in recording: only its sha256 is read)."""
    db = folder / name
    dbm.init_db(db)
    import_machine(db, PAPER, variant="paper")
    rec = folder / "run.mcap"
    rec.write_bytes(b"a machine-rig archive stands in here: only its sha256 is read")
    return db, rec


def _write(db, recording, *effects, **kw):
    return write_loop_variant(db, base="paper", summary=_summary(*effects), scenario=_scenario(),
                              spec=resolve_variant(db, "paper"), recording=recording, **kw)


def _counts(db):
    with dbm.open_db(db) as conn:
        return dbm.table_counts(conn), conn.execute("SELECT COUNT(*) FROM variant_effects").fetchone()[0]


def test_migration_6_from_version_5_keeps_data_and_adds_loop_effects(tmp_path):
    path = tmp_path / "v5.db"
    conn = dbm.connect(path, create=True, upto=5)
    conn.execute("INSERT INTO runs (id, kind, source, source_sha256, created, washlab_version, added, added_by) "
                 "VALUES (1, 'validation', 'washlab validate --identify', 'ee', '2026-01-01', '0.0.9', "
                 "'2026-01-01', '0.0.9')")
    conn.execute("INSERT INTO records (id, run_id, family, model, provenance, created) "
                 "VALUES (1, 1, 'bushing', 'bushing', 'xi*', '2026-01-01')")
    conn.execute("INSERT INTO variants (id, name, created) VALUES (1, 'old', '2026-01-01')")
    conn.execute("INSERT INTO assignments VALUES (1, 'strut_LF.bushing_upper', 1)")
    with pytest.raises(sqlite3.IntegrityError):       # version 5 knows no loop runs
        conn.execute("INSERT INTO runs (kind, source, source_sha256, created, washlab_version, added, "
                     "added_by) VALUES ('loop', 's', 'ff', 'c', 'v', 'a', 'b')")
    # to version 7, the last before variants carried checksums (8), whose migration then
    # covers the effect added here as a database of version 7 would hold it
    assert dbm.migrate(conn, upto=7) == [6, 7]
    conn.execute("INSERT INTO runs (kind, source, source_sha256, created, washlab_version, added, "
                 "added_by) VALUES ('loop', 's', 'ff', 'c', 'v', 'a', 'b')")
    conn.execute("INSERT INTO variant_effects VALUES (1, 0, 1)")
    with pytest.raises(sqlite3.IntegrityError, match="append-only"):
        conn.execute("DELETE FROM variant_effects")
    conn.close()
    s = dbm.init_db(path)
    assert (s["schema_version_before"], s["schema_version"]) == (7, dbm.SCHEMA_VERSION)
    with dbm.open_db(path) as conn:
        assert get_record(conn, 1).provenance == "xi*"
        with pytest.raises(sqlite3.IntegrityError, match="append-only"):
            conn.execute("DELETE FROM variant_effects")
    assert variant_table(path, "old")["slots"]["strut_LF.bushing_upper"]["id"] == 1
    assert [v["loop_effects"] for v in list_variants(path)] == [1]


def test_loop_variant_carries_the_effects_and_leaves_the_base_alone(paper_db, recording):
    base_before = resolve_variant(paper_db, "paper")
    slots_before = assignments(dbm.connect(paper_db), "paper")
    housing = _effect("housing_mode", {"k_c": 45e3, "c_c": 150.0})
    w = _write(paper_db, recording, housing)
    assert w["variant"] == "paper+loop:housing_mode" and not w["unchanged"]
    # the base: same machine, same records, no effects
    assert resolve_variant(paper_db, "paper") == base_before
    assert resolve_variant(paper_db, "paper").effects == ()
    with dbm.open_db(paper_db) as conn:
        assert assignments(conn, "paper") == slots_before
        assert assignments(conn, w["variant"]) == slots_before           # derived: the same records
        rec = get_record(conn, w["records"][0])
        run = conn.execute("SELECT * FROM runs WHERE id = ?", (rec.run_id,)).fetchone()
    assert (rec.family, rec.model) == ("loop_effect", "housing_mode")
    assert rec.params["k_c"].value == 45e3 and rec.params["k_c"].unit == "N/m"
    assert rec.params["c_c"].stderr == pytest.approx(1.5)
    assert run["kind"] == "loop"
    from washlab.rigs.fileio import sha256_file
    assert run["source_sha256"] == sha256_file(recording) == rec.extra["recording_sha256"]
    assert sha256_file(recording)[:12] in rec.provenance
    assert [c["label"] for c in rec.extra["candidate_scores"]] == ["housing_mode", "sensor_delay[disp_z]"]
    assert rec.errors["before"]["held_out"]["E_M"] == 3e-3
    # resolved: every foot in series with a corner of those values, the rest as the base
    raw = resolve_variant(paper_db, w["variant"])
    assert [e.effect for e in raw.effects] == ["housing_mode"] and raw.augmentation is None
    with pytest.raises(MachineInputError, match="not applied"):     # never assembled without them
        raw.scenario_with_effects(_scenario())
    spec = applied(raw)
    assert spec.augmentation is not None and spec.name == w["variant"]
    for s in ("LF", "LB", "RF", "RB"):
        law = spec.components[f"foot_{s}"].law
        assert (law.k_c, law.c_c) == (45e3, 150.0)
    assert spec.components["strut_LF.damper"] == base_before.components["strut_LF.damper"]
    assert spec.bodies == base_before.bodies
    t = variant_table(paper_db, w["variant"])
    assert t["parent"] == "paper" and [e["effect"] for e in t["loop_effects"]] == ["housing_mode"]
    d = diff_variants(paper_db, "paper", w["variant"])
    assert d["differing_slots"] == [] and d["same_loop_effects"] is False


def test_extra_unbalance_is_the_loops_own_augmented_scenario(paper_db, recording):
    params = {"mass": 0.13, "angle": 2.09}
    w = _write(paper_db, recording, _effect("extra_unbalance", params))
    spec = applied(resolve_variant(paper_db, w["variant"]))
    sc = _scenario()
    # what the loop simulated: the registry's apply on the recording's scenario
    ctx = SimpleNamespace(scenario=sc, spec=resolve_variant(paper_db, "paper"))
    _, loop_sc = CANDIDATES["extra_unbalance"].apply(ctx, params, {})
    mine = spec.scenario_with_effects(sc)
    assert mine.unbalance_mass == pytest.approx(loop_sc.unbalance_mass, rel=1e-12)
    assert np.allclose(mine.unbalance_position, loop_sc.unbalance_position, atol=1e-12)
    # Table 4's unbalance body becomes the same resultant (the same declared 0.3 kg there)
    ub = spec.bodies["unbalance"]
    assert ub.mass == pytest.approx(loop_sc.unbalance_mass, rel=1e-9)
    # with no declared unbalance the extra mass alone, at its own place
    import dataclasses
    alone = spec.scenario_with_effects(dataclasses.replace(sc, unbalance_mass=0.0))
    assert alone.unbalance_mass == pytest.approx(0.13)
    c = np.asarray(spec.bodies["drum"].com)
    r_decl = np.asarray(sc.unbalance_position) - c
    r_alone = np.asarray(alone.unbalance_position) - c
    perp = lambda v: np.array([v[0], 0.0, v[2]])                 # the drum axis is y
    cos = perp(r_decl) @ perp(r_alone) / (np.linalg.norm(perp(r_decl)) * np.linalg.norm(perp(r_alone)))
    assert math.acos(np.clip(cos, -1, 1)) == pytest.approx(2.09, abs=1e-9)
    # a plain variant leaves the scenario as it is
    assert applied(resolve_variant(paper_db, "paper")).scenario_with_effects(sc) is sc


def test_sensor_effects_act_on_the_simulated_channels_as_in_the_loop(paper_db, recording):
    from washlab.rigs.recording import Recording, Signal

    gain = _effect("sensor_gain", {"gain": 1.08}, {"channel": "force_RF"}, level="sensor")
    delay = _effect("sensor_delay", {"delay": 4e-3}, {"channel": "disp_z"}, level="sensor")
    xtalk = _effect("sensor_crosstalk", {"coefficient": 0.15}, {"channel": "disp_x", "source": "disp_z"},
                    level="sensor")
    w = _write(paper_db, recording, gain, delay, xtalk)
    assert w["variant"] == "paper+loop:sensor_gain[force_RF]+sensor_delay[disp_z]+sensor_crosstalk[disp_x<-disp_z]"
    spec = applied(resolve_variant(paper_db, w["variant"]))
    assert spec.components == resolve_variant(paper_db, "paper").components     # not the machine
    t = np.arange(2000) / 1000.0
    sig = {"force_RF": 300 + 40 * np.sin(30 * t), "disp_z": 1e-3 * np.sin(50 * t) + 2e-4,
           "disp_x": 5e-4 * np.cos(20 * t), "force_LF": 280 + 0 * t}
    rec = Recording("machine", {c: Signal(c, v, 1000.0, "N" if c.startswith("f") else "m") for c, v in sig.items()})
    out = spec.recording_with_sensors(rec)
    ctx = SimpleNamespace(base=sig, pair=SimpleNamespace(t=t))
    want = dict(sig)
    for e in (gain, delay, xtalk):
        want = CANDIDATES[e["effect"]].apply(ctx, {k: p["value"] for k, p in e["params"].items()},
                                             e["target"], sim=want)
    for c in sig:
        assert np.array_equal(out[c].values, want[c]), c
    assert out["force_RF"].values[5] == pytest.approx(1.08 * sig["force_RF"][5])
    assert np.array_equal(rec["force_RF"].values, sig["force_RF"])              # the input untouched


def test_rewriting_the_same_loop_reuses_the_variant_and_a_clash_is_refused(paper_db, recording):
    gain = _effect("sensor_gain", {"gain": 1.08}, {"channel": "force_RF"}, level="sensor")
    first = _write(paper_db, recording, gain)
    again = _write(paper_db, recording, gain)
    assert again["unchanged"] and again["variant"] == first["variant"]
    before = _counts(paper_db)
    other = _effect("sensor_gain", {"gain": 1.05}, {"channel": "force_RF"}, level="sensor")
    with pytest.raises(MachineInputError, match="exists already"):
        _write(paper_db, recording, other)
    assert _counts(paper_db) == before                       # nothing half-written
    digest = _write(paper_db, recording, other, on_clash="digest")
    assert digest["variant"].startswith(first["variant"] + "-") and not digest["unchanged"]


def test_bad_loop_effects_are_refused_and_nothing_is_written(paper_db, recording):
    before = _counts(paper_db)
    with pytest.raises(MachineInputError, match="accepted no effect"):
        write_loop_variant(paper_db, base="paper", summary={"status": "unexplained", "accepted": []},
                           scenario=_scenario(), spec=resolve_variant(paper_db, "paper"), recording=recording)
    outside = _effect("sensor_gain", {"gain": 3.5}, {"channel": "force_RF"}, level="sensor")
    with pytest.raises(MachineInputError, match="outside its bounds"):
        _write(paper_db, recording, _effect("housing_mode", {"k_c": 45e3, "c_c": 150.0}), outside)
    unknown = dict(_effect("sensor_gain", {"gain": 1.1}, {"channel": "force_RF"}, level="sensor"),
                   effect="sensor_offset")
    with pytest.raises(MachineInputError, match="unknown machine-level loop effect 'sensor_offset'"):
        _write(paper_db, recording, unknown)
    with pytest.raises(MachineInputError, match="no variant 'nope'"):
        write_loop_variant(paper_db, base="nope", summary=_summary(outside), scenario=_scenario(),
                           spec=resolve_variant(paper_db, "paper"), recording=recording)
    assert _counts(paper_db) == before
    assert [v["name"] for v in list_variants(paper_db)] == ["paper"]


def test_a_variant_derived_from_an_augmented_one_keeps_its_effects(paper_db, recording):
    w = _write(paper_db, recording, _effect("housing_mode", {"k_c": 45e3, "c_c": 150.0}))
    with dbm.open_db(paper_db) as conn:
        bushing = assignments(conn, "paper")["strut_LF.bushing_upper"]
    made = create_variant(paper_db, "augmented-copy", from_variant=w["variant"],
                          sets={"strut_LF.bushing_upper": bushing})
    assert made["loop_effects"] == w["records"]
    spec = applied(resolve_variant(paper_db, "augmented-copy"))
    assert spec.components["foot_RB"].law.k_c == 45e3
    # the loop effect record is not a component: a slot refuses it
    with pytest.raises(MachineInputError, match="takes a 'foot' record"):
        create_variant(paper_db, "bad", from_variant="paper", sets={"foot_LF": w["records"][0]})


def test_housing_variant_lowers_the_housing_modes_at_standstill(paper_db, recording):
    """`washlab eigen --variant NEW` runs the flexible housing: the bounce and rocking of
    the housing on its feet (the rigid corners' 53-94 Hz, docs/notes/loop-machine-virtual-rig.md) come down."""
    from washlab.machine.loop.housing import HousingSurrogate

    w = _write(paper_db, recording, _effect("housing_mode", {"k_c": 45e3, "c_c": 150.0}))
    spec = applied(resolve_variant(paper_db, w["variant"]))
    from washlab.machine.forces.elements import Foot, preload_compression
    base = resolve_variant(paper_db, "paper")
    load = sum(b.mass for b in base.bodies.values()) * 9.80665 / 4
    k_base = Foot(base.components["foot_LF"], preload_compression(base.components["foot_LF"], load)).tangent()[0][2]
    k_new = Foot(spec.components["foot_LF"], preload_compression(spec.components["foot_LF"], load)).tangent()[0][2]
    assert k_new == pytest.approx(1.0 / (1.0 / k_base + 1.0 / 45e3), rel=0.02)   # the corner in series
    f_rigid = HousingSurrogate.from_spec(base).frequencies()
    f_new = HousingSurrogate.from_spec(spec).frequencies()
    assert max(f_new) < 0.5 * min(f_rigid)
