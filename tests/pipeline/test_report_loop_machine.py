"""The report's machine-level loop part (pipeline/report/loop_machine.py), through
`washlab report` (CliRunner): the outcome, the error table before/after on training,
held-out data and the whole run, the candidates with their scores, the accepted
effect's parameters, the new variant's name, the residual figures before and after
(each once); a broken summary exits 2 naming the file."""
import json
from pathlib import Path

import pytest
from click.testing import CliRunner

from washlab.pipeline.cli import main as cli


def _png(path: Path, label: str) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(2, 1.5))
    ax.set_title(label)
    ax.plot([0, 1], [0, 1])
    fig.savefig(path)
    plt.close(fig)


def _errors(scale):
    return {"E_D": 2.5e-3 * scale, "E_F": 180.0 * scale, "E_M": 20.5e-3 * scale}


def _doc(accepted=True):
    cand = [{"round": 1, "label": "extra_unbalance", "level": "machine", "n_params": 2,
             "screening_gain": 0.387, "screening_score": 0.287, "held_out_gain": 0.433,
             "held_out_E_M_gain": 0.222, "rank_score": 0.333,
             "reason": "accepted: held-out residual +43.3%" if accepted else "rejected: does not pay"},
            {"round": 1, "label": "housing_mode", "level": "machine", "n_params": 2, "screening_gain": -0.038,
             "screening_score": -0.138, "reason": "rejected: screening gain -0.038 does not pay for 2 parameter(s)"}]
    doc = {"level": "machine", "variant": "fitted-abc", "recording": "/x/machine_01_validation_short.mcap",
           "scenario": "validation_short", "holdout": "run-up for training, run-down held out",
           "status": "accepted" if accepted else "unexplained",
           "message": "accepted: extra_unbalance" if accepted else "unexplained: no candidate explains held-out residual",
           "before": {"training": _errors(0.95), "held_out": _errors(1.0)},
           "after": {"training": _errors(0.75), "held_out": _errors(0.8)} if accepted else None,
           "whole_run": {"before": _errors(0.98), "after": _errors(0.79) if accepted else None},
           "accepted": [{"effect": "extra_unbalance", "label": "extra_unbalance", "level": "machine",
                         "params": {"mass": {"value": 0.0912, "unit": "kg", "stderr": 0.0052},
                                    "angle": {"value": 2.776, "unit": "rad", "stderr": 0.049}},
                         "held_out_gain": 0.433, "held_out_E_M_gain": 0.222}] if accepted else [],
           "candidates": cand, "options": {"penalty": 0.05},
           "signature_before": {"features": ["orders of the raw residual: 1 86%",
                                             "force envelope residual peaks at 580 rpm"]},
           "signature_after": {"features": ["orders of the raw residual: 1 87%"]} if accepted else None,
           "variant_written": {"variant": "fitted-abc+loop:extra_unbalance", "base": "fitted-abc",
                               "db": "/x/params.db", "records": [31], "unchanged": False} if accepted else None}
    return doc


def _build(tmp_path: Path, doc: dict) -> Path:
    folder = tmp_path / "build" / "loop" / "machine"
    folder.mkdir(parents=True)
    (folder / "machine_loop.json").write_text(json.dumps(doc))
    names = ["envelope_residual", "residual_orders"]
    if doc["accepted"]:
        names += ["envelope_residual_after", "residual_orders_after"]
    for n in names:
        _png(folder / f"{n}.png", n)
    return tmp_path / "build"


def _loop_section(html: str) -> str:
    start = html.index('id="sec-loop"')
    end = html.index('id="sec-studies"', start)
    return html[start:end]


def test_report_draws_the_machine_level_loop(tmp_path):
    build = _build(tmp_path, _doc())
    r = CliRunner().invoke(cli, ["report", str(build), "--json"])
    assert r.exit_code == 0, r.output
    sec = _loop_section((build / "report.html").read_text())
    assert "Errors before and after" in sec and "held-out after" in sec and "whole run after" in sec
    assert "20.5" in sec and "16.4" in sec             # E_M held out before / after, in mm
    assert "180" in sec and "144" in sec                # E_F held out before / after, N
    assert "0.0912" in sec and "0.0052" in sec         # the accepted effect and its standard error
    assert "housing_mode" in sec and "does not pay" in sec
    assert "fitted-abc+loop:extra_unbalance" in sec
    assert "force envelope residual peaks at 580 rpm" in sec
    assert sec.count("<img ") == 4                      # the four figures, each once
    assert "Envelope residual against spin speed (displacements, foot forces), after" in sec


def test_report_says_so_when_nothing_was_accepted(tmp_path):
    build = _build(tmp_path, _doc(accepted=False))
    r = CliRunner().invoke(cli, ["report", str(build)])
    assert r.exit_code == 0, r.output
    sec = _loop_section((build / "report.html").read_text())
    assert "unexplained" in sec and "No effect accepted: no augmented model, no new variant." in sec
    assert sec.count("<img ") == 2
    assert "Check runs" not in sec


