"""The cycle file: exact round trip, atomic write, clear refusal of bad files."""
from __future__ import annotations

import json

import numpy as np
import pytest

from washlab.rigs.signals.cycles import Cycle, cycle_path, load_cycle, save_cycle
from washlab.rigs.errors import RecordingError


def make_cycle(name: str = "strut_f5_a10", n: int = 64) -> Cycle:
    rng = np.random.default_rng(3)
    phase = np.arange(n) / n
    freq = 5.0 + 1.0 / 3.0                      # not exactly representable in decimal
    x = 0.01 * np.sin(2 * np.pi * phase) + 1e-17
    return Cycle(
        name=name, rig="strut", frequency=freq, amplitude=0.01 * (1 + 1e-13),
        phase=phase, time=phase / freq, displacement=x,
        force=120.0 * np.cos(2 * np.pi * phase) + rng.normal(0, 1e-3, n),
        displacement_std=np.abs(rng.normal(0, 1e-6, n)),
        force_std=np.abs(rng.normal(0, 0.3, n)), n_periods=17,
        conditions={"excitation_frequency": 5.3, "specimen": "S-07"},
        provenance={"source": "recordings/strut_f5_a10.mcap", "sha256": "ab" * 32,
                    "window": [1.25, 4.5], "washlab_version": "0.1.0"},
    )


def test_round_trip_is_exact(tmp_path):
    cycle = make_cycle()
    path = save_cycle(cycle, tmp_path)
    assert path == tmp_path / "strut_f5_a10.cycle.json"
    back = load_cycle(path)
    for key in ("phase", "time", "displacement", "force", "displacement_std", "force_std"):
        assert np.array_equal(getattr(back, key), getattr(cycle, key)), key
    assert back.frequency == cycle.frequency and back.amplitude == cycle.amplitude
    assert back.n_periods == 17 and isinstance(back.n_periods, int)
    assert back.name == cycle.name and back.rig == "strut"
    assert back.conditions == cycle.conditions and back.provenance == cycle.provenance
    # the period-wrapping velocity of a sine is the analytic one within discretisation
    v_true = 0.01 * 2 * np.pi * cycle.frequency * np.cos(2 * np.pi * cycle.phase)
    assert np.max(np.abs(back.velocity - v_true)) < 0.01 * np.max(np.abs(v_true))


def test_save_to_explicit_file_name_leaves_no_temporary(tmp_path):
    target = cycle_path(tmp_path, "other")
    save_cycle(make_cycle(), target)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["other.cycle.json"]


def test_invalid_cycle_is_not_written(tmp_path):
    bad = make_cycle()
    bad.force = bad.force[:-1]
    with pytest.raises(RecordingError, match="force has shape"):
        save_cycle(bad, tmp_path)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("mutate, message", [
    (lambda d: d.pop("force"), "lacks force"),
    (lambda d: d.update(format="something"), "not a cycle file"),
    (lambda d: d.update(format_version=99), "version 99"),
    (lambda d: d.update(n_periods=0), "n_periods"),
    (lambda d: d.update(frequency=-1.0), "frequency"),
    (lambda d: d.update(phase=d["phase"][::-1]), "phase is not increasing"),
    (lambda d: d.update(time=[t * 2 for t in d["time"]]), "time is not phase / frequency"),
    (lambda d: d.update(force_std=d["force_std"][:3]), "force_std has shape"),
    (lambda d: d.update(force=["x"] * len(d["force"])), "malformed"),
])
def test_bad_file_is_refused_naming_it(tmp_path, mutate, message):
    path = save_cycle(make_cycle(), tmp_path)
    doc = json.loads(path.read_text())
    mutate(doc)
    path.write_text(json.dumps(doc))
    with pytest.raises(RecordingError, match=message) as info:
        load_cycle(path)
    assert str(path) in str(info.value)


def test_truncated_and_missing_files_are_refused(tmp_path):
    path = save_cycle(make_cycle(), tmp_path)
    path.write_text(path.read_text()[:200])
    with pytest.raises(RecordingError, match="not a readable cycle file") as info:
        load_cycle(path)
    assert str(path) in str(info.value)
    with pytest.raises(RecordingError, match="no such cycle file"):
        load_cycle(tmp_path / "absent.cycle.json")
