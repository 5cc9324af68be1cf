"""`washlab run` (minimal: ingest of data/raw/<rig>/) through click's CliRunner."""
from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

import numpy as np
from click.testing import CliRunner

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "rigs"))
from labview import MAPS, rig_channels, write_rig_tdms  # noqa: E402

from washlab.pipeline.cli import available_stages, main  # noqa: E402
from washlab.rigs.archive import read_recording  # noqa: E402


def _fake_data(tmp_path, rigs=("foot", "strut")):
    data = tmp_path / "data"
    shutil.copytree(MAPS, data / "maps")
    for rig in rigs:
        (data / "raw" / rig).mkdir(parents=True)
        write_rig_tdms(data / "raw" / rig / f"{rig}_1.tdms", rig, rig_channels(rig, n=1200))
    return data


def test_run_ingests_every_rig_folder(tmp_path):
    data = _fake_data(tmp_path)
    out = tmp_path / "build"
    result = CliRunner().invoke(main, ["run", "--data", str(data), "--out", str(out), "--json"])
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)
    assert summary["ingest"]["foot"]["ingested"] == 1 and summary["ingest"]["strut"]["ingested"] == 1
    assert summary["ingest"]["machine"]["status"] == "no raw files"
    assert read_recording(out / "recordings" / "foot" / "foot_1.mcap").rig == "foot"
    missing = {s for s, ok in available_stages().items() if not ok and s != "run"}
    assert set(summary["missing_stages"]) == missing
    text = CliRunner().invoke(main, ["run", "--data", str(data), "--out", str(out)])
    assert text.exit_code == 0 and "ingest foot" in text.stdout
    if missing:
        assert "stages still missing" in text.stdout


def test_run_reports_bad_raw_files_with_exit_2(tmp_path):
    data = _fake_data(tmp_path, rigs=("strut",))
    channels = rig_channels("strut", n=1200)
    channels["LVDT"][3] = np.nan
    write_rig_tdms(data / "raw" / "strut" / "broken.tdms", "strut", channels)
    result = CliRunner().invoke(main, ["run", "--data", str(data), "--out", str(tmp_path / "b")])
    assert result.exit_code == 2
    assert "broken.tdms: channel 'LVDT'" in result.stdout
    assert (tmp_path / "b" / "recordings" / "strut" / "strut_1.mcap").exists()
    assert not (tmp_path / "b" / "recordings" / "strut" / "broken.mcap").exists()


def test_run_without_raw_folder_is_bad_input(tmp_path):
    result = CliRunner().invoke(main, ["run", "--data", str(tmp_path), "--out", str(tmp_path / "b")])
    assert result.exit_code == 2 and "raw/" in result.stderr
