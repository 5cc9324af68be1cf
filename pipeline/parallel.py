"""Stages of a run at once: each in a forked process, started once the stages it waits for
(washlab.pipeline.stage_graph) have finished, up to `jobs` of them.

A stage runs in a process forked from the run's (so it starts with the modules the run
imported and the StageSpec's own function, which need not pickle); what it returns (its
summary) or raises comes back pickled. Its exception is raised in the run with the stage
named in its message and the worker's traceback as its cause; a stage whose summary or
exception does not pickle, or whose process dies, fails with a message saying so. After a
failure no further stage starts, the stages running finish and are recorded, and then the
failure is raised: nothing is left half-written by the run stopping.

With two stages at once their progress bars would overwrite each other's line: in a
worker, stderr (and stdout, which a command sends to stderr) shows whole lines only, each
prefixed with the stage's name; a bar's redraws (text ended by a carriage return) are
dropped. The run says when each stage starts and finishes.
"""
from __future__ import annotations

import multiprocessing
import multiprocessing.connection
import pickle
import sys
import threading
import time
import traceback
from collections.abc import Callable
from pathlib import Path

from washlab.pipeline.stage_graph import dependencies


class RemoteTraceback(Exception):
    """The traceback of an exception raised in a stage's worker process."""

    def __str__(self) -> str:
        return self.args[0]


class StageLines:
    """A text stream that writes whole lines, each prefixed with `[name] `, to `stream`;
    text ended by a carriage return (a progress bar redrawn) is dropped."""

    def __init__(self, stream, name: str):
        self.stream, self.prefix, self.pending = stream, f"[{name}] ", ""
        self.lock = threading.Lock()        # a ticking bar's thread writes too

    def write(self, text: str) -> int:
        with self.lock:
            self.pending += text
            *lines, self.pending = self.pending.split("\n")
            self.pending = self.pending.rpartition("\r")[2]
            out = [line.rpartition("\r")[2] for line in lines]
            out = "".join(f"{self.prefix}{line}\n" for line in out if line.strip())
            if out:
                self.stream.write(out)
                self.stream.flush()
        return len(text)

    def flush(self) -> None:
        self.stream.flush()

    def close(self) -> None:
        """Write what is left of a last line that no newline ended."""
        self.write("\n" if self.pending.strip() else "")

    def isatty(self) -> bool:
        return False

    def __getattr__(self, name):
        return getattr(self.stream, name)


def _portable(exc: BaseException, name: str) -> BaseException:
    """The exception with the stage named in its message, as it will arrive in the run: its
    own type where its message is its first argument and it pickles (washlab's input errors
    stay input errors, exit 2), else a RuntimeError saying what it was; an interrupt as it is."""
    if not isinstance(exc, Exception):
        return exc
    if exc.args and isinstance(exc.args[0], str):
        exc.args = (f"stage {name}: {exc.args[0]}", *exc.args[1:])
        try:
            pickle.loads(pickle.dumps(exc))
            return exc
        except Exception:
            pass
    return RuntimeError(f"stage {name}: {type(exc).__name__}: {exc}")


def _work(spec, conn) -> None:
    """The body of a stage's process: run it, send back ("ok", summary, seconds) or
    ("error", exception, traceback text)."""
    sys.stdout = sys.stderr = StageLines(sys.stderr, spec.name)
    try:
        start = time.perf_counter()
        summary = spec.run()
        seconds = time.perf_counter() - start
        try:
            message = pickle.dumps(("ok", summary, seconds))
        except Exception as exc:
            raise TypeError(f"the summary it returned does not pickle: {exc}") from exc
    except BaseException as exc:    # KeyboardInterrupt too: the run decides what follows
        message = pickle.dumps(("error", _portable(exc, spec.name), traceback.format_exc()))
    conn.send_bytes(message)
    conn.close()
    sys.stderr.close()


