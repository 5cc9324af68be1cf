"""Stand-ins for a point evaluator that tell a test where a point ran and stop a run in
the middle of a point, on whatever process Dask sends it to.

They live in a module of their own so that Dask's workers can import them by name: the
workers of a LocalCluster get this process's sys.path, those of tests/pipeline/dask_processes.py
this folder on their PYTHONPATH. Calls are counted in a log folder shared by all
processes (one file per call, its number claimed atomically), so the counts and the order
hold across workers and across a killed and a resumed run.
"""
from __future__ import annotations

import os
import threading
from pathlib import Path

from washlab.pipeline.cluster import point_key


def _claim(log: Path, tag: str) -> int:
    """The next call number in `log` (the first NNNN whose file this call creates), and
    the call's entry NNNN--<tag>."""
    n = 1
    while True:
        try:
            os.close(os.open(log / f"{n:04d}", os.O_CREAT | os.O_EXCL | os.O_WRONLY))
            break
        except FileExistsError:
            n += 1
    (log / f"{n:04d}--{tag}").touch()
    return n


def calls(log: str | Path) -> list[tuple[str, str]]:
    """(point key, where) of every logged call, in call order."""
    names = sorted(p.name for p in Path(log).iterdir() if "--" in p.name)
    return [tuple(name.split("--")[1:3]) for name in names]


def _where() -> str:
    """The Dask worker's address (':' and '/' spelled '_'), or 'here' outside a worker."""
    try:
        from distributed import get_worker

        return get_worker().address.replace(":", "_").replace("/", "_")
    except (ImportError, ValueError):
        return "here"


def address(where: str) -> str:
    """A worker address as `calls` returns it, spelled back (tcp___127.0.0.1_4000)."""
    protocol, _, rest = where.partition("___")
    host, _, port = rest.rpartition("_")
    return f"{protocol}://{host}:{port}"


def logging_calls(point, *, real, log):
    """`real(point)`, each call logged with the worker it ran on."""
    _claim(Path(log), f"{point_key(point)}--{_where()}")
    return real(point)


def holding(point, *, real, log, marker, hold_at=1):
    """`real(point)`, except the call numbered `hold_at` (counted across processes): it
    writes its process id to `marker` (atomically, by rename) and waits to be killed."""
    n = _claim(Path(log), f"{point_key(point)}--{_where()}")
    if n != hold_at:
        return real(point)
    tmp = Path(f"{marker}.{os.getpid()}.tmp")
    tmp.write_text(str(os.getpid()))
    os.replace(tmp, marker)
    threading.Event().wait()        # until the test kills this process
