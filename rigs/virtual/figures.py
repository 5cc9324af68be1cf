"""Figures of the virtual lab's raw data, to hold against the paper's Fig. 10, 12 and 18.

Reads the raw TDMS files with npTDMS and the channel maps of data/maps (what ingest will
do properly), cuts the steady part given by the campaign's schedule (from the generator's
manifest) and averages over the steady periods on a phase grid (a plain bin average: the
averaging stage does this properly). For documentation only; no stage reads these.
"""
from __future__ import annotations

import io
import json
import tomllib
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from nptdms import TdmsFile  # noqa: E402

from washlab.rigs.formats import units
from washlab.rigs.errors import RecordingError  # noqa: E402
from washlab.rigs.fileio import write_bytes_atomic
from washlab.data import shipped
from washlab.rigs.virtual import benches
from washlab.rigs.virtual.effects import EFFECTS
from washlab.rigs.virtual.truth import FootTruth, StrutTruth

MAPS = shipped("maps")


def read_raw(path: Path, rig: str) -> dict[str, np.ndarray]:
    """Canonical signals (SI) of one raw file via data/maps/<rig>.toml, plus 'rate'."""
    cmap = tomllib.loads((MAPS / f"{rig}.toml").read_text())
    f = TdmsFile.read(path)
    group = f[cmap["group"]]
    out = {}
    for signal, spec in cmap["signals"].items():
        ch = group[spec["channel"]]
        out[signal] = units.to_si(ch[:], ch.properties.get("unit_string", spec.get("unit", "")))
        out["rate"] = 1.0 / float(ch.properties["wf_increment"])
    out["properties"] = dict(f.properties)
    return out


def phase_average(x: np.ndarray, f: np.ndarray, rate: float, frequency: float,
                  start: float, stop: float, bins: int = 200):
    """Steady part [start, stop) s: raw (x, f) and bin averages over the phase grid."""
    t = np.arange(x.size) / rate
    keep = (t >= start) & (t < stop)
    bins = max(8, min(bins, int(rate / frequency) // 2))
    phase = np.mod((t[keep] - start) * frequency, 1.0)
    idx = np.minimum((phase * bins).astype(int), bins - 1)
    count = np.bincount(idx, minlength=bins)
    xa = np.bincount(idx, x[keep], minlength=bins) / count
    fa = np.bincount(idx, f[keep], minlength=bins) / count
    return x[keep], f[keep], np.append(xa, xa[0]), np.append(fa, fa[0])


def _recordings(raw_dir: Path, manifest: dict, rig: str):
    for rec in manifest["recordings"]:
        if rec["rig"] == rig:
            yield rec, read_raw(raw_dir / rec["file"], rig)


def strut_figure(raw_dir: Path, manifest_path: Path, out: Path, *,
                 amplitude: float = 5e-3) -> Path:
    """Fig. 12-like: (a) one stroke amplitude (m) at several frequencies, (b) several
    strokes at the lowest frequencies."""
    manifest = json.loads(Path(manifest_path).read_text())
    recs = list(_recordings(Path(raw_dir), manifest, "strut"))
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.5), sharey=True)
    amps = [r["conditions"]["excitation_amplitude"] for r, _ in recs]
    a_ref = amplitude if np.any(np.isclose(amps, amplitude)) else _most_common(amps)
    f_sets = sorted({r["conditions"]["excitation_frequency"] for r, _ in recs})
    panel_b = [r for r, _ in recs if r["conditions"]["excitation_frequency"] in f_sets[:3]]
    for (rec, sig) in recs:
        c = rec["conditions"]
        in_a = np.isclose(c["excitation_amplitude"], a_ref)
        in_b = rec in panel_b
        if not (in_a or in_b):
            continue
        sch = rec["schedule"]
        _, _, xa, fa = phase_average(sig["displacement"], sig["force"], sig["rate"],
                                     c["excitation_frequency"], sch["steady_start"],
                                     sch["steady_end"])
        label = f"{c['excitation_frequency']:g} Hz, {c['excitation_amplitude'] * 1e3:g} mm"
        for ax, on in ((axes[0], in_a), (axes[1], in_b)):
            if on:
                ax.plot(xa * 1e3, fa, label=label)
    axes[0].set_title(f"a) stroke amplitude {a_ref * 1e3:g} mm, varying frequency")
    axes[1].set_title("b) varying stroke, low frequencies")
    for ax in axes:
        _label(ax, "strut compression from mid position [mm]", None, legend_size=8)
    axes[0].set_ylabel("strut force [N] (spring + damper)")
    return _save(fig, out, "Virtual strut rig, default campaign: averaged steady loops "
                           "(cf. paper Fig. 12, 16, 17)")


