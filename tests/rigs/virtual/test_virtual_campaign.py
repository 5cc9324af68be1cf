"""Campaigns: determinism, raw files as the channel maps expect, no truth in raw files,
bad campaigns refused without output, and the shipped default data."""
import hashlib
import json
import tomllib
from pathlib import Path

import numpy as np
import pytest
from nptdms import TdmsFile

from virtual_lab_fixtures import tiny_campaign
from washlab.rigs.errors import RecordingError
from washlab.rigs.ingest.stage import run_ingest
from washlab.rigs.virtual.campaign import RIG_ORDER, _effects, _plan, generate, load_campaign
from washlab.rigs.virtual.effects import EFFECTS
from washlab.rigs.virtual.sensors import RATES

ROOT = Path(__file__).resolve().parents[3]
MAPS = ROOT / "data" / "maps"


def files(folder: Path) -> dict[str, bytes]:
    return {p.relative_to(folder).as_posix(): p.read_bytes()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def test_same_campaign_and_seed_give_identical_bytes(tmp_path):
    camp = tiny_campaign(tmp_path)
    generate(camp, tmp_path / "a", progress=False)
    generate(camp, tmp_path / "b", progress=False)
    a, b = files(tmp_path / "a"), files(tmp_path / "b")
    assert len(a) == 6                      # 5 raw files + the manifest
    assert a == b
    other = tiny_campaign(tmp_path, seed=8, name="tiny8.toml")
    generate(other, tmp_path / "c", progress=False)
    c = files(tmp_path / "c")
    raw = [k for k in a if k.endswith(".tdms")]
    assert all(a[k] != c[k] for k in raw)   # another seed, other noise


def test_raw_files_carry_what_the_channel_maps_expect(tmp_path):
    summary = generate(tiny_campaign(tmp_path), tmp_path / "out", progress=False)
    manifest = json.loads(Path(summary["truth"]).read_text())
    start = np.datetime64("2026-05-04T07:00:00", "us")
    for rig in ("strut", "foot", "bushing"):
        cmap = tomllib.loads((MAPS / f"{rig}.toml").read_text())
        recs = [r for r in manifest["recordings"] if r["rig"] == rig]
        for n, rec in enumerate(recs):
            f = TdmsFile.read(tmp_path / "out" / rec["file"])
            group = f[cmap["group"]]
            for sig, spec in cmap["signals"].items():
                ch = group[spec["channel"]]
                assert ch.properties["unit_string"] == spec["unit"]
                assert ch.properties["wf_increment"] == pytest.approx(1.0 / RATES[rig])
                assert ch.data.dtype == np.float64
                if n == 0:
                    assert ch.properties["wf_start_time"] == start
                else:
                    assert ch.properties["wf_start_time"] > start
            for cond, spec in cmap["conditions"].items():
                assert spec["property"] in f.properties, (rig, cond)
        # and the ingest stage reads them with the shipped map
        out = run_ingest([tmp_path / "out" / rig], rig, MAPS / f"{rig}.toml", tmp_path / "mcap" / rig)
        assert not out["failed"] and len(out["ingested"]) == len(recs)
        for got, rec in zip(out["ingested"], recs):
            for key, value in rec["conditions"].items():
                assert got["conditions"][key] == pytest.approx(value), (rig, key)


def test_raw_files_do_not_reveal_effects_or_truth(tmp_path):
    every = "\n".join(f'[[effects]]\nname = "{name}"\n' for name in EFFECTS)
    with_fx = generate(tiny_campaign(tmp_path, effects=every), tmp_path / "fx", progress=False)
    generate(tiny_campaign(tmp_path, name="clean.toml"), tmp_path / "clean", progress=False)
    fx_files = sorted(p.relative_to(tmp_path / "fx") for p in (tmp_path / "fx").rglob("*.tdms"))
    clean_files = sorted(p.relative_to(tmp_path / "clean") for p in (tmp_path / "clean").rglob("*.tdms"))
    assert fx_files == clean_files           # same names with and without effects
    manifest = json.loads(Path(with_fx["truth"]).read_text())
    assert {e["name"] for e in manifest["effects"]} == set(EFFECTS)
    truth_words = set(EFFECTS) | {"friction_force", "yield_median", "branch_tau", "exponent",
                                  "viscous", "truth", "effect"}
    for rel in fx_files:
        a = TdmsFile.read(tmp_path / "fx" / rel)
        b = TdmsFile.read(tmp_path / "clean" / rel)
        assert a.properties == b.properties
        text = json.dumps({"file": dict(a.properties), "name": str(rel),
                           "groups": {g.name: [dict(c.properties) for c in g.channels()]
                                      for g in a.groups()}}, default=str).lower()
        assert not [w for w in truth_words if w in text]
        # and the data do differ: the effects act
        assert any(not np.array_equal(ca[:], cb[:]) for ga, gb in zip(a.groups(), b.groups())
                   for ca, cb in zip(ga.channels(), gb.channels()))


@pytest.mark.parametrize("edit, message", [
    (lambda t: t.replace("frequency_hz = 30.0", "frequency_hz = 45.0"), "outside what the rig"),
    (lambda t: t + '\n[[effects]]\nname = "stiction"\n', "valid effects: breakaway"),
    (lambda t: t + '\n[[effects]]\nname = "fixture_resonance"\nrigs = ["strut"]\n', "acts on foot"),
    (lambda t: t.replace("seed = 7", "seed = -1"), "seed"),
    (lambda t: t.replace("[bushing]", "[bushings]"), "unknown campaign key"),
    (lambda t: t.replace('type = "upper"', 'type = "middle"'), "no bushing 'middle'"),
    (lambda t: t.replace("hold = 0.05\n", "hold = 0.05\ntruth = { friction = 3.0 }\n", 1),
     "unknown parameter"),
    (lambda t: t.replace("[strut]", "[strut"), "not a valid TOML"),
    (lambda t: t.replace("steady_periods = 5\nramp_periods = 1\nhold = 0.05",
                         "steady_periods = 0\nramp_periods = 1\nhold = 0.05"), "steady period"),
    (lambda t: t.replace("preload = 180.0", "preload = -5.0"), "preload must be positive"),
    (lambda t: t.replace("cycles = 2", "cycles = 0"), "at least one cycle"),
])
def test_bad_campaigns_are_refused_and_write_nothing(tmp_path, edit, message):
    camp = tiny_campaign(tmp_path)
    camp.write_text(edit(camp.read_text()))
    with pytest.raises(RecordingError, match=message) as err:
        generate(camp, tmp_path / "out", progress=False)
    assert str(camp) in str(err.value)
    assert not (tmp_path / "out").exists()


def test_unknown_campaign_name_lists_the_known_ones():
    with pytest.raises(RecordingError, match="known campaigns: .*default"):
        load_campaign("no_such_campaign")


# ---------------------------------------------------------------- the shipped data
SHIPPED = ROOT / "data" / "raw"
MANIFEST = ROOT / "data" / "truth" / "default.json"
MACHINE_MANIFESTS = (ROOT / "data" / "truth" / "machine.json", ROOT / "data" / "truth" / "machine_b.json")
DEFAULT_RIGS = ("foot", "strut", "bushing")   # raw/machine comes from machine_validation.toml


def default_files() -> dict[str, bytes]:
    return {f"{rig}/{rel}": data for rig in DEFAULT_RIGS for rel, data in files(SHIPPED / rig).items()}


def test_default_campaign_covers_the_issue():
    raw = tomllib.loads((ROOT / "data" / "campaigns" / "default.toml").read_text())
    assert "effects" not in raw
    strut = raw["strut"]["experiments"]
    amps = [e["amplitude_mm"] for e in strut]
    freqs = [e["frequency_hz"] for e in strut]
    assert len(strut) >= 10 and 7.5 in freqs and 13.0 in freqs
    assert min(amps) <= 2.0 and max(amps) >= 25.0 and min(freqs) <= 1.0 and max(freqs) >= 30.0
    foot = raw["foot"]["experiments"]
    amps = [e["amplitude_mm"] for e in foot]
    freqs = [e["frequency_hz"] for e in foot]
    assert len(foot) >= 12 and min(freqs) <= 5.0 and max(freqs) >= 200.0
    assert min(amps) <= 0.02 and max(amps) >= 0.5
    sweeps = {(e["type"], e["axis"]) for e in raw["bushing"]["experiments"]}
    assert sweeps == {("lower", "x'"), ("lower", "y'"), ("upper", "x'"), ("upper", "y'")}
    for e in raw["strut"]["experiments"] + raw["foot"]["experiments"]:
        assert e.get("steady_periods", raw["strut"]["steady_periods"]) >= 20


def test_shipped_raw_data_is_what_the_manifest_describes():
    manifest = json.loads(MANIFEST.read_text())
    assert manifest["campaign"] == "default" and manifest["effects"] == []
    listed = {r["file"]: r["sha256"] for r in manifest["recordings"]}
    shipped = {p.relative_to(SHIPPED).as_posix(): p for rig in DEFAULT_RIGS
               for p in (SHIPPED / rig).rglob("*.tdms")}
    assert set(listed) == set(shipped)
    for name, path in shipped.items():
        assert hashlib.sha256(path.read_bytes()).hexdigest() == listed[name], name
    assert not list(SHIPPED.rglob("*.json"))        # the truth stays outside data/raw
    total = sum(p.stat().st_size for p in SHIPPED.rglob("*") if p.is_file())
    assert total < 40e6


def test_every_shipped_raw_file_belongs_to_a_manifest():
    listed = {r["file"] for r in json.loads(MANIFEST.read_text())["recordings"]}
    for path in MACHINE_MANIFESTS:           # the machine rig's runs: one manifest each
        machine = json.loads(path.read_text())
        listed |= {r["file"] if "/" in r["file"] else f"machine/{r['file']}" for r in machine["recordings"]}
    shipped = {p.relative_to(SHIPPED).as_posix() for p in SHIPPED.rglob("*") if p.is_file()}
    assert shipped <= listed, shipped - listed


def test_shipped_raw_data_ingests_with_the_shipped_maps(tmp_path):
    manifest = json.loads(MANIFEST.read_text())
    for rig in ("strut", "foot", "bushing"):
        out = run_ingest([SHIPPED / rig], rig, MAPS / f"{rig}.toml", tmp_path / rig)
        assert not out["failed"], out["failed"]
        assert len(out["ingested"]) == sum(r["rig"] == rig for r in manifest["recordings"])


@pytest.mark.slow
def test_default_campaign_regenerates_the_shipped_files(tmp_path):
    generate("default", tmp_path, truth_path=tmp_path / "default.json", progress=False)
    for rel, data in default_files().items():
        assert (tmp_path / rel).read_bytes() == data, rel
    assert (tmp_path / "default.json").read_bytes() == MANIFEST.read_bytes()


@pytest.mark.parametrize("name", sorted(EFFECTS))
def test_each_effect_has_a_valid_example_campaign(name):
    cmp = load_campaign(f"effect_{name}")
    active = _effects(cmp)
    assert [e["name"] for e in active] == [name]
    rigs = [r for r in RIG_ORDER if r in cmp.raw]
    assert set(rigs) <= set(EFFECTS[name].rigs)
    n = sum(len(cmp.raw[r]["experiments"]) for r in rigs)
    assert 1 <= n <= 6                      # small
    for rig in rigs:
        for i, exp in enumerate(cmp.raw[rig]["experiments"]):
            _plan(cmp, rig, i, exp)
