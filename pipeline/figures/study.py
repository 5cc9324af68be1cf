"""Figures of a parameter study: responses against each parameter.

- `eigen_figure`: standstill eigenfrequencies against each parameter, one panel per
  parameter and one line per mode (Fig. 26).
- `scenario_figure`: F_Kp, F_D, the walking margin and the named outputs against the
  parameters (Fig. 27). With one-at-a-time variations of positive parameters, all
  parameters share one axis per response, as multiples of their base values; otherwise
  one panel per response and parameter, against the parameter's value.

In a grid, a response against one parameter is drawn once per combination of the other
parameters' values. Figures are written atomically (figures.files.save_figure).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from washlab.pipeline.figures.files import save_figure

# response column -> (axis label, scale from SI)
SCALES = {"F_D_N": ("F_D, Eq. 26 [N]", 1.0), "F_Kp_m": ("F_Kp, Eq. 27 [mm]", 1e3),
          "walking_margin": ("walking margin mu - max |F_lat|/F_z [-]", 1.0),
          "walking_ratio_max": ("max |F_lat| / F_z [-]", 1.0)}


def curves(table, study, p, column: str) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """(label, x = the parameter's value, y) curves of `column` against parameter p."""
    if study.design == "one_at_a_time":
        rows = table[(table["varied"] == p.label) | (table["varied"] == "base")]
        rows = rows.sort_values(p.label)
        return [("", rows[p.label].to_numpy(float), rows[column].to_numpy(float))]
    others = [q for q in study.parameters if q is not p]
    out = []
    groups = table.groupby([q.label for q in others], sort=True) if others else [((), table)]
    for key, rows in groups:
        key = key if isinstance(key, tuple) else (key,)
        rows = rows.sort_values(p.label)
        label = ", ".join(f"{q.label} = {v:.4g}" for q, v in zip(others, key))
        out.append((label, rows[p.label].to_numpy(float), rows[column].to_numpy(float)))
    return out


def _log_axis(x: np.ndarray) -> bool:
    x = x[np.isfinite(x)]
    return x.size > 1 and x.min() > 0 and x.max() / x.min() >= 4.0


def _set_log(ax, x: np.ndarray) -> None:
    """A log axis, ticked at the study's own values when there are few of them."""
    # matplotlib is heavy: imported when a figure is drawn (as in _grid)
    from matplotlib.ticker import FixedLocator, FuncFormatter, NullFormatter, NullLocator

    ax.set_xscale("log")
    ticks = np.unique(x[np.isfinite(x)])
    if ticks.size <= 9:
        ax.xaxis.set_major_locator(FixedLocator(ticks))
        ax.xaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:.3g}"))
        ax.xaxis.set_minor_locator(NullLocator())
    ax.xaxis.set_minor_formatter(NullFormatter())


def label_of(column: str, study) -> tuple[str, float]:
    """(axis label, scale from SI) of a response column; lengths in mm."""
    if column in SCALES:
        return SCALES[column]

    for o in study.responses.outputs:
        if o.name == column:
            unit = o.unit
            where = "" if o.window is None else f", {o.window[0]:g}-{o.window[1]:g} s"
            if unit == "m":
                return f"{column} ({o.statistic} of {o.signal}{where}) [mm]", 1e3
            return f"{column} ({o.statistic} of {o.signal}{where}) [{unit}]", 1.0
    return column, 1.0


def _undefined(ax, y) -> None:
    if not np.isfinite(np.asarray(y, float)).any():
        ax.text(0.5, 0.5, "undefined at every point\n(a foot lifts off)", ha="center",
                va="center", transform=ax.transAxes, fontsize=8)


def _axis_label(p) -> str:
    return f"{p.label} [{p.unit or '-'}]"