def foot_figure(raw_dir: Path, manifest_path: Path, out: Path, *,
                amplitude: float = 0.1e-3) -> Path:
    """Fig. 10-like: (a) unaveraged and averaged data, (b) averaged loops of one amplitude
    (m) at several frequencies."""
    manifest = json.loads(Path(manifest_path).read_text())
    recs = list(_recordings(Path(raw_dir), manifest, "foot"))
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.5))
    amps = [r["conditions"]["excitation_amplitude"] for r, _ in recs]
    if not np.any(np.isclose(amps, amplitude)):
        amplitude = _most_common(amps)
    pick = min(recs, key=lambda rs: (abs(rs[0]["conditions"]["excitation_frequency"] - 50.0),
                                     -rs[0]["conditions"]["excitation_amplitude"]))
    for rec, sig in recs:
        c = rec["conditions"]
        sch = rec["schedule"]
        xr, fr, xa, fa = phase_average(sig["displacement"], sig["force"], sig["rate"],
                                       c["excitation_frequency"], sch["steady_start"],
                                       sch["steady_end"])
        label = f"{c['excitation_frequency']:g} Hz, {c['excitation_amplitude'] * 1e3:g} mm"
        if rec is pick[0]:
            axes[0].plot(xr * 1e3, fr, ".", ms=1, color="0.6", label="unaveraged")
            axes[0].plot(xa * 1e3, fa, "k-", lw=1.5, label=f"averaged ({label})")
        if np.isclose(c["excitation_amplitude"], amplitude):
            axes[1].plot(xa * 1e3, fa, label=label)
    axes[0].set_title("a) unaveraged and averaged data")
    axes[1].set_title(f"b) averaged data, amplitude {amplitude * 1e3:g} mm, varying frequency")
    for ax in axes:
        _label(ax, "foot compression [mm]", "foot force [N] (preload included)")
    return _save(fig, out, "Virtual foot rig, default campaign, preload 180 N (cf. paper Fig. 10, 18)")


def loop_figures(raw_dir: Path, manifest_path: Path, out_dir: Path) -> list[Path]:
    """strut_loop.png and foot_loop.png for the rigs the campaign ran."""
    try:
        manifest = json.loads(Path(manifest_path).read_text())
        rigs = {r["rig"] for r in manifest["recordings"]}
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise RecordingError(manifest_path, f"not a truth manifest of the virtual lab: {exc}") from None
    missing = [r["file"] for r in manifest["recordings"] if not (Path(raw_dir) / r["file"]).is_file()]
    if missing:
        raise RecordingError(raw_dir, f"raw file(s) of the manifest not found: {', '.join(missing[:3])}")
    written = []
    if "strut" in rigs:
        written.append(strut_figure(raw_dir, manifest_path, Path(out_dir) / "strut_loop.png"))
    if "foot" in rigs:
        written.append(foot_figure(raw_dir, manifest_path, Path(out_dir) / "foot_loop.png"))
    if not written:
        raise RecordingError(manifest_path, "the campaign has no strut or foot recordings to plot")
    return written


# (effect, rig, frequency Hz, amplitude m, parameters) for the effects figure
EFFECT_CASES = (
    ("breakaway", "strut", 3.0, 5e-3, {}),
    ("backlash", "strut", 7.5, 5e-3, {}),
    ("inertia", "strut", 30.0, 2e-3, {}),
    ("warmup", "strut", 2.0, 10e-3, {"heat_capacity": 3.0}),
    ("fixture_resonance", "foot", 200.0, 0.05e-3, {}),
    ("crosstalk", "strut", 1.0, 20e-3, {"fraction": 0.03}),
)


def effects_figure(out: Path) -> Path:
    """Each optional effect against the clean rig, same experiment and same random draws."""

    fig, axes = plt.subplots(2, 3, figsize=(13, 7.5))
    for ax, (name, rig, freq, amp, params) in zip(axes.ravel(), EFFECT_CASES):
        spec = EFFECTS[name]
        obj = spec.build(spec.resolve(params, "figure"))
        with_fx = {"friction": [obj]} if spec.hook == "friction" else {spec.hook: obj}
        for hooks, style, label in (({}, "k-", "clean"), (with_fx, "r-", name)):
            rng = np.random.default_rng(1)
            if rig == "strut":
                run = benches.run_strut(truth=StrutTruth(), frequency=freq, amplitude=amp,
                                        steady_periods=12, ramp_periods=1, hold=0.05,
                                        specimen="s", hooks=hooks, rng=rng)
            else:
                run = benches.run_foot(truth=FootTruth(), frequency=freq, amplitude=amp,
                                       preload=180.0, steady_periods=12, ramp_periods=1,
                                       preload_time=0.05, hold=0.02, specimen="f",
                                       hooks=hooks, rng=rng)
            x = units.to_si(run.channels[0].values, run.channels[0].unit)
            f = run.channels[1].values
            rate = run.channels[0].rate
            sch = run.schedule
            if name == "warmup":     # the drift itself: first and last steady periods
                t = np.arange(x.size) / rate
                for k, alpha in ((0, 1.0), (11, 0.5)):
                    w = (t >= sch["steady_start"] + k / freq) & (t < sch["steady_start"] + (k + 1) / freq)
                    ax.plot(x[w] * 1e3, f[w], style, lw=1, alpha=alpha,
                            label=f"{label}, period {k + 1}")
                continue
            _, _, xa, fa = phase_average(x, f, rate, freq, sch["steady_start"], sch["steady_end"])
            ax.plot(xa * 1e3, fa, style, lw=1.2, label=label)
        ax.set_title(f"{name}: {rig}, {freq:g} Hz, {amp * 1e3:g} mm", fontsize=9)
        _label(ax, "displacement [mm]", "force [N]")
    return _save(fig, out, "Optional effects of the virtual lab (red) against the clean rig (black)")


def _most_common(values):
    vals, counts = np.unique(np.round(values, 9), return_counts=True)
    return float(vals[np.argmax(counts)])


def _label(ax, xlabel: str, ylabel: str | None, legend_size: int = 7) -> None:
    """Axis labels (no y label: None), a light grid and the legend of one panel."""
    ax.set_xlabel(xlabel)
    if ylabel is not None:
        ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=legend_size)


def _save(fig, out: Path, title: str) -> Path:
    """The figure under its title, laid out and written to `out` (PNG, 110 dpi)."""
    fig.suptitle(title)
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    buf = io.BytesIO()
    try:
        fig.savefig(buf, format="png", dpi=110)
    finally:
        plt.close(fig)
    return write_bytes_atomic(out, buf.getvalue())      # whole or absent, as every output
