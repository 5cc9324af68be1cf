"""The study stage end to end: responses on tiny cases, interrupted and resumed runs, the
CLI, the balancer dispatch, and the chain's study stage as the report shows it."""
import importlib.util
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest
from click.testing import CliRunner

import point_probes
from dask_processes import wait_for
from scenario_text import scenario_toml
from washlab.machine.model.spec import PAPER_MACHINE
from washlab.pipeline.study import responses as study_responses
from washlab.pipeline.cli import main
from washlab.pipeline.cluster import load_results
from washlab.pipeline.study.run import run_study

EVALUATE_POINT = study_responses.evaluate_point
# from rest to 300 rpm in 0.5 s, then held
SHORT_SCENARIO = scenario_toml("short_300rpm", (0.0, 0.5, 1.5), (0.0, 300.0, 300.0),
                               unbalance_mass=0.5, rate=1000.0, tacho_rate=2000.0)


def study_spec(path, name, target, values, responses):
    """A parameter study of the paper machine: one parameter `target` with its `values` line
    (values = [...] or factors = [...]), the [responses] lines."""
    path.write_text(f"""
[study]
name = "{name}"
[base]
machine = "{PAPER_MACHINE}"
[[parameters]]
target = "{target}"
{values}
[responses]
{responses}
""")
    return path


def eigen_spec(tmp_path, target="foot_*.k_x", factors="[0.5, 2.0]", name="spec.toml"):
    return study_spec(tmp_path / name, "eig", target, f"factors = {factors}",
                      "eigenfrequencies = true\nmodes = [1, 2, 7, 8]")


def test_stiffer_feet_raise_every_standstill_frequency(tmp_path):
    # Rayleigh: a stiffer spring can lower no eigenfrequency; the lateral foot
    # stiffness carries no preload, so the equilibrium stays where it was
    spec = eigen_spec(tmp_path, target="foot_*.k_y", factors="[0.5, 2.0]")
    s = run_study(spec, tmp_path / "out", workers=0, progress=False)
    table = pd.read_csv(s["table"]).sort_values("foot_*.k_y")
    freqs = table[[f"f{i}_hz" for i in range(1, 13)]].to_numpy()
    assert (freqs[1:] >= freqs[:-1] * (1 - 1e-6)).all()
    assert freqs[2, 6] > 1.05 * freqs[0, 6] or freqs[2, 7] > 1.05 * freqs[0, 7]
    assert s["points"] == 3 and s["computed"] == 3
    assert Path(s["figures"][0]).name == "eig_eigen.png" and Path(s["figures"][0]).stat().st_size > 5000


def test_objectives_under_a_short_scenario(tmp_path):
    (tmp_path / "short.toml").write_text(SHORT_SCENARIO)
    spec = study_spec(tmp_path / "spec.toml", "ub", "scenario.unbalance_mass", "values = [0.0, 1.0]", """\
scenario = "short.toml"
friction_coefficient = 0.4
[[responses.outputs]]
name = "tub_y_min"
signal = "tub_point_y"
statistic = "min"
[[responses.outputs]]
name = "force_LF_pp_late"
signal = "force_LF"
statistic = "peak_to_peak"
window = [1.0, 1.5]""")
    s = run_study(spec, tmp_path / "out", workers=0, progress=False)
    t = pd.read_csv(s["table"]).sort_values("scenario.unbalance_mass").set_index("scenario.unbalance_mass")
    # no unbalance: at constant speed (after 1 s) nothing drives the machine but the decay
    # of the spin-up's reaction torque
    assert t.loc[0.0, "force_LF_pp_late"] < 0.02 * t.loc[0.5, "force_LF_pp_late"]
    # more unbalance, more transmitted force and motion, less margin against walking
    # (undefined, NaN, once a foot lifts off)
    for column in ("F_D_N", "F_Kp_m", "force_LF_pp_late"):
        assert t.loc[0.0, column] < t.loc[0.5, column] < t.loc[1.0, column]
    assert 0.4 > t.loc[0.0, "walking_margin"] > t.loc[0.5, "walking_margin"]
    assert not t.loc[1.0, "walking_margin"] >= t.loc[0.5, "walking_margin"]
    # F_Kp is the largest motion towards the front panel (-y): the lowest tub_point_y
    assert t["tub_y_min"].to_numpy() == pytest.approx(-t["F_Kp_m"].to_numpy(), abs=1e-12)
    assert (t["simulated_s"] == 1.5).all()
    assert Path(s["figures"][0]).name == "ub_scenario.png"


