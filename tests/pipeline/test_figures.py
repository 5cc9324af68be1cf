"""The stages' figures: titles that say what and which run, axes that say what the rig
measures, legends that cover no data, and small PNG files that still decode.

A figure is checked as drawn: the drawing function's save is replaced by one that keeps
the figure, and the checks read the rendered artists' extents (display pixels)."""
from __future__ import annotations

import io
import math
from pathlib import Path
from types import SimpleNamespace

import matplotlib

matplotlib.use("Agg")
import matplotlib.figure  # noqa: E402
import matplotlib.patches  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from PIL import Image  # noqa: E402

from washlab.components.fitting.forward import CycleData  # noqa: E402
from washlab.machine.validation.contour import Contour  # noqa: E402
from washlab.machine.validation.envelope import ChannelContours, plot_contours  # noqa: E402
from washlab.pipeline.figures import average, fit, loop  # noqa: E402
from washlab.pipeline.figures.files import pyplot, save_figure  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
PAPER = ROOT / "data" / "machines" / "paper.toml"
RUNS = ("machine_01_validation_short", "machine_02_validation_short")


# ------------------------------------------------------------------------------ helpers

@pytest.fixture
def kept(monkeypatch):
    """Figures the patched drawing modules would have saved, by file name."""
    figures: dict[str, object] = {}

    def keep(fig, path, **_):
        figures[Path(path).name] = fig
        return Path(path)

    for module in (average, fit, loop):
        monkeypatch.setattr(module, "save_figure", keep)
    yield figures
    pyplot().close("all")


def _renderer(fig):
    fig.canvas.draw()
    return fig.canvas.get_renderer()


def _data_points(fig) -> np.ndarray:
    """Display coordinates of every drawn data line (points inside their axes), each
    segment filled in at 2 px so that a line crossing a box is seen in it."""
    out = []
    for ax in fig.axes:
        box = ax.get_window_extent()
        for line in ax.get_lines():
            if line.get_transform() != ax.transData or len(line.get_xydata()) == 0:
                continue                       # axhline / axvline: reference lines, not data
            xy = ax.transData.transform(line.get_xydata())
            xy = xy[np.all(np.isfinite(xy), axis=1)]
            steps = np.maximum(1, np.ceil(np.hypot(*np.diff(xy, axis=0).T) / 2.0)).astype(int)
            dense = [np.linspace(a, b, k, endpoint=False) for a, b, k in zip(xy[:-1], xy[1:], steps)]
            xy = np.vstack(dense + [xy[-1:]]) if dense else xy
            inside = ((xy[:, 0] >= box.x0) & (xy[:, 0] <= box.x1)
                      & (xy[:, 1] >= box.y0) & (xy[:, 1] <= box.y1))
            out.append(xy[inside])
    return np.vstack(out) if out else np.empty((0, 2))


def _legends(fig):
    return list(fig.legends) + [ax.get_legend() for ax in fig.axes if ax.get_legend()]


def covered_points(fig) -> int:
    """How many drawn data points lie under a legend of `fig`."""
    renderer = _renderer(fig)
    pts = _data_points(fig)
    n = 0
    for legend in _legends(fig):
        b = legend.get_window_extent(renderer)
        n += int(np.sum((pts[:, 0] > b.x0) & (pts[:, 0] < b.x1)
                        & (pts[:, 1] > b.y0) & (pts[:, 1] < b.y1)))
    return n


def _overlaps(a, b) -> bool:
    return a.x0 < b.x1 and b.x0 < a.x1 and a.y0 < b.y1 and b.y0 < a.y1


def legends_clear(fig) -> bool:
    """Every legend inside the figure and clear of the figure's own texts (suptitle,
    suplabels) and of the other legends."""
    renderer = _renderer(fig)
    boxes = [legend.get_window_extent(renderer) for legend in _legends(fig)]
    texts = [t.get_window_extent(renderer) for t in fig.texts if t.get_text()]
    inside = all(b.x0 >= 0 and b.y0 >= 0 and b.x1 <= fig.bbox.x1 and b.y1 <= fig.bbox.y1
                 for b in boxes)
    return inside and not any(_overlaps(b, t) for b in boxes for t in texts) and not any(
        _overlaps(a, b) for i, a in enumerate(boxes) for b in boxes[i + 1:])


