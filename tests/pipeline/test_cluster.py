"""Resumable Dask map: interrupted sweeps continue, nothing recomputed, nothing lost."""
import json
import os
import signal
import subprocess
import sys
import textwrap
import uuid
from pathlib import Path

import cloudpickle
import pytest

from washlab.pipeline.cluster import (dask_client, load_results, point_key, resumable_map,
                                      write_point_json)
from washlab.pipeline.errors import PipelineInputError

cloudpickle.register_pickle_by_value(sys.modules[__name__])  # workers cannot import tests


def square(point, *, log_dir, fail_on=None):
    """Logs each call as its own file, so calls are counted across processes."""
    Path(log_dir, f"{point_key(point)}-{uuid.uuid4().hex}").touch()
    if fail_on is not None and point["x"] in fail_on:
        raise RuntimeError(f"planned failure at x={point['x']}")
    return {"y": point["x"] ** 2}


def calls(log_dir):
    names = [p.name.split("-")[0] for p in Path(log_dir).iterdir()]
    return {k: names.count(k) for k in set(names)}


POINTS = [{"x": float(x)} for x in range(8)]


def test_in_process_map_interrupted_then_resumed(tmp_path):
    import functools

    log = tmp_path / "log"
    log.mkdir()
    fn = functools.partial(square, log_dir=str(log), fail_on={5.0})
    with pytest.raises(RuntimeError, match="x=5"):
        resumable_map(fn, POINTS, tmp_path / "out", workers=0, progress=False)
    assert {r["point"]["x"] for r in load_results(tmp_path / "out").values()} == {0, 1, 2, 3, 4}
    records = resumable_map(functools.partial(square, log_dir=str(log)), POINTS, tmp_path / "out",
                            workers=0, progress=False)
    assert [r["result"]["y"] for r in records] == [x * x for x in range(8)]
    counts = calls(log)
    assert all(counts[point_key(p)] == 1 for p in POINTS[:5])  # finished points: once
    assert counts[point_key(POINTS[5])] == 2  # the failed one is done again
    assert all(counts[point_key(p)] == 1 for p in POINTS[6:])
    assert not list((tmp_path / "out" / "points").glob(".*"))  # no temporary files left


def test_dask_two_workers_failure_then_resume(tmp_path):
    import functools

    log = tmp_path / "log"
    log.mkdir()
    with dask_client(workers=2) as client:
        assert len(client.scheduler_info()["workers"]) == 2
        with pytest.raises(RuntimeError, match="x=3"):
            resumable_map(functools.partial(square, log_dir=str(log), fail_on={3.0}), POINTS,
                          tmp_path / "out", client=client, progress=False)
        before = load_results(tmp_path / "out")
        assert point_key(POINTS[3]) not in before
        records = resumable_map(functools.partial(square, log_dir=str(log)), POINTS,
                                tmp_path / "out", client=client, progress=False)
    assert [r["result"]["y"] for r in records] == [x * x for x in range(8)]
    counts = calls(log)
    for key in before:  # stored before the failure: never computed again
        assert counts[key] == 1
    assert len(load_results(tmp_path / "out")) == len(POINTS)


def test_killed_process_resumes_without_recomputing(tmp_path):
    """A run killed in the middle of its fourth point keeps the three before it; started
    again it computes only the other five. The fourth call says so on stdout and waits to be
    killed, so what is stored at the kill does not depend on how fast anything runs."""
    out, log = tmp_path / "out", tmp_path / "log"
    log.mkdir()
    script = tmp_path / "run.py"
    script.write_text(textwrap.dedent(f"""
        import sys, uuid
        from pathlib import Path
        from washlab.pipeline.cluster import point_key, resumable_map
        hold_at, count = int(sys.argv[1]), []
        def slow(point):
            Path({str(log)!r}, point_key(point) + "-" + uuid.uuid4().hex).touch()
            count.append(point)
            if len(count) == hold_at:
                print("holding", flush=True)
                sys.stdin.readline()            # never answered: killed here
            return {{"y": point["x"] ** 2}}
        resumable_map(slow, [{{"x": float(x)}} for x in range(8)], {str(out)!r}, workers=0,
                      progress=False)
    """))
    proc = subprocess.Popen([sys.executable, str(script), "4"], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline() == "holding\n"    # the event: blocks until it comes
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    finished = set(load_results(out))
    assert finished == {point_key(p) for p in POINTS[:3]}
    subprocess.run([sys.executable, str(script), "0"], check=True, stdin=subprocess.DEVNULL)
    counts = calls(log)
    assert all(counts[k] == 1 for k in finished)
    assert counts[point_key(POINTS[3])] == 2                  # the killed one, once more
    assert len(load_results(out)) == len(POINTS)
    assert not list((out / "points").glob(".*"))            # no temporary file left


def test_point_key_is_order_free_and_rejects_non_json():
    assert point_key({"a": 1, "b": 2.5}) == point_key({"b": 2.5, "a": 1})
    assert point_key({"a": 1}) != point_key({"a": 2})
    with pytest.raises(PipelineInputError):
        point_key({"a": float("nan")})


def test_unreadable_result_file_is_named(tmp_path):
    (tmp_path / "points").mkdir()
    bad = tmp_path / "points" / "0123.json"
    bad.write_text("{not json")
    with pytest.raises(PipelineInputError, match="0123.json"):
        load_results(tmp_path)


def test_duplicate_points_rejected(tmp_path):
    with pytest.raises(PipelineInputError, match="distinct"):
        resumable_map(lambda p: p, [{"x": 1}, {"x": 1}], tmp_path, workers=0, progress=False)


def test_atomic_write_replaces_whole_file(tmp_path):
    path = tmp_path / "r.json"
    write_point_json(path, {"a": 1})
    write_point_json(path, {"a": 2})
    assert json.loads(path.read_text()) == {"a": 2}
    assert os.listdir(tmp_path) == ["r.json"]
