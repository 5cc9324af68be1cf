"""The report's machine section: the eigen stage's summary (machine/, eigen/), drawn as the
natural frequencies against Appendix A, the diagnosis of the mismatch, the Campbell
diagram, the static equilibrium and the model's own damping."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from washlab.pipeline.errors import PipelineInputError
from washlab.pipeline.report.html import details, figure, fmt, heading, kv, new_figure, para, png_of, table
from washlab.pipeline.report.modes import comparison_table
from washlab.pipeline.report.sections import paper_results, rel
from washlab.pipeline.report.summaries import is_numbers, render_json, stage_section, summary_value


def _eigen_summary_keys(rest: dict) -> None:
    """Read the eigen stage's own summary (machine.linearise.eigen_summary: "standstill"
    modes and "speeds" rows) as the section's "frequencies_hz" and "campbell"."""
    standstill, speeds = rest.get("standstill"), rest.get("speeds")
    if isinstance(standstill, list) and "frequencies_hz" not in rest:
        rest["frequencies_hz"] = [m["f_hz"] for m in standstill if isinstance(m, dict) and "f_hz" in m]
        rest["mode_shapes"] = [m.get("shape", "") for m in standstill if isinstance(m, dict)]
        del rest["standstill"]
    if isinstance(speeds, list) and "campbell" not in rest and speeds:
        rest["campbell"] = {"speed_rpm": [r["rpm"] for r in speeds],
                            "frequencies_hz": [r["f_hz"] for r in speeds]}
        del rest["speeds"]


SUSPENSION_MODES = 6     # modes 1-6: the tub on its suspension (Appendix A's order)


def _machine_special(doc: dict, path: Path, build: Path) -> list[str]:
    blocks = [heading(rel(path, build), 4)]
    rest = dict(doc)
    _eigen_summary_keys(rest)
    shapes = rest.pop("mode_shapes", None)
    freqs = rest.pop("frequencies_hz", None)
    if freqs is not None:
        if not is_numbers(freqs):
            raise PipelineInputError(f"{path}: \"frequencies_hz\" is not a list of numbers")
        ref = paper_results()["appendix_a"]["frequencies_hz"]
        ours = sorted(float(f) for f in freqs)
        n = max(len(ours), len(ref))
        rows = []
        for i in range(n):
            a = ours[i] if i < len(ours) else None
            b = ref[i] if i < len(ref) else None
            shape = shapes[i] if shapes and i < len(shapes) else ""
            rows.append((i + 1, a, None if a is None else a * 60, b,
                         None if a is None or b is None else 100 * (a - b) / b, shape))
        blocks.append(table(("mode", "washlab [Hz]", "washlab [rpm]", "Appendix A [Hz]",
                             "difference [%]", "mode shape"), rows,
                            "Natural frequencies at standstill against Appendix A"))
    diagnosis = rest.pop("diagnosis", None)
    if isinstance(diagnosis, dict):
        blocks += diagnosis_blocks(diagnosis, path)
    comparison = rest.pop("comparison", None)
    if comparison is not None:
        blocks.append(details("Standstill modes side by side: the run's variant, the paper machine "
                              "and the appendix-a machine", [comparison_table(comparison, path)]))
    campbell = rest.pop("campbell", None)
    if isinstance(campbell, dict):
        blocks.append(_campbell(campbell, path))
    equilibrium = rest.pop("equilibrium", None)
    if isinstance(equilibrium, dict):
        blocks += equilibrium_blocks(equilibrium)
    elif equilibrium is not None:
        blocks += render_json(equilibrium, "Static equilibrium")
    if rest:
        blocks.append(details("The model's own damping and other results of the linearisation",
                              render_json(rest, "")))
    return blocks


def equilibrium_blocks(eq: dict) -> list[str]:
    """The static equilibrium: its offsets in words, the forces per corner in one table."""
    scalars = {k: v for k, v in eq.items() if not isinstance(v, dict)}
    per_corner = {k: v for k, v in eq.items() if isinstance(v, dict)}
    blocks = [kv({k: summary_value(v) for k, v in scalars.items()}, "Static equilibrium")] if scalars else []
    corners = list(dict.fromkeys(c for v in per_corner.values() for c in v))
    if per_corner:
        blocks.append(table(["quantity"] + corners, [[k] + [summary_value(v.get(c)) for c in corners]
                                                     for k, v in per_corner.items()],
                            "Static equilibrium: forces per corner"))
    return blocks


