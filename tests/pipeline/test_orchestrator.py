"""The run orchestrator: skip unchanged stages, rerun changed ones, keep a manifest."""
import json

import pytest

from washlab.pipeline.orchestrator import StageSpec, load_manifest, run_stages


def _copy_stage(src, dst, calls, params=None):
    def run():
        calls.append(dst.name)
        dst.write_text(src.read_text().upper())
        return {"chars": len(src.read_text())}

    return StageSpec("upper", run, inputs=[src], params=params or {"mode": "upper"},
                     outputs=[dst], code=("pipeline",))


def test_unchanged_stage_is_skipped_and_changed_input_reruns(tmp_path):
    src, dst, manifest = tmp_path / "in.txt", tmp_path / "out.txt", tmp_path / "manifest.json"
    src.write_text("abc")
    calls = []
    first = run_stages([_copy_stage(src, dst, calls)], manifest)
    second = run_stages([_copy_stage(src, dst, calls)], manifest)
    assert [r.skipped for r in first + second] == [False, True]
    assert second[0].summary == {"chars": 3}
    src.write_text("abcd")
    third = run_stages([_copy_stage(src, dst, calls)], manifest)
    assert not third[0].skipped and dst.read_text() == "ABCD"
    assert len(calls) == 2


def test_parameter_change_and_force_rerun(tmp_path):
    src, dst, manifest = tmp_path / "in.txt", tmp_path / "out.txt", tmp_path / "m.json"
    src.write_text("x")
    calls = []
    run_stages([_copy_stage(src, dst, calls)], manifest)
    run_stages([_copy_stage(src, dst, calls, params={"mode": "other"})], manifest)
    run_stages([_copy_stage(src, dst, calls, params={"mode": "other"})], manifest, force=True)
    assert len(calls) == 3


def test_tampered_output_reruns_the_stage(tmp_path):
    src, dst, manifest = tmp_path / "in.txt", tmp_path / "out.txt", tmp_path / "m.json"
    src.write_text("x")
    calls = []
    run_stages([_copy_stage(src, dst, calls)], manifest)
    dst.write_text("tampered")
    result = run_stages([_copy_stage(src, dst, calls)], manifest)
    assert not result[0].skipped and dst.read_text() == "X"


def test_manifest_records_hashes_params_versions_and_timings(tmp_path):
    src, dst, manifest = tmp_path / "in.txt", tmp_path / "out.txt", tmp_path / "m.json"
    src.write_text("hello")
    run_stages([_copy_stage(src, dst, [])], manifest, seeds={"lab": 7})
    data = json.loads(manifest.read_text())
    entry = data["stages"]["upper"]
    import hashlib
    assert entry["inputs"][str(src)] == hashlib.sha256(b"hello").hexdigest()
    assert entry["outputs"][str(dst)] == hashlib.sha256(b"HELLO").hexdigest()
    assert entry["params"] == {"mode": "upper"} and entry["seconds"] >= 0
    assert data["seeds"] == {"lab": 7} and "numpy" in data["versions"]


def test_failed_stage_keeps_the_finished_ones_in_the_manifest(tmp_path):
    src, dst, manifest = tmp_path / "in.txt", tmp_path / "out.txt", tmp_path / "m.json"
    src.write_text("x")

    def boom():
        raise RuntimeError("stage failed")

    stages = [_copy_stage(src, dst, []), StageSpec("boom", boom, inputs=[dst], code=("pipeline",))]
    with pytest.raises(RuntimeError):
        run_stages(stages, manifest)
    assert "upper" in load_manifest(manifest)["stages"]
    assert "boom" not in load_manifest(manifest)["stages"]
