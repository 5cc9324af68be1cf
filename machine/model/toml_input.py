"""Reading a machine-side TOML input (a machine file, a modal target, an update file)."""
from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

from washlab.machine.errors import MachineInputError
from washlab.rigs.errors import RecordingError
from washlab.rigs.fileio import check_regular_file


def read_input_toml(path: str | Path, what: str) -> dict[str, Any]:
    """The TOML document of the input file `path` (`what` it is, e.g. "machine file"), or a
    MachineInputError naming the file: missing, not a regular file (a folder; a FIFO, whose
    read would wait for a writer forever), not UTF-8 or not valid TOML."""
    path = Path(path)
    if not path.exists():
        raise MachineInputError(f"{path}: no such {what}")
    try:
        check_regular_file(path)
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except RecordingError as exc:
        raise MachineInputError(str(exc)) from None
    except FileNotFoundError:              # removed meanwhile
        raise MachineInputError(f"{path}: no such {what}") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise MachineInputError(f"{path}: not valid TOML: {exc}") from None
