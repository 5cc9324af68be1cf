"""The machine-level residual: a measured spin run against the simulated one, and its signature.

`pair(archive, sim_recording, scenario)` puts a machine-rig recording and a simulation of
it on one time grid (the simulation's, 1 kHz): each measured channel is smoothed by a
centred box over the rate ratio (an odd number of samples, so no delay; white sensor noise
averages down) and interpolated onto the grid; both runs share the recording's time base
(as the validate stage assumes) and the measured drum speed from the tachometer, so their
contours (Fig. 20) are cut into the same segments. The simulated channels are seen
through the same box (`box_equaliser`): a box whose samples spread over a variance s^2
(in time) lowers a component at f by about (2 pi f)^2 s^2 / 2, 3.2e-4 at 15 Hz for 5
samples at 5 kHz, which a fitted load-cell gain took as its own (1.09965 for 1.1, 3 of
its standard errors).

Held out (`holdout`): a spin run that turns (run-up, top speed, run-down) is split in the
middle of its top-speed plateau; the run-up is the training data, the run-down (the same
speeds passed again, a different history and noise) is held out. A run that never turns
is cut into blocks of `BLOCK_S` seconds, alternately training and held out.

Every comparison removes each channel's zero offset (its mean residual over the training
data, a nuisance every rig has), for the base model and for every candidate alike.

The residual is weighted as E_M weighs it (Eq. 23 as corrected): displacements in m,
forces times k_d (m/N). Its signature (`signature`): the share of the displacement and
force channels; the orders of the raw residual (revolution-synchronous demodulation:
order 1, the low integer orders, the motor's order 11, the non-synchronous rest); per
channel its correlation with the simulated signal (a gain), its rate (a delay) and the
other channels (crosstalk); the speed at which the force envelope residual peaks and how
narrow the peak is (a resonance).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from washlab.machine.errors import MachineInputError
from washlab.machine.validation.envelope import load_validation_settings, channel_contours, envelope_errors
from washlab.machine.validation.compare import align, read_machine_archive
from washlab.machine.validation.glitches import remove_glitches

BLOCK_S = 1.0                          # s: alternate blocks when the run never turns
ORDERS = (1, 2, 3, 4, 11, 22)          # the orders the signature reports (11: the motor, belt 1:11)
RPM = 60.0 / (2.0 * np.pi)


@dataclass
class Pair:
    t: np.ndarray                      # (N,) s, the common grid
    channels: tuple[str, ...]
    kinds: dict                        # channel -> "displacement" | "force"
    meas: dict                         # channel -> (N,) SI
    sim: dict                          # channel -> (N,) SI
    speed: np.ndarray                  # (N,) rad/s, from the measured tachometer
    angle: np.ndarray                  # (N,) rad, the drum angle of the scenario
    noise: dict                        # channel -> rms of the sensor noise left on the grid
    weights: dict                      # channel -> E_M weight (1, or k_d m/N)
    train: np.ndarray                  # (N,) bool
    hold: np.ndarray                   # (N,) bool
    holdout: str                       # how the data were held out
    settings: object = None
    info: dict = field(default_factory=dict)
    first: int = 0                     # the simulation's sample at the grid's start
    box_var: float = 0.0               # s^2: the time variance of the box the measured channels were smoothed by

    @property
    def dt(self) -> float:
        return float(self.t[1] - self.t[0])

    def on_grid(self, values) -> np.ndarray:
        """A simulated channel (sampled from t = 0, as the simulation runs) on the grid, seen
        through the measured channels' box (`box_equaliser`); shorter where the simulation
        stopped early (a training-window run)."""
        return box_equaliser(np.asarray(values, float)[self.first:self.first + self.t.size],
                             self.box_var, self.dt)


def box_equaliser(x: np.ndarray, box_var: float, dt: float) -> np.ndarray:
    """Point samples x (step dt) as a centred average whose weights spread over the time
    variance box_var (s^2) would show them: x + (box_var / 2) x'' (to second order; x''
    from the second difference, the ends held)."""
    if box_var <= 0.0 or x.size < 3:
        return x
    d2 = np.zeros_like(x)
    d2[1:-1] = x[:-2] - 2.0 * x[1:-1] + x[2:]
    return x + 0.5 * box_var / dt ** 2 * d2


def read_measured(archive, channels):
    """{channel: (t, values)} and the tachometer speed (t, rad/s) of a machine archive."""
    rec, t_w, w = read_machine_archive(archive, channels)
    out = {c: (rec[c].t0 + np.arange(rec[c].values.size) / rec[c].rate, rec[c].values, rec[c].rate)
           for c in channels}
    return rec, out, (t_w, w)


def _smooth(x: np.ndarray, width: int) -> np.ndarray:
    if width <= 1:
        return x
    k = np.ones(width) / width
    pad = width // 2
    xp = np.concatenate([np.full(pad, x[0]), x, np.full(width - 1 - pad, x[-1])])
    return np.convolve(xp, k, mode="valid")


def box_width(rate: float, grid_rate: float) -> int:
    """Samples of the centred box a measured channel is smoothed by: the rate ratio,
    rounded to an odd number (an even box would delay the channel by half a sample)."""
    w = max(1, int(round(rate / grid_rate)))
    return w if w % 2 == 1 else w + 1


def _noise(x: np.ndarray, width: int) -> float:
    """rms of the white noise left on the grid: the sample-to-sample scatter about a
    5-sample running mean at the recording's rate, averaged down by the box."""
    x = np.asarray(x, float)
    if x.size < 20:
        return 0.0
    s = np.std(x - _smooth(x, 5)) / np.sqrt(1.0 - 1.0 / 5.0)
    return float(s / np.sqrt(width))


