"""Writing the stages' figures: pyplot on the file-only Agg backend, and an atomic PNG save
(a temporary file in the same folder, then a rename: an interrupted run leaves the last
good figure or none, never half a file)."""
from __future__ import annotations

import os
import tempfile
from pathlib import Path


def pyplot():
    """matplotlib.pyplot on the Agg backend (no display needed).

    Imported here, when a figure is drawn: matplotlib is heavy, and the modules that draw
    are imported by commands that may not draw at all."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig, path: str | Path, *, dpi: int = 110) -> Path:
    """Write `fig` as a PNG at `path` atomically and close it; returns the path."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".png", dir=path.parent)
    os.close(fd)
    try:
        fig.savefig(tmp, dpi=dpi, format="png")
        os.replace(tmp, path)
    finally:
        pyplot().close(fig)
        if os.path.exists(tmp):
            os.unlink(tmp)
    return path
