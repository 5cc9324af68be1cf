"""The `washlab` command: a click group whose stages are loaded on first use.

Each stage lives in its own module (`washlab.pipeline.cmd_<stage>`) so that `washlab
--help` stays fast (Exudyn is imported only by the stages that need it) and a stage that
has not been built yet is simply absent. Commands parse options, call a stage function
and print its summary; they hold no numerics.

Exit status: 0 on success, 2 on bad input (a file, option or record washlab cannot
accept), 1 on an internal error.
"""
from __future__ import annotations

import contextlib
import functools
import importlib
import importlib.util
import json
import sys
import traceback
from collections.abc import Callable
from typing import Any

import click
from washlab.rigs.fileio import json_default

# stage name -> "module:attribute" of its click command, in the order of the data flow
STAGES: dict[str, str] = {
    "ingest": "washlab.pipeline.commands.ingest:ingest",
    "average": "washlab.pipeline.commands.average:average",
    "fit": "washlab.pipeline.commands.fit:fit",
    "db": "washlab.pipeline.commands.db:db",
    "simulate": "washlab.pipeline.commands.simulate:simulate",
    "eigen": "washlab.pipeline.commands.eigen:eigen",
    "verify": "washlab.pipeline.commands.eigen:verify",
    "validate": "washlab.pipeline.commands.validate:validate",
    "report": "washlab.pipeline.commands.report:report",
    "loop": "washlab.pipeline.commands.loop:loop",
    "study": "washlab.pipeline.commands.study:study",
    "lab": "washlab.pipeline.commands.lab:lab",
    "run": "washlab.pipeline.commands.run:run",
}

EXIT_OK, EXIT_INTERNAL, EXIT_BAD_INPUT = 0, 1, 2


def input_errors() -> tuple[type[BaseException], ...]:
    """Exception types that mean bad input (exit 2), gathered from every package."""
    found: list[type[BaseException]] = [click.BadParameter, click.UsageError]
    for module, name in (
        ("washlab.rigs.errors", "RecordingError"),
        ("washlab.components.errors", "ModelInputError"),
        ("washlab.machine.errors", "MachineInputError"),
        ("washlab.pipeline.errors", "PipelineInputError"),
    ):
        try:
            found.append(getattr(importlib.import_module(module), name))
        except (ImportError, AttributeError):
            pass
    return tuple(found)


def available_stages() -> dict[str, bool]:
    """Which stages of STAGES exist in this installation."""
    present = {}
    for name, target in STAGES.items():
        module = target.split(":")[0]
        present[name] = importlib.util.find_spec(module) is not None
    return present


class StageGroup(click.Group):
    """A group whose commands are imported from STAGES when first asked for."""

    def list_commands(self, ctx: click.Context) -> list[str]:
        return [name for name, ok in available_stages().items() if ok]

    def get_command(self, ctx: click.Context, cmd_name: str) -> click.Command | None:
        target = STAGES.get(cmd_name)
        if target is None:
            return None
        module, attr = target.split(":")
        try:
            return getattr(importlib.import_module(module), attr)
        except ModuleNotFoundError as exc:
            if exc.name == module:
                return None
            raise


@click.group(cls=StageGroup)
@click.version_option(package_name="washlab")
def main() -> None:
    """washlab: from washing-machine rig recordings to a validated multibody model.

    Stages follow the data flow: ingest -> average -> fit -> db -> simulate -> validate
    -> report; `run` does the whole chain. Every stage takes --json to print its summary
    as one JSON object.
    """


def json_option(fn: Callable) -> Callable:
    return click.option("--json", "as_json", is_flag=True,
                        help="Print the summary as one JSON object.")(fn)


# where `emit` prints: the command's own stdout, set by `stage` while a command runs
_summary_stream: list[Any] = []


def emit(summary: dict[str, Any], as_json: bool, text: Callable[[dict[str, Any]], str]) -> None:
    """Print a stage summary: `text(summary)` for people, or the dict as JSON."""
    out = _summary_stream[-1] if _summary_stream else None
    if as_json:
        click.echo(json.dumps(summary, default=json_default, sort_keys=True), file=out)
    else:
        click.echo(text(summary), file=out)


def stage(fn: Callable) -> Callable:
    """Wrap a command body: bad input -> exit 2 with the message, anything else -> exit 1."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        # Only the summary goes to stdout, so that `--json` output is one JSON object:
        # anything else printed while the stage runs (Exudyn's solver warnings, which it
        # writes through Python's sys.stdout) goes to stderr.
        _summary_stream.append(sys.stdout)
        try:
            with contextlib.redirect_stdout(sys.stderr):
                return fn(*args, **kwargs)
        except click.exceptions.Exit:
            raise
        except input_errors() as exc:
            click.echo(f"error: {exc}", err=True)
            sys.exit(EXIT_BAD_INPUT)
        except KeyboardInterrupt:
            click.echo("interrupted", err=True)
            sys.exit(130)
        except Exception as exc:  # an internal error: say so, with the traceback
            click.echo(f"internal error: {type(exc).__name__}: {exc}", err=True)
            click.echo(traceback.format_exc(), err=True)
            sys.exit(EXIT_INTERNAL)
        finally:
            _summary_stream.pop()

    return wrapper



if __name__ == "__main__":
    main()
