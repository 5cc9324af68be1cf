"""Studies and the validation identification on a real Dask cluster: a `dask scheduler` and
`dask worker` processes on localhost (tests/pipeline/dask_processes.py), reached through
`--scheduler tcp://127.0.0.1:PORT` (washlab study, washlab validate --identify) and the
pipeline file's `scheduler`. The results are those of a run in this process; a worker
killed in the middle of a point is survived, with no point lost or stored twice."""
from __future__ import annotations

import functools
import json
import os
import signal
import socket
import threading
from pathlib import Path

import dask
import pandas as pd
import pytest
from click.testing import CliRunner

from dask_processes import POLL_S, dask_processes
from point_probes import address, calls, holding, logging_calls
from washlab.machine.model.spec import PAPER_MACHINE
from washlab.pipeline.cli import main
from washlab.pipeline.cluster import load_results
from washlab.pipeline.study import responses as study_responses
from washlab.pipeline.study.run import run_study

EVALUATE_POINT = study_responses.evaluate_point     # the real one, before any monkeypatch
ROOT = Path(__file__).resolve().parents[2]
RAW = ROOT / "data" / "raw" / "machine" / "machine_01_validation_short.tdms"
# eigenfrequencies computed in a worker (one BLAS thread, Dask sets it) and in this process
# (as many as numpy likes) differ in the last digits of the sums, not more
SAME = 1e-9


def eigen_spec(path: Path, factors: str) -> Path:
    path.write_text(f"""
[study]
name = "eig"
[base]
machine = "{PAPER_MACHINE}"
[[parameters]]
target = "strut_*.spring.k_s"
factors = {factors}
[responses]
eigenfrequencies = true
modes = [1, 2, 3]
""")
    return path


def on_cluster(log: Path, cluster) -> int:
    """How many calls were logged; each must have run on one of the cluster's workers."""
    where = {address(w) for _, w in calls(log)}
    assert where <= cluster.worker_addresses(), (where, cluster.worker_addresses())
    return len(calls(log))


def frequencies(table_csv: str) -> pd.DataFrame:
    table = pd.read_csv(table_csv)
    return table.sort_values("strut_*.spring.k_s").set_index("strut_*.spring.k_s")[
        [f"f{i}_hz" for i in range(1, 13)]]


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    with dask_processes(tmp_path_factory.mktemp("dask"), n_workers=2) as c:
        yield c


def test_cli_study_on_the_cluster_is_the_local_study(cluster, tmp_path, monkeypatch):
    spec = eigen_spec(tmp_path / "spec.toml", "[0.8, 1.25]")
    log = tmp_path / "log"
    log.mkdir()
    monkeypatch.setattr(study_responses, "evaluate_point",
                        functools.partial(logging_calls, real=EVALUATE_POINT, log=str(log)))
    r = CliRunner().invoke(main, ["study", str(spec), "--out", str(tmp_path / "remote"),
                                  "--scheduler", cluster.address, "--json"])
    assert r.exit_code == 0, r.output + cluster.log_text()
    remote = json.loads(r.stdout)
    assert (remote["points"], remote["computed"], remote["scheduler"]) == (3, 3, cluster.address)
    assert on_cluster(log, cluster) == 3
    monkeypatch.setattr(study_responses, "evaluate_point", EVALUATE_POINT)
    local = run_study(spec, tmp_path / "local", workers=0, progress=False)
    pd.testing.assert_frame_equal(frequencies(remote["table"]), frequencies(local["table"]),
                                  check_exact=False, rtol=SAME)


@pytest.mark.slow
def test_validate_identify_on_the_cluster_is_the_local_identification(cluster, tmp_path, monkeypatch):
    from washlab.pipeline.machines import evaluate_point
    from washlab.pipeline.stages import identify_xi

    log = tmp_path / "log"
    log.mkdir()

    def identify(out, *where):
        r = CliRunner().invoke(main, ["validate", "--machine", str(ROOT / "data" / "machines" / "paper.toml"),
                                      "--recording", str(RAW), "--out", str(out), "--end", "2.5",
                                      "--identify", "--max-sims", "3", "--quiet", "--json", *where])
        assert r.exit_code == 0, r.output + cluster.log_text()
        return (json.loads(r.output.strip().splitlines()[-1]),
                json.loads((out / "validation" / "identification.json").read_text()))

    monkeypatch.setattr(identify_xi, "evaluate_point",
                        functools.partial(logging_calls, real=evaluate_point, log=str(log)))
    monkeypatch.chdir(tmp_path)        # relative paths: the workers' folder is not this one
    remote, remote_ident = identify(Path("remote"), "--scheduler", cluster.address)
    assert on_cluster(log, cluster) == 3
    monkeypatch.setattr(identify_xi, "evaluate_point", evaluate_point)
    local, local_ident = identify(Path("local"), "--workers", "0")
    assert remote["identification"]["scheduler"] == cluster.address
    assert remote["identification"]["workers"] is None
    assert len(remote_ident["history"]) == len(local_ident["history"]) == 3
    for a, b in zip(remote_ident["history"], local_ident["history"]):
        assert a["xi"] == b["xi"] and a["role"] == b["role"]
        assert a["E_M"] == pytest.approx(b["E_M"], rel=SAME)
    assert remote["xi_after"] == local["xi_after"]
    assert remote["after"]["E_M"] == pytest.approx(local["after"]["E_M"], rel=SAME)


