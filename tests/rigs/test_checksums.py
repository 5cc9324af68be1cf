"""Checksums of washlab's JSON outputs (issue 19, item 5; rigs/checksums.py) and of the
cycle file in particular: written with every cycle, checked as it is read."""
from __future__ import annotations

import json

import numpy as np
import pytest

from washlab.rigs.checksums import (ChecksumMismatch, UncheckedFileWarning, content_checksum,
                                    verify_checksum, with_checksum)
from washlab.rigs.errors import RecordingError
from washlab.rigs.fileio import json_default
from washlab.rigs.signals.cycles import Cycle, load_cycle, save_cycle


def make_cycle(name: str = "strut_07") -> Cycle:
    phase = np.arange(64) / 64
    x = 5e-3 * np.sin(2 * np.pi * phase)
    force = 2900 * x + 20 * np.sign(np.cos(2 * np.pi * phase)) + 40
    return Cycle(name, "strut", 7.5, 5e-3, phase, phase / 7.5, x, force,
                 np.full(64, 1e-6), np.full(64, 0.3), 12,
                 {"excitation_frequency": 7.5, "specimen": "strut RF-07"},
                 {"source": "strut_07.mcap", "floor": {"force": {"ratio": 80.0}}})


def test_the_checksum_is_of_the_content_not_of_its_layout():
    doc = {"b": [1.5, 2.0, np.float64(0.1)], "a": {"x": np.int64(3), "y": None}, "t": (1, 2)}
    sealed = with_checksum(doc)
    assert sealed["checksum"].startswith("sha256:") and len(sealed["checksum"]) == 7 + 64
    # written with another indentation and key order and read back: the same checksum
    text = json.dumps(dict(reversed(list(sealed.items()))), indent=4, default=json_default)
    assert verify_checksum(json.loads(text), "x.json", "washlab test")
    changed = json.loads(json.dumps(sealed, default=json_default))
    changed["b"][0] = 1.5000001
    with pytest.raises(ChecksumMismatch, match="x.json: its content does not match its checksum"):
        verify_checksum(changed, "x.json", "washlab test")
    assert content_checksum(doc) == content_checksum(sealed)       # its own field left out


def test_a_cycle_is_written_with_its_checksum_and_read_back_checked(tmp_path):
    path = save_cycle(make_cycle(), tmp_path)
    doc = json.loads(path.read_text())
    assert doc["checksum"] == content_checksum(doc)
    back = load_cycle(path)
    assert np.array_equal(back.force, make_cycle().force)
    # re-indented by an editor that changes nothing else: still good
    path.write_text(json.dumps(doc, indent=4, sort_keys=True))
    assert np.array_equal(load_cycle(path).force, make_cycle().force)


@pytest.mark.parametrize("edit", [
    lambda d: d.update(force=[f * 1000 for f in d["force"]]),       # forces x1000 by hand
    lambda d: d["displacement"].__setitem__(3, d["displacement"][3] + 1e-9),
    lambda d: d.update(n_periods=13),
    lambda d: d["conditions"].update(specimen="strut RF-08"),
    lambda d: d.update(checksum="sha256:" + "0" * 64),
    lambda d: d.update(checksum="crc32:1234"),
], ids=["forces x1000", "one point", "periods", "a condition", "another checksum", "not sha256"])
def test_a_cycle_edited_by_hand_is_refused_naming_the_file(tmp_path, edit):
    path = save_cycle(make_cycle(), tmp_path)
    doc = json.loads(path.read_text())
    edit(doc)
    path.write_text(json.dumps(doc, indent=1))
    with pytest.raises(RecordingError, match="edited by hand or damaged") as info:
        load_cycle(path)
    assert str(path) in str(info.value) and "washlab average" in str(info.value)


def test_an_old_cycle_without_a_checksum_is_read_with_a_warning(tmp_path):
    path = save_cycle(make_cycle(), tmp_path)
    doc = json.loads(path.read_text())
    del doc["checksum"]
    path.write_text(json.dumps(doc, indent=1))
    with pytest.warns(UncheckedFileWarning, match=f"{path}: the file carries no checksum"):
        cycle = load_cycle(path)
    assert np.array_equal(cycle.force, make_cycle().force)
