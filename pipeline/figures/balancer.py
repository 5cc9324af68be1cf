"""Figures and table of the balancer study (Fig. 32a-c, Fig. 32d); written atomically."""
from __future__ import annotations

import os
import tempfile
from pathlib import Path

from washlab.pipeline.figures.files import pyplot, save_figure


def write_table(table, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    os.close(fd)
    table.to_csv(tmp, index=False)
    os.replace(tmp, path)


def plot_sweep(table, bare: dict, unit: str, path: Path, carrier: str = "") -> None:
    """Fig. 32d: peak-to-peak of the rotating system's CoM per direction against C_B, over
    the whole run (solid) and the last 2 s at top speed (dashed); the run without balancers
    as horizontal lines."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for a, colour in zip("xyz", ("C0", "C1", "C2")):
        ax.plot(table["c_b"], 1e3 * table[f"pp_{a}"], color=colour, lw=1, label=f"{a}, whole run")
        ax.plot(table["c_b"], 1e3 * table[f"pp_hold_{a}"], color=colour, lw=1, ls="--", label=f"{a}, last 2 s")
        ax.axhline(1e3 * bare[f"pp_{a}"], color=colour, lw=0.6, ls=":")
    ax.set_xlabel(f"C_B [{unit}]")
    ax.set_ylabel("peak-to-peak of CoM [mm]")
    ax.set_title("Fig. 32d: C_B sweep (dotted: no balancers, whole run)" + (f"\n{carrier}" if carrier else ""),
                 fontsize=10)
    ax.legend(fontsize=7, ncol=3)
    ax.grid(True, alpha=0.3)
    fig.tight_layout()
    save_figure(fig, path)


def plot_history(bare: dict, curves: list[dict], unit: str, scale: float, path: Path,
                 carrier: str = "") -> None:
    """Fig. 32a-c: CoM of drum + unbalance + balls in x, y, z against time."""
    plt = pyplot()
    fig, axes = plt.subplots(3, 1, figsize=(8, 8), sharex=True)
    runs = [("no balancers", bare)] + [(f"C_B = {r['c_b'] / scale:g} {unit}", r) for r in curves]
    for label, r in runs:
        s = r["series"]
        for ax, a in zip(axes, "xyz"):
            ax.plot(s["time"], [1e3 * v for v in s[a]], lw=0.5, label=label)
    for ax, a in zip(axes, "xyz"):
        ax.set_ylabel(f"{a} [mm]")
        ax.grid(True, alpha=0.3)
    axes[0].legend(loc="upper left", fontsize=8)
    axes[0].set_title("Fig. 32a-c: CoM of the rotating system" + (f"\n{carrier}" if carrier else ""),
                      fontsize=10)
    axes[-1].set_xlabel("time [s]")
    fig.tight_layout()
    save_figure(fig, path)


def plot_comparison(table, path: Path) -> None:
    """The balancer studies of several carriers side by side: whole-run and last-2-s
    peak-to-peak of the CoM per direction against C_B (washlab.pipeline.study.balancer.
    compare_studies' table)."""
    plt = pyplot()
    fig, axes = plt.subplots(2, 3, figsize=(12, 6.5), sharex=True)
    for k, (label, part) in enumerate(table.groupby("carrier", sort=False)):
        colour = f"C{k}"
        bare, runs = part[part["c_b"] == 0.0], part[part["c_b"] > 0.0].sort_values("c_b")
        for row, key in enumerate(("pp", "pp_hold")):
            for col, a in enumerate("xyz"):
                ax = axes[row, col]
                ax.plot(runs["c_b"], runs[f"{key}_{a}_mm"], "o-", color=colour, ms=3, lw=1, label=label)
                if len(bare):
                    ax.axhline(float(bare[f"{key}_{a}_mm"].iloc[0]), color=colour, ls="--", lw=0.8)
    for col, a in enumerate("xyz"):
        axes[0, col].set_title(f"{a}: whole run (dashed: no balancers)")
        axes[1, col].set_title(f"{a}: last 2 s at 800 rpm")
        axes[1, col].set_xlabel("C_B [N mm s/rad]")
        for row in range(2):
            axes[row, col].set_xscale("log")
            axes[row, col].set_yscale("log")
            axes[row, col].grid(True, which="both", alpha=0.3)
    axes[0, 0].set_ylabel("peak-to-peak [mm]")
    axes[1, 0].set_ylabel("peak-to-peak [mm]")
    axes[0, 0].legend(fontsize=8)
    fig.suptitle("Section 5.2 balancer: CoM of the rotating system, three carriers")
    fig.tight_layout()
    save_figure(fig, path)
