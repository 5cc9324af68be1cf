"""Which stage of a run waits for which: the graph from the stages' declared files."""
from pathlib import Path

from washlab.data import shipped
from washlab.pipeline.chain import load_settings, plan_run
from washlab.pipeline.orchestrator import StageSpec
from washlab.pipeline.stage_graph import Matching, dependencies


def _stage(name, inputs=(), outputs=()):
    return StageSpec(name, dict, inputs=list(inputs), outputs=outputs if callable(outputs) else list(outputs))


def _near(a: Path, b: Path) -> bool:
    return a == b or a in b.parents or b in a.parents


def _writes(spec, path: Path) -> bool:
    """The stage, as plan_run declares it, writes `path`, a file inside it or a folder holding it."""
    if isinstance(spec.outputs, Matching):
        made = [spec.outputs.folder / name for name in ("strut.fit.json", "foot.fit.json", "bushing.fit.json",
                                                        "component_strut.json", "component_foot.json")]
        return any(_near(m, path) and m.match(spec.outputs.pattern) for m in made) or \
            spec.outputs.folder in path.parents and path.relative_to(spec.outputs.folder).match(spec.outputs.pattern)
    return any(_near(Path(o), path) for o in spec.outputs)


def _reads(spec, path: Path) -> bool:
    return any(_near(Path(i), path) for i in spec.inputs)


def test_the_shipped_plan_waits_for_every_writer_and_serialises_params_db(tmp_path):
    stages, _ = plan_run(load_settings(shipped("pipeline.toml")), shipped("."), tmp_path, progress=False)
    waits = dependencies(stages)
    names = [s.name for s in stages]

    def after(later, earlier):
        return names.index(earlier) in waits[names.index(later)]

    # every stage waits for each earlier stage that writes a file it reads
    for j, spec in enumerate(stages):
        for path in map(Path, spec.inputs):
            for i in range(j):
                if _writes(stages[i], path):
                    assert i in waits[j], (names[j], names[i], path)
    # params.db: its writers and readers one at a time, in plan order
    db = tmp_path / "params.db"
    touching = [i for i, s in enumerate(stages) if _reads(s, db) or _writes(s, db)]
    assert [names[i] for i in touching] == ["db", "validate", "loop:machine", "report"]
    for a, b in zip(touching, touching[1:]):
        assert a in waits[b]
    # ... and the chains that share nothing are free to run side by side
    assert not after("average:strut", "fit:foot") and not after("fit:strut", "fit:foot")
    assert not after("loop:strut", "db") and not after("eigen", "validate")
    assert not after("simulate:validation", "verify") and not after("loop:machine", "loop:strut")
    assert after("db", "fit:strut") and after("loop:strut", "fit:strut") and after("report", "loop:strut")


def test_matching_outputs_overlap_only_the_entries_they_name(tmp_path):
    fits = tmp_path / "fits"
    stages = [_stage("fit:strut", [tmp_path / "c"], Matching(fits, "strut.*")),
              _stage("fit:foot", [tmp_path / "d"], Matching(fits, "foot.*")),
              _stage("db", [fits / "strut.fit.json"], [tmp_path / "params.db"]),
              _stage("report", [fits], [tmp_path / "report.html"]),
              _stage("loop:strut", [fits / "strut.fit.json"], Matching(tmp_path / "loop", "*strut*")),
              _stage("loop:foot", [fits / "foot.fit.json"], Matching(tmp_path / "loop", "*foot*"))]
    waits = dependencies(stages)
    assert waits[1] == set()                 # strut.* and foot.* name no common file
    assert waits[2] == {0}                   # db reads strut.fit.json only
    assert waits[3] == {0, 1}                # the folder holds both
    assert waits[4] == {0}
    assert waits[5] == {1, 4}                # *strut* and *foot* could both match "strut_foot"


def test_a_stage_whose_outputs_are_unknown_waits_for_all_and_all_wait_for_it(tmp_path):
    stages = [_stage("a", [], [tmp_path / "a"]), _stage("b", [], lambda: [tmp_path / "b"]),
              _stage("c", [], [tmp_path / "c"])]
    assert dependencies(stages) == [set(), {0}, {1}]


def test_reads_of_a_file_wait_for_its_writer_and_a_later_writer_waits_for_them(tmp_path):
    shared = tmp_path / "shared.db"
    stages = [_stage("read1", [shared], [tmp_path / "r1"]), _stage("read2", [shared], [tmp_path / "r2"]),
              _stage("write", [], [shared]), _stage("read3", [shared], [tmp_path / "r3"])]
    # two readers side by side; the writer after both (it would change what they read)
    assert dependencies(stages) == [set(), set(), {0, 1}, {2}]