def _receive(spec, process, conn) -> tuple:
    try:
        message = pickle.loads(conn.recv_bytes())
    except (EOFError, OSError):
        process.join()
        return ("error", RuntimeError(f"stage {spec.name}: its process ended (exit code "
                                      f"{process.exitcode}) without a result"), "")
    finally:
        conn.close()
    process.join()
    return message


def critical_paths(waits: list[set[int]], weights: list[float]) -> list[float]:
    """Each stage's weight plus the heaviest chain of stages that wait on it, down to the
    end of the run: the stage on the longest chain starts first."""
    longest = [0.0] * len(waits)
    for i in reversed(range(len(waits))):
        after = [longest[k] for k in range(i + 1, len(waits)) if i in waits[k]]
        longest[i] = weights[i] + max(after, default=0.0)
    return longest


def input_bytes(spec) -> int:
    """The size of the files the stage reads (folders recursively), as they are now."""
    total = 0
    for path in map(Path, spec.inputs):
        files = [path] if path.is_file() else (p for p in path.rglob("*") if p.is_file()) if path.is_dir() else []
        total += sum(f.stat().st_size for f in files)
    return total


def run_concurrently(run, stages: list, jobs: int, on_stage: Callable[[str, str], None] | None) -> list:
    """Run `stages` (StageSpecs) with the bookkeeping `run` of the orchestrator, up to `jobs`
    at once; their StageResults in the order of `stages`.

    `run.prepare(spec)` gives what a stage that must run is recorded with (a tuple) or the
    result of one it skips; `run.record(spec, prepared, seconds, summary)` the result of one
    that ran. Of the stages ready, the one on the longest chain of stages still to run
    starts first: each weighs its seconds in the previous manifest, 1 where there is none
    (a run from scratch: the longest chain in stages); of chains as long, the stage that
    reads more data (in a run from scratch the machine-rig recordings that validate and the
    machine loop simulate against, before eigen's or a study's machine file)."""
    waits = dependencies(stages)
    weights = [float(run.previous.get(s.name, {}).get("seconds") or 1.0) for s in stages]
    longest = critical_paths(waits, weights)
    context = multiprocessing.get_context("fork")
    pending, finished = list(range(len(stages))), set()
    running: dict = {}                # reading end -> (position, process, prepared)
    results: dict[int, object] = {}
    failure = None

    def say(name: str, state: str) -> None:
        if on_stage:
            on_stage(name, state)

    try:
        while pending or running:
            started = True
            while failure is None and started and len(running) < jobs:
                started = False
                ready = sorted((i for i in pending if waits[i] <= finished),
                               key=lambda i: (-longest[i], -input_bytes(stages[i]), i))
                for i in ready:
                    if len(running) >= jobs:
                        break
                    pending.remove(i)
                    prepared = run.prepare(stages[i])
                    if not isinstance(prepared, tuple):      # skipped: unchanged
                        results[i] = prepared
                        finished.add(i)
                        say(stages[i].name, "skip")
                        started = True           # what waited for it may start now
                        continue
                    receiver, sender = context.Pipe(duplex=False)
                    process = context.Process(target=_work, args=(stages[i], sender),
                                              name=f"washlab {stages[i].name}")
                    say(stages[i].name, "run")
                    process.start()
                    sender.close()
                    running[receiver] = (i, process, prepared)
            if not running:
                break
            for receiver in multiprocessing.connection.wait(list(running)):
                i, process, prepared = running.pop(receiver)
                message = _receive(stages[i], process, receiver)
                if message[0] == "ok":
                    results[i] = run.record(stages[i], prepared, message[2], message[1])
                    finished.add(i)
                    say(stages[i].name, "done")
                elif failure is None:
                    failure = message
    finally:
        for i, process, _ in running.values():     # interrupted: stop the stages still running
            process.terminate()
            process.join()
    if failure is not None:
        _, exc, text = failure
        raise exc from (RemoteTraceback(text) if text else None)
    return [results[i] for i in range(len(stages))]