def test_pipeline_file_scheduler_reaches_the_study_and_validate_stages(cluster, tmp_path, monkeypatch):
    from washlab.pipeline import chain

    build = tmp_path / "build"
    (build / "db").mkdir(parents=True)
    machine = build / "db" / "machine.toml"
    machine.write_bytes(PAPER_MACHINE.read_bytes())
    spec = eigen_spec(tmp_path / "suspension.toml", "[1.25]")
    log = tmp_path / "log"
    log.mkdir()
    monkeypatch.setattr(study_responses, "evaluate_point",
                        functools.partial(logging_calls, real=EVALUATE_POINT, log=str(log)))
    settings = {"workers": 0, "scheduler": cluster.address}   # [study] of the pipeline file
    chain._study_stage(machine, spec, build, settings, progress=False).run()
    summary = json.loads((build / "studies" / "suspension" / "eig.json").read_text())
    assert summary["scheduler"] == cluster.address and summary["points"] == 2
    assert on_cluster(log, cluster) == 2

    # [validate]: the identification gets the scheduler (its run on a cluster: the test above)
    (build / "recordings" / "machine").mkdir(parents=True)
    (build / "recordings" / "machine" / "run.mcap").touch()
    (build / "db" / "chain.json").write_text(json.dumps({"variant": "paper"}))
    seen = []
    monkeypatch.setattr(chain, "run_validate", lambda **kw: seen.append(kw) or {})
    chain._validate_stage(build, {"identify": True, "scheduler": cluster.address}, progress=False).run()
    assert [(kw["identify"], kw["scheduler"]) for kw in seen] == [(True, cluster.address)]


def kill_on_claim(marker: Path, stop: threading.Event, killed: list) -> None:
    """Kill the worker process that writes its id to `marker`, as soon as it does."""
    while not marker.exists():
        if stop.wait(POLL_S):
            return
    pid = int(marker.read_text())
    os.kill(pid, signal.SIGKILL)    # a `dask worker` process this test started
    killed.append(pid)


def test_a_worker_killed_in_the_middle_of_a_point_loses_nothing(tmp_path, monkeypatch):
    spec = eigen_spec(tmp_path / "spec.toml", "[0.8, 1.25, 1.5]")
    log, marker = tmp_path / "log", tmp_path / "claimed"
    log.mkdir()
    killed: list[int] = []
    stop = threading.Event()
    killer = threading.Thread(target=kill_on_claim, args=(marker, stop, killed), daemon=True)
    with dask_processes(tmp_path / "dask", n_workers=2) as cluster:
        monkeypatch.setattr(study_responses, "evaluate_point", functools.partial(
            holding, real=EVALUATE_POINT, marker=str(marker), log=str(log), hold_at=1))
        killer.start()
        try:
            s = run_study(spec, tmp_path / "out", scheduler=cluster.address, progress=False)
        finally:
            stop.set()
            killer.join()
    assert len(killed) == 1, cluster.log_text()
    keys = [key for key, _ in calls(log)]
    stored = load_results(tmp_path / "out" / "work")
    assert (s["points"], s["computed"], len(stored)) == (4, 4, 4)     # none lost
    table = pd.read_csv(s["table"])
    assert len(table) == 4 and table["key"].is_unique                  # none twice
    assert set(keys) == set(stored)
    assert keys.count(keys[0]) >= 2, "the killed point was not run again"   # it ran elsewhere
    assert not list((tmp_path / "out" / "work" / "points").glob(".*"))
    monkeypatch.setattr(study_responses, "evaluate_point", EVALUATE_POINT)
    local = run_study(spec, tmp_path / "local", workers=0, progress=False)
    pd.testing.assert_frame_equal(frequencies(s["table"]), frequencies(local["table"]),
                                  check_exact=False, rtol=SAME)


def test_an_unreachable_scheduler_is_bad_input(tmp_path):
    with socket.socket() as sock:        # a port nobody listens on
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    spec = eigen_spec(tmp_path / "spec.toml", "[1.25]")
    with dask.config.set({"distributed.comm.timeouts.connect": "2s"}):
        r = CliRunner().invoke(main, ["study", str(spec), "--out", str(tmp_path / "o"),
                                      "--scheduler", f"tcp://127.0.0.1:{port}"])
    assert r.exit_code == 2
    assert f"tcp://127.0.0.1:{port}" in r.output and "dask scheduler" in r.output