def holdout(t: np.ndarray, speed: np.ndarray) -> tuple[np.ndarray, np.ndarray, str]:
    """(train, hold, description) masks on t (module docstring)."""
    top = float(np.max(speed))
    at_top = np.flatnonzero(speed >= 0.98 * top)
    if top > 0 and at_top.size:
        t_split = 0.5 * (t[at_top[0]] + t[at_top[-1]])
        after = speed[t > t_split]
        if after.size and float(after.min()) < 0.7 * top and (t[-1] - t_split) > 0.2 * (t[-1] - t[0]):
            train = t <= t_split
            return train, ~train, (f"run-up (t <= {t_split:.2f} s) for training, run-down held out "
                                   f"(the same speeds passed again)")
    block = np.floor((t - t[0]) / BLOCK_S).astype(int)
    train = block % 2 == 0
    return train, ~train, f"alternate blocks of {BLOCK_S:g} s: even blocks training, odd held out"


def pair(archive, sim_recording, scenario, settings=None) -> Pair:
    """The measured run `archive` and the simulation `sim_recording` on one grid."""

    settings = settings or load_validation_settings()
    chans = tuple(settings.displacement_channels + settings.force_channels)

    _, meas, (t_w, w) = read_measured(archive, chans)
    # on the scenario's time base, as validate compares (a recording started before the
    # motor would be compared off by its lead-in): the samples from the motor start on,
    # single-sample glitches replaced; the grid is the overlap with the simulation (a
    # recording started after the motor begins later)
    alignment = align(t_w, w, scenario, archive)
    shift = alignment["time_shift_s"]
    t_w = t_w - shift
    aligned = {}
    for c, (tm, xm, rate) in meas.items():
        ts = tm - shift
        after = ts >= -1e-9
        aligned[c] = (ts[after], remove_glitches(xm[after])[0], rate)
    meas = aligned
    sig0 = sim_recording[chans[0]]
    t_sim = np.arange(sig0.values.size) / sig0.rate
    t_start = max(0.0, max(m[0][0] for m in meas.values() if m[0].size))
    t_end = min(t_sim[-1], min(m[0][-1] for m in meas.values() if m[0].size))
    keep = (t_sim >= t_start - 1e-12) & (t_sim <= t_end + 1e-12)
    t = t_sim[keep]
    if t.size < 100 or any(m[0].size == 0 for m in meas.values()):
        raise MachineInputError(f"{archive}: the recording and the simulation overlap by "
                                f"{max(0.0, t_end - t_start):.3f} s only")
    grid_rate = sig0.rate
    m_out, s_out, noise, boxes = {}, {}, {}, []
    for c in chans:
        tm, xm, rate = meas[c]
        width = box_width(rate, grid_rate)
        boxes.append((width * width - 1) / (12.0 * rate * rate))     # the box's time variance
        m_out[c] = np.interp(t, tm, _smooth(xm, width))
        noise[c] = _noise(xm, width)
    box_var = float(np.median(boxes))
    for c in chans:
        s_out[c] = box_equaliser(np.asarray(sim_recording[c].values, float)[keep], box_var, 1.0 / grid_rate)
    speed = np.interp(t, t_w, w)
    angle = scenario.angle(t)
    kinds = {c: ("displacement" if c in settings.displacement_channels else "force") for c in chans}
    weights = {c: (1.0 if kinds[c] == "displacement" else settings.k_d) for c in chans}
    train, hold, how = holdout(t, speed)
    return Pair(t, chans, kinds, m_out, s_out, speed, angle, noise, weights, train, hold, how, settings,
                {"archive": str(archive), "grid_rate_hz": grid_rate, "duration_s": float(t[-1]),
                 "time_shift_s": shift, "box_variance_s2": box_var}, int(np.flatnonzero(keep)[0]), box_var)


