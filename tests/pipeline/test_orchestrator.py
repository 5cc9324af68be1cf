"""The run orchestrator: skip unchanged stages, rerun changed ones, keep a manifest."""
import hashlib
import json
import time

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


def _db_chain(tmp_path, calls):
    """"make" writes a database, "add" reads it and adds to it (as validate and the machine
    loop add to params.db), "read" reads it, "other" reads none of it."""
    db, made = tmp_path / "params.db", tmp_path / "made.txt"
    (tmp_path / "in.txt").write_text("x")

    def make():
        calls.append("make")
        db.write_text(f"created at {time.time_ns()}\n")     # another file each time
        made.write_text("made")
        return {}

    def add():
        calls.append("add")
        db.write_text(db.read_text() + "a variant\n")
        (tmp_path / "added.txt").write_text("added")
        return {}

    def read():
        calls.append("read")
        (tmp_path / "read.txt").write_text(db.read_text().upper())
        return {}

    def other():
        calls.append("other")
        (tmp_path / "other.txt").write_text("other")
        return {}

    return [StageSpec("make", make, inputs=[tmp_path / "in.txt"], outputs=[made, db], code=("pipeline",)),
            StageSpec("add", add, inputs=[db], outputs=[tmp_path / "added.txt", db], code=("pipeline",)),
            StageSpec("read", read, inputs=[db], outputs=[tmp_path / "read.txt"], code=("pipeline",)),
            StageSpec("other", other, inputs=[made], outputs=[tmp_path / "other.txt"],
                      code=("pipeline",))]


def test_a_removed_or_changed_output_reruns_its_stage_and_what_reads_it(tmp_path):
    calls, manifest = [], tmp_path / "manifest.json"
    run_stages(_db_chain(tmp_path, calls), manifest)
    assert calls == ["make", "add", "read", "other"]
    again = run_stages(_db_chain(tmp_path, calls), manifest)    # "add" changed the db: no rerun
    assert all(r.skipped for r in again) and len(calls) == 4
    for damage in ((tmp_path / "params.db").unlink,
                   lambda: (tmp_path / "params.db").write_text("damaged")):
        damage()
        del calls[:]
        results = run_stages(_db_chain(tmp_path, calls), manifest)
        assert calls == ["make", "add", "read"]                 # "other" reads only made.txt
        assert [r.skipped for r in results] == [False, False, False, True]
        assert (tmp_path / "params.db").read_text().endswith("a variant\n")
        assert all(r.skipped for r in run_stages(_db_chain(tmp_path, calls), manifest))


@pytest.mark.parametrize("text", ["[]", '{"stages": []}', '"x"', '{"stages": {"upper": 3}}',
                                  '{"stages": {"upper": {"key": "k", "outputs": ["a"]}}}'])
def test_a_manifest_of_the_wrong_shape_is_no_cache_with_a_warning(tmp_path, text):
    src, dst, manifest = _files(tmp_path, "x")
    manifest.write_text(text)
    calls = []
    with pytest.warns(UserWarning, match="manifest.json: not a run manifest"):
        result = run_stages([_copy_stage(src, dst, calls)], manifest)
    assert not result[0].skipped and calls == ["out.txt"]
    assert run_stages([_copy_stage(src, dst, calls)], manifest)[0].skipped


def test_the_run_hashes_params_db_for_every_stage_that_reads_or_writes_it(tmp_path):
    from washlab.pipeline.chain import plan_run
    from washlab.data import shipped

    settings = {"ingest": {"rigs": ["strut", "machine"]}}
    stages = {s.name: s for s in plan_run(settings, shipped("."), tmp_path, progress=False)[0]}
    db = tmp_path / "params.db"
    assert db in stages["db"].outputs
    for name in ("validate", "loop:machine"):
        assert db in stages[name].inputs and db in stages[name].outputs
    assert db in stages["report"].inputs
