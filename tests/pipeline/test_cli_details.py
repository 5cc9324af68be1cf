"""The command line's details (issue 20): messages, refusals, defaults, units and help.

- a missing raw file is "no such file or folder", and a failed ingest or average leaves no
  new folder behind;
- with --json every command answers bad input with one JSON object on stdout, exit 2;
- `report --out` into a folder that is not there is refused, naming the folder;
- counts are refused below 1 where click parses them;
- `validate --max-sims` and `[validate] max_sims` of `washlab run` have one default;
- every option of every command has help text, and `washlab --help` uses no deprecated
  click API;
- the run's summary: the best model per component, one named line per validated run with
  units, the report as an absolute file:// link.
"""
from __future__ import annotations

import json
import subprocess
import sys
import tomllib
from pathlib import Path

import click
import pytest
from click.testing import CliRunner

from washlab.components.fitting.synthetic import BUSHING_CAMPAIGN, synthetic_cycles
from washlab.components.published import published
from washlab.pipeline.chain import plan_run
from washlab.pipeline.cli import main
from washlab.pipeline.commands.run import summary_text
from washlab.pipeline.stages.fit import run_fit
from washlab.pipeline.stages.validate import MAX_SIMS
from washlab.rigs.signals.cycles import Cycle, save_cycle

DATA = Path(__file__).resolve().parents[2] / "data"


