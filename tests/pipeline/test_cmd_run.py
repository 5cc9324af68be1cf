"""`washlab run`: the chain on a tiny virtual-lab campaign, caching, manifest, bad input."""
from __future__ import annotations

import hashlib
import json
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "rigs" / "virtual"))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "rigs"))
from labview import rig_channels, write_rig_tdms  # noqa: E402
from virtual_lab_fixtures import tiny_campaign  # noqa: E402

from washlab.pipeline.cli import main  # noqa: E402
from washlab.rigs.virtual.campaign import generate  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]

PIPELINE = """
[ingest]
rigs = ["strut", "foot", "machine"]
[average]
min_periods = 3
[fit]
strut = ["coulomb", "haversine"]
foot = ["foot_linear"]
leave_one_out = false
[db]
machine = "machines/paper.toml"
strut_damper = "haversine"
foot = "best"
[machine]
eigen_rpm = [0, 500]
[simulate]
scenarios = []
"""


@pytest.fixture(scope="module")
def tiny_data(tmp_path_factory):
    return make_tiny_data(tmp_path_factory.mktemp("tiny"))


def make_tiny_data(root: Path) -> Path:
    """A data folder under `root`: the shipped maps and machines, a tiny virtual campaign's
    strut and foot recordings (no bushing, no machine rig) and PIPELINE."""
    data = root / "data"
    shutil.copytree(ROOT / "data" / "maps", data / "maps")
    shutil.copytree(ROOT / "data" / "machines", data / "machines")
    campaign = tiny_campaign(root)   # with enough steady periods to average
    campaign.write_text(campaign.read_text().replace("steady_periods = 5", "steady_periods = 12"))
    generate(campaign, data / "raw", truth_path=root / "truth.json")
    shutil.rmtree(data / "raw" / "bushing")
    (data / "pipeline.toml").write_text(PIPELINE)
    return data


def _digests(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file() and p.suffix != ".db"
            and p.name not in ("manifest.json",) and not p.name.startswith("params.db")}


def cycle_arrays(out: Path) -> dict[str, list]:
    found = {}
    for path in sorted((out / "cycles").rglob("*.cycle.json")):
        doc = json.loads(path.read_text())
        found[path.name] = [doc[k] for k in ("displacement", "force", "frequency", "n_periods")]
    return found


@pytest.mark.slow
def test_run_chains_the_stages_then_skips_them_when_nothing_changed(tiny_data, tmp_path):
    out = tmp_path / "build"
    first = CliRunner().invoke(main, ["run", "--data", str(tiny_data), "--out", str(out), "--json", "--quiet"])
    assert first.exit_code == 0, first.output
    s = json.loads(first.stdout)
    ran = [st["stage"] for st in s["stages"]]
    assert ran == ["ingest:strut", "average:strut", "fit:strut", "ingest:foot", "average:foot",
                   "fit:foot", "db", "eigen", "report"]
    assert not any(st["skipped"] for st in s["stages"])
    assert any("ingest machine" in item for item in s["left_out"])
    db = next(st for st in s["stages"] if st["stage"] == "db")["summary"]
    assert db["variant"].startswith("fitted-") and "strut_LF.damper" in db["fitted_slots"]
    # db/ lists and exports the variant the run made from the fits, not only the ones the
    # database held before it (a new user's walkthrough saw the previous run's there)
    listed = json.loads((out / "db" / "summary.json").read_text())
    assert db["variant"] in listed["variants"] and (out / "db" / f"{db['variant']}.toml").is_file()
    assert (out / "report.html").is_file() and (out / "fits" / "strut.fit.json").is_file()
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["left_out"] == s["left_out"] and "exudyn" in manifest["versions"]
    assert set(manifest["stages"]) == set(ran)
    before = _digests(out)
    fit_before = json.loads((out / "fits" / "strut.fit.json").read_text())
    fit_values = {m: {p: v["value"] for p, v in d["params"].items()} for m, d in fit_before["models"].items()}
    arrays = cycle_arrays(out)

    second = CliRunner().invoke(main, ["run", "--data", str(tiny_data), "--out", str(out), "--json", "--quiet"])
    assert second.exit_code == 0, second.output
    assert all(st["skipped"] for st in json.loads(second.stdout)["stages"])
    assert _digests(out) == before

    forced = CliRunner().invoke(main, ["run", "--data", str(tiny_data), "--out", str(out), "--json",
                                       "--quiet", "--force"])
    assert forced.exit_code == 0, forced.output
    assert not any(st["skipped"] for st in json.loads(forced.stdout)["stages"])
    # a forced rerun on unchanged data gives the same cycles and parameters (only the
    # provenance's timestamps and the archives' sha256 differ)
    fit_after = json.loads((out / "fits" / "strut.fit.json").read_text())
    values = {m: {p: v["value"] for p, v in d["params"].items()} for m, d in fit_after["models"].items()}
    assert values == fit_values
    assert cycle_arrays(out) == arrays

    # params.db moved away: the db stage makes it again, and what reads it reruns
    (out / "params.db").rename(tmp_path / "moved.db")
    third = CliRunner().invoke(main, ["run", "--data", str(tiny_data), "--out", str(out), "--json", "--quiet"])
    assert third.exit_code == 0, third.output
    reran = [st["stage"] for st in json.loads(third.stdout)["stages"] if not st["skipped"]]
    assert reran[0] == "db" and "report" in reran and (out / "params.db").is_file()
    assert not any(name.startswith(("ingest", "average", "fit")) for name in reran)