def eigen_figure(table, study, path: Path, modes) -> Path:
    fig, axes = _grid(len(study.parameters), width=4.2, height=3.4)
    colours = _colours(len(modes))
    styles = ["-", "--", ":", "-."]
    for ax, p in zip(axes, study.parameters):
        xs_all = []
        for m, colour in zip(modes, colours):
            for j, (label, x, y) in enumerate(curves(table, study, p, f"f{m}_hz")):
                ax.plot(x, y, marker="o", ms=3, color=colour, ls=styles[j % len(styles)],
                        label=f"mode {m}" + (f" ({label})" if label else ""))
                xs_all.append(x)
        _mark_base(ax, p)
        if _log_axis(np.concatenate(xs_all)):
            _set_log(ax, np.concatenate(xs_all))
        ax.set_xlabel(_axis_label(p))
        ax.set_ylabel("eigenfrequency at standstill [Hz]")
        ax.grid(True, lw=0.3)
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", fontsize=7,
               ncol=min(len(labels), 3 if study.design == "grid" else 6))
    fig.suptitle(f"{study.title}: undamped eigenfrequencies at static equilibrium (Fig. 26 style)",
                 fontsize=9)
    return _save(fig, path)


def scenario_figure(table, study, path: Path, columns: list[str]) -> Path:
    shared = study.design == "one_at_a_time" and all(
        min(p.base) > 0 for p in study.parameters)
    if shared:
        fig, axes = _grid(len(columns), width=4.6, height=3.4)
        for ax, column in zip(axes, columns):
            label, scale = label_of(column, study)
            xs, ys = [], []
            for p in study.parameters:
                (_, x, y), = curves(table, study, p, column)
                ax.plot(x / p.base[0], y * scale, marker="o", ms=3, label=p.label)
                xs.append(x / p.base[0])
                ys.append(y)
            _undefined(ax, np.concatenate(ys))
            ax.axvline(1.0, color="k", lw=0.6, ls=":")
            if _log_axis(np.concatenate(xs)):
                _set_log(ax, np.concatenate(xs))
            ax.set_xlabel("parameter / its base value [-]")
            ax.set_ylabel(label)
            ax.grid(True, lw=0.3)
        axes[0].legend(fontsize=7)
    else:
        n = len(study.parameters)
        fig, axes = _grid(len(columns) * n, width=4.2, height=3.2, ncols=n)
        for i, column in enumerate(columns):
            label, scale = label_of(column, study)
            for j, p in enumerate(study.parameters):
                ax = axes[i * n + j]
                cs = curves(table, study, p, column)
                for name, x, y in cs:
                    ax.plot(x, y * scale, marker="o", ms=3, label=name or None)
                _undefined(ax, np.concatenate([y for _, _, y in cs]))
                _mark_base(ax, p)
                if _log_axis(np.concatenate([x for _, x, _ in cs])):
                    _set_log(ax, np.concatenate([x for _, x, _ in cs]))
                ax.set_xlabel(_axis_label(p))
                ax.set_ylabel(label)
                ax.grid(True, lw=0.3)
                if any(name for name, _, _ in cs) and i == 0:
                    ax.legend(fontsize=6)
    fig.suptitle(f"{study.title}: responses under the scenario (Fig. 27 style)", fontsize=9)
    return _save(fig, path)


def _mark_base(ax, p) -> None:
    if np.isfinite(p.base[0]):
        ax.axvline(p.base[0], color="k", lw=0.6, ls=":")


def _colours(n: int):
    import matplotlib     # heavy: imported when a figure is drawn

    cmap = matplotlib.colormaps["tab10"]
    return [cmap(i % 10) for i in range(n)]


def _grid(n: int, *, width: float, height: float, ncols: int | None = None):
    # matplotlib is heavy: imported when a figure is drawn (this module is imported with
    # the study stage, which may draw nothing)
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    ncols = ncols or min(n, 3)
    nrows = int(np.ceil(n / ncols))
    fig = Figure(figsize=(width * ncols, height * nrows + 0.4), layout="constrained")
    axes = np.atleast_1d(fig.subplots(nrows, ncols, squeeze=False).ravel())
    for ax in axes[n:]:
        ax.set_visible(False)
    return fig, list(axes[:n])


def _save(fig, path: Path) -> Path:
    return save_figure(fig, path)
