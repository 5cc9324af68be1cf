"""Many simulations through Dask, resumable point by point.

`dask_client` gives a `distributed.Client`: a LocalCluster on this machine with a chosen
number of single-threaded worker processes by default, or a connection to a running
scheduler (`scheduler="tcp://host:8786"`) for a real cluster. On a real cluster the points
run wherever the scheduler sends them, and a point whose worker dies is sent to another
(Dask reruns a task whose worker was lost, up to `distributed.scheduler.allowed-failures`
times); its result is stored once, by this process, when it arrives. The workers must run
the same washlab and dependencies (constraints.txt) and see the files the points name
under the same paths.

`resumable_map(fn, points, out_dir)` evaluates `fn(point)` for every parameter point and
stores each finished result at once as its own small JSON file
(`out_dir/points/<key>.json`, written to a temporary file, fsync'ed, then renamed). A run
that is interrupted (an exception, Ctrl-C, a killed process) and started again with the
same points loads what is there and computes only the missing points: nothing finished is
recomputed and nothing is lost. A point's key is a hash of its canonical JSON form, so the
order of the points does not matter.
"""
from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import os
import sys
import tempfile
import time
import uuid
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

from tqdm import tqdm

from washlab.pipeline.errors import PipelineInputError

POINTS_DIR = "points"


def point_key(point: dict[str, Any]) -> str:
    """Stable name of a parameter point: sha256 of its sorted JSON, 16 hex digits."""
    try:
        text = json.dumps(point, sort_keys=True, separators=(",", ":"), allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise PipelineInputError(f"parameter point is not plain JSON: {point!r} ({exc})") from exc
    return hashlib.sha256(text.encode()).hexdigest()[:16]


@contextlib.contextmanager
def dask_client(workers: int = 2, scheduler: str | None = None) -> Iterator[Any]:
    """A Dask client: LocalCluster of `workers` single-thread processes, or `scheduler`."""
    # Dask is heavy and optional (the "cluster" extra): imported when a cluster is asked for
    from distributed import Client, LocalCluster

    if scheduler:
        try:
            client = Client(scheduler)
        except (OSError, TimeoutError, ValueError) as exc:   # refused, timed out, bad address
            raise PipelineInputError(
                f"cannot reach the Dask scheduler at {scheduler} ({exc}); start one with "
                "`dask scheduler` and workers with `dask worker ADDRESS` (README.md, "
                "\"A real Dask cluster\")") from exc
        try:
            yield client
        finally:
            client.close()
        return
    if workers < 1:
        raise PipelineInputError(f"a local cluster needs at least one worker, got {workers}")
    cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                           dashboard_address=None, silence_logs=logging.ERROR)
    client = Client(cluster)
    try:
        yield client
    finally:
        client.close()
        cluster.close()


def write_point_json(path: Path, obj: Any) -> None:
    """Write a point's JSON to `path` via a temporary file in the same folder, fsync, rename:
    a result survives a killed worker (washlab.rigs.fileio.write_json_atomic refuses NaN;
    a point's result may hold one)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as fh:
            json.dump(obj, fh, sort_keys=True)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def load_results(out_dir: str | Path) -> dict[str, dict[str, Any]]:
    """Finished records in `out_dir`, by point key. A file that cannot be read is named."""
    found = {}
    folder = Path(out_dir) / POINTS_DIR
    if not folder.is_dir():
        return found
    for path in sorted(folder.glob("*.json")):
        try:
            record = json.loads(path.read_text())
            found[record["key"]] = record
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise PipelineInputError(f"{path}: unreadable sweep result ({exc}); delete it to "
                                     "recompute that point") from exc
    return found


def _timed(fn: Callable[[dict], Any], point: dict) -> tuple[Any, float]:
    start = time.perf_counter()
    result = fn(point)
    return result, time.perf_counter() - start


def resumable_map(fn: Callable[[dict], Any], points: Sequence[dict[str, Any]],
                  out_dir: str | Path, *, client: Any = None, workers: int = 2,
                  scheduler: str | None = None, progress: bool = True,
                  description: str = "points") -> list[dict[str, Any]]:
    """Evaluate `fn(point)` for every point, storing each result as soon as it is done.

    fn must be importable by the workers (a module-level function or a functools.partial
    of one) and return plain JSON data. client: an existing Dask client; otherwise one is
    made with `workers` / `scheduler`; workers=0 evaluates in this process, in order,
    without Dask. Returns the records in the order of `points`; each record is
    {"key", "point", "result", "seconds"}. If fn raises, the points finished so far stay
    stored and the exception propagates; calling again continues from there.
    """
    out_dir = Path(out_dir)
    keys = [point_key(p) for p in points]
    if len(set(keys)) != len(keys):
        raise PipelineInputError("the parameter points are not distinct")
    done = load_results(out_dir)
    todo = [(k, p) for k, p in zip(keys, points) if k not in done]
    bar = tqdm(total=len(points), initial=len(points) - len(todo), desc=description,
               file=sys.stderr, disable=not progress, unit="pt")

    def store(key: str, point: dict, result: Any, seconds: float) -> None:
        record = {"key": key, "point": point, "result": result, "seconds": seconds}
        write_point_json(out_dir / POINTS_DIR / f"{key}.json", record)
        done[key] = record
        bar.update(1)

    try:
        if not todo:
            pass
        elif client is None and workers == 0 and not scheduler:
            for key, point in todo:
                store(key, point, *_timed(fn, point))
        elif client is None:
            with dask_client(workers, scheduler) as own:
                _map_dask(own, fn, todo, store)
        else:
            _map_dask(client, fn, todo, store)
    finally:
        bar.close()
    return [done[k] for k in keys]


def _map_dask(client: Any, fn: Callable, todo: list[tuple[str, dict]], store: Callable) -> None:
    from distributed import as_completed     # Dask: heavy and optional, as in dask_client

    # a fresh task key per submission: a key of an earlier, failed attempt would hand back
    # that attempt's error
    run = uuid.uuid4().hex[:8]
    futures = {client.submit(_timed, fn, point, pure=False, key=f"point-{key}-{run}"): (key, point)
               for key, point in todo}
    try:
        for future in as_completed(futures):
            key, point = futures[future]
            result, seconds = future.result()  # re-raises the worker's exception here
            store(key, point, result, seconds)
    finally:
        client.cancel([f for f in futures if not f.done()])
