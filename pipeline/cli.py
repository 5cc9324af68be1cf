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
import os
import sys
import traceback
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, NamedTuple

# One OpenBLAS thread unless the user asks for more, set before numpy loads it (the
# import below): washlab's matrices are small, and OpenBLAS's threads waiting for work
# took CPU from everything else on the machine without making anything faster (loop:strut
# at load 3-5: 94 s wall and CPU with OpenBLAS's threads, 26 s with one; on an idle machine
# one thread is no slower; docs/notes/run-times.md). Dask's worker processes are started with the same setting.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import click  # noqa: E402
from washlab.rigs.fileio import json_default  # noqa: E402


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
    """A group whose commands are imported from STAGES when first asked for, and which
    answers an option click refuses (`--max-sims -3`) with a JSON error object too when
    the command line asks for --json."""

    def parse_args(self, ctx: click.Context, args: list[str]) -> list[str]:
        ctx.meta["washlab.json"] = "--json" in args
        return super().parse_args(ctx, args)

    def invoke(self, ctx: click.Context) -> Any:
        try:
            return super().invoke(ctx)
        except click.UsageError as exc:      # BadParameter too: click prints it, exit 2
            if ctx.meta.get("washlab.json"):
                click.echo(error_json(exc.format_message(), EXIT_BAD_INPUT))
            raise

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
            formatter.write_dl([(name, short_help(STAGES[name].summary, limit)) for name in names])


def short_help(summary: str, limit: int) -> str:
    """The summary cut to `limit` characters as click cuts a command's short help, through
    the public Command API (click.utils.make_default_short_help goes in Click 9)."""
    return click.Command("stage", help=summary).get_short_help_str(limit)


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


class _Running(NamedTuple):
    """A command while it runs: where its summary goes, and whether it has printed one."""

    stdout: Any
    emitted: list[bool]


# the commands running (a stack: `stage` pushes one, `emit` prints to the last)
_running: list[_Running] = []


def emit(summary: dict[str, Any], as_json: bool, text: Callable[[dict[str, Any]], str]) -> None:
    """Print a stage summary: `text(summary)` for people, or the dict as JSON."""
    out = _running[-1].stdout if _running else None
    if as_json:
        click.echo(json.dumps(summary, default=json_default, sort_keys=True), file=out)
    else:
        click.echo(text(summary), file=out)
    if _running:
        _running[-1].emitted[0] = True


def error_json(message: str, status: int) -> str:
    """What `--json` prints instead of a summary when a command fails: one JSON object."""
    kind = "bad input" if status == EXIT_BAD_INPUT else "internal error"
    return json.dumps({"error": message, "kind": kind, "exit_status": status}, sort_keys=True)


@contextlib.contextmanager
def output_folder(path: str | Path) -> Iterator[Path]:
    """The command's output folder `path`, made by the stage inside the block: on leaving
    (done, refused or failed), the folders the block made are removed again if they are
    still empty, so that a command that wrote nothing (every file refused, a path that is
    not there) leaves no new folder behind. A folder that was there before stays."""
    path = Path(path)
    new = [p for p in (path, *path.parents) if not p.exists()]     # deepest first
    try:
        yield path
    finally:
        for folder in new:
            try:
                folder.rmdir()
            except OSError:      # not empty (the stage wrote into it), or never made
                break


def stage(fn: Callable) -> Callable:
    """Wrap a command body: bad input -> exit 2 with the message, anything else -> exit 1.

    With --json a failed command prints one JSON object, {"error", "kind", "exit_status"},
    on stdout (unless it printed its summary first, as ingest does with the files it could
    not read), and the message on stderr as without."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        # Only the summary goes to stdout, so that `--json` output is one JSON object:
        # anything else printed while the stage runs (Exudyn's solver warnings, which it
        # writes through Python's sys.stdout) goes to stderr.
        running = _Running(sys.stdout, [False])
        _running.append(running)

        def fail(message: str, status: int):
            if kwargs.get("as_json") and not running.emitted[0]:
                click.echo(error_json(message, status), file=running.stdout)
            sys.exit(status)

        try:
            with contextlib.redirect_stdout(sys.stderr):
                return fn(*args, **kwargs)
        except click.exceptions.Exit:
            raise
        except input_errors() as exc:
            click.echo(f"error: {exc}", err=True)
            fail(str(exc), EXIT_BAD_INPUT)
        except KeyboardInterrupt:
            click.echo("interrupted", err=True)
            sys.exit(130)
        except Exception as exc:  # an internal error: say so, with the traceback
            click.echo(f"internal error: {type(exc).__name__}: {exc}", err=True)
            click.echo(traceback.format_exc(), err=True)
            fail(f"internal error: {type(exc).__name__}: {exc}", EXIT_INTERNAL)
        finally:
            _running.pop()

    return wrapper



if __name__ == "__main__":
    main()
