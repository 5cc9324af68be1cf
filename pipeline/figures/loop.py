"""Figures of the loop stage: the residual of each experiment before and after the
accepted effect, and the residual's signature (phase profile, odd and even parts against
the displacement)."""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from washlab.pipeline.figures.files import save_figure  # noqa: E402


def plot_residuals(component: str, model: str, cycles, res, out_dir: Path) -> Path:
    """One row per experiment: measured and modelled force against displacement (left),
    residual against phase before and after (right)."""
    best = res["accepted"][-1] if res["accepted"] else None
    m = len(cycles)
    fig, axes = plt.subplots(m, 2, figsize=(10, 2.2 * m + 0.6), squeeze=False)
    for ax, c in zip(axes, cycles):
        before = res["base"]["model_force"][c.name]
        ph = np.arange(c.n) / c.n
        ax[0].plot(1e3 * c.z, c.force, "k", lw=1.2, label="measured")
        ax[0].plot(1e3 * c.z, before, "C0", lw=0.9, label=model)
        ax[1].plot(ph, c.force - before, "C0", lw=0.9, label=f"{model}")
        if best:
            after = best.model_force[c.name]
            ax[0].plot(1e3 * c.z, after, "C3--", lw=0.9, label=f"+ {best.composite.name}")
            ax[1].plot(ph, c.force - after, "C3", lw=0.9, label=f"+ {best.composite.name}")
        ax[0].set_ylabel("force [N]")
        ax[1].set_ylabel("residual [N]")
        ax[0].set_title(c.name, fontsize=8)
        ax[1].axhline(0, color="0.6", lw=0.5)
    axes[-1][0].set_xlabel("displacement [mm]")
    axes[-1][1].set_xlabel("phase [-]")
    axes[0][0].legend(fontsize=7)
    axes[0][1].legend(fontsize=7)
    fig.suptitle(f"{component}: residual before and after "
                 + (best.composite.name if best else "(no effect accepted)"), fontsize=10)
    fig.tight_layout()
    return save_figure(fig, out_dir / f"{component}.residual.png")


def plot_signature(component: str, before: dict, after: dict | None, out_dir: Path) -> Path:
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.4))
    for sig, style, label in ((before, "C0", "before"), (after, "C3", "after")):
        if sig is None:
            continue
        n = sig["phase_bins"]
        ax[0].plot((np.arange(n) + 0.5) / n, sig["phase_profile"], style, label=label)
        k = sig["displacement_bins"]
        u = -1 + (np.arange(k) + 0.5) * 2 / k
        ax[1].plot(u, sig["odd_in_rate"], style, label=f"odd in rate, {label}")
        ax[1].plot(u, sig["even_in_rate"], style + "--", label=f"even in rate, {label}")
    ax[0].set_xlabel("phase [-]")
    ax[0].set_ylabel("mean residual / force spread")
    ax[1].set_xlabel("displacement / amplitude [-]")
    for a in ax:
        a.axhline(0, color="0.6", lw=0.5)
        a.legend(fontsize=7)
    fig.suptitle(f"{component}: residual signature", fontsize=10)
    fig.tight_layout()
    return save_figure(fig, out_dir / f"{component}.signature.png")
