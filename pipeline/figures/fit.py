"""Figures of the fit stage: measured against modelled loops (Fig. 16-18).

- `<component>.<model>.loops.png`: every cycle of the component, measured force against
  displacement with the fitted model over it, E_j in each panel's title.
- `<component>.compare.png`: two cycles (the slowest and the fastest excitation), the
  measured loop with every fitted model, as in Fig. 16-18.

Each is written atomically (washlab.pipeline.figures.files.save_figure).
"""
from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from washlab.pipeline.figures.files import save_figure  # noqa: E402

_UNITS = {"bushing": (180.0 / math.pi, "deg", 1.0, "N m")}   # display only; SI inside


def plot_fits(component: str, fits: dict, data: dict, out_dir: Path) -> list[Path]:
    out_dir = Path(out_dir)
    zs, zu, fs, fu = _UNITS.get(component, (1e3, "mm", 1.0, "N"))
    written = []
    for key, fit in fits.items():
        names = list(fit.model_force)
        ncol = min(4, len(names))
        nrow = math.ceil(len(names) / ncol)
        fig, axes = plt.subplots(nrow, ncol, figsize=(3.2 * ncol, 2.6 * nrow), squeeze=False)
        for ax, name in zip(axes.flat, names):
            c = data[name]
            ax.plot(_closed(c.z) * zs, _closed(c.force) * fs, "k.", ms=2, label="measured")
            ax.plot(_closed(c.z) * zs, _closed(fit.model_force[name]) * fs, "r-", lw=1.2,
                    label=key)
            f_hz = 1.0 / (c.n * c.dt)
            ax.set_title(f"{name}: {f_hz:.3g} Hz, E_j {100 * fit.E_j[name]:.1f} %", fontsize=8)
            ax.tick_params(labelsize=7)
        for ax in list(axes.flat)[len(names):]:
            ax.axis("off")
        axes[0, 0].legend(fontsize=7)
        fig.supxlabel(f"displacement [{zu}]", fontsize=8)
        fig.supylabel(f"force [{fu}]", fontsize=8)
        fig.suptitle(f"{component}: {key} {fit.spec.equation}, E_M {100 * fit.E_M:.1f} %",
                     fontsize=9)
        fig.tight_layout()
        written.append(save_figure(fig, out_dir / f"{component}.{key}.loops.png"))
    if fits:
        written.append(_compare(component, fits, data, out_dir, zs, zu, fs, fu))
    return written


def _compare(component, fits, data, out_dir, zs, zu, fs, fu) -> Path:
    first = next(iter(fits.values()))
    names = list(first.model_force)
    freq = {n: 1.0 / (data[n].n * data[n].dt) for n in names}
    pick = sorted({min(names, key=freq.get), max(names, key=freq.get)}, key=freq.get)
    fig, axes = plt.subplots(1, len(pick), figsize=(5.2 * len(pick), 4.0), squeeze=False)
    for ax, name in zip(axes.flat, pick):
        c = data[name]
        ax.plot(_closed(c.z) * zs, _closed(c.force) * fs, "k.", ms=3, label="measured")
        for key, fit in fits.items():
            if name in fit.model_force:
                ax.plot(_closed(c.z) * zs, _closed(fit.model_force[name]) * fs, lw=1.2,
                        label=f"{key} (E_j {100 * fit.E_j[name]:.1f} %)")
        ax.set_title(f"{name}: {freq[name]:.3g} Hz ({60 * freq[name]:.0f} rpm)", fontsize=9)
        ax.set_xlabel(f"displacement [{zu}]")
        ax.set_ylabel(f"force [{fu}]")
        ax.legend(fontsize=7)
    fig.tight_layout()
    return save_figure(fig, out_dir / f"{component}.compare.png")


def _closed(x):
    x = np.asarray(x)
    return np.append(x, x[:1])