def _suptitle_overlaps_axes(fig) -> bool:
    renderer = _renderer(fig)
    text = next(t for t in fig.texts if t.get_text() == fig.get_suptitle())
    box = text.get_window_extent(renderer)
    return any(_overlaps(box, ax.get_tightbbox(renderer)) for ax in fig.axes if ax.get_visible())


def _titles(fig) -> list[str]:
    return [ax.get_title() for ax in fig.axes if ax.get_title()]


def _cycle(name: str, freq: float, amp: float, *, gain: float, n: int = 200) -> CycleData:
    """A friction-like loop (nearly rectangular: it fills its panel, so a legend inside
    the panel would cover it)."""
    ph = 2 * np.pi * np.arange(n) / n
    z = amp * np.sin(ph)
    force = gain * (np.tanh(8 * np.cos(ph)) + 0.3 * np.sin(ph))
    return CycleData(name, z, force, 1.0 / (freq * n))


def _fit(cycles, equation: str, scale: float, *, diagonal: bool = False):
    """What the figures read of a fit (model_force, E_j, E_M, spec.equation); `diagonal`:
    a straight line corner to corner through the loop (a linear spring's)."""
    force = {c.name: (0.5 * np.ptp(c.force) * c.z / np.max(np.abs(c.z)) if diagonal
                      else scale * c.force) for c in cycles}
    return SimpleNamespace(model_force=force,
                           E_j={c.name: abs(1 - scale) for c in cycles}, E_M=abs(1 - scale),
                           spec=SimpleNamespace(equation=equation))


def _all_text(fig) -> str:
    parts = _titles(fig) + [t.get_text() for t in fig.texts]
    for ax in fig.axes:
        parts += [ax.get_xlabel(), ax.get_ylabel()]
    return "\n".join(parts)


# ----------------------------------------------------------------- validation figures

@pytest.fixture(scope="module")
def validated(tmp_path_factory):
    from washlab.pipeline.stages.validate import run_validate

    out = tmp_path_factory.mktemp("validate")
    for k, name in enumerate(RUNS):
        run_validate(variant=None, machine_file=PAPER, out_dir=out, end=2.5, progress=False,
                     recording=ROOT / "data" / "raw" / "machine" / f"{name}.tdms",
                     subfolder=None if k == 0 else name)
    return {RUNS[0]: out / "validation", RUNS[1]: out / "validation" / RUNS[1]}


def test_validation_figures_are_titled_by_quantity_and_run(validated):
    titles = {(run, png): Image.open(folder / png).text["Title"]
              for run, folder in validated.items() for png in ("displacements.png", "forces.png")}
    assert len(set(titles.values())) == 4              # four figures, four titles
    for (run, png), title in titles.items():
        assert run in title
        other = RUNS[1 - RUNS.index(run)]
        assert other not in title
        assert ("P_TC displacements" in title) == (png == "displacements.png")
        assert ("Foot forces" in title) == (png == "forces.png")
        assert "xi*" not in title                       # no identification in these runs


def _contours(a: float, t: np.ndarray) -> ChannelContours:
    # a contour that fills the panel's width and height: any legend inside covers it
    w = np.where(t < 10, 8.0 * t, 8.0 * (20 - t))
    wobble = a * (0.6 + 0.4 * np.sin(3 * t))
    c = lambda v, low: Contour(t, v, np.arange(t.size), w, low, 1, 1, True)
    return ChannelContours("x", c(wobble, False), c(-wobble, True))


