"""The stage wrapper of pipeline/cli.py: exit codes, and stdout holding only the summary."""
import json

import click
import exudyn as exu
from click.testing import CliRunner

from washlab.pipeline.cli import EXIT_BAD_INPUT, EXIT_INTERNAL, emit, json_option, stage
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
