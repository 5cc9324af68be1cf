"""Validation errors between simulated and measured contours (Eq. 23-25, Fig. 22-23).

Each channel (the three P_TC displacements, the four vertical foot forces) is reduced to
its upper and lower contour (`washlab.machine.validation.contour`, Fig. 20). The contours of model and
measurement are interpolated onto a common abscissa (time, or spin speed per monotonic
branch of the speed profile) over the span both cover, and subtracted. Per channel and
contour the error is the RMS of that difference; E_D combines the displacement channels
(Eq. 24), E_F the force channels (Eq. 25), and E_M = E_D + k_d E_F (Eq. 23 as corrected in
docs/paper-readings.md). Every choice the paper leaves open is a named value in
data/validation.toml.

Units: displacements m, forces N, speeds rad/s. E_M is a displacement-equivalent error: k_d
is 0.1 mm/N (1e-4 m/N), so E_M comes out in metres; the paper's E_M = 6.6 is 6.6 mm.
"""
from __future__ import annotations

import json
import math
import os
import tempfile
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from washlab.machine.validation.contour import Contour, contour
from washlab.machine.errors import MachineInputError
from washlab.data import shipped
from washlab.rigs.fileio import write_bytes_atomic

SETTINGS_FILE = shipped("validation.toml")
_LENGTH_UNITS = {"m": 1.0, "mm": 1e-3}


@dataclass(frozen=True)
class ValidationSettings:
    """The named values of data/validation.toml, in SI."""

    k_d: float                      # m/N: E_M = E_D + k_d E_F
    combine: str                    # "sum" or "rms", see COMBINE
    abscissa: str                   # "time" or "speed"
    grid_points: int
    speed_hysteresis: float         # rad/s
    periods_per_segment: float
    tol: float
    max_passes: int
    displacement_channels: tuple[str, ...]
    force_channels: tuple[str, ...]
    paper: dict[str, float] = field(default_factory=dict)
    source: str = ""

    def contour_options(self) -> dict[str, Any]:
        return {"periods_per_segment": self.periods_per_segment, "tol": self.tol,
                "max_passes": self.max_passes}


def load_validation_settings(path: str | Path | None = None) -> ValidationSettings:
    """Read the validation settings (data/validation.toml by default)."""
    path = Path(path) if path is not None else SETTINGS_FILE
    try:
        doc = tomllib.loads(path.read_text(encoding="utf-8"))
        err, con, ch = doc["error"], doc["contour"], doc["channels"]
        unit = err["k_d_unit"]
        if not unit.endswith("/N") or unit[:-2] not in _LENGTH_UNITS:
            raise ValueError(f"k_d_unit {unit!r} is not one of "
                             f"{', '.join(u + '/N' for u in _LENGTH_UNITS)}")
        settings = ValidationSettings(
            k_d=float(err["k_d"]) * _LENGTH_UNITS[unit[:-2]],
            combine=str(err["combine"]), abscissa=str(err["abscissa"]),
            grid_points=int(err["grid_points"]), speed_hysteresis=float(err["speed_hysteresis"]),
            periods_per_segment=float(con["periods_per_segment"]), tol=float(con["tol"]),
            max_passes=int(con["max_passes"]),
            displacement_channels=tuple(ch["displacement"]), force_channels=tuple(ch["force"]),
            paper={k: float(v) for k, v in doc.get("paper", {}).items()}, source=str(path))
    except FileNotFoundError:
        raise MachineInputError(f"{path}: no such validation settings file") from None
    except (OSError, tomllib.TOMLDecodeError, KeyError, TypeError, ValueError) as exc:
        raise MachineInputError(f"{path}: not usable validation settings ({exc!r})") from None
    if settings.combine not in COMBINE:
        raise MachineInputError(f"{path}: combine {settings.combine!r}; valid: {', '.join(COMBINE)}")
    if settings.abscissa not in ABSCISSAE:
        raise MachineInputError(f"{path}: abscissa {settings.abscissa!r}; valid: "
                                f"{', '.join(ABSCISSAE)}")
    if settings.grid_points < 10:
        raise MachineInputError(f"{path}: grid_points must be at least 10")
    return settings


@dataclass(frozen=True)
class ChannelContours:
    """Upper and lower contour of one channel of one run."""

    name: str
    upper: Contour
    lower: Contour


