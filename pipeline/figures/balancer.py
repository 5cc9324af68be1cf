"""Figures and table of the balancer study (Fig. 32a-c, Fig. 32d); written atomically."""
from __future__ import annotations

import os
import tempfile
from pathlib import Path


def write_table(table, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    os.close(fd)
    table.to_csv(tmp, index=False)
    os.replace(tmp, path)


def _save(fig, path: Path) -> None:
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=path.suffix, dir=path.parent)
    os.close(fd)
    fig.savefig(tmp, dpi=120)
    os.replace(tmp, path)


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_sweep(table, bare: dict, unit: str, path: Path, carrier: str = "") -> None:
    """Fig. 32d: peak-to-peak of the rotating system's CoM per direction against C_B, over
    the whole run (solid) and the last 2 s at top speed (dashed); the run without balancers
    as horizontal lines."""
    plt = _pyplot()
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
    _save(fig, path)
    plt.close(fig)


def plot_history(bare: dict, curves: list[dict], unit: str, scale: float, path: Path,
                 carrier: str = "") -> None:
    """Fig. 32a-c: CoM of drum + unbalance + balls in x, y, z against time."""
    plt = _pyplot()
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
    _save(fig, path)
    plt.close(fig)
