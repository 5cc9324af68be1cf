"""Writing the stages' figures: pyplot on the file-only Agg backend, and an atomic PNG save
(a temporary file in the same folder, then a rename: an interrupted run leaves the last
good figure or none, never half a file; a killed run's temporary is removed by the next
`washlab run`)."""
from __future__ import annotations

import io
from pathlib import Path

from washlab.rigs.fileio import write_bytes_atomic


def pyplot():
    """matplotlib.pyplot on the Agg backend (no display needed).

    Imported here, when a figure is drawn: matplotlib is heavy, and the modules that draw
    are imported by commands that may not draw at all."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig, path: str | Path, *, dpi: int = 110) -> Path:
    """Write `fig` as a PNG at `path` atomically and close it; returns the path.

    Written as every output is (washlab.rigs.fileio.write_bytes_atomic): its temporary file
    is `.NAME.XXXXXXXX.PID.tmp`, which the next `washlab run` removes if this process was
    killed, and which no `*.png` pattern finds (the report embeds every *.png of a folder:
    a half-written `.NAME.XXXXXXXX.png` that a killed run left made every later report fail).
    """
    buf = io.BytesIO()
    try:
        fig.savefig(buf, dpi=dpi, format="png")
    finally:
        pyplot().close(fig)
    return write_bytes_atomic(path, buf.getvalue())