def channel_contours(name: str, t: np.ndarray, x: np.ndarray, omega: np.ndarray, *,
                     omega_t: np.ndarray | None = None,
                     settings: ValidationSettings | None = None) -> ChannelContours:
    """Both contours of channel `name` (signal `x` on `t`, speed `omega`, see `contour`)."""
    opts = (settings or load_validation_settings()).contour_options()
    return ChannelContours(name,
                           contour(t, x, omega, omega_t=omega_t, name=name, **opts),
                           contour(t, x, omega, omega_t=omega_t, name=name, lower=True, **opts))


@dataclass(frozen=True)
class ChannelError:
    """The contour errors of one channel (unit of the channel)."""

    channel: str
    rms_upper: float         # RMS over the common abscissa of sim - meas, upper contour
    rms_lower: float         # same, lower contour
    peak_to_peak_sim: float  # largest upper - lower over the common span
    peak_to_peak_meas: float
    peak_to_peak_error: float      # sim - meas
    peak_to_peak_relative: float   # (sim - meas) / meas; nan if meas is 0
    span: tuple[float, float]      # the common abscissa range compared (s or rad/s)


@dataclass(frozen=True)
class EnvelopeErrors:
    """E_D (m), E_F (N), E_M (m) and the per-channel errors behind them."""

    E_D: float
    E_F: float
    E_M: float
    k_d: float               # m/N
    combine: str
    abscissa: str
    channels: dict[str, ChannelError]

    def to_dict(self) -> dict[str, Any]:
        doc = finite_or_none(asdict(self))
        doc["E_M_mm"] = self.E_M * 1e3
        doc["units"] = {"E_D": "m", "E_F": "N", "E_M": "m", "E_M_mm": "mm", "k_d": "m/N"}
        return doc


def _sum(errors: Sequence[ChannelError]) -> float:
    return float(sum(e.rms_upper + e.rms_lower for e in errors))


def _rms(errors: Sequence[ChannelError]) -> float:
    squares = [e.rms_upper ** 2 + e.rms_lower ** 2 for e in errors]
    return float(math.sqrt(sum(squares) / (2 * len(squares))))


# how per-channel contour errors combine into E_D and E_F (data/validation.toml, combine)
COMBINE = {"sum": _sum, "rms": _rms}


def channel_error(sim: ChannelContours, meas: ChannelContours, *, abscissa: str | None = None,
                  grid_points: int | None = None, speed_hysteresis: float | None = None
                  ) -> ChannelError:
    """Compare the contours of one channel on a common abscissa ("time" or "speed").

    Options left at None take their value from data/validation.toml.
    """
    if abscissa is None or grid_points is None or speed_hysteresis is None:
        s = load_validation_settings()
        abscissa = s.abscissa if abscissa is None else abscissa
        grid_points = s.grid_points if grid_points is None else grid_points
        speed_hysteresis = s.speed_hysteresis if speed_hysteresis is None else speed_hysteresis
    try:
        grid_fn = ABSCISSAE[abscissa]
    except KeyError:
        raise MachineInputError(f"abscissa {abscissa!r}; valid: {', '.join(ABSCISSAE)}") from None
    su, sl, mu, ml, span = grid_fn(sim, meas, grid_points, speed_hysteresis)
    p2p_sim = float(np.max(su - sl))
    p2p_meas = float(np.max(mu - ml))
    diff = p2p_sim - p2p_meas
    return ChannelError(
        channel=sim.name,
        rms_upper=float(np.sqrt(np.mean((su - mu) ** 2))),
        rms_lower=float(np.sqrt(np.mean((sl - ml) ** 2))),
        peak_to_peak_sim=p2p_sim, peak_to_peak_meas=p2p_meas, peak_to_peak_error=diff,
        peak_to_peak_relative=diff / p2p_meas if p2p_meas != 0 else float("nan"),
        span=span)


def _on_time(sim, meas, n, _hysteresis):
    curves = (sim.upper, sim.lower, meas.upper, meas.lower)
    t0 = max(c.t[0] for c in curves)
    t1 = min(c.t[-1] for c in curves)
    if not t1 > t0:
        raise MachineInputError(f"channel {sim.name}: the simulated and measured contours "
                                f"share no time span")
    grid = np.linspace(t0, t1, n)
    return (*(np.interp(grid, c.t, c.values) for c in curves), (float(t0), float(t1)))