def test_run_reports_bad_raw_files_with_exit_2(tiny_data, tmp_path):
    data = tmp_path / "data"
    shutil.copytree(tiny_data, data)
    channels = rig_channels("strut", n=1200)
    channels["LVDT"][3] = np.nan
    write_rig_tdms(data / "raw" / "strut" / "broken.tdms", "strut", channels)
    (data / "pipeline.toml").write_text(PIPELINE.replace('rigs = ["strut", "foot", "machine"]',
                                                         'rigs = ["strut"]'))
    out = tmp_path / "b"
    result = CliRunner().invoke(main, ["run", "--data", str(data), "--out", str(out), "--quiet"])
    assert result.exit_code == 2, result.output
    assert "broken.tdms: channel 'LVDT'" in result.stdout
    assert len(list((out / "recordings" / "strut").glob("*.mcap"))) == 2
    assert not (out / "recordings" / "strut" / "broken.mcap").exists()
    assert (out / "fits" / "strut.fit.json").is_file()   # the good recordings went on


def test_run_without_raw_folder_is_bad_input(tmp_path):
    result = CliRunner().invoke(main, ["run", "--data", str(tmp_path), "--out", str(tmp_path / "b")])
    assert result.exit_code == 2 and "raw/" in result.stderr


def test_bad_pipeline_file_is_bad_input(tiny_data, tmp_path):
    bad = tmp_path / "p.toml"
    bad.write_text("[db\nstrut_damper = ")
    result = CliRunner().invoke(main, ["run", str(bad), "--data", str(tiny_data), "--out", str(tmp_path / "b")])
    assert result.exit_code == 2 and "p.toml" in result.stderr


def test_a_pipeline_file_naming_missing_inputs_is_refused_before_any_stage(tiny_data, tmp_path):
    # a copied pipeline file whose verify scenario is not in this data folder: before, the
    # run went through ingest, average, fit, db and eigen and stopped at verify
    pipeline = tmp_path / "p.toml"
    pipeline.write_text(PIPELINE + '\n[verify]\nscenario = "scenarios/ramp_1000rpm.toml"\n'
                                   'steps_ms = [2, 1]\nend = 0.5\n')
    out = tmp_path / "b"
    result = CliRunner().invoke(main, ["run", str(pipeline), "--data", str(tiny_data), "--out",
                                       str(out), "--quiet"])
    assert result.exit_code == 2, result.output
    assert "input file(s) missing, nothing run" in result.stderr
    assert "scenarios/ramp_1000rpm.toml" in result.stderr and "verify" in result.stderr
    assert not (out / "recordings").exists() and not (out / "manifest.json").exists()


def _summaries(out: Path) -> dict[str, dict]:
    stages = json.loads((out / "manifest.json").read_text())["stages"]
    text = json.dumps({n: e["summary"] for n, e in stages.items()}).replace(str(out), "OUT")
    return json.loads(text)


@pytest.mark.slow
@pytest.mark.acceptance      # two runs of the chain: about 25 s, over the default run's ~20 s a test
def test_two_jobs_run_the_chain_to_the_same_manifest_and_outputs_as_one(tiny_data, tmp_path):
    runs = {}
    for jobs in ("1", "2"):
        out = tmp_path / f"jobs{jobs}"
        result = CliRunner().invoke(main, ["run", "--data", str(tiny_data), "--out", str(out), "--json",
                                           "--jobs", jobs])
        assert result.exit_code == 0, result.output
        runs[jobs] = out
    one, two = runs["1"], runs["2"]
    m1, m2 = (json.loads((o / "manifest.json").read_text()) for o in (one, two))
    assert list(m2["stages"]) == list(m1["stages"])
    for name in m1["stages"]:
        assert {Path(p).relative_to(two) for p in m2["stages"][name]["outputs"]} == \
            {Path(p).relative_to(one) for p in m1["stages"][name]["outputs"]}, name
    s1, s2 = _summaries(one), _summaries(two)
    s1.pop("report"), s2.pop("report")          # the report's size: it embeds the run's own paths
    assert s2 == s1
    fits = [{m: {p: v["value"] for p, v in d["params"].items()} for m, d in
             json.loads((o / "fits" / "strut.fit.json").read_text())["models"].items()} for o in (one, two)]
    assert fits[1] == fits[0] and cycle_arrays(two) == cycle_arrays(one)
