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
    return save_figure(fig, path)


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
    return save_figure(fig, path)


def eigen_comparison_figure(comparison: dict, path, band: float = 0.05) -> Path:
    """Each machine's standstill frequency over Appendix A's, per mode, with the +-`band`
    (default 5 %) around a match."""
    plt = pyplot()
    fa = np.asarray(comparison["appendix_a_hz"])
    modes = np.arange(1, fa.size + 1)
    fig, ax = plt.subplots(figsize=(8, 4.5))
    ax.axhspan(1.0 - band, 1.0 + band, color="0.9", label=f"+-{band:.0%}")
    ax.axhline(1.0, color="k", lw=0.8)
    for k, row in enumerate(comparison["rows"]):
        ax.plot(modes + 0.08 * (k - 0.5 * (len(comparison["rows"]) - 1)), row["ratio"], "o-", ms=4, lw=0.8,
                label=f"{row['machine']} (max {row['max_error']:.0%})")
    ax.set_xticks(modes)
    ax.set_xticklabels([f"{m}\n{f:.1f}" for m, f in zip(modes, fa)], fontsize=7)
    ax.set_xlabel("mode, and Appendix A's frequency [Hz]")
    ax.set_ylabel("f / f (Appendix A)")
    ax.legend(fontsize=8)
    ax.set_title("Undamped standstill frequencies against Appendix A")
    fig.tight_layout()
    return save_figure(fig, path)