def _on_speed(sim, meas, n, hysteresis):
    curves = (sim.upper, sim.lower, meas.upper, meas.lower)
    branches = [speed_branches(c, hysteresis) for c in curves]
    dirs = [[d for d, _, _ in b] for b in branches]
    if any(d != dirs[0] for d in dirs[1:]):
        raise MachineInputError(
            f"channel {sim.name}: the speed profiles differ in shape (branches, +1 rising, "
            f"-1 falling: simulated {dirs[0]}, measured {dirs[2]})")
    limits = []
    for parts in zip(*branches):
        lo = max(np.min(w) for _, w, _ in parts)
        hi = min(np.max(w) for _, w, _ in parts)
        limits.append((lo, hi) if hi > lo else None)
    total = sum(hi - lo for lo, hi in filter(None, limits))
    if not total > 0:
        raise MachineInputError(f"channel {sim.name}: the simulated and measured contours "
                                f"share no spin-speed range")
    grids = [np.linspace(lo, hi, max(2, int(round(n * (hi - lo) / total))))
             for lo, hi in filter(None, limits)]
    out = []
    for k, _ in enumerate(curves):
        used = [b for b, lim in zip(branches[k], limits) if lim is not None]
        out.append(np.concatenate([_interp_branch(w, v, g) for (_, w, v), g in zip(used, grids)]))
    lo_all = min(g[0] for g in grids)
    hi_all = max(g[-1] for g in grids)
    return (*out, (float(lo_all), float(hi_all)))


ABSCISSAE = {"time": _on_time, "speed": _on_speed}


def speed_branches(c: Contour, hysteresis: float) -> list[tuple[int, np.ndarray, np.ndarray]]:
    """Split a contour into monotonic branches of its speed: [(direction, speed, value)].

    A branch ends where the speed has turned back by more than `hysteresis` (rad/s) from
    its extreme; within a branch the speed is made monotonic by its running extreme, so
    jitter and plateaus do not fold the abscissa.
    """
    w = c.omega
    cuts, direction, ext_i = [0], 0, 0
    for i in range(1, w.size):
        if direction == 0:
            if abs(w[i] - w[0]) > hysteresis:      # the first clear move sets the direction
                direction, ext_i = (1 if w[i] > w[0] else -1), i
        elif direction * (w[i] - w[ext_i]) > 0:
            ext_i = i
        elif direction * (w[ext_i] - w[i]) > hysteresis:
            cuts.append(ext_i)
            direction, ext_i = -direction, i
    cuts.append(w.size)
    out = []
    for a, b in zip(cuts[:-1], cuts[1:]):
        seg_w = w[a:b + 1] if b < w.size else w[a:b]
        seg_v = c.values[a:b + 1] if b < w.size else c.values[a:b]
        if seg_w.size < 2:
            continue
        d = 1 if seg_w[-1] >= seg_w[0] else -1
        mono = np.maximum.accumulate(seg_w) if d > 0 else np.minimum.accumulate(seg_w)
        out.append((d, mono, seg_v))
    return out


def _interp_branch(w: np.ndarray, v: np.ndarray, grid: np.ndarray) -> np.ndarray:
    order = np.argsort(w, kind="stable")
    w, v = w[order], v[order]
    keep = np.concatenate(([True], np.diff(w) > 0))   # ties: the first sample of the tie
    return np.interp(grid, w[keep], v[keep])


def envelope_errors(sim: Mapping[str, ChannelContours], meas: Mapping[str, ChannelContours], *,
                    settings: ValidationSettings | None = None) -> EnvelopeErrors:
    """E_D, E_F and E_M (Eq. 23-25) from the contours of a simulated and a measured run.

    Both mappings are keyed by canonical channel name and must hold every channel of
    `settings.displacement_channels` and `settings.force_channels`.
    """
    s = settings or load_validation_settings()
    wanted = s.displacement_channels + s.force_channels
    for label, run in (("simulated", sim), ("measured", meas)):
        missing = [c for c in wanted if c not in run]
        if missing:
            raise MachineInputError(f"the {label} run lacks the channel(s) {', '.join(missing)}")
    errors = {c: channel_error(sim[c], meas[c], abscissa=s.abscissa, grid_points=s.grid_points,
                               speed_hysteresis=s.speed_hysteresis) for c in wanted}
    combine = COMBINE[s.combine]
    e_d = combine([errors[c] for c in s.displacement_channels])
    e_f = combine([errors[c] for c in s.force_channels])
    return EnvelopeErrors(E_D=e_d, E_F=e_f, E_M=e_d + s.k_d * e_f, k_d=s.k_d,
                          combine=s.combine, abscissa=s.abscissa, channels=errors)


