"""Figures of the loop stage: the residual of each experiment before and after the
accepted effect, and the residual's signature (phase profile, odd and even parts against
the displacement)."""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from washlab.pipeline.figures.quantities import rig_quantities  # noqa: E402
from washlab.pipeline.figures.files import save_figure  # noqa: E402


def plot_residuals(component: str, model: str, cycles, res, out_dir: Path) -> Path:
    """One row per experiment: measured and modelled force against displacement (left),
    residual against phase before and after (right); `component` is the rig the cycles
    come from (its canonical signals label the axes)."""
    x, f = rig_quantities(component)
    best = res["accepted"][-1] if res["accepted"] else None
    m = len(cycles)
    fig, axes = plt.subplots(m, 2, figsize=(10, 2.0 * m + 1.0), squeeze=False,
                             layout="constrained")
    for ax, c in zip(axes, cycles):
        before = res["base"]["model_force"][c.name]
        ph = np.arange(c.n + 1) / c.n
        z = _closed(c.z) * x.scale
        ax[0].plot(z, _closed(c.force) * f.scale, "k", lw=1.2, label="measured")
        ax[0].plot(z, _closed(before) * f.scale, "C0", lw=0.9, label=model)
        ax[1].plot(ph, _closed(c.force - before) * f.scale, "C0", lw=0.9, label=model)
        if best:
            after = best.model_force[c.name]
            ax[0].plot(z, _closed(after) * f.scale, "C3--", lw=0.9,
                       label=f"{model} + {best.composite.name}")
            ax[1].plot(ph, _closed(c.force - after) * f.scale, "C3", lw=0.9,
                       label=f"{model} + {best.composite.name}")
        ax[0].set_ylabel(f.label, fontsize=8)
        ax[1].set_ylabel(f"residual [{f.unit}]", fontsize=8)
        ax[0].set_title(c.name, fontsize=8, loc="left")
        ax[1].axhline(0, color="0.6", lw=0.5)
        ax[1].set_xlim(0, 1)
        for a in ax:
            a.tick_params(labelsize=7)
    axes[-1][0].set_xlabel(x.label, fontsize=8)
    axes[-1][1].set_xlabel("phase [-]", fontsize=8)
    handles, labels = axes[0][0].get_legend_handles_labels()
    # below the panels: constrained layout keeps an outside legend clear of the panels'
    # labels, not of a suptitle
    fig.legend(handles, labels, loc="outside lower center", ncol=3, fontsize=8, frameon=False)
    fig.suptitle(f"{component}: residual (measured - model) before and after "
                 + (best.composite.name if best else "(no effect accepted)"), fontsize=10)
    return save_figure(fig, out_dir / f"{component}.residual.png")


def plot_signature(component: str, before: dict, after: dict | None, out_dir: Path) -> Path:
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.8), layout="constrained")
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
    ax[0].set_ylabel("mean residual / force spread [-]")
    ax[1].set_xlabel("displacement / amplitude [-]")
    ax[1].set_ylabel("mean residual / force spread [-]")
    for a in ax:
        a.axhline(0, color="0.6", lw=0.5)
        a.legend(fontsize=7, ncol=2, loc="upper center", bbox_to_anchor=(0.5, -0.18),
                 frameon=False)
    fig.suptitle(f"{component}: residual signature", fontsize=10)
    return save_figure(fig, out_dir / f"{component}.signature.png")


def _closed(a):
    a = np.asarray(a)
    return np.append(a, a[:1])