# -- comparisons -------------------------------------------------------------------------

def offsets(p: Pair, sim: dict) -> dict:
    """Each channel's zero offset: the mean of measured - simulated over the training data."""
    return {c: float(np.mean(p.meas[c][p.train] - sim[c][p.train])) for c in p.channels}


def residual(p: Pair, sim: dict, off: dict | None = None) -> dict:
    """Measured - simulated - offset, per channel (SI)."""
    off = offsets(p, sim) if off is None else off
    return {c: p.meas[c] - sim[c] - off[c] for c in p.channels}


def weighted_sse(p: Pair, res: dict, mask: np.ndarray) -> float:
    """Sum over channels of the E_M-weighted squared residual on `mask`."""
    return float(sum(np.sum((p.weights[c] * res[c][mask]) ** 2) for c in p.channels))


def noise_sse(p: Pair, mask: np.ndarray) -> float:
    n = int(np.count_nonzero(mask))
    return float(sum(n * (p.weights[c] * p.noise[c]) ** 2 for c in p.channels))


def window_errors(p: Pair, sim: dict, mask: np.ndarray, off: dict | None = None):
    """E_D, E_F, E_M (washlab.machine.validation.envelope) of the simulated signals `sim`
    against the measured ones on the samples `mask` (offsets removed)."""

    off = offsets(p, sim) if off is None else off
    t, w = p.t[mask], p.speed[mask]
    s = p.settings
    m_c = {c: channel_contours(c, t, p.meas[c][mask] - off[c], w, settings=s) for c in p.channels}
    s_c = {c: channel_contours(c, t, sim[c][mask], w, settings=s) for c in p.channels}
    return envelope_errors(s_c, m_c, settings=s), s_c, m_c


def error_measures(p: Pair, sim: dict, mask: np.ndarray) -> dict:
    """E_D, E_F, E_M of `window_errors` as a JSON-ready dict (SI, and mm beside)."""
    e, _, _ = window_errors(p, sim, mask)
    return {"E_D": e.E_D, "E_F": e.E_F, "E_M": e.E_M, "E_D_mm": e.E_D * 1e3, "E_M_mm": e.E_M * 1e3}


# -- orders ------------------------------------------------------------------------------

def demodulate(x: np.ndarray, angle: np.ndarray, order: float = 1.0, revs: float = 1.0) -> np.ndarray:
    """Complex amplitude Z(t) of the component Re(Z e^{i order angle}) of x: x e^{-i order
    angle} averaged over `revs` drum revolutions (a whole number of the order's periods)."""
    y = np.asarray(x, float) * np.exp(-1j * order * angle)
    dphi = np.gradient(angle)
    cum = np.concatenate([[0.0], np.cumsum(y * dphi)])
    cw = np.concatenate([[0.0], np.cumsum(dphi)])
    half = np.pi * revs
    lo = np.searchsorted(angle, angle - half, side="left")
    hi = np.searchsorted(angle, angle + half, side="right")
    span = cw[hi] - cw[lo]
    out = np.where(span > 0, (cum[hi] - cum[lo]) / np.where(span > 0, span, 1.0), 0.0)
    return 2.0 * out


def order_content(p: Pair, res: dict, mask: np.ndarray, orders=ORDERS) -> dict:
    """Share of the E_M-weighted residual energy at each order (and 'other': what is left)."""
    total = weighted_sse(p, res, mask)
    out = {}
    left = {c: res[c].copy() for c in p.channels}
    moving = mask & (p.speed > 2.0)
    for k in orders:
        e = 0.0
        for c in p.channels:
            z = demodulate(res[c], p.angle, k, revs=2.0)
            part = np.real(z * np.exp(1j * k * p.angle))
            part[~moving] = 0.0
            left[c] = left[c] - part
            e += float(np.sum((p.weights[c] * part[mask]) ** 2))
        out[f"order_{k}"] = e / total if total > 0 else 0.0
    out["other"] = weighted_sse(p, left, mask) / total if total > 0 else 0.0
    return out


