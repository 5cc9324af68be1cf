"""The growth curves' figure (benchmarks/growth.py --figure PATH, docs/figures/growth.png):
2x2 panels, log-log where the curve is a growth (ingest, fit, simulate; a dotted line of
slope 1 through the first point shows linear growth), throughput against workers for the
study, with the throughput its CPU time per simulation gives on otherwise idle cores
(the machine is shared: the cores the cluster got are written at each point)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter, NullLocator

from washlab.pipeline.figures.files import pyplot, save_figure

PANELS = {"ingest": ("(a) ingest", "raw file [MB]"),
          "fit": ("(b) fit, Iwan strut damper", "experiments"),
          "simulate": ("(c) simulation, 1000 rpm ramp", "simulated time [s]"),
          "study": ("(d) study on a Dask cluster", "worker processes")}


def _slope(exponent: float | None) -> str:
    return "" if exponent is None else f" (slope {exponent:.2f})"


def _growth(ax, result: dict, title: str, xlabel: str) -> None:
    x = np.array([p["x"] for p in result["points"]], float)
    for key, style, label in (("wall_s", "o-", "wall"), ("cpu_s", "s--", "CPU")):
        y = np.array([p[key] for p in result["points"]], float)
        ax.loglog(x, y, style, label=label + _slope(result[f"exponent_{key.split('_')[0]}"]))
    y0 = result["points"][0]["cpu_s"]
    ax.loglog(x, y0 * x / x[0], ":", color="grey", label="linear")
    ax.set(title=title, xlabel=xlabel, ylabel="time [s]")
    _plain_ticks(ax, x)
    ax.legend(fontsize=8, loc="upper left")


def _plain_ticks(ax, x) -> None:
    """x ticks at the measured sizes, y ticks at 1, 2, 5 x 10^k: plain numbers."""
    ax.set_xticks(x, [f"{v:g}" for v in x])
    ax.xaxis.set_minor_locator(NullLocator())
    ax.yaxis.set_major_locator(LogLocator(base=10, subs=(1.0, 2.0, 5.0)))
    ax.yaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
    ax.yaxis.set_minor_formatter(NullFormatter())


def _memory(ax, result: dict) -> None:
    twin = ax.twinx()
    x = [p["x"] for p in result["points"]]
    twin.semilogx(x, result["peak_rss_mb"], "^-", color="tab:green", label="peak RSS")
    twin.set_ylim(0, 1.3 * max(result["peak_rss_mb"]))
    twin.set_ylabel("peak RSS [MB]", color="tab:green")
    twin.legend(fontsize=8, loc="lower right")
    _plain_ticks(ax, x)


def _study(ax, result: dict, title: str, xlabel: str) -> None:
    x = np.array([p["x"] for p in result["points"]], float)
    y = np.array(result["sims_per_min"], float)
    ax.plot(x, y, "o-", label="measured" + _slope(result["exponent_throughput"]))
    idle = [p["sims_per_min_idle_cores"] for p in result["points"]]
    ax.plot(x, idle, "s:", color="grey", label=f"from CPU time, on min(workers, {result['cpus']}) idle cores")
    for xi, yi, p in zip(x, y, result["points"]):     # what the cluster got of the machine
        ax.annotate(f"{p['cores_used']:.2f} cores used", (xi, yi), textcoords="offset points",
                    xytext=(6, -12), ha="left", fontsize=8)
    ax.set(title=title, xlabel=xlabel, ylabel="simulations per minute", xticks=x)
    ax.set_xlim(x.min() - 0.3, x.max() + 0.9)
    ax.set_ylim(0, 1.35 * max(max(idle), y.max()))              # room for the legend
    ax.legend(fontsize=8, loc="upper left")


def growth_figure(results: dict, path: str | Path) -> Path:
    """The panels of the curves in `results` (growth.py's JSON objects by curve name)."""
    plt = pyplot()
    fig, axes = plt.subplots(2, 2, figsize=(10, 7.5))
    fig.suptitle("washlab growth curves (benchmarks/growth.py)")
    for ax, (curve, (title, xlabel)) in zip(axes.flat, PANELS.items()):
        if curve not in results:
            ax.set_axis_off()
            ax.text(0.5, 0.5, f"{curve}: not run", ha="center", transform=ax.transAxes)
        elif curve == "study":
            _study(ax, results[curve], title, xlabel)
        else:
            _growth(ax, results[curve], title, xlabel)
            if curve == "ingest":
                _memory(ax, results[curve])
    fig.tight_layout()
    return save_figure(fig, path)
