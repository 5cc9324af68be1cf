"""washlab run's study stage with a relative build folder (the default, `--out build`):
the run's machine file is found where the run put it, not beside the study spec."""
import shutil
from pathlib import Path

from washlab.pipeline.chain import _study_stage

DATA = Path(__file__).resolve().parents[2] / "data"

SPEC = """
[study]
name = "relative_build"
design = "one_at_a_time"

[base]
machine = "../machines/paper.toml"

[[parameters]]
label = "top spring k_t"
target = "top_spring_*.k_t"
factors = [2.0]

[responses]
eigenfrequencies = true
modes = [1, 2]
"""


def test_study_stage_finds_the_run_machine_under_a_relative_build_folder(tmp_path, monkeypatch):
    specs = tmp_path / "data" / "studies"
    specs.mkdir(parents=True)
    (specs / "relative_build.toml").write_text(SPEC)
    monkeypatch.chdir(tmp_path)
    machine = Path("build") / "db" / "machine.toml"          # relative, as washlab run makes it
    machine.parent.mkdir(parents=True)
    shutil.copy(DATA / "machines" / "paper.toml", machine)
    stage = _study_stage(machine, specs / "relative_build.toml", Path("build"), {"workers": 0},
                         False)
    result = stage.run()
    assert result["points"] == 2 and result["computed"] == 2
    assert (tmp_path / "build" / "studies" / "relative_build").is_dir()
    assert not (specs / "build").exists()
