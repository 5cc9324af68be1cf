"""The averaging figure of one cycle (after Fig. 10a of the paper).

Four panels: (a) force against displacement, every steady period unaveraged (thin) and the
averaged loop (thick); (b) force and (c) displacement over the phase, with the periods,
the average and a +-2 standard deviation band; (d) the displacement amplitude of every
period-long block of the whole recording, with the steady window that was averaged.
"""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.collections import LineCollection  # noqa: E402
import numpy as np  # noqa: E402

from washlab.pipeline.figures.quantities import rig_quantities  # noqa: E402
from washlab.pipeline.figures.files import save_figure  # noqa: E402
from washlab.rigs.signals.averaging import Averaged  # noqa: E402

MAX_PERIODS_DRAWN = 40      # more thin lines only blacken the panel


def plot_averaging(averaged: Averaged, path: str | Path) -> Path:
    """Write the averaging figure of `averaged` as a PNG (atomically); returns the path."""
    path = Path(path)
    cycle = averaged.cycle
    x, f = rig_quantities(cycle.rig)
    xu, xs, xlabel = x.unit, x.scale, x.label
    fs, flabel = f.scale, f.label
    n = averaged.periods_x.shape[0]
    drawn = np.unique(np.linspace(0, n - 1, min(n, MAX_PERIODS_DRAWN)).round().astype(int))
    phase = np.append(cycle.phase, 1.0)

    def closed(a: np.ndarray) -> np.ndarray:
        return np.append(a, a[..., :1], axis=-1)

    fig, axes = plt.subplots(2, 2, figsize=(11, 8), layout="constrained")
    ax = axes[0, 0]
    ax.add_collection(LineCollection(
        np.stack([closed(averaged.periods_x[drawn]) * xs, closed(averaged.periods_f[drawn]) * fs],
                 axis=-1), colors="0.7", linewidths=0.5))
    ax.plot(closed(cycle.displacement) * xs, closed(cycle.force) * fs, color="C3", lw=2,
            label=f"averaged over {n} periods")
    ax.set(xlabel=xlabel, ylabel=flabel, title="(a) unaveraged and averaged")
    ax.legend(loc="best", fontsize=8)
    for ax, mean, std, periods, scale, label, title in (
            (axes[0, 1], cycle.force, cycle.force_std, averaged.periods_f, fs, flabel,
             f"(b) {f.name} over the phase, band +-2 std"),
            (axes[1, 0], cycle.displacement, cycle.displacement_std, averaged.periods_x, xs,
             xlabel, f"(c) {x.name} over the phase, band +-2 std")):
        lines = closed(periods[drawn]) * scale
        ax.add_collection(LineCollection(
            np.stack([np.broadcast_to(phase, lines.shape), lines], axis=-1),
            colors="0.75", linewidths=0.5))
        ax.fill_between(phase, closed(mean - 2 * std) * scale, closed(mean + 2 * std) * scale,
                        color="C0", alpha=0.35, lw=0, zorder=3, label="+-2 std")
        ax.plot(phase, closed(mean) * scale, color="C3", lw=1.5, zorder=4, label="average")
        ax.legend(loc="best", fontsize=8)
        ax.set(xlabel="phase [-]", ylabel=label, title=title, xlim=(0, 1))
    ax = axes[1, 1]
    blocks, steady = averaged.window.periods, averaged.window.steady_periods
    ax.plot(blocks.mid, blocks.amp_x * xs, ".", ms=3, color="0.4", label="fundamental amplitude per period")
    ax.plot(blocks.mid[steady], blocks.amp_x[steady] * xs, ".", ms=3, color="C2",
            label="steady periods")
    prov = cycle.provenance
    ax.axvspan(prov["window_start"], prov["window_stop"], color="C2", alpha=0.15,
               label="averaged window")
    # the fundamental's amplitude (rigs/signals/fundamental.py), the steadiness measure; the
    # title's is half the averaged cycle's peak-to-peak: on a non-sinusoidal stroke (a
    # triangular sweep's fundamental is 8/pi^2 = 0.81 of its peak) the two differ
    ax.set(xlabel="time [s]", ylabel=f"fundamental amplitude [{xu}]",
           title=f"(d) steady window, f = {cycle.frequency:.5g} Hz")
    ax.legend(loc="best", fontsize=8)
    fig.suptitle(f"{cycle.name} ({cycle.rig} rig): {n} periods, amplitude (half peak-to-peak) "
                 f"{cycle.amplitude * xs:.4g} {xu}")
    return save_figure(fig, path)