def counting(log: Path, fail_after: int | None = None):
    """evaluate_point, logging each call; raising on call number fail_after + 1."""
    real = EVALUATE_POINT

    def fn(point):
        n = len(list(log.iterdir()))
        (log / f"{n}-{json.dumps(point['setting'], sort_keys=True)}").touch()
        if fail_after is not None and n >= fail_after:
            raise RuntimeError("interrupted on purpose")
        return real(point)
    return fn


def fixed_code(monkeypatch):
    """Hold the code hash of the stored points (others edit machine/ in the shared tree
    while a test runs; a point stored by other code is recomputed, by design)."""
    from washlab.pipeline import orchestrator

    monkeypatch.setattr(orchestrator, "code_hash", lambda packages: "fixed")


def test_interrupted_study_resumes_without_recomputing(tmp_path, monkeypatch):
    fixed_code(monkeypatch)
    spec = eigen_spec(tmp_path, target="top_spring_*.k_t", factors="[0.5, 2.0]")
    log = tmp_path / "log"
    log.mkdir()
    out = tmp_path / "out"
    monkeypatch.setattr(study_responses, "evaluate_point", counting(log, fail_after=2))
    with pytest.raises(RuntimeError, match="on purpose"):
        run_study(spec, out, workers=0, progress=False)
    stored = load_results(out / "work")
    assert len(stored) == 2
    assert not (out / "eig.csv").exists() and not (out / "eig.json").exists()
    before = {k: r["result"] for k, r in stored.items()}
    monkeypatch.setattr(study_responses, "evaluate_point", counting(log))
    s = run_study(spec, out, workers=0, progress=False)
    assert (s["computed"], s["reused"], s["points"]) == (1, 2, 3)
    assert len(list(log.iterdir())) == 4            # 3 calls, the failed one, once more
    table = pd.read_csv(s["table"])
    for key, result in before.items():              # what was stored is what is reported
        row = table[table["key"] == key].iloc[0]
        assert row["f1_hz"] == pytest.approx(result["f1_hz"], rel=1e-12)
    assert len(table) == 3 and table["f1_hz"].notna().all()


HOLDING_STUDY = """
import functools, sys
sys.path.insert(0, {probes!r})            # the Dask workers get this sys.path too
import point_probes
from washlab.pipeline.cli import main
from washlab.pipeline.study import responses
responses.evaluate_point = functools.partial(point_probes.holding, real=responses.evaluate_point,
                                             log={log!r}, marker={marker!r}, hold_at=3)
main(["study", {spec!r}, "--out", {out!r}, "--workers", "1"])
"""


