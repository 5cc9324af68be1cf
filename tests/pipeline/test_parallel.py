"""Stages at once (--jobs 2): the same manifest and outputs as one after the other, the
shared file's users one at a time, a worker's failure named and nothing left half-written."""
import json
import os
import time

import pytest
from click.testing import CliRunner

from washlab.pipeline.cli import main
from washlab.pipeline.errors import PipelineInputError
from washlab.pipeline.orchestrator import StageSpec, run_stages
from washlab.rigs.fileio import write_text_atomic


def _log(folder, text):
    with open(folder / "log.txt", "a") as fh:      # O_APPEND: one line per write from any process
        fh.write(f"{text} {os.getpid()}\n")


def _step(folder, name, reads, writes, append_to=None):
    """A stage that logs its start and end, and writes each of `writes` as the upper-cased
    text of what it reads (appending its name to `append_to`, a file shared by several)."""
    def run():
        _log(folder, f"start {name}")
        text = "".join((folder / r).read_text() for r in reads if (folder / r).is_file())
        time.sleep(0.05)
        for w in writes:
            write_text_atomic(folder / w, (text.upper() + name) if w != append_to else
                              ((folder / w).read_text() if (folder / w).is_file() else "") + name + "\n")
        _log(folder, f"end {name}")
        return {"stage": name, "chars": len(text)}

    return StageSpec(name, run, inputs=[folder / "in.txt", *[folder / r for r in reads]],
                     outputs=[folder / w for w in writes], code=("pipeline",))


def _chain(folder):
    """Two independent chains, and a shared database three stages write and one reads."""
    return [_step(folder, "a", [], ["a.txt"]),
            _step(folder, "b", ["a.txt"], ["b.txt"]),
            _step(folder, "x", [], ["x.txt"]),
            _step(folder, "y", ["x.txt"], ["y.txt"]),
            _step(folder, "make_db", ["b.txt"], ["shared.db"], "shared.db"),
            _step(folder, "add_db", ["shared.db"], ["shared.db", "added.txt"], "shared.db"),
            _step(folder, "z", ["y.txt"], ["z.txt"]),
            _step(folder, "add_db_2", ["shared.db"], ["shared.db"], "shared.db"),
            _step(folder, "read_db", ["shared.db", "z.txt"], ["read.txt"])]


def _run(folder, jobs):
    folder.mkdir()
    (folder / "in.txt").write_text("in")
    return run_stages(_chain(folder), folder / "manifest.json", jobs=jobs)


def _outputs(folder):
    return {p.name: p.read_text() for p in sorted(folder.glob("*.txt")) if p.name != "log.txt"} | \
        {"shared.db": (folder / "shared.db").read_text()}


def test_two_jobs_give_the_manifest_and_outputs_of_one(tmp_path):
    one, two = _run(tmp_path / "one", 1), _run(tmp_path / "two", 2)
    assert [r.name for r in two] == [r.name for r in one] and not any(r.skipped for r in two)
    assert [r.summary for r in two] == [r.summary for r in one]
    assert _outputs(tmp_path / "two") == _outputs(tmp_path / "one")
    assert (tmp_path / "two" / "shared.db").read_text() == "make_db\nadd_db\nadd_db_2\n"
    m1, m2 = (json.loads((tmp_path / f / "manifest.json").read_text()) for f in ("one", "two"))
    assert list(m2["stages"]) == list(m1["stages"]) == [s.name for s in _chain(tmp_path)]
    for name, entry in m2["stages"].items():
        assert entry["summary"] == m1["stages"][name]["summary"]
        assert {os.path.basename(p): h for p, h in entry["outputs"].items()} == \
            {os.path.basename(p): h for p, h in m1["stages"][name]["outputs"].items()}
    # the stages one after the other ran in this process; with two jobs each in its own
    pids = {line.split()[2] for line in (tmp_path / "two" / "log.txt").read_text().splitlines()}
    assert str(os.getpid()) not in pids and len(pids) == len(_chain(tmp_path))
    # unchanged: a second run with two jobs skips them all
    again = run_stages(_chain(tmp_path / "two"), tmp_path / "two" / "manifest.json", jobs=2)
    assert all(r.skipped for r in again)


def test_the_shared_files_users_never_overlap_and_wait_for_their_writers(tmp_path):
    _run(tmp_path / "two", 2)
    events = [line.split()[:2] for line in (tmp_path / "two" / "log.txt").read_text().splitlines()]
    at = {(kind, name): i for i, (kind, name) in enumerate(events)}
    users = ["make_db", "add_db", "add_db_2", "read_db"]
    for earlier, later in zip(users, users[1:]):
        assert at[("end", earlier)] < at[("start", later)]
    for writer, reader in (("a", "b"), ("b", "make_db"), ("x", "y"), ("y", "z"), ("z", "read_db")):
        assert at[("end", writer)] < at[("start", reader)]


