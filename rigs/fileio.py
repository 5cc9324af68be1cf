"""Writing outputs safely, naming what they came from, and reading TOML inputs: shared by
every stage.

Every file washlab writes goes through `write_text_atomic` / `write_json_atomic`: a
temporary file in the target folder, flushed to disk, then renamed over the target, so an
interrupted run leaves the last good file or none, never half a file. Written files get
the usual permissions (0666 less the umask), not mkstemp's private 0600: outputs are for
sharing. A TOML input that does not parse is refused naming the file (`read_toml`).

Faults of the machine, not of washlab:
- a full disk (ENOSPC, and a reached quota or file size limit alike) while an output is
  written becomes a `DiskFullError` naming the output (`writing`), its temporary file
  removed, so the command line says what to do (exit 2) instead of showing a traceback;
- a temporary file is named `.NAME.PID.tmp` (the archive writer's, `temporary_path`) or
  `.NAME.XXXXXXXX.PID.tmp` (mkstemp's here), so that the temporaries a killed run left
  behind can be told from those of a run still writing (`remove_stale_temporaries`);
- an input is read only from a regular file (`check_regular_file`): a FIFO would make the
  read wait for a writer forever, a device might never end.
"""
from __future__ import annotations

import errno
import hashlib
import json
import os
import re
import stat
import tempfile
import tomllib
from collections.abc import Iterator
from contextlib import contextmanager
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

import numpy as np

from washlab.rigs.errors import DiskFullError, RecordingError

# errno of a write that did not fit -> what the message says
_NO_ROOM = {errno.ENOSPC: "no space left on the device",
            errno.EFBIG: "the file would exceed the largest file the file system allows"}
if hasattr(errno, "EDQUOT"):               # (not on Windows)
    _NO_ROOM[errno.EDQUOT] = "the disk quota is exceeded"
# washlab's temporary files, `.NAME.PID.tmp` (temporary_path) and `.NAME.XXXXXXXX.PID.tmp`
# (mkstemp's, XXXXXXXX its random part): the PID is always the last part before .tmp
TEMPORARY = re.compile(r"\.(?P<name>.+)\.(?P<pid>[1-9][0-9]{0,9})\.tmp")
_NOT_REGULAR = ((stat.S_ISDIR, "a folder"), (stat.S_ISFIFO, "a FIFO (named pipe)"),
                (stat.S_ISSOCK, "a socket"), (stat.S_ISCHR, "a character device"),
                (stat.S_ISBLK, "a block device"))


@contextmanager
def writing(path: str | Path) -> Iterator[None]:
    """A write of the output `path` inside: a full disk (ENOSPC, EDQUOT, EFBIG) becomes a
    DiskFullError naming `path`; other errors pass as they are. The writer inside still
    removes its own temporary file (as every writer here does on any error)."""
    try:
        yield
    except OSError as exc:
        if exc.errno in _NO_ROOM:
            raise DiskFullError(path, _NO_ROOM[exc.errno]) from exc
        raise


def temporary_path(path: Path) -> Path:
    """The temporary file that `path` is written to before it is renamed: `.NAME.PID.tmp`
    beside it (one per process and target)."""
    return path.with_name(f".{path.name}.{os.getpid()}.tmp")


def remove_stale_temporaries(folder: str | Path) -> list[Path]:
    """Remove the temporary files that dead washlab runs left in `folder`; the removed paths.

    Only regular files whose names match washlab's own pattern (TEMPORARY) exactly are
    looked at, only in `folder` itself (no subfolder), and only those whose PID is no live
    process (`kill(pid, 0)` says "no such process") are removed: the temporaries of a run
    still writing, of this process, or of another user's process (which kill may not
    signal) stay. On a system without POSIX signals nothing is removed. A PID is only
    known on this machine: a folder that runs on other machines write into at the same time
    (a shared network folder) is not one to clean up this way.
    """
    folder, removed = Path(folder), []
    if os.name != "posix" or not folder.is_dir():
        return removed
    for entry in os.scandir(folder):
        match = TEMPORARY.fullmatch(entry.name)
        if match is None or not entry.is_file(follow_symlinks=False):
            continue
        pid = int(match["pid"])
        if pid == os.getpid() or _alive(pid):
            continue
        try:
            os.unlink(entry.path)
        except FileNotFoundError:          # another run cleaned it up meanwhile
            continue
        removed.append(Path(entry.path))
    return removed


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OverflowError):   # someone else's process, or no PID at all
        return True
    return True


def check_regular_file(path: str | Path) -> None:
    """RecordingError naming `path` unless it is a regular file (or a link to one), checked
    before the file is opened: it cannot be read, or it is a folder, a FIFO, a socket or a
    device (a FIFO would make the read wait for a writer forever)."""
    try:
        mode = os.stat(path).st_mode
    except OSError as exc:
        raise RecordingError(path, f"cannot read: {exc.strerror or exc}") from None
    if not stat.S_ISREG(mode):
        kind = next((name for test, name in _NOT_REGULAR if test(mode)), "no regular file")
        raise RecordingError(path, f"{kind}, not a regular file: washlab reads only regular files")


def write_bytes_atomic(path: str | Path, data: bytes) -> Path:
    """`data` as the file `path`, atomically (see the module docstring); a full disk is a
    DiskFullError naming `path`, with nothing left under its name."""
    path = Path(path)
    with writing(path):
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=f".{os.getpid()}.tmp",
                                   dir=path.parent)
        try:
            with os.fdopen(fd, "wb") as fh:
                fh.write(data)
                fh.flush()
                os.fsync(fh.fileno())
            umask = os.umask(0)
            os.umask(umask)
            os.chmod(tmp, 0o666 & ~umask)
            os.replace(tmp, path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
    return path


def write_text_atomic(path: str | Path, text: str) -> Path:
    return write_bytes_atomic(path, text.encode("utf-8"))


def write_json_atomic(path: str | Path, obj: Any, *, indent: int | None = 1,
                      sort_keys: bool = False) -> Path:
    """JSON with numpy scalars/arrays and paths converted; NaN and infinity refused."""
    text = json.dumps(obj, indent=indent, sort_keys=sort_keys, allow_nan=False, default=json_default)
    return write_text_atomic(path, text + "\n")


def json_default(obj: Any) -> Any:
    if isinstance(obj, Path):
        return str(obj)
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def sha256_file(path: str | Path, chunk: int = 1 << 20) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        while block := fh.read(chunk):
            digest.update(block)
    return digest.hexdigest()


def washlab_version() -> str:
    try:
        return version("washlab")
    except PackageNotFoundError:   # running from a checkout that is not installed
        return "unknown"


def read_toml(path: Path, problem: str, data: bytes | None = None) -> dict[str, Any]:
    """The TOML document in the file `path` (or in `data`, its bytes already read).

    Not UTF-8 or not valid TOML, or no regular file: a RecordingError naming the file,
    saying `problem` and the parser's message (or what the file is)."""
    if data is None:
        check_regular_file(path)
    try:
        # decoded as they are: read_text would make a lone \r (not TOML) a line end
        text = (path.read_bytes() if data is None else data).decode("utf-8")
        return tomllib.loads(text)
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise RecordingError(path, f"{problem}: {exc}") from None
