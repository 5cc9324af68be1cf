"""Figures of the fit stage: measured against modelled loops (Fig. 16-18).

- `<component>.<model>.loops.png`: every cycle of the component, measured force against
  displacement (a bushing: torque against angle) with the fitted model over it, E_j in each
  panel's title.
- `<component>.compare.png`: two cycles (the slowest and the fastest excitation), the
  measured loop with every fitted model, as in Fig. 16-18.

A panel is titled by the rig's excitation (frequency in Hz, amplitude), never in rpm: rpm
is a spin speed. Each is written atomically (washlab.pipeline.figures.files.save_figure).
"""
from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.ticker import MaxNLocator  # noqa: E402
import numpy as np  # noqa: E402

from washlab.pipeline.figures.quantities import Quantity, rig_quantities  # noqa: E402
from washlab.pipeline.figures.files import save_figure  # noqa: E402


def plot_fits(component: str, fits: dict, data: dict, out_dir: Path) -> list[Path]:
    """The loops figure of every fit and the comparison figure; `component` is the rig the
    cycles come from (its canonical signals label the axes)."""
    out_dir = Path(out_dir)
    x, f = rig_quantities(component)
    written = []
    for key, fit in fits.items():
        names = list(fit.model_force)
        ncol = min(4, len(names))
        nrow = math.ceil(len(names) / ncol)
        fig, axes = plt.subplots(nrow, ncol, figsize=(3.2 * ncol, 2.8 * nrow + 0.7),
                                 squeeze=False, layout="constrained")
        for ax, name in zip(axes.flat, names):
            c = data[name]
            ax.plot(_closed(c.z) * x.scale, _closed(c.force) * f.scale, "k.", ms=2,
                    label="measured")
            ax.plot(_closed(c.z) * x.scale, _closed(fit.model_force[name]) * f.scale, "r-",
                    lw=1.2, label=key)
            ax.set_title(f"{name}\n{excitation(c, x)}, E_j {100 * fit.E_j[name]:.1f} %",
                         fontsize=8)
            ax.tick_params(labelsize=7)
            ax.xaxis.set_major_locator(MaxNLocator(5))   # a 3 in panel reads 5 ticks
        for ax in list(axes.flat)[len(names):]:
            ax.axis("off")
        for k, ax in enumerate(axes.flat[:len(names)]):
            if k + ncol >= len(names):               # the lowest panel of its column
                ax.set_xlabel(x.label, fontsize=8)
            if k % ncol == 0:
                ax.set_ylabel(f.label, fontsize=8)
        # below the panels (constrained layout keeps an outside legend clear of the
        # panels' labels, not of a suptitle or a supxlabel)
        handles, labels = axes[0, 0].get_legend_handles_labels()
        fig.legend(handles, labels, loc="outside lower center", ncol=2, fontsize=8,
                   frameon=False)
        fig.suptitle(f"{component}: {key} {fit.spec.equation}, E_M {100 * fit.E_M:.1f} %",
                     fontsize=9)
        written.append(save_figure(fig, out_dir / f"{component}.{key}.loops.png"))
    if fits:
        written.append(_compare(component, fits, data, out_dir, x, f))
    return written


def excitation(c, x: Quantity) -> str:
    """A rig cycle's excitation as a title says it: "200 Hz, 0.05 mm" (frequency of the
    cycle, amplitude half its stroke in the display unit of `x`)."""
    f_hz = 1.0 / (c.n * c.dt)
    amplitude = 0.5 * float(np.ptp(c.z)) * x.scale
    return f"{f_hz:.3g} Hz, {amplitude:.3g} {x.unit}"


def _compare(component: str, fits: dict, data: dict, out_dir: Path, x: Quantity,
             f: Quantity) -> Path:
    first = next(iter(fits.values()))
    names = list(first.model_force)
    freq = {n: 1.0 / (data[n].n * data[n].dt) for n in names}
    pick = sorted({min(names, key=freq.get), max(names, key=freq.get)}, key=freq.get)
    # the legend (one line per model, with its E_j in this cycle) goes below each panel
    rows = math.ceil((len(fits) + 1) / 2)
    fig, axes = plt.subplots(1, len(pick), figsize=(5.2 * len(pick), 4.0 + 0.2 * rows),
                             squeeze=False, layout="constrained")
    for ax, name in zip(axes.flat, pick):
        c = data[name]
        ax.plot(_closed(c.z) * x.scale, _closed(c.force) * f.scale, "k.", ms=3, label="measured")
        for key, fit in fits.items():
            if name in fit.model_force:
                ax.plot(_closed(c.z) * x.scale, _closed(fit.model_force[name]) * f.scale,
                        lw=1.2, label=f"{key} (E_j {100 * fit.E_j[name]:.1f} %)")
        ax.set_title(f"{name}: {excitation(c, x)}", fontsize=9)
        ax.set_xlabel(x.label)
        ax.set_ylabel(f.label)
        ax.legend(fontsize=7, ncol=2, loc="upper center", bbox_to_anchor=(0.5, -0.14),
                  frameon=False)
    fig.suptitle(f"{component}: every model on the slowest and the fastest cycle", fontsize=9)
    return save_figure(fig, out_dir / f"{component}.compare.png")


def _closed(x):
    x = np.asarray(x)
    return np.append(x, x[:1])