@pytest.mark.slow
def test_killed_study_resumes_through_dask(tmp_path, monkeypatch):
    """`washlab study` on a local Dask cluster, killed (with its workers) in the middle of
    its third point: the two points before it stay stored, untouched by the resumed run,
    which computes the other three. The third call waits to be killed, so what is stored at
    the kill does not depend on how fast anything runs."""
    spec = eigen_spec(tmp_path, target="strut_*.spring.k_s", factors="[0.8, 0.9, 1.1, 1.25]")
    out, held, marker = tmp_path / "out", tmp_path / "held", tmp_path / "holding"
    held.mkdir()
    script = HOLDING_STUDY.format(probes=str(Path(__file__).parent), log=str(held),
                                  marker=str(marker), spec=str(spec), out=str(out))
    proc = subprocess.Popen([sys.executable, "-c", script], cwd=tmp_path,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    points = out / "work" / "points"
    try:   # the events: the third call holding, and the first two stored by the study
        wait_for(lambda: marker.exists() and len(list(points.glob("*.json"))) == 2,
                 "the third point held and two stored", alive=(proc,))
    finally:
        os.killpg(proc.pid, signal.SIGKILL)          # the study and its Dask workers
        proc.wait()
    stored = {p.name: p.read_bytes() for p in points.glob("*.json")}
    assert len(stored) == 2 and len(point_probes.calls(held)) == 3
    assert not (out / "eig.json").exists()
    log = tmp_path / "log"
    log.mkdir()
    monkeypatch.setattr(study_responses, "evaluate_point", counting(log))
    s = run_study(spec, out, workers=0, progress=False)
    assert (s["reused"], s["computed"]) == (2, 3)
    assert len(list(log.iterdir())) == 3
    for name, data in stored.items():               # untouched by the second run
        assert (points / name).read_bytes() == data
    assert not list(points.glob(".*"))


def test_cli_study_then_rerun_reuses_everything(tmp_path, monkeypatch):
    fixed_code(monkeypatch)
    spec = eigen_spec(tmp_path, target="strut_*.bushing_lower.K_y", factors="[2.0]")
    runner = CliRunner()
    first = runner.invoke(main, ["study", str(spec), "--out", str(tmp_path / "o"), "--workers", "0",
                                 "--json"])
    assert first.exit_code == 0, first.output
    s = json.loads(first.stdout)
    assert (s["points"], s["computed"]) == (2, 2)
    assert Path(s["table"]).exists() and Path(s["summary_file"]).exists()
    if importlib.util.find_spec("pyarrow") is None:
        assert s["parquet"] is None
    else:
        parquet, csv = pd.read_parquet(s["parquet"]), pd.read_csv(s["table"])
        assert list(parquet.columns) == list(csv.columns)
        assert parquet["f1_hz"].to_numpy() == pytest.approx(csv["f1_hz"].to_numpy(), rel=1e-12)
    second = runner.invoke(main, ["study", str(spec), "--out", str(tmp_path / "o"), "--workers", "0"])
    assert second.exit_code == 0, second.output
    assert "0 computed, 2 reused" in second.stdout
    assert "f1_hz vs strut_*.bushing_lower.K_y" in second.stdout


def test_cli_bad_spec_exits_2_and_writes_nothing(tmp_path):
    spec = eigen_spec(tmp_path, target="strut_*.bushing_lower.K_q")
    result = CliRunner().invoke(main, ["study", str(spec), "--out", str(tmp_path / "o")])
    assert result.exit_code == 2
    assert str(spec) in result.output and "parameters[0].target" in result.output
    assert not (tmp_path / "o").exists()


def test_balancer_kind_goes_to_the_balancer_sweep(tmp_path, monkeypatch):
    from washlab.pipeline.study import balancer as balancer_sweep

    spec = tmp_path / "b.toml"
    spec.write_text('[study]\nkind = "balancer"\nname = "bb"\n[sweep]\nc_b = [1.0, 2.0]\n')
    calls = []

    def fake(doc, spec_path, out_dir, *, workers, scheduler, progress):
        calls.append((doc, spec_path, out_dir, workers, scheduler, progress))
        return {"kind": "balancer", "points": 2}

    monkeypatch.setattr(balancer_sweep, "run_balancer_study", fake, raising=False)
    result = CliRunner().invoke(main, ["study", str(spec), "--out", str(tmp_path / "o"),
                                       "--workers", "1", "--json"])
    assert result.exit_code == 0, result.output
    assert json.loads(result.stdout) == {"kind": "balancer", "points": 2}
    doc, path, out, workers, scheduler, progress = calls[0]
    assert doc["sweep"]["c_b"] == [1.0, 2.0] and path == spec and out == tmp_path / "o"
    assert (workers, scheduler) == (1, None)


def test_balancer_kind_without_the_sweep_is_bad_input(tmp_path, monkeypatch):
    from washlab.pipeline.study import balancer as balancer_sweep

    monkeypatch.delattr(balancer_sweep, "run_balancer_study", raising=False)
    spec = tmp_path / "b.toml"
    spec.write_text('[study]\nkind = "balancer"\n')
    result = CliRunner().invoke(main, ["study", str(spec)])
    assert result.exit_code == 2 and "run_balancer_study" in result.output


def test_chain_study_stage_and_its_report_section(tmp_path):
    from washlab.pipeline.chain import _study_stage
    from washlab.pipeline.report.summaries import studies

    build = tmp_path / "build"
    (build / "db").mkdir(parents=True)
    machine = build / "db" / "machine.toml"
    machine.write_bytes(PAPER_MACHINE.read_bytes())
    spec = eigen_spec(tmp_path, target="tub.mass", factors="[1.2]", name="mass_eigen.toml")
    stage = _study_stage(machine, spec, build, {"workers": 0}, progress=False)
    assert stage.name == "study:mass_eigen"
    summary = stage.run()
    assert summary["points"] == 2
    assert (build / "studies" / "mass_eigen" / "eig.csv").exists()
    assert len(load_results(build / "study_work" / "mass_eigen")) == 2
    stored = json.loads((build / "studies" / "mass_eigen" / "eig.json").read_text())
    assert stored["base"]["machine"] == str(machine)      # the run's variant, not the spec's
    section = studies(build)
    html = "\n".join(section.blocks)
    assert not section.not_run
    assert html.count("<img") == 1 and "f1_hz" in html and "effects" in html
    assert "points/" not in html                          # the stored points stay out


def fabricated(log: Path):
    """A stand-in for evaluate_point (the summary is under test, not the physics): the
    eigenfrequencies 1..12 Hz, f1 undefined (None) at the base point, as a walking margin
    is after a lift-off; each call logged."""
    def fn(point):
        (log / f"{len(list(log.iterdir()))}").touch()
        out = {f"f{i}_hz": float(i) for i in range(1, 13)}
        if not point["setting"]:
            out["f1_hz"] = None
        return out
    return fn


def test_response_undefined_at_the_base_is_null_in_the_json_summary(tmp_path, monkeypatch):
    spec = eigen_spec(tmp_path, target="tub.mass", factors="[2.0]")
    log = tmp_path / "log"
    log.mkdir()
    monkeypatch.setattr(study_responses, "evaluate_point", fabricated(log))
    runner = CliRunner()
    first = runner.invoke(main, ["study", str(spec), "--out", str(tmp_path / "o"), "--workers", "0",
                                 "--json"])
    assert first.exit_code == 0, first.output

    def no_nan(constant):
        raise AssertionError(f"{constant} is not JSON")
    s = json.loads(first.stdout, parse_constant=no_nan)
    effect = [e for e in s["effects"] if e["response"] == "f1_hz"][0]
    assert effect["at_base"] is None and effect["undefined_points"] == 1
    second = runner.invoke(main, ["study", str(spec), "--out", str(tmp_path / "o"), "--workers", "0"])
    assert second.exit_code == 0, second.output
    assert "f1_hz vs tub.mass: 1 .. 1, base undefined" in second.stdout


def test_points_stored_by_other_code_are_recomputed(tmp_path, monkeypatch):
    from washlab.pipeline import orchestrator

    spec = eigen_spec(tmp_path, target="tub.mass", factors="[2.0]")
    log = tmp_path / "log"
    log.mkdir()
    monkeypatch.setattr(study_responses, "evaluate_point", fabricated(log))
    monkeypatch.setattr(orchestrator, "code_hash", lambda packages: "some code")
    first = run_study(spec, tmp_path / "out", workers=0, progress=False)
    again = run_study(spec, tmp_path / "out", workers=0, progress=False)
    assert (first["computed"], again["computed"], again["reused"]) == (2, 0, 2)
    monkeypatch.setattr(orchestrator, "code_hash", lambda packages: "other code")
    changed = run_study(spec, tmp_path / "out", workers=0, progress=False)
    assert (changed["computed"], changed["reused"]) == (2, 0)
    assert len(list(log.iterdir())) == 4


def test_an_edited_machine_file_is_read_again_in_the_same_process(tmp_path):
    machine = tmp_path / "machine.toml"
    text = PAPER_MACHINE.read_text()
    assert text.count("mass = { value = 35.6, unit = \"kg\" }") == 1      # the tub, Table 4
    machine.write_text(text)
    assert study_responses.base_spec(str(machine), None, None).bodies["tub"].mass == 35.6
    machine.write_text(text.replace("mass = { value = 35.6,", "mass = { value = 40.0,"))
    assert study_responses.base_spec(str(machine), None, None).bodies["tub"].mass == 40.0
