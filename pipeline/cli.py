"""The `washlab` command: a click group whose stages are loaded on first use.

Each stage lives in its own module (`washlab.pipeline.commands.<stage>`), imported only
when that stage runs or its own --help is asked for; `washlab --help` lists the stages
with the summaries kept in STAGES, so it imports none of them (Exudyn and matplotlib
cost 2.7 s). A stage that has not been built yet is simply absent. Commands parse
options, call a stage function and print its summary; they hold no numerics.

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
from typing import Any, NamedTuple

import click
from click.utils import make_default_short_help
from washlab.rigs.fileio import json_default


class Stage(NamedTuple):
    """Where a stage's click command lives, and the start of its help."""

    target: str    # "module:attribute" of the click command
    summary: str   # the first sentence of the command's help (a test keeps them equal)


# stage name -> its command, in the order of the data flow
STAGES: dict[str, Stage] = {
    "ingest": Stage("washlab.pipeline.commands.ingest:ingest",
                    "Ingest raw recordings (TDMS, CSV + sidecar, LVM; folders expand to their "
                    "files)."),
    "average": Stage("washlab.pipeline.commands.average:average",
                     "Average the steady periods of each RECORDING (MCAP file, or a folder of "
                     "them)."),
    "fit": Stage("washlab.pipeline.commands.fit:fit",
                 "Fit every requested model to the CYCLES (<name>.cycle.json files or folders) "
                 "of one component, minimising Eq. (19) over all of them; write "
                 "OUT/<component>.fit.json."),
    "db": Stage("washlab.pipeline.commands.db:db",
                "Parameter database: model records with provenance, machine variants."),
    "simulate": Stage("washlab.pipeline.commands.simulate:simulate",
                      "Simulate a spin scenario and write the machine-rig signals (MCAP)."),
    "eigen": Stage("washlab.pipeline.commands.eigen:eigen",
                   "Natural frequencies and modes at standstill and against spin speed."),
    "update": Stage("washlab.pipeline.commands.update:update",
                    "Update a machine's free parameters against modal data (natural frequencies, "
                    "mode shapes or a published system matrix)."),
    "verify": Stage("washlab.pipeline.commands.eigen:verify",
                    "Integrator convergence study as in Fig 19: a foot force at decreasing step "
                    "size."),
    "validate": Stage("washlab.pipeline.commands.validate:validate",
                      "Validate a machine variant against a machine-rig RECORDING (E_D, E_F, "
                      "E_M)."),
    "report": Stage("washlab.pipeline.commands.report:report",
                    "Write the HTML report of BUILD_DIR (default: build)."),
    "loop": Stage("washlab.pipeline.commands.loop:loop",
                  "Analyse the residual of FIT_FILE (fits/<component>.fit.json), rank the "
                  "candidate effects on held-out experiments, accept one only where it "
                  "generalises."),
    "study": Stage("washlab.pipeline.commands.study:study",
                   "Run a parameter study: responses of a machine variant against its "
                   "parameters."),
    "lab": Stage("washlab.pipeline.commands.lab:lab",
                 "Virtual test rigs: raw TDMS recordings from truth models, as a real rig "
                 "writes them."),
    "run": Stage("washlab.pipeline.commands.run:run",
                 "Run the whole chain: ingest, average, fit, db, loop, eigen, verify, simulate, "
                 "validate, the machine-level loop, study, report."),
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
    for name, entry in STAGES.items():
        module = entry.target.split(":")[0]
        present[name] = importlib.util.find_spec(module) is not None
    return present


class StageGroup(click.Group):
    """A group whose commands are imported from STAGES when first asked for."""

    def list_commands(self, ctx: click.Context) -> list[str]:
        return [name for name, ok in available_stages().items() if ok]

    def get_command(self, ctx: click.Context, cmd_name: str) -> click.Command | None:
        entry = STAGES.get(cmd_name)
        if entry is None:
            return None
        module, attr = entry.target.split(":")
        try:
            return getattr(importlib.import_module(module), attr)
        except ModuleNotFoundError as exc:
            if exc.name == module:
                return None
            raise

    def format_commands(self, ctx: click.Context, formatter: click.HelpFormatter) -> None:
        """The command list from the summaries in STAGES: click's own asks every command
        for its short help and so imports them all."""
        names = self.list_commands(ctx)
        if not names:
            return
        limit = formatter.width - 6 - max(len(name) for name in names)   # as click's own
        with formatter.section("Commands"):
            formatter.write_dl([(name, make_default_short_help(STAGES[name].summary, limit))
                                for name in names])


@click.group(cls=StageGroup)
@click.version_option(package_name="washlab")
def main() -> None:
    """washlab: from washing-machine rig recordings to a validated multibody model.

    Stages follow the data flow: ingest -> average -> fit -> db -> eigen -> verify ->
    simulate -> validate -> loop -> study -> report. lab makes raw recordings on virtual
    rigs for ingest, loop looks at the residuals of fit and validate, update fits a
    machine to modal data (a modal survey, Appendix A), and run does the whole chain. Every stage takes --json to print its summary as one JSON object.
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