def test_report_shows_the_check_runs(tmp_path):
    doc = _doc(accepted=False)
    doc["check_runs"] = [{"recording": "/x/machine_02_validation_short.mcap", "scenario": "validation_short",
                          "declared_unbalance_kg": 0.3}]
    doc["candidates"][0]["check_runs"] = [{"recording": "/x/machine_02_validation_short.mcap", "gain": -1.96,
                                           "errors_before": _errors(1.1), "errors_after": _errors(2.05)}]
    build = _build(tmp_path, doc)
    r = CliRunner().invoke(cli, ["report", str(build)])
    assert r.exit_code == 0, r.output
    sec = _loop_section((build / "report.html").read_text())
    assert "Check runs" in sec and "machine_02_validation_short.mcap" in sec
    assert "-196" in sec and "22.5" in sec and "42" in sec          # gain %, E_M before / after in mm


@pytest.mark.parametrize("broken", ["candidates", "status"])
def test_report_refuses_a_broken_machine_loop_summary(tmp_path, broken):
    doc = _doc()
    del doc[broken]
    build = _build(tmp_path, doc)
    r = CliRunner().invoke(cli, ["report", str(build)])
    assert r.exit_code == 2 and "machine_loop.json" in r.output and broken in r.output, r.output
    assert not (build / "report.html").exists()


def test_report_shows_the_parts_of_the_standard_errors_and_the_joint_refit(tmp_path):
    doc = _doc()
    doc["accepted"][0]["uncertainty"] = {"calibrated": True, "parts_external": {
        "statistical": {"mass": 0.00031, "angle": 0.0042}, "convergence": {"mass": 0.00017, "angle": 0.0011},
        "held_out_scatter": {"mass": 0.00023, "angle": 0.0019},
        "discretisation": {"mass": 0.00486, "angle": 0.0477}}}
    doc["joint_refit"] = {"names": ["extra_unbalance:mass", "extra_unbalance:angle"],
                          "effects": ["extra_unbalance"], "simulations": 9, "stopped": "step below xtol",
                          "before": [{"mass": 0.0899, "angle": 2.751}], "after": [{"mass": 0.0912, "angle": 2.776}],
                          "stderr": [{"mass": 0.0052, "angle": 0.049}],
                          "correlation": [[1.0, -0.731], [-0.731, 1.0]],
                          "correlation_statistical": [[1.0, -0.264], [-0.264, 1.0]]}
    build = _build(tmp_path, doc)
    r = CliRunner().invoke(cli, ["report", str(build)])
    assert r.exit_code == 0, r.output
    sec = _loop_section((build / "report.html").read_text())
    assert "The parts of each standard error" in sec and "discretisation" in sec
    # the discretisation terms, each shown in the table's units (0.0477 rad = 2.733 deg)
    assert "0.00486" in sec and "2.733" in sec
    assert "Joint refit of the accepted effects" in sec and "0.0899" in sec
    assert "-0.731" in sec and "-0.264" in sec              # both correlation tables


def test_report_shows_the_base_parameters_of_the_joint_refit(tmp_path):
    doc = _doc()
    doc["joint_refit"] = {"names": ["housing_mode:k_c", "housing_mode:c_c", "base:foot_*.c1"],
                          "effects": ["housing_mode"], "simulations": 41, "stopped": "step below xtol",
                          "before": [{"k_c": 36100.0, "c_c": 251.0}], "after": [{"k_c": 37950.0, "c_c": 221.5}],
                          "stderr": [{"k_c": 410.0, "c_c": 3.1}],
                          "base": [{"name": "base:foot_*.c1", "nominal": 3270.0, "value": 2204.0, "stderr": 61.0,
                                    "unit": "N s/m"}],
                          "correlation": [[1.0, 0.2, 0.1], [0.2, 1.0, -0.613], [0.1, -0.613, 1.0]],
                          "base_screening": {"simulations": 28, "criteria": {"min_correlation": 0.3,
                                                                             "min_shift_sigma": 1.0, "max": 2},
                                             "candidates": [
                                                 {"name": "base:foot_*.c1", "correlation": 0.71, "shift_sigma": 9.4,
                                                  "chosen": True, "reason": "refitted with the effects"},
                                                 {"name": "base:top_spring_*.k_t", "correlation": 0.05,
                                                  "shift_sigma": 0.02, "chosen": False,
                                                  "reason": "correlation 0.05 < 0.3"}]}}
    build = _build(tmp_path, doc)
    r = CliRunner().invoke(cli, ["report", str(build)])
    assert r.exit_code == 0, r.output
    sec = _loop_section((build / "report.html").read_text())
    assert "base:foot_*.c1" in sec and "2204" in sec and "3270" in sec and "-0.613" in sec
    # the screening: every free base parameter with its correlation and shift, the chosen first
    assert "base:top_spring_*.k_t" in sec and "0.71" in sec and "9.4" in sec
    assert sec.index("base:foot_*.c1") < sec.index("base:top_spring_*.k_t")


def test_report_says_why_no_base_parameter_was_refitted(tmp_path):
    doc = _doc()
    doc["joint_refit"] = {"ok": False, "reason": "no base parameter interacts with the accepted effect: "
                                                 "nothing refitted",
                          "base_screening": {"simulations": 28, "criteria": {}, "candidates": [
                              {"name": "base:foot_*.k0", "correlation": 0.95, "shift_sigma": 0.4, "chosen": False,
                               "reason": "freed, it would move the effects by 0.40 standard errors (< 1.0)"}]}}
    build = _build(tmp_path, doc)
    r = CliRunner().invoke(cli, ["report", str(build)])
    assert r.exit_code == 0, r.output
    sec = _loop_section((build / "report.html").read_text())
    assert "no base parameter interacts" in sec and "base:foot_*.k0" in sec and "0.95" in sec
