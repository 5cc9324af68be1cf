"""`washlab average` on MCAP archives written with the project's own archive writer."""
from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner

from washlab.pipeline.chain import plan_run
from washlab.pipeline.cli import main
from washlab.pipeline.errors import PipelineInputError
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


def test_tolerances_are_options_and_reach_the_cycle(archives, tmp_path):
    """Every tolerance is an option; the cycle's provenance records the settings used, and
    the summary the periods kept and the samples the repair changed per signal."""
    result = CliRunner().invoke(main, [
        "average", str(archives / "strut_f8.mcap"), "--out", str(tmp_path), "--no-figures",
        "--amplitude-tol", "0.02", "--frequency-tol", "0.01", "--noise-sigmas", "5",
        "--max-tol", "0.2", "--edge-sigmas", "5", "--edge-tol", "0.002", "--min-periods", "4",
        "--drift-order", "1", "--outlier-sigmas", "7", "--max-repair-share", "0.01",
        "--no-glitch-repair"])
    assert result.exit_code == 0, result.output
    settings = load_cycle(tmp_path / "strut_f8.cycle.json").provenance["settings"]
    assert settings == {"amplitude_tol": 0.02, "frequency_tol": 0.01, "noise_sigmas": 5.0,
                        "max_tol": 0.2, "edge_sigmas": 5.0, "edge_tol": 0.002,
                        "min_periods": 4, "n_phase": 256, "drift_order": 1,
                        "outlier_sigmas": 7.0, "repair_glitches": False,
                        "max_repair_share": 0.01}
    assert "periods" in result.stdout and "of the recording" in result.stdout
    bad = CliRunner().invoke(main, ["average", str(archives / "strut_f8.mcap"), "--out",
                                    str(tmp_path / "x"), "--edge-tol", "0"])
    assert bad.exit_code == 2 and "--edge-tol" in bad.output


def test_glitch_counts_per_signal_in_the_summary(tmp_path):
    rec = strut_recording("spiky", 8.13, 8.0, 2.0, 7)
    force = rec["force"].values
    force[[1500, 2300, 3100]] += 400.0                      # three interference spikes
    write_recording(rec, tmp_path / "spiky.mcap")
    result = CliRunner().invoke(main, ["average", str(tmp_path / "spiky.mcap"), "--out",
                                       str(tmp_path / "cyc"), "--no-figures", "--json"])
    assert result.exit_code == 0, result.output
    entry = json.loads(result.stdout)["cycles"][0]
    assert entry["samples_changed"] == {"displacement": 0, "force": 3}
    text = CliRunner().invoke(main, ["average", str(tmp_path / "spiky.mcap"), "--out",
                                     str(tmp_path / "cyc2"), "--no-figures"])
    assert "3 spike(s) repaired" in text.stdout
    assert "samples changed: displacement 0, force 3" in text.stdout


@pytest.mark.parametrize("section, message", [
    ({"min_period": 3}, r"unknown key 'min_period'; the keys are .*min_periods"),
    ({"edge_tol": -1.0}, r"edge_tol must be above 0"),
    ({"repair_glitches": "yes"}, r"repair_glitches must be true or false"),
])
def test_the_pipeline_files_average_section_is_checked(tmp_path, section, message):
    """[average] takes the same keys as the options: a misspelt key is refused by name,
    before anything runs (before, it was ignored and the default used)."""
    data = tmp_path / "data"
    (data / "raw" / "strut").mkdir(parents=True)
    (data / "raw" / "strut" / "run.csv").write_text("a,b\n0,0\n")
    with pytest.raises(PipelineInputError, match=r"pipeline file \[average\]: " + message):
        plan_run({"ingest": {"rigs": ["strut"]}, "average": section}, data, tmp_path / "out",
                 progress=False)
    stages, _ = plan_run({"ingest": {"rigs": ["strut"]}, "average": {"max_tol": 0.2}}, data,
                         tmp_path / "out", progress=False)
    average = next(s for s in stages if s.name == "average:strut")
    assert average.params["max_tol"] == 0.2 and average.params["min_periods"] == 3