def residual_vector(sim: Mapping[str, ChannelContours], meas: Mapping[str, ChannelContours],
                    grid: np.ndarray, *, settings: ValidationSettings | None = None) -> np.ndarray:
    """The contour differences sim - meas of every channel and contour on the time `grid`
    (s), as one vector: per channel (displacements, then forces, in the settings' order) the
    upper then the lower contour, each block divided by sqrt(grid size) and the force blocks
    multiplied by k_d, so that each block's norm is that contour's RMS error in m (the terms
    of E_M for combine = "sum"). For sensitivities and the Gauss-Newton approximation; the
    grid is fixed by the caller so that vectors of different runs line up.
    """
    s = settings or load_validation_settings()
    grid = np.asarray(grid, dtype=float)
    scale = 1.0 / math.sqrt(grid.size)
    blocks = []
    for c in s.displacement_channels + s.force_channels:
        w = scale * (s.k_d if c in s.force_channels else 1.0)
        for side in ("upper", "lower"):
            a, b = getattr(sim[c], side), getattr(meas[c], side)
            blocks.append(w * (np.interp(grid, a.t, a.values) - np.interp(grid, b.t, b.values)))
    return np.concatenate(blocks)


def save_envelope_errors(errors: EnvelopeErrors, path: str | Path,
                         extra: Mapping[str, Any] | None = None) -> Path:
    """Write `errors` (and `extra` entries) as JSON, atomically."""
    doc = errors.to_dict()
    doc.update(extra or {})
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    text = json.dumps(doc, indent=1, sort_keys=True, default=_json_default)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text + "\n")
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def finite_or_none(obj: Any) -> Any:
    """JSON has no NaN: non-finite floats become null."""
    if isinstance(obj, dict):
        return {k: finite_or_none(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [finite_or_none(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def contour_figure(pairs: Mapping[str, tuple[ChannelContours, ChannelContours]], *,
                   title: str = "", scale: float = 1.0, unit: str = ""):
    """Fig. 22 / 23: simulated and measured contours of each channel against spin speed,
    as a matplotlib Figure (Agg canvas), one panel per channel.

    pairs: channel -> (simulated, measured) contours. scale, unit: how values are shown
    (e.g. 1e3, "mm" for displacements; 1, "N" for forces). The legend sits below the
    panels, outside them: inside, it hid the contours of the first channel.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    n = len(pairs)
    if n == 0:
        raise MachineInputError("contour figure: no channels to plot")
    fig = Figure(figsize=(7.0, 2.2 * n + 1.0), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(n, 1, sharex=True, squeeze=False)[:, 0]
    rpm = 60.0 / (2.0 * np.pi)
    for ax, (name, (sim, meas)) in zip(axes, pairs.items()):
        for run, colour, label in ((meas, "0.25", "measurement"), (sim, "tab:red", "simulation")):
            for c, style in ((run.upper, "-"), (run.lower, "--")):
                ax.plot(c.omega * rpm, c.values * scale, style, color=colour, lw=0.9,
                        label=f"{label}, {'lower' if c.lower else 'upper'} contour")
        ax.set_ylabel(f"{name} [{unit}]" if unit else name)
        ax.grid(True, lw=0.3)
    axes[-1].set_xlabel("spin speed [rpm]")
    if title:
        fig.suptitle(title, fontsize=10)
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncol=2, fontsize=8, frameon=False)
    return fig


def plot_contours(pairs: Mapping[str, tuple[ChannelContours, ChannelContours]], path: str | Path,
                  *, title: str = "", scale: float = 1.0, unit: str = "") -> Path:
    """`contour_figure` written as PNG at `path` (110 dpi), atomically (its temporary is
    `.NAME.XXXXXXXX.PID.tmp`, which no `*.png` pattern finds); returns the path. The
    pipeline stores its figures smaller (washlab.pipeline.figures.files.save_figure)."""
    import io

    fig = contour_figure(pairs, title=title, scale=scale, unit=unit)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    return write_bytes_atomic(path, buf.getvalue())