def test_a_failing_stage_in_a_worker_raises_its_error_named_and_leaves_no_temporary(tmp_path):
    folder = tmp_path / "run"
    folder.mkdir()
    (folder / "in.txt").write_text("in")

    def boom():
        (folder / "half.txt").write_text("")     # what a stage wrote before failing stays its own
        raise PipelineInputError(f"{folder / 'in.txt'}: not a recording")

    stages = _chain(folder)[:4] + [StageSpec("boom", boom, inputs=[folder / "b.txt"],
                                             outputs=[folder / "boom.txt"], code=("pipeline",)),
                                   _step(folder, "after", ["boom.txt"], ["after.txt"])]
    with pytest.raises(PipelineInputError, match=r"stage boom: .*in.txt: not a recording"):
        run_stages(stages, folder / "manifest.json", jobs=2)
    manifest = json.loads((folder / "manifest.json").read_text())
    assert set(manifest["stages"]) == {"a", "b", "x", "y"}     # the others finished and are recorded
    assert not (folder / "after.txt").exists()
    assert not [p for p in folder.iterdir() if p.name.endswith(".tmp")]


def test_a_summary_that_does_not_pickle_fails_with_a_message(tmp_path):
    stages = [StageSpec("lambda", lambda: {"f": lambda: 0}, outputs=[], code=("pipeline",))]
    with pytest.raises(TypeError, match="stage lambda: the summary it returned does not pickle"):
        run_stages(stages, tmp_path / "manifest.json", jobs=2)


def test_washlab_run_names_the_failed_stage_with_exit_2(tmp_path, monkeypatch):
    import washlab.pipeline.run_all as run_all

    (tmp_path / "data" / "raw").mkdir(parents=True)
    (tmp_path / "data" / "pipeline.toml").write_text("[run]\njobs = 2\n")
    (tmp_path / "data" / "in.txt").write_text("in")

    def plan(settings, data_dir, out_dir, progress=True):
        def boom():
            raise PipelineInputError("fit.json: no models")
        return _chain(out_dir)[:2] + [StageSpec("fit:boom", boom, inputs=[out_dir / "a.txt"],
                                                code=("pipeline",))], []

    out = tmp_path / "out"
    out.mkdir()
    (out / "in.txt").write_text("in")
    monkeypatch.setattr(run_all, "plan_run", plan)
    result = CliRunner().invoke(main, ["run", "--data", str(tmp_path / "data"), "--out", str(out), "--json"])
    assert result.exit_code == 2, result.output
    assert json.loads(result.stdout)["error"] == "stage fit:boom: fit.json: no models"
    assert "stage fit:boom: fit.json: no models" in result.stderr
    assert not [p for p in out.rglob("*") if p.name.endswith(".tmp")]


@pytest.mark.parametrize("jobs", ["0", "two"])
def test_a_bad_jobs_setting_is_refused(tmp_path, jobs):
    (tmp_path / "raw").mkdir()
    (tmp_path / "pipeline.toml").write_text(f"[run]\njobs = {jobs if jobs != 'two' else repr(jobs)}\n")
    result = CliRunner().invoke(main, ["run", "--data", str(tmp_path), "--out", str(tmp_path / "out")])
    assert result.exit_code == 2 and "[run] jobs must be a whole number of at least 1" in result.output
    result = CliRunner().invoke(main, ["run", "--data", str(tmp_path), "--jobs", "0"])
    assert result.exit_code == 2


def test_a_workers_output_comes_as_whole_lines_named_by_its_stage_and_bars_are_dropped():
    import io
    from washlab.pipeline.parallel import StageLines

    out = io.StringIO()
    lines = StageLines(out, "fit:strut")
    lines.write("fit  10%|#  |\rfit  50%|##  |\r")       # a bar redrawn, then cleared
    lines.write("\r          \rwarning: a model did not")
    lines.write(" converge\nsecond")
    assert out.getvalue() == "[fit:strut] warning: a model did not converge\n"
    lines.close()
    assert out.getvalue().endswith("[fit:strut] second\n")


def test_an_error_without_a_message_argument_still_names_the_stage(tmp_path):
    def broken():
        raise OSError(2, "No such file or directory")

    with pytest.raises(RuntimeError, match=r"stage broken: (FileNotFoundError|OSError): .*No such file"):
        run_stages([StageSpec("broken", broken, code=("pipeline",))], tmp_path / "manifest.json", jobs=2)
