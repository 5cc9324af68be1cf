"""Figures of the machine-level loop: the envelope residual against spin speed and the
orders of the raw residual (washlab.pipeline.stages.loop_machine)."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from washlab.machine.loop import residual as lr
from washlab.pipeline.figures.files import pyplot, save_figure

RPM = 60.0 / (2.0 * math.pi)


def envelope_residual_plot(pair, sim: dict, path: Path, title: str) -> Path:
    """Upper and lower contour of simulated minus measured (offsets removed), against spin
    speed, one panel per channel; run-up (training) solid, run-down (held out) dashed."""
    plt = pyplot()
    n = len(pair.channels)
    fig, axes = plt.subplots(n, 1, figsize=(7.5, 1.7 * n + 1.2), sharex=True, squeeze=False,
                             layout="constrained")
    off = lr.offsets(pair, sim)
    for mask, style, label in ((pair.train, "-", "training"), (pair.hold, "--", "held out")):
        _, s_c, m_c = lr.window_errors(pair, sim, mask, off)
        for ax, c in zip(axes[:, 0], pair.channels):
            scale, unit = (1e3, "mm") if pair.kinds[c] == "displacement" else (1.0, "N")
            for which, colour in (("upper", "tab:red"), ("lower", "tab:blue")):
                cs, cm = getattr(s_c[c], which), getattr(m_c[c], which)
                t = cm.t
                r = np.interp(t, cs.t, cs.values) - cm.values
                ax.plot(cm.omega * RPM, r * scale, style, color=colour, lw=0.8,
                        label=f"{which}, {label}")
            ax.set_ylabel(f"{c} [{unit}]", fontsize=8)
            ax.axhline(0.0, color="0.6", lw=0.5)
            ax.grid(True, lw=0.3)
    handles, labels = axes[0, 0].get_legend_handles_labels()
    # below the panels: constrained layout keeps an outside legend clear of the panels'
    # labels, not of a suptitle
    fig.legend(handles, labels, loc="outside lower center", ncol=4, fontsize=7, frameon=False)
    axes[-1, 0].set_xlabel("spin speed [rpm]")
    fig.suptitle(title + "\n(simulated - measured contour)", fontsize=9)
    return save_figure(fig, path)


def order_plot(pair, sim: dict, path: Path, title: str) -> Path:
    """Order maps of the raw residual (measured - simulated) of the displacement and the
    force channels (E_M-weighted sum over the channels of each kind), and the order-1
    amplitude of each channel's residual against speed."""
    plt = pyplot()
    res = lr.residual(pair, sim)
    fig, axes = plt.subplots(1, 3, figsize=(12, 4.0), layout="constrained")
    moving = pair.speed > 2.0
    a = pair.angle[moving]
    for ax, kind, scale, unit in ((axes[0], "displacement", 1e3, "mm"), (axes[1], "force", 1.0, "N")):
        chans = [c for c in pair.channels if pair.kinds[c] == kind]
        maps = [lr.order_map(res[c][moving], a, pair.speed[moving]) for c in chans]
        if not maps or maps[0][0].size == 0:
            ax.set_title(f"{kind}: too few revolutions")
            continue
        speed, orders, _ = maps[0]
        amp = np.sqrt(sum(m[2] ** 2 for m in maps)) * scale
        k = np.arange(speed.size)                  # windows in time order (speeds repeat)
        mesh = ax.pcolormesh(orders, k, amp, shading="auto", cmap="magma")
        fig.colorbar(mesh, ax=ax, label=f"residual amplitude [{unit}]")
        ticks = k[:: max(1, speed.size // 8)]
        ax.set_yticks(ticks, [f"{speed[i] * RPM:.0f}" for i in ticks], fontsize=7)
        ax.set_xlabel("order (multiples of the drum speed)")
        ax.set_ylabel("spin speed [rpm] (windows in time order)")
        ax.set_title(f"{kind} channels", fontsize=9)
    ax = axes[2]
    for c in pair.channels:
        z = np.abs(lr.demodulate(res[c], pair.angle, 1.0))
        scale = 1e3 if pair.kinds[c] == "displacement" else pair.settings.k_d * 1e3
        ax.plot(pair.speed[moving] * RPM, z[moving] * scale, lw=0.7, label=c)
    ax.set_xlabel("spin speed [rpm]")
    ax.set_ylabel("order-1 residual [mm; forces x k_d]")
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.02, 1.0), frameon=False)
    ax.grid(True, lw=0.3)
    fig.suptitle(title, fontsize=9)
    return save_figure(fig, path)
