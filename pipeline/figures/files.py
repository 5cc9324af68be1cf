"""Writing the stages' figures: pyplot on the file-only Agg backend, and an atomic, compact
PNG save (a temporary file in the same folder, then a rename: an interrupted run leaves the
last good figure or none, never half a file; a killed run's temporary is removed by the next
`washlab run`).

A figure is drawn once at `DPI` and stored as an 8-bit palette PNG: line plots hold few
colours (a handful of line colours and the anti-aliased edges between them and white), so
an adaptive palette of `PALETTE_COLOURS` keeps the plot to within a few grey levels on
the edge pixels, and leaves white white. The report embeds every figure as base64: as
matplotlib writes them (RGBA, 110 dpi), the default run's figures weighed 9.3 MB, now
3.0 MB; docs/notes/figures.md gives the measurements behind these values.
"""
from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from washlab.rigs.fileio import write_bytes_atomic

DPI = 100               # the report's page is about 1040 px wide: a 10 in figure fills it
PALETTE_COLOURS = 256   # the most a PNG palette holds


def pyplot():
    """matplotlib.pyplot on the Agg backend (no display needed).

    Imported here, when a figure is drawn: matplotlib is heavy, and the modules that draw
    are imported by commands that may not draw at all."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def figure_title(fig) -> str:
    """The figure's title: its suptitle, else the first axes' title ('' if none)."""
    title = fig.get_suptitle()
    if title:
        return title
    return next((ax.get_title() for ax in fig.axes if ax.get_title()), "")


def png_bytes(fig, *, dpi: int = DPI) -> bytes:
    """`fig` drawn by Agg at `dpi` as a palette PNG, its title in the PNG's "Title" text.

    An image of at most PALETTE_COLOURS colours is stored exactly; a richer one (colour
    maps, alpha bands over many lines) through a median-cut palette without dithering
    (dithering speckles flat areas and compresses worse)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from PIL import Image

    shown = fig.dpi
    fig.set_dpi(dpi)
    try:
        canvas = fig.canvas if isinstance(fig.canvas, FigureCanvasAgg) else FigureCanvasAgg(fig)
        canvas.draw()
        rgb = Image.fromarray(np.array(canvas.buffer_rgba())[..., :3])
    finally:
        fig.set_dpi(shown)
    return palette_png(rgb, figure_title(fig))


def palette_png(rgb, title: str = "") -> bytes:
    """The RGB image `rgb` (PIL) as a palette PNG (see `png_bytes`), `title` in its "Title"."""
    from PIL import Image, PngImagePlugin

    few = rgb.getcolors(maxcolors=PALETTE_COLOURS)
    image = rgb.quantize(colors=len(few) if few else PALETTE_COLOURS,
                         method=Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE)
    info = PngImagePlugin.PngInfo()
    if title:
        info.add_itxt("Title", title)
    buf = io.BytesIO()
    image.save(buf, format="PNG", optimize=True, pnginfo=info)
    return buf.getvalue()


def save_figure(fig, path: str | Path, *, dpi: int = DPI) -> Path:
    """Write `fig` as a compact PNG (`png_bytes`) at `path` atomically and close it;
    returns the path.

    Written as every output is (washlab.rigs.fileio.write_bytes_atomic): its temporary file
    is `.NAME.XXXXXXXX.PID.tmp`, which the next `washlab run` removes if this process was
    killed, and which no `*.png` pattern finds (the report embeds every *.png of a folder:
    a half-written `.NAME.XXXXXXXX.png` that a killed run left made every later report fail).
    """
    try:
        data = png_bytes(fig, dpi=dpi)
    finally:
        pyplot().close(fig)
    return write_bytes_atomic(path, data)
