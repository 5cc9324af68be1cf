"""The growth curves' figure (benchmarks/growth.py --figure PATH, docs/figures/growth.png):
2x2 panels, log-log where the curve is a growth (ingest, fit, simulate; a dotted line of
slope 1 through the first point shows linear growth), throughput against workers for the
study (a dotted line: perfect scaling from one worker)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from washlab.pipeline.figures.files import pyplot, save_figure

PANELS = {"ingest": ("(a) ingest", "raw file [MB]"),
          "fit": ("(b) fit, Iwan strut damper", "experiments"),
          "simulate": ("(c) simulation, 1000 rpm ramp", "simulated time [s]"),
          "study": ("(d) study on a Dask cluster", "worker processes")}


def _growth(ax, result: dict, title: str, xlabel: str) -> None:
    x = np.array([p["x"] for p in result["points"]], float)
    for key, style, label in (("wall_s", "o-", "wall"), ("cpu_s", "s--", "CPU")):
        y = np.array([p[key] for p in result["points"]], float)
        exp = result[f"exponent_{key.split('_')[0]}"]
        ax.loglog(x, y, style, label=f"{label} (slope {exp:.2f})")
    y0 = result["points"][0]["cpu_s"]
    ax.loglog(x, y0 * x / x[0], ":", color="grey", label="linear")
    ax.set(title=title, xlabel=xlabel, ylabel="time [s]")
    ax.legend(fontsize=8, loc="upper left")


def _memory(ax, result: dict) -> None:
    twin = ax.twinx()
    x = [p["x"] for p in result["points"]]
    twin.semilogx(x, result["peak_rss_mb"], "^-", color="tab:green", label="peak RSS")
    twin.set_ylim(0, 1.3 * max(result["peak_rss_mb"]))
    twin.set_ylabel("peak RSS [MB]", color="tab:green")
    twin.legend(fontsize=8, loc="lower right")


def _study(ax, result: dict, title: str, xlabel: str) -> None:
    x = np.array([p["x"] for p in result["points"]], float)
    y = np.array(result["sims_per_min"], float)
    ax.plot(x, y, "o-", label=f"measured (slope {result['exponent_throughput']:.2f})")
    ax.plot(x, y[0] * x / x[0], ":", color="grey", label="perfect scaling")
    ax.axvline(result["cpus"], color="tab:red", lw=0.8, label=f"{result['cpus']} cores")
    ax.set(title=title, xlabel=xlabel, ylabel="simulations per minute", xticks=x)
    ax.set_ylim(0, None)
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
