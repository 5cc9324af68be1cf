"""Writing outputs safely, naming what they came from, and reading TOML inputs: shared by
every stage.

Every file washlab writes goes through `write_text_atomic` / `write_json_atomic`: a
temporary file in the target folder, flushed to disk, then renamed over the target, so an
interrupted run leaves the last good file or none, never half a file. Written files get
the usual permissions (0666 less the umask), not mkstemp's private 0600: outputs are for
sharing. A TOML input that does not parse is refused naming the file (`read_toml`).
"""
from __future__ import annotations

import hashlib
import json
import os
import tempfile
import tomllib
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

import numpy as np

from washlab.rigs.errors import RecordingError


def write_bytes_atomic(path: str | Path, data: bytes) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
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

    Not UTF-8 or not valid TOML: a RecordingError naming the file, saying `problem` and
    the parser's message."""
    try:
        text = path.read_text(encoding="utf-8") if data is None else data.decode("utf-8")
        return tomllib.loads(text)
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise RecordingError(path, f"{problem}: {exc}") from None