def order_map(x: np.ndarray, angle: np.ndarray, speed: np.ndarray, *, revs: int = 4,
              max_order: float = 24.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(speed rad/s (m,), orders (k,), amplitude (m, k)) of x: windows of `revs`
    revolutions resampled to a uniform angle grid, Fourier amplitudes at multiples of
    1/revs orders; the windows follow each other in time (a run-up and run-down pass the
    same speeds twice)."""
    n_per_rev = 64
    edges = np.arange(angle[0], angle[-1], 2 * np.pi * revs)
    orders = np.arange(1, int(max_order * revs) + 1) / revs
    speeds, amps = [], []
    for a0 in edges[:-1]:
        grid = a0 + np.arange(n_per_rev * revs) * (2 * np.pi / n_per_rev)
        xs = np.interp(grid, angle, x)
        spec = np.abs(np.fft.rfft(xs - xs.mean())) * 2.0 / xs.size
        amps.append(spec[1:orders.size + 1])
        speeds.append(float(np.interp(a0 + np.pi * revs, angle, speed)))
    if not amps:
        return np.zeros(0), orders, np.zeros((0, orders.size))
    return np.array(speeds), orders, np.array(amps)


# -- signature ---------------------------------------------------------------------------

def _corr(a: np.ndarray, b: np.ndarray) -> float:
    a, b = a - a.mean(), b - b.mean()
    d = np.sqrt(np.sum(a * a) * np.sum(b * b))
    return float(np.sum(a * b) / d) if d > 0 else 0.0


def signature(p: Pair, sim: dict, res: dict) -> dict:
    """The features of the residual (module docstring) and a few lines saying them."""
    m = p.train | p.hold
    total = weighted_sse(p, res, m)
    share = {c: float(np.sum((p.weights[c] * res[c][m]) ** 2)) / total if total > 0 else 0.0
             for c in p.channels}
    group = {k: sum(v for c, v in share.items() if p.kinds[c] == k) for k in ("displacement", "force")}
    orders = order_content(p, res, m)
    per = {}
    for c in p.channels:
        s = sim[c] - sim[c][0]
        rate = np.gradient(sim[c], p.t)
        others = {o: abs(_corr(res[c][m], sim[o][m])) for o in p.channels
                  if o != c and p.kinds[o] == p.kinds[c]}
        best = max(others, key=others.get) if others else None
        per[c] = {"share": share[c], "corr_signal": _corr(res[c][m], s[m]),
                  "corr_rate": _corr(res[c][m], rate[m]),
                  "corr_other": {best: others[best]} if best else {},
                  "noise_ratio": float(np.sqrt(np.mean(res[c][m] ** 2)) / p.noise[c]) if p.noise[c] > 0 else None}
    peak = _force_peak(p, res)
    noise = noise_sse(p, m)
    lines = [f"residual {np.sqrt(total / max(noise, 1e-300)):.1f}x the sensor noise (E_M-weighted rms)",
             f"shares: displacement {group['displacement']:.0%}, force {group['force']:.0%}; "
             f"largest channel {max(share, key=share.get)} ({max(share.values()):.0%})",
             "orders of the raw residual: " + ", ".join(f"{k.replace('order_', '')} {v:.0%}"
                                                       for k, v in orders.items() if v >= 0.05)]
    for c, f in per.items():
        if f["share"] >= 0.15:
            bits = [f"{c}: {f['share']:.0%} of the residual", f"corr. with its simulated signal {f['corr_signal']:+.2f}",
                    f"with its rate {f['corr_rate']:+.2f}"]
            bits += [f"with {o} {v:.2f}" for o, v in f["corr_other"].items()]
            lines.append(", ".join(bits))
    if peak:
        lines.append(f"force envelope residual peaks at {peak['speed_rpm']:.0f} rpm "
                     f"(half-height width {peak['width_rpm']:.0f} rpm)")
    return {"features": lines, "group_share": group, "channel": per, "orders": orders,
            "force_peak": peak, "noise_ratio": float(np.sqrt(total / max(noise, 1e-300)))}


def _force_peak(p: Pair, res: dict) -> dict | None:
    """Where the force channels' residual order-1 amplitude peaks against speed."""
    forces = [c for c in p.channels if p.kinds[c] == "force"]
    m = (p.train | p.hold) & (p.speed > 5.0)
    if not forces or not m.any():
        return None
    amp = np.sqrt(sum(np.abs(demodulate(res[c], p.angle, 1.0)) ** 2 for c in forces))[m]
    w = p.speed[m] * RPM
    bins = np.linspace(w.min(), w.max(), 41)
    idx = np.clip(np.digitize(w, bins) - 1, 0, 39)
    prof = np.array([amp[idx == i].mean() if np.any(idx == i) else 0.0 for i in range(40)])
    mid = 0.5 * (bins[1:] + bins[:-1])
    k = int(np.argmax(prof))
    above = mid[prof >= 0.5 * prof[k]]
    return {"speed_rpm": float(mid[k]), "amplitude_N": float(prof[k]),
            "width_rpm": float(above.max() - above.min()) if above.size else 0.0,
            "profile_rpm": mid.tolist(), "profile_N": prof.tolist()}