def invoke(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


def test_a_missing_raw_path_is_no_such_file_and_leaves_no_folder(tmp_path):
    out = tmp_path / "new" / "recordings"
    r = invoke("ingest", tmp_path / "nosuch_dir", "--rig", "foot", "--out", out)
    assert r.exit_code == 2
    assert "nosuch_dir: cannot read: no such file or folder" in r.output
    assert "unknown raw format" not in r.output
    assert not (tmp_path / "new").exists()


def test_a_failed_average_leaves_no_folder_and_an_existing_one_stays(tmp_path):
    out = tmp_path / "new" / "cycles"
    r = invoke("average", tmp_path / "nosuch.mcap", "--out", out)
    assert r.exit_code == 2 and "nosuch.mcap: no such file or folder" in r.stderr
    assert not (tmp_path / "new").exists()
    kept = tmp_path / "kept"
    kept.mkdir()
    assert invoke("average", tmp_path / "nosuch.mcap", "--out", kept).exit_code == 2
    assert kept.is_dir()


# bad input of every kind of command that takes --json, and the word its message must hold
BAD_INPUT = [
    (["fit", "nosuch", "--component", "strut", "--out", "{tmp}/fits"], "nosuch"),
    (["loop", "{tmp}/nosuch.fit.json", "--out", "{tmp}"], "nosuch.fit.json"),
    (["eigen", "--machine", "{tmp}/nosuch.toml"], "nosuch.toml"),
    (["simulate", "--machine", "{tmp}/nosuch.toml", "--scenario", "x.toml", "--out", "{tmp}/s"],
     "nosuch.toml"),
    (["validate", "--machine", "{tmp}/nosuch.toml", "--recording", "r.mcap"], "nosuch.toml"),
    (["verify", "--machine", "{tmp}/nosuch.toml", "--scenario", "x.toml", "--out", "{tmp}/v"],
     "nosuch.toml"),
    (["report", "{tmp}", "--out", "{tmp}/nosuch_dir/r.html"], "nosuch_dir"),
    (["db", "show", "--record", "1", "--db", "{tmp}/nosuch.db"], "nosuch.db"),
    (["study", "{tmp}/nosuch.toml"], "nosuch.toml"),
    (["update", "{tmp}/nosuch.toml", "--machine", "x.toml"], "nosuch.toml"),
    (["run", "--data", "{tmp}/nosuch_data", "--out", "{tmp}/b"], "nosuch_data"),
    (["loop", "x.fit.json", "--out", "{tmp}", "--max-sims", "-3"], "--max-sims"),
]


@pytest.mark.parametrize("args, named", BAD_INPUT, ids=[" ".join(a[:2]) for a, _ in BAD_INPUT])
def test_json_commands_answer_bad_input_with_one_json_object(args, named, tmp_path):
    r = invoke(*[a.replace("{tmp}", str(tmp_path)) for a in args], "--json")
    assert r.exit_code == 2, r.output
    doc = json.loads(r.stdout)             # one object, nothing else on stdout
    assert doc["exit_status"] == 2 and doc["kind"] == "bad input" and named in doc["error"]
    assert named in r.stderr               # and the message for people, as without --json


def test_report_refuses_an_out_folder_that_is_not_there(tmp_path):
    target = tmp_path / "nosuch_dir" / "r.html"
    r = invoke("report", tmp_path, "--out", target)
    assert r.exit_code == 2 and str(tmp_path / "nosuch_dir") in r.stderr
    assert not target.parent.exists()


@pytest.mark.parametrize("option, value", [("--max-sims", "-3"), ("--max-sims", "0"),
                                           ("--max-effects", "0"), ("--end", "-1")])
def test_loop_refuses_counts_below_one_at_either_level(option, value, tmp_path):
    r = invoke("loop", tmp_path / "strut.fit.json", "--out", tmp_path, option, value)
    assert r.exit_code == 2 and option in r.output


def test_db_show_refuses_a_record_number_below_one(tmp_path):
    r = invoke("db", "show", "--record", "0", "--db", tmp_path / "p.db")
    assert r.exit_code == 2 and "--record" in r.output


def test_validate_max_sims_has_one_default_in_the_cli_the_run_and_the_pipeline_file(tmp_path):
    option = next(p for p in main.get_command(click.Context(main), "validate").params
                  if p.name == "max_sims")
    shipped = tomllib.loads((DATA / "pipeline.toml").read_text())["validate"]["max_sims"]
    (tmp_path / "raw" / "machine").mkdir(parents=True)
    (tmp_path / "raw" / "machine" / "run.tdms").write_bytes(b"")
    stages, _ = plan_run({"validate": {}}, tmp_path, tmp_path / "build", progress=False)
    planned = next(s for s in stages if s.name == "validate").params["max_sims"]
    assert option.default == planned == shipped == MAX_SIMS
    assert f"default {MAX_SIMS}" in (Path(__file__).resolve().parents[2] / "docs" /
                                     "validation.md").read_text()


def _commands(command: click.Command, path: tuple[str, ...]):
    yield path, command
    if isinstance(command, click.Group):
        ctx = click.Context(command)
        for name in command.list_commands(ctx):
            yield from _commands(command.get_command(ctx, name), path + (name,))


def test_every_option_of_every_command_has_help_text():
    missing = [f"washlab {' '.join(path)} {'/'.join(p.opts)}"
               for path, command in _commands(main, ())
               for p in command.params if isinstance(p, click.Option) and not (p.help or "").strip()]
    assert not missing, "options without help: " + ", ".join(missing)


def test_the_command_list_uses_no_deprecated_click_api():
    # in a fresh Python: click warns when the deprecated name is imported, at import time
    code = ("import sys, warnings; warnings.simplefilter('always', DeprecationWarning); "
            "from washlab.pipeline.cli import main; sys.argv = ['washlab', '--help']; main()")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and "simulate  Simulate a spin scenario" in r.stdout
    assert "click" not in r.stderr and "DeprecationWarning" not in r.stderr, r.stderr


def _bushing_fit(folder: Path) -> dict:
    """The fit stage's summary as `washlab run` keeps it, on synthetic bushing cycles."""
    cycles = []
    for kind in ("lower", "upper"):
        cond = [{"bushing_type": kind, "bushing_axis": a} for a in ("x'", "y'")]
        cycles += synthetic_cycles("bushing", "bushing", published("table_7", f"bushing_{kind}").params,
                                   BUSHING_CAMPAIGN, seed=3, conditions=cond, prefix=f"{kind}_")
    paths = []
    (folder / "cycles").mkdir()
    for c in cycles:
        f = 1.0 / (c.n * c.dt)
        phase = [i / c.n for i in range(c.n)]
        cyc = Cycle(c.name, "bushing", f, 0.5 * (c.z.max() - c.z.min()), phase,
                    [p / f for p in phase], c.z, c.force, 0 * c.z, 0 * c.z, 20,
                    dict(c.conditions), {"source": "test"})
        paths.append(save_cycle(cyc, folder / "cycles"))
    result = run_fit(paths, "bushing", "all", folder / "fits", plots=False, progress=False)
    return {k: result[k] for k in ("fit_file", "table", "best_model", "n_cycles")}


def test_the_run_summary_names_models_runs_and_units_and_links_the_report(tmp_path):
    fit = _bushing_fit(tmp_path)
    validated = [{"recording": f"build/recordings/machine/{name}.mcap", "variant": "fitted-1",
                  "before": {"E_D_mm": d, "E_F": 187.0, "E_M_mm": m}, "after": None}
                 for name, d, m in (("machine_01_validation", 3.52, 22.2),
                                    ("machine_02_turned", 3.79, 22.6))]
    summary = {"data": "data", "out": "build", "pipeline": "data/pipeline.toml",
               "stages": [{"stage": "fit:bushing", "skipped": False, "seconds": 0.7, "summary": fit},
                          {"stage": "validate", "skipped": False, "seconds": 9.6,
                           "summary": {"validated": validated}}],
               "left_out": [], "missing_stages": [], "report": "build/report.html",
               "failed_inputs": []}
    text = summary_text(summary)
    fit_line = next(line for line in text.splitlines() if "fit:bushing" in line)
    assert "lower: bushing (E_M " in fit_line and "upper: bushing (E_M " in fit_line
    assert "bushing_upper" not in fit_line            # an entry of the fit, not a model
    assert "    machine_01_validation: E_D 3.52 mm, E_F 187 N, E_M 22.2 mm" in text
    assert "    machine_02_turned: E_D 3.79 mm, E_F 187 N, E_M 22.6 mm" in text
    assert f"report: {(Path.cwd() / 'build' / 'report.html').as_uri()}" in text