def test_contour_figure_legend_covers_no_contour(monkeypatch, tmp_path):
    drawn = []
    savefig = matplotlib.figure.Figure.savefig

    def keep(self, *args, **kwargs):
        drawn.append(self)
        return savefig(self, *args, **kwargs)

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", keep)
    t = np.linspace(0.0, 20.0, 400)
    pairs = {n: (_contours(2.5e-3, t), _contours(2e-3, t)) for n in ("disp_x", "disp_y", "disp_z")}
    plot_contours(pairs, tmp_path / "fig22.png", title="P_TC", scale=1e3, unit="mm")
    (fig,) = drawn
    assert _legends(fig)
    assert covered_points(fig) == 0
    assert legends_clear(fig)


# -------------------------------------------------------------------------- fit figures

def test_bushing_fit_figures_say_angle_and_torque(kept, tmp_path):
    cycles = [_cycle("bushing_01_lower_x", 0.1875, math.radians(4), gain=120.0),
              _cycle("bushing_02_lower_y", 0.125, math.radians(6), gain=20.0)]
    fit.plot_fits("bushing", {"bushing_lower": _fit(cycles, "Eq. (15)", 0.95)},
                  {c.name: c for c in cycles}, tmp_path)
    for name in ("bushing.bushing_lower.loops.png", "bushing.compare.png"):
        text = _all_text(kept[name])
        assert "angle [deg]" in text and "torque [N m]" in text, name
        assert "displacement" not in text and "force" not in text, name


def test_rig_titles_give_the_excitation_in_hz_not_rpm(kept, tmp_path):
    cycles = [_cycle("foot_02", 5.0, 0.2e-3, gain=500.0),
              _cycle("foot_13", 200.0, 0.05e-3, gain=150.0)]
    fit.plot_fits("foot", {"foot_linear": _fit(cycles, "Eq. (11)", 0.8),
                           "foot_maxwell": _fit(cycles, "Eq. (12-14)", 0.97)},
                  {c.name: c for c in cycles}, tmp_path)
    titles = _titles(kept["foot.compare.png"]) + _titles(kept["foot.foot_maxwell.loops.png"])
    assert titles
    for title in titles:
        assert "rpm" not in title
    compare = _titles(kept["foot.compare.png"])
    assert any("200 Hz, 0.05 mm" in t for t in compare), compare
    assert any("5 Hz, 0.2 mm" in t for t in compare), compare


def test_fit_legends_cover_no_loop(kept, tmp_path):
    cycles = [_cycle(f"strut_{k:02d}", f, a, gain=60.0)
              for k, (f, a) in enumerate(((1.0, 10e-3), (7.5, 5e-3), (30.0, 2e-3)), 1)]
    # the loops fill their panels' edges and a linear model crosses the middle: there is
    # no free place for a legend inside a panel
    fits = {m: _fit(cycles, "Eq. (7)", s, diagonal=m == "linear") for m, s in
            (("linear", 0.7), ("bingham", 0.8), ("arctan", 0.9), ("haversine", 0.95),
             ("bouc_wen", 1.02), ("iwan", 1.05))}
    fit.plot_fits("strut", fits, {c.name: c for c in cycles}, tmp_path)
    for name in ("strut.compare.png", "strut.iwan.loops.png"):
        assert covered_points(kept[name]) == 0, name
        assert legends_clear(kept[name]), name


# ------------------------------------------------------------------------- loop figures

def test_residual_figure_title_clear_of_the_panels_and_legend_clear_of_data(kept, tmp_path):
    cycles = [_cycle(f"strut_{k:02d}", f, 5e-3, gain=60.0)
              for k, f in enumerate(np.linspace(1.0, 30.0, 12), 1)]   # the strut campaign's 12
    after = SimpleNamespace(model_force={c.name: 1.01 * c.force for c in cycles},
                            composite=SimpleNamespace(name="rate_dependence"))
    res = {"base": {"model_force": {c.name: 0.9 * c.force for c in cycles}}, "accepted": [after]}
    loop.plot_residuals("strut", "iwan", cycles, res, tmp_path)
    fig = kept["strut.residual.png"]
    assert not _suptitle_overlaps_axes(fig)
    assert covered_points(fig) == 0
    assert legends_clear(fig)


