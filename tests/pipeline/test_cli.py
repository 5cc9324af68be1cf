"""pipeline/cli.py: the stage wrapper (exit codes, stdout holding only the summary) and a
`washlab --help` that lists every stage without importing any."""
import importlib
import json
import re
import subprocess
import sys

import click
import exudyn as exu
import pytest
from click.testing import CliRunner

from washlab.pipeline.cli import (EXIT_BAD_INPUT, EXIT_INTERNAL, STAGES, emit, json_option, main,
                                  stage)
from washlab.pipeline.errors import PipelineInputError


@click.command()
@click.option("--fail", type=click.Choice(["none", "input", "internal"]), default="none")
@json_option
@stage
def noisy(fail, as_json):
    """A stage whose body prints, as Exudyn's solver does (through Python's stdout)."""
    exu.Print("Warning: solver memory allocation grew")
    print("a stray print")
    if fail == "input":
        raise PipelineInputError("bad.toml: key 'x' missing")
    if fail == "internal":
        raise ZeroDivisionError("oops")
    emit({"value": 1.5}, as_json, lambda s: f"value {s['value']}")


def test_json_output_is_one_object_even_when_the_body_prints():
    r = CliRunner().invoke(noisy, ["--json"])
    assert r.exit_code == 0, r.output
    assert json.loads(r.stdout) == {"value": 1.5}
    assert "memory allocation" in r.stderr and "a stray print" in r.stderr


def test_text_summary_on_stdout_and_prints_on_stderr():
    r = CliRunner().invoke(noisy, [])
    assert r.stdout == "value 1.5\n"
    assert "a stray print" in r.stderr


def test_exit_codes_and_messages():
    bad = CliRunner().invoke(noisy, ["--fail", "input"])
    assert bad.exit_code == EXIT_BAD_INPUT and "bad.toml: key 'x' missing" in bad.stderr
    assert bad.stdout == ""
    internal = CliRunner().invoke(noisy, ["--fail", "internal"])
    assert internal.exit_code == EXIT_INTERNAL
    assert "ZeroDivisionError" in internal.stderr and internal.stdout == ""


# run as the `washlab` script does; the modules imported go to stderr as one JSON list
_HELP_IN_A_FRESH_PYTHON = """
import json, sys
from washlab.pipeline.cli import main
sys.argv = ["washlab", "--help"]
try:
    main()
except SystemExit as exc:
    code = exc.code
print(json.dumps(sorted(sys.modules)), file=sys.stderr)
sys.exit(code)
"""


def test_help_imports_no_stage_module():
    r = subprocess.run([sys.executable, "-c", _HELP_IN_A_FRESH_PYTHON], capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    modules = json.loads(r.stderr.strip().splitlines()[-1])
    heavy = [m for m in modules
             if m.split(".")[0] in ("exudyn", "matplotlib")
             or m.startswith(("washlab.machine", "washlab.components", "washlab.pipeline.commands."))]
    assert heavy == []
    for name, entry in STAGES.items():   # and still lists every stage with its summary
        assert re.search(rf"^  {name} +{re.escape(entry.summary[:30])}", r.stdout, re.M), name


def test_help_data_flow_line_names_every_stage():
    r = CliRunner().invoke(main, ["--help"])
    assert r.exit_code == 0, r.output
    flow = re.search(r"Stages follow the data flow:.*?\n\n", r.output, re.S)
    assert flow is not None, r.output
    missing = [name for name in STAGES if not re.search(rf"\b{name}\b", flow.group(0))]
    assert missing == []


@pytest.mark.parametrize("name", list(STAGES))
def test_summary_kept_beside_stages_starts_the_commands_own_help(name):
    module, attr = STAGES[name].target.split(":")
    command = getattr(importlib.import_module(module), attr)
    assert " ".join(command.help.split()).startswith(STAGES[name].summary)