def diagnosis_blocks(d: dict, path: Path) -> list[str]:
    """The eigen stage's "diagnosis": the mismatch to Appendix A and what moves it."""
    try:
        head = (f"Mismatch to Appendix A (RMS of log f/f_A): suspension modes "
                f"{fmt(float(d['rms_suspension']), 2)}, housing modes {fmt(float(d['rms_housing']), 2)}.")
    except (KeyError, TypeError, ValueError) as exc:
        raise PipelineInputError(f"{path}: \"diagnosis\" needs rms_suspension and rms_housing "
                                 f"({exc!r})") from None
    if d.get("largest_changes"):
        rows = [(c.get("candidate"), c.get("changes"), c.get("mode"), c.get("shape"), c.get("from_hz"),
                 c.get("to_hz")) for c in d["largest_changes"]]
        return [para(head + " The feet carry the housing through flexible corners; Appendix A is the "
                     "paper's model on rigid corners, so the mismatch measures the corners as much as "
                     "the assumptions. The mode each assumption moves most:"),
                table(("change", "what it changes", "mode", "shape", "from [Hz]", "to [Hz]"), rows)]
    rows = [(m.get("modes"), m.get("candidate"), m.get("changes"), m.get("rms_before"), m.get("rms_after"))
            for m in d.get("what_moves_it") or []]
    return [para(head + " What moves it (likely causes first):"),
            table(("modes", "change", "what it changes", "RMS log f/f_A now", "after the change"), rows)]


def _campbell(doc: dict, path: Path) -> str:
    """Two panels: every mode against the run's speed range (log frequency axis, so the
    suspension modes are not squeezed under the housing modes), and the suspension modes
    alone, where the spin speed crosses them; the legend outside the axes."""
    try:
        speed = np.asarray(doc["speed_rpm"], dtype=float)
        freq = np.asarray(doc["frequencies_hz"], dtype=float)
        if freq.ndim != 2 or freq.shape[0] != speed.size:
            raise ValueError(f"frequencies_hz has shape {freq.shape}, speed_rpm {speed.shape}")
    except (KeyError, TypeError, ValueError) as exc:
        raise PipelineInputError(f"{path}: \"campbell\" needs speed_rpm (n) and "
                                 f"frequencies_hz (n x modes) ({exc})") from None
    fig = new_figure(9.0, 3.6)
    ax_all, ax_zoom = fig.subplots(1, 2)
    top_speed = float(speed.max()) if speed.max() > 0 else 1.0
    order1 = np.linspace(0.0, top_speed, 60)     # points, so that the log axis shows it too
    n_zoom = min(SUSPENSION_MODES, freq.shape[1])
    for i in range(freq.shape[1]):
        (line,) = ax_all.plot(speed, freq[:, i], lw=1.0, marker=".", ms=3)
        if i < n_zoom:
            ax_zoom.plot(speed, freq[:, i], lw=1.0, marker=".", ms=3, color=line.get_color(),
                         label=f"mode {i + 1}")
    for ax in (ax_all, ax_zoom):
        ax.plot(order1, order1 / 60.0, "k--", lw=0.8, label="1x spin speed" if ax is ax_zoom else None)
        ax.set_xlim(0, top_speed)
        ax.set_xlabel("spin speed [rpm]")
        ax.grid(True, lw=0.3)
    positive = freq[np.isfinite(freq) & (freq > 0)]
    if positive.size:
        ax_all.set_yscale("log")
        ax_all.set_ylim(0.8 * min(float(positive.min()), top_speed / 60.0), 1.25 * float(positive.max()))
    ax_all.set_ylabel("natural frequency [Hz]")
    ax_all.set_title("(a) all modes", fontsize=9)
    zoom_top = max(float(np.nanmax(freq[:, :n_zoom])), top_speed / 60.0 if top_speed / 60.0 < 2 * float(
        np.nanmax(freq[:, :n_zoom])) else 0.0)
    ax_zoom.set_ylim(0, 1.15 * zoom_top)
    ax_zoom.set_title(f"(b) modes 1-{n_zoom}, the suspension", fontsize=9)
    fig.legend(loc="outside right center", fontsize=7)
    return figure(png_of(fig), "Campbell diagram (Fig. 24): natural frequencies against spin speed; "
                               "where a mode crosses the 1x line the run passes a resonance")


def _machine_figures(folder: Path, build: Path, blocks: list[str]) -> list[Path]:
    # eigen_vs_speed.png is panel (b) of the Campbell diagram drawn above: not again
    drawn = any("Campbell diagram" in b for b in blocks)
    return [p for p in sorted(folder.rglob("*.png")) if not (drawn and p.name == "eigen_vs_speed.png")]


machine = stage_section("machine", "The machine: equilibrium, frequencies, Campbell diagram",
                         ("machine", "eigen"), "Machine figure", _machine_special,
                         figures=_machine_figures)
