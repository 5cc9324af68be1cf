"""What the loop's campaign tests (test_loop_campaigns.py, test_loop_component_rigs.py)
share: the real chain lab generate -> ingest -> average -> fit -> loop on one campaign in a
temporary folder, a fixture made of it, and the checks on an accepted effect. The loop sees
only the cycles and the fit; the truth manifest is written apart and read only by the
assertions."""
from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import pytest

from washlab.pipeline.stages.fit import run_fit
from washlab.pipeline.stages.loop_component import run_loop_component
from washlab.rigs.ingest.stage import run_ingest
from washlab.rigs.average import run_average
from washlab.rigs.virtual.campaign import generate

ROOT = Path(__file__).resolve().parents[2]
CAMPAIGNS = ROOT / "data" / "campaigns"


def loop_chain(tmp: Path, rig: str, toml: str, models: str,
               tamper: Callable[[Path], None] | None = None) -> tuple[dict, dict]:
    """(loop summary, truth manifest) of the campaign text `toml` on `rig`, fitting `models`
    ("all" or names); `tamper(path)` changes each raw TDMS file before it is ingested."""
    (tmp / "campaign.toml").write_text(toml)
    truth_path = tmp / "truth" / "truth.json"          # outside everything the loop reads
    generate(tmp / "campaign.toml", tmp / "raw", truth_path=truth_path, progress=False)
    if tamper:
        for f in sorted((tmp / "raw" / rig).glob("*.tdms")):
            tamper(f)
    ing = run_ingest([tmp / "raw" / rig], rig, ROOT / "data" / "maps" / f"{rig}.toml",
                     tmp / "rec")
    assert not ing["failed"], ing["failed"]
    avg = run_average([tmp / "rec"], tmp / "cyc", n_phase=128)
    assert not avg["failed"], avg["failed"]
    run_fit([tmp / "cyc"], rig, models, tmp / "fits", plots=False, progress=False, loo=False)
    summary = run_loop_component(tmp / "fits" / f"{rig}.fit.json", tmp / "out", progress=False)
    return summary, json.loads(truth_path.read_text())


def chain_fixture(name: str, *, scope: str, rig: str, models: str, toml: Callable[[], str],
                  tamper: Callable[[Path], None] | None = None):
    """A fixture called `name`: loop_chain of the campaign text `toml()` in a folder of its
    own, run once per `scope`."""

    @pytest.fixture(scope=scope, name=name)
    def run(tmp_path_factory):
        return loop_chain(tmp_path_factory.mktemp(name), rig, toml(), models, tamper)

    return run


def accepted_param(summary: dict, effect: str, name: str) -> float:
    """The accepted effect's parameter from the final joint fit."""
    return summary["accepted_params"][effect][name]["value"]


def check_accepted(summary: dict, effect: str, model: str | None = None) -> None:
    """`effect` alone accepted (on the fit entry `model`, if given), lowering the held-out
    and the training E_M, its augmented model written, the summary on disk saying so."""
    if model is not None:
        assert summary["model"] == model
    assert summary["status"] == "accepted", summary["message"]
    assert summary["accepted"] == [effect], [(c["round"], c["effect"], c["reason"])
                                             for c in summary["candidates"]]
    assert summary["after"]["held_out_E_M"] < 0.8 * summary["before"]["held_out_E_M"]
    assert summary["after"]["E_M"] < summary["before"]["E_M"]
    assert Path(summary["augmented_model"]).exists()
    # the summary file on disk is what the report reads
    disk = json.loads(Path(summary["summary_file"]).read_text())
    assert disk["accepted"] == [effect]


def check_recovered(run: tuple[dict, dict], effect: str, param: str, truth_param: str, *,
                    rel: float, model: str | None = None) -> dict:
    """`effect` alone accepted (check_accepted) and its parameter `param` within `rel` of
    the truth manifest's `truth_param` of the campaign's effect; returns the summary."""
    summary, truth = run
    check_accepted(summary, effect, model)
    expected = truth["effects"][0]["params"][truth_param]
    assert accepted_param(summary, effect, param) == pytest.approx(expected, rel=rel)
    return summary


def check_nothing_accepted(summary: dict) -> None:
    """No effect accepted: no after-errors, the residual unexplained or at the noise floor,
    no augmented model written."""
    assert summary["accepted"] == [] and summary["after"] is None, summary["message"]
    assert summary["status"] in ("unexplained", "noise floor")
    assert not list(Path(summary["summary_file"]).parent.glob("*.model.json"))
