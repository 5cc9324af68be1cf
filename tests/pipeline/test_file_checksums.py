"""Cycle and fit files carry a checksum of their content that the next stage checks
(issue 19, item 5): `washlab fit` refuses a hand-edited cycle, `washlab db add-fit`, the
db stage, `washlab loop` and the report a hand-edited fit, each with exit 2 naming the
file; files written before checksums are accepted with a warning."""
from __future__ import annotations

import json
import shutil
import sqlite3

import numpy as np
import pytest
from click.testing import CliRunner

from washlab.components.fitting.synthetic import STRUT_CAMPAIGN, synthetic_cycles
from washlab.components.published import published
from washlab.pipeline.cli import main
from washlab.pipeline.errors import PipelineInputError
from washlab.pipeline.report.sections import fits as fits_section
from washlab.pipeline.stages.db import run_db
from washlab.rigs.checksums import ChecksumMismatch, UncheckedFileWarning, content_checksum
from washlab.rigs.signals.cycles import Cycle, save_cycle

MISMATCH = "its content does not match its checksum: edited by hand or damaged"


def invoke(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


@pytest.fixture(scope="module")
def fitted(tmp_path_factory):
    """Four strut cycles written by washlab, and their coulomb fit."""
    root = tmp_path_factory.mktemp("chain")
    truth = dict(published("section_4_2", "haversine").params, k_s=2900.0, force_offset=1.0)
    folder = root / "cycles" / "strut"
    folder.mkdir(parents=True)
    for c in synthetic_cycles("strut", "haversine", truth, STRUT_CAMPAIGN[:4], seed=4):
        f = 1.0 / (c.n * c.dt)
        phase = np.arange(c.n) / c.n
        save_cycle(Cycle(c.name, "strut", f, 0.5 * np.ptp(c.z), phase, phase / f, c.z, c.force,
                         np.zeros(c.n), np.full(c.n, 0.1), 20, dict(c.conditions),
                         {"source": "test"}), folder)
    result = invoke("fit", folder, "--component", "strut", "--models", "coulomb", "--no-loo",
                    "--no-figures", "--out", root / "fits")
    assert result.exit_code == 0, result.output
    return root


def edited_copy(src, dst, edit):
    doc = json.loads(src.read_text())
    edit(doc)
    dst.parent.mkdir(parents=True, exist_ok=True)
    dst.write_text(json.dumps(doc, indent=1))
    return dst


def times_1000(doc):
    doc["force"] = [1000 * f for f in doc["force"]]


def new_friction(doc):
    doc["models"]["coulomb"]["params"]["F0"]["value"] *= 2


def test_the_fit_file_carries_the_checksum_of_its_content(fitted):
    doc = json.loads((fitted / "fits" / "strut.fit.json").read_text())
    assert doc["checksum"] == content_checksum(doc)


def test_fit_refuses_a_cycle_whose_forces_were_multiplied_by_hand(fitted, tmp_path):
    cycles = tmp_path / "strut"
    shutil.copytree(fitted / "cycles" / "strut", cycles)
    victim = sorted(cycles.glob("*.cycle.json"))[1]
    edited_copy(victim, victim, times_1000)
    result = invoke("fit", cycles, "--component", "strut", "--models", "coulomb", "--no-loo",
                    "--no-figures", "--out", tmp_path / "fits")
    assert result.exit_code == 2, result.output
    assert str(victim) in result.output and MISMATCH in result.output
    assert "washlab average" in result.output
    assert not (tmp_path / "fits" / "strut.fit.json").exists()


def test_fit_reads_an_old_cycle_without_a_checksum_with_a_warning(fitted, tmp_path):
    cycles = tmp_path / "strut"
    shutil.copytree(fitted / "cycles" / "strut", cycles)
    old = sorted(cycles.glob("*.cycle.json"))[0]
    edited_copy(old, old, lambda d: d.pop("checksum"))
    with pytest.warns(UncheckedFileWarning, match=f"{old}: the file carries no checksum"):
        result = invoke("fit", cycles, "--component", "strut", "--models", "coulomb",
                        "--no-loo", "--no-figures", "--out", tmp_path / "fits")
    assert result.exit_code == 0, result.output


def records(db) -> int:
    with sqlite3.connect(db) as conn:
        return conn.execute("SELECT COUNT(*) FROM records").fetchone()[0]


def test_db_add_fit_refuses_a_fit_edited_by_hand_and_adds_nothing(fitted, tmp_path):
    db = tmp_path / "params.db"
    assert invoke("db", "init", "--db", db).exit_code == 0
    good = fitted / "fits" / "strut.fit.json"
    bad = edited_copy(good, tmp_path / "edited" / "strut.fit.json", new_friction)
    result = invoke("db", "add-fit", good, bad, "--db", db)
    assert result.exit_code == 2, result.output
    assert str(bad) in result.output and MISMATCH in result.output and "washlab fit" in result.output
    assert records(db) == 0                       # checked all before adding any
    assert invoke("db", "add-fit", good, "--db", db).exit_code == 0
    assert records(db) > 0


def test_the_db_stage_refuses_it_too(fitted, tmp_path):
    bad = edited_copy(fitted / "fits" / "strut.fit.json", tmp_path / "strut.fit.json",
                      new_friction)
    with pytest.raises(ChecksumMismatch, match=MISMATCH) as info:
        run_db(tmp_path / "params.db", tmp_path / "db", machine_file=tmp_path / "none.toml",
               fit_files=[bad], base_variant="paper", strut_damper="best", foot="best")
    assert str(bad) in str(info.value) and not (tmp_path / "params.db").exists()


def test_db_add_fit_accepts_an_old_fit_without_a_checksum_with_a_warning(fitted, tmp_path):
    db = tmp_path / "params.db"
    assert invoke("db", "init", "--db", db).exit_code == 0
    old = edited_copy(fitted / "fits" / "strut.fit.json", tmp_path / "strut.fit.json",
                      lambda d: d.pop("checksum"))
    with pytest.warns(UncheckedFileWarning, match=f"{old}: the file carries no checksum"):
        result = invoke("db", "add-fit", old, "--db", db)
    assert result.exit_code == 0, result.output
    assert records(db) > 0


def test_the_loop_refuses_a_fit_edited_by_hand(fitted, tmp_path):
    bad = edited_copy(fitted / "fits" / "strut.fit.json", tmp_path / "strut.fit.json",
                      new_friction)
    result = invoke("loop", bad, "--cycles", fitted / "cycles" / "strut", "--out",
                    tmp_path / "out", "--no-figures")
    assert result.exit_code == 2, result.output
    assert str(bad) in result.output and MISMATCH in result.output
    assert not (tmp_path / "out" / "loop").exists()


def test_the_report_refuses_a_fit_edited_by_hand(fitted, tmp_path):
    build = tmp_path / "build"
    edited_copy(fitted / "fits" / "strut.fit.json", build / "fits" / "strut.fit.json",
                new_friction)
    with pytest.raises(PipelineInputError, match=MISMATCH):
        fits_section(build)
    result = invoke("report", build)
    assert result.exit_code == 2, result.output
    assert "strut.fit.json" in result.output and MISMATCH in result.output
    shutil.copy(fitted / "fits" / "strut.fit.json", build / "fits" / "strut.fit.json")
    assert not fits_section(build).not_run
