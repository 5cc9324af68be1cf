"""`washlab average` on MCAP archives written with the project's own archive writer."""
from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner

from washlab.pipeline.cli import main
from washlab.rigs.archive.write import write_recording
from washlab.rigs.signals.cycles import load_cycle
from washlab.rigs.recording import Recording, Signal

RATE = 2_000.0


def strut_recording(name: str, f: float, declared: float, t_steady: float, seed: int) -> Recording:
    """A 10 mm stroke with 0.5 s cosine ramps, a friction loop, offset, drift and noise."""
    rng = np.random.default_rng(seed)
    t = np.arange(int((1.2 + t_steady) * RATE)) / RATE
    ramp = 0.5
    u = np.clip((t - 0.1) / ramp, 0, 1)
    d = np.clip((t - 0.1 - ramp - t_steady) / ramp, 0, 1)
    env = 0.25 * (1 - np.cos(np.pi * u)) * (1 + np.cos(np.pi * d))
    w = 2 * np.pi * f
    x = 0.01 * env * np.sin(w * t)
    v = 0.01 * env * w * np.cos(w * t)
    force = 2900 * x + 40 * v + 25 * np.tanh(v / (0.3 * 0.01 * w)) + 120 + 3 * t
    return Recording("strut", {
        "displacement": Signal("displacement", x + 1e-3 + rng.normal(0, 2e-5, t.size), RATE, "m"),
        "force": Signal("force", force + rng.normal(0, 1.0, t.size), RATE, "N")},
        {"excitation_frequency": declared}, {}, name)


@pytest.fixture(scope="module")
def archives(tmp_path_factory):
    folder = tmp_path_factory.mktemp("recordings")
    write_recording(strut_recording("strut_f8", 8.13, 8.0, 2.0, 1), folder / "strut_f8.mcap")
    write_recording(strut_recording("strut_f15", 15.2, 15.0, 1.5, 2), folder / "strut_f15.mcap")
    bad = folder / "bad"
    bad.mkdir()
    # all ramp: 0.5 s up and 0.5 s down, no plateau
    write_recording(strut_recording("ramp_only", 8.0, 8.0, 0.0, 3), bad / "ramp_only.mcap")
    data = (folder / "strut_f8.mcap").read_bytes()
    (bad / "corrupt.mcap").write_bytes(data[:len(data) // 2] + bytes([data[len(data) // 2] ^ 0xFF])
                                       + data[len(data) // 2 + 1:])
    return folder


def test_folder_of_good_recordings(archives, tmp_path):
    out = tmp_path / "cycles"
    result = CliRunner().invoke(main, ["average", str(archives), "--out", str(out), "--json"])
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)
    assert summary["n_ok"] == 2 and summary["n_failed"] == 0
    by_name = {c["name"]: c for c in summary["cycles"]}
    assert set(by_name) == {"strut_f8", "strut_f15"}
    for name, f, steady in (("strut_f8", 8.13, 2.0), ("strut_f15", 15.2, 1.5)):
        entry = by_name[name]
        assert abs(entry["frequency"] / f - 1) < 1e-4
        cycle = load_cycle(out / f"{name}.cycle.json")
        assert cycle.n_periods == entry["n_periods"]
        assert abs(cycle.n_periods - steady * f) <= 1.5
        assert cycle.amplitude == pytest.approx(0.01, rel=0.005)
        assert cycle.provenance["sha256"] and cycle.provenance["source"].endswith(f"{name}.mcap")
        png = out / f"{name}.average.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not [p for p in out.iterdir() if p.name.startswith(".")]   # no temporaries left


def test_good_and_bad_recordings_mixed(archives, tmp_path):
    out = tmp_path / "cycles"
    result = CliRunner().invoke(main, ["average", str(archives / "strut_f8.mcap"),
                                       str(archives / "bad"), "--out", str(out), "--no-figures"])
    assert result.exit_code == 2
    assert "averaged 1 of 3 recording(s)" in result.stdout
    assert "strut_f8: 8.13" in result.stdout
    assert "ramp_only.mcap" in result.stderr and "steady part" in result.stderr
    assert "corrupt.mcap" in result.stderr
    assert sorted(p.name for p in out.iterdir()) == ["strut_f8.cycle.json"]


def test_n_phase_option_sets_the_grid(archives, tmp_path):
    result = CliRunner().invoke(main, ["average", str(archives / "strut_f8.mcap"), "--out",
                                       str(tmp_path), "--n-phase", "100", "--no-figures"])
    assert result.exit_code == 0, result.output
    cycle = load_cycle(tmp_path / "strut_f8.cycle.json")
    assert cycle.phase.size == 100 and cycle.phase[1] == pytest.approx(0.01)
    assert not (tmp_path / "strut_f8.average.png").exists()


def test_min_periods_option_refuses_a_short_steady_part(archives, tmp_path):
    result = CliRunner().invoke(main, ["average", str(archives / "strut_f15.mcap"), "--out",
                                       str(tmp_path), "--min-periods", "40", "--json",
                                       "--no-figures"])
    assert result.exit_code == 2
    summary = json.loads(result.stdout)
    assert summary["n_ok"] == 0 and summary["min_periods"] == 40
    assert "strut_f15.mcap" in summary["failed"][0]["error"]
    assert "fewer than the minimum of 40" in summary["failed"][0]["error"]


def test_missing_path_and_empty_folder(tmp_path):
    empty = tmp_path / "empty"
    empty.mkdir()
    result = CliRunner().invoke(main, ["average", str(tmp_path / "nope.mcap"), str(empty),
                                       "--out", str(tmp_path / "out")])
    assert result.exit_code == 2
    assert "nope.mcap: no such file or folder" in result.stderr
    assert "no *.mcap recordings in this folder" in result.stderr
