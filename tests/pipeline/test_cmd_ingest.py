"""`washlab ingest` through click's CliRunner."""
from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
from click.testing import CliRunner

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "rigs"))
from labview import rig_channels, write_rig_tdms  # noqa: E402

from washlab.pipeline.commands import ingest as cmd_ingest
from washlab.data import shipped
from washlab.pipeline.cli import main  # noqa: E402
from washlab.rigs.archive.read import read_attachment, read_recording  # noqa: E402


def test_ingest_with_the_shipped_map(tmp_path):
    src = write_rig_tdms(tmp_path / "foot_a.tdms", "foot", rig_channels("foot", n=1500))
    result = CliRunner().invoke(main, ["ingest", str(src), "--rig", "foot", "--out", str(tmp_path / "out")])
    assert result.exit_code == 0, result.output
    assert "1 ingested, 0 failed" in result.stdout and "foot_a.mcap" in result.stdout
    assert read_recording(tmp_path / "out" / "foot_a.mcap")["force"].values.size == 1500


def test_ingest_json_and_attach_raw(tmp_path):
    src = write_rig_tdms(tmp_path / "s.tdms", "strut", rig_channels("strut", n=1500))
    result = CliRunner().invoke(main, ["ingest", str(tmp_path), "--rig", "strut", "--out",
                                       str(tmp_path / "out"), "--attach-raw", "--json"])
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)
    assert summary["failed"] == [] and summary["ingested"][0]["signals"] == ["displacement", "force"]
    assert read_attachment(summary["ingested"][0]["output"], "raw/s.tdms") == src.read_bytes()


def test_bad_file_in_a_folder_exits_2_naming_it(tmp_path):
    raw = tmp_path / "raw"
    raw.mkdir()
    write_rig_tdms(raw / "good.tdms", "strut", rig_channels("strut", n=1500))
    channels = rig_channels("strut", n=1500)
    channels["Load_Cell"][99] = np.inf
    write_rig_tdms(raw / "bad.tdms", "strut", channels)
    result = CliRunner().invoke(main, ["ingest", str(raw), "--rig", "strut", "--out",
                                       str(tmp_path / "out"), "--json"])
    assert result.exit_code == 2
    summary = json.loads(result.stdout)
    assert [Path(i["output"]).name for i in summary["ingested"]] == ["good.mcap"]
    assert "bad.tdms: channel 'Load_Cell'" in result.stderr
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["good.mcap"]


def test_foreign_map_option_and_missing_default_map(tmp_path, monkeypatch):
    src = write_rig_tdms(tmp_path / "b.tdms", "bushing", rig_channels("bushing", n=800))
    cmap = tmp_path / "mine.toml"
    cmap.write_text(shipped("maps", "bushing.toml").read_text()
                    .replace('unit = "deg"', 'unit = "rad"'))
    result = CliRunner().invoke(main, ["ingest", str(src), "--rig", "bushing", "--map", str(cmap),
                                       "--out", str(tmp_path / "o1")])
    # the file says deg, the given map says rad: refused rather than guessed
    assert result.exit_code == 2 and "channel 'Angle'" in result.stderr
    monkeypatch.setattr(cmd_ingest, "shipped", lambda *parts: tmp_path.joinpath("elsewhere", *parts))
    result = CliRunner().invoke(main, ["ingest", str(src), "--rig", "bushing", "--out", str(tmp_path / "o2")])
    assert result.exit_code == 2
    assert "bushing.toml" in result.stderr and "--map" in result.stderr


def test_unknown_rig_is_a_usage_error(tmp_path):
    result = CliRunner().invoke(main, ["ingest", str(tmp_path), "--rig", "dryer", "--out", str(tmp_path)])
    assert result.exit_code == 2 and "dryer" in result.output


def test_compression_level_option(tmp_path):
    src = write_rig_tdms(tmp_path / "f.tdms", "foot", rig_channels("foot", n=20000))
    sizes = {}
    for level in ("-1", "12"):
        out = tmp_path / f"out{level}"
        r = CliRunner().invoke(main, ["ingest", str(src), "--rig", "foot", "--out", str(out),
                                      "--compression-level", level])
        assert r.exit_code == 0, r.output
        sizes[level] = (out / "f.mcap").stat().st_size
        rec = read_recording(out / "f.mcap")
        if level == "-1":
            first = {n: rec[n].values for n in ("force", "displacement")}
        else:
            for n, v in first.items():
                assert np.array_equal(rec[n].values, v)     # the level changes the size, never a value
    assert sizes["12"] < sizes["-1"]
    r = CliRunner().invoke(main, ["ingest", str(src), "--rig", "foot", "--out", str(tmp_path / "x"),
                                  "--compression-level", "40"])
    assert r.exit_code == 2 and not (tmp_path / "x" / "f.mcap").exists()
