"""Figures and files of the machine-model commands (eigen, verify)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from washlab.pipeline.figures.files import pyplot, save_figure


def convergence_figure(study: dict, path) -> Path:
    """Fig. 19 style: the signal for each step size, and its difference to the finest."""
    plt = pyplot()
    t = study["time"]
    fig, (ax, ax2) = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    ref = study["runs"][-1]["values"]
    for r in study["runs"]:
        ax.plot(t, r["values"], lw=0.8, label=f"step {r['step_s'] * 1e3:g} ms")
        ax2.plot(t, r["values"] - ref, lw=0.8)
    ax.set_ylabel(f"{study['signal']} [N]")
    ax.legend(fontsize=8)
    ax.set_title(f"Integrator convergence, {study['machine']} / {study['scenario']}")
    ax2.set_ylabel("difference to finest [N]")
    ax2.set_xlabel("time [s]")
    fig.tight_layout()
    return save_figure(fig, path, dpi=120)


def eigen_vs_speed_figure(summary: dict, path) -> Path:
    """Fig. 24 style: undamped natural frequencies (rpm) against spin speed (rpm)."""
    plt = pyplot()
    rpm = np.array([s["rpm"] for s in summary["speeds"]])
    F = np.array([s["f_hz"][:6] for s in summary["speeds"]]) * 60.0
    fig, ax = plt.subplots(figsize=(7, 5))
    for k in range(F.shape[1]):
        ax.plot(rpm, F[:, k], "o-", ms=3, label=f"mode {k + 1}")
    ax.plot(rpm, rpm, "k--", lw=0.8, label="1x spin speed")
    ax.set_xlabel("spin speed [rpm]")
    ax.set_ylabel("natural frequency [rpm]")
    ax.legend(fontsize=8)
    ax.set_title(f"Suspension modes against spin speed, {summary['machine']}")
    fig.tight_layout()
    return save_figure(fig, path, dpi=120)