def test_bushing_residual_figure_says_angle_and_torque(kept, tmp_path):
    cycles = [_cycle(f"bushing_0{k}", 0.125, math.radians(4), gain=100.0) for k in (1, 2, 3)]
    res = {"base": {"model_force": {c.name: 0.9 * c.force for c in cycles}}, "accepted": []}
    loop.plot_residuals("bushing", "bushing_lower", cycles, res, tmp_path)
    text = _all_text(kept["bushing.residual.png"])
    assert "angle [deg]" in text and "torque [N m]" in text and "residual [N m]" in text


def test_bushing_averaging_figure_names_torque_and_angle(kept, tmp_path):
    from washlab.rigs.archive.read import read_recording
    from washlab.rigs.ingest.stage import run_ingest
    from washlab.rigs.signals.averaging import average_recording

    raw = ROOT / "data" / "raw" / "bushing" / "bushing_01_lower_x.tdms"
    s = run_ingest([raw], "bushing", ROOT / "data" / "maps" / "bushing.toml", tmp_path)
    path = Path(s["ingested"][0]["output"])
    average.plot_averaging(average_recording(read_recording(path), source=path), tmp_path / "a.png")
    titles = _titles(kept["a.png"])
    assert any(t.startswith("(b) torque over the phase") for t in titles), titles
    assert any(t.startswith("(c) angle over the phase") for t in titles), titles
    assert "force" not in _all_text(kept["a.png"])


# --------------------------------------------------------------------------- PNG files

def _line_figure():
    """A typical stage figure: four panels of a few lines, a grid, a legend (10 x 8 in)."""
    plt = pyplot()
    fig, axes = plt.subplots(2, 2, figsize=(10, 8), layout="constrained")
    t = np.linspace(0, 1, 2000)
    for k, ax in enumerate(axes.flat):
        for j in range(4):
            ax.plot(t, np.sin(2 * np.pi * (k + 1) * t + j) + 0.05 * np.sin(90 * t * (j + 1)),
                    lw=0.9, label=f"line {j}")
        ax.grid(True, lw=0.3)
        ax.set(xlabel="phase [-]", ylabel="force [N]", title=f"panel {k}")
    axes[0, 0].legend(fontsize=7)
    fig.suptitle("a line figure")
    return fig


def _rgb(fig, dpi: int) -> np.ndarray:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    return np.asarray(Image.open(buf).convert("RGB"), dtype=int)


def test_saved_figure_is_a_small_png_that_decodes_to_the_drawing(tmp_path):
    fig = _line_figure()
    reference = _rgb(fig, 100)                          # matplotlib's own RGBA PNG
    path = save_figure(fig, tmp_path / "lines.png")
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    # matplotlib's own PNG of this figure is 283 kB at 100 dpi (320 kB at the 110 dpi the
    # figures had); the palette PNG 108 kB
    assert len(data) < 150_000, len(data)
    with Image.open(path) as im:
        im.verify()
    with Image.open(path) as im:
        assert im.size == (1000, 800)
        got = np.asarray(im.convert("RGB"), dtype=int)
    assert got.shape == reference.shape
    diff = np.abs(got - reference).max(axis=2)
    assert diff.mean() < 1.0                            # on average within one grey level
    assert np.percentile(diff, 99) < 40                 # only anti-aliased edge pixels move
    white = np.all(reference == 255, axis=2)
    assert np.all(got[white] == 255)                    # the background stays white
    assert not list(tmp_path.glob(".*"))                # no temporary left


def test_a_figure_of_few_colours_is_stored_exactly(tmp_path):
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(4, 3))
    ax.add_patch(matplotlib.patches.Rectangle((0.2, 0.2), 0.5, 0.5, color="tab:red",
                                              antialiased=False))
    ax.set_axis_off()
    reference = _rgb(fig, 100)
    path = save_figure(fig, tmp_path / "flat.png")
    with Image.open(path) as im:
        assert im.mode == "P"
        got = np.asarray(im.convert("RGB"), dtype=int)
    assert np.array_equal(got, reference)
