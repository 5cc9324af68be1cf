"""The run orchestrator: skip unchanged stages, rerun changed ones, keep a manifest."""
import hashlib
import json

import pytest

from washlab.pipeline.orchestrator import (StageSpec, code_hash, load_manifest, package_folder,
                                           run_stages)


def _copy_stage(src, dst, calls, params=None):
    def run():
        calls.append(dst.name)
        dst.write_text(src.read_text().upper())
        return {"chars": len(src.read_text())}

    return StageSpec("upper", run, inputs=[src], params=params or {"mode": "upper"},
                     outputs=[dst], code=("pipeline",))


def _files(tmp_path, text):
    """The copy stage's input (holding `text`), its output and the manifest."""
    src = tmp_path / "in.txt"
    src.write_text(text)
    return src, tmp_path / "out.txt", tmp_path / "manifest.json"


def test_unchanged_stage_is_skipped_and_changed_input_reruns(tmp_path):
    src, dst, manifest = _files(tmp_path, "abc")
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
    src, dst, manifest = _files(tmp_path, "x")
    calls = []
    run_stages([_copy_stage(src, dst, calls)], manifest)
    run_stages([_copy_stage(src, dst, calls, params={"mode": "other"})], manifest)
    run_stages([_copy_stage(src, dst, calls, params={"mode": "other"})], manifest, force=True)
    assert len(calls) == 3


def test_tampered_output_reruns_the_stage(tmp_path):
    src, dst, manifest = _files(tmp_path, "x")
    calls = []
    run_stages([_copy_stage(src, dst, calls)], manifest)
    dst.write_text("tampered")
    result = run_stages([_copy_stage(src, dst, calls)], manifest)
    assert not result[0].skipped and dst.read_text() == "X"


def test_manifest_records_hashes_params_versions_and_timings(tmp_path):
    src, dst, manifest = _files(tmp_path, "hello")
    run_stages([_copy_stage(src, dst, [])], manifest, seeds={"lab": 7})
    data = json.loads(manifest.read_text())
    entry = data["stages"]["upper"]
    import hashlib
    assert entry["inputs"][str(src)] == hashlib.sha256(b"hello").hexdigest()
    assert entry["outputs"][str(dst)] == hashlib.sha256(b"HELLO").hexdigest()
    assert entry["params"] == {"mode": "upper"} and entry["seconds"] >= 0
    assert data["seeds"] == {"lab": 7} and "numpy" in data["versions"]


def test_failed_stage_keeps_the_finished_ones_in_the_manifest(tmp_path):
    src, dst, manifest = _files(tmp_path, "x")

    def boom():
        raise RuntimeError("stage failed")

    stages = [_copy_stage(src, dst, []), StageSpec("boom", boom, inputs=[dst], code=("pipeline",))]
    with pytest.raises(RuntimeError):
        run_stages(stages, manifest)
    assert "upper" in load_manifest(manifest)["stages"]
    assert "boom" not in load_manifest(manifest)["stages"]


def test_code_hash_reads_the_package_where_python_imports_it_from(tmp_path, monkeypatch):
    # a package outside the checkout, as an installed wheel's would be: the hash covers its
    # files named relative to the package, so a checkout and a wheel of the same source agree
    package = tmp_path / "washlab" / "hashprobe"
    (package / "sub").mkdir(parents=True)
    (package / "__init__.py").write_text("")
    (package / "sub" / "__init__.py").write_text("x = 1\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    assert package_folder("hashprobe") == package
    expected = hashlib.sha256()
    for name, text in (("hashprobe/__init__.py", b""), ("hashprobe/sub/__init__.py", b"x = 1\n")):
        expected.update(name.encode())
        expected.update(text)
    assert code_hash(["hashprobe"]) == expected.hexdigest()
    (package / "sub" / "__init__.py").write_text("x = 2\n")
    assert code_hash(["hashprobe"]) != expected.hexdigest()
    with pytest.raises(ValueError, match="washlab.nosuchpackage"):
        code_hash(["nosuchpackage"])
