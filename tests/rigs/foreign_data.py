"""Recordings another lab might send washlab (test helper, not a test module).

Written independently of washlab's virtual lab and shipped generators: its own specimen
laws, its own channel names, units, signs and zero offsets, and the defects of real
recordings, each switchable on its own:

- "taper": amplitude ramped in and out with a cosine over `taper_periods` periods;
- "short": only `short_periods` steady periods between the ramps;
- "drift": slow laser drift of the displacement (`drift` m over the record, quadratic);
- "noise": white noise on both channels (`noise_x` m, `noise_f` N, 1 sigma);
- "spikes": a few single-sample spikes on force and displacement;
- "dropout": a short stretch where the displacement holds its last value;
- "transient": an actuator ring-down at the start (another frequency, decaying);
- "midcycle": the record starts in mid-cycle (an arbitrary phase of the excitation).

A specimen is a foot (rubber: stiffness, viscous damping and a little friction around a
preload), a strut (spring + friction damper, a Coulomb force with a smooth tanh
transition plus viscous damping, plus the load cell's offset) or a bushing (rotational
stiffness with a little friction, swept slowly about one axis). Everything is SI inside;
the raw channels are converted to the lab's units at the end (`LAB_UNITS`).

`truth_cycle(spec, freq, amp, n)` is the noise-free steady cycle on washlab's phase grid
(phase 0 at the upward crossing of the displacement), to compare averaged cycles with.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from nptdms import ChannelObject, GroupObject, RootObject, TdmsWriter

LBF = 4.4482216152605            # N per lbf
INCH = 0.0254                    # m per inch


@dataclass
class Foot:
    """A rubber foot: F = k z + c v + Ff tanh(v / v0), z the compression from unloaded."""
    k: float = 8.5e5             # N/m
    c: float = 1400.0            # N s/m
    friction: float = 1.5        # N
    v0: float = 2e-3             # m/s, width of the friction transition
    preload: float = 180.0       # N, static load: the mean compression is preload / k

    def force(self, z, v):
        return self.k * z + self.c * v + self.friction * np.tanh(v / self.v0)

    def mean_z(self, amp: float) -> float:
        return self.preload / self.k


@dataclass
class Strut:
    """A strut on its rig: spring k_s (compressed to `spring_length_mid` at mid stroke, free
    length z0) + friction damper F0 tanh(v / v0) + C v, + the load cell's offset."""
    F0: float = 22.0             # N
    v0: float = 4e-3             # m/s
    C: float = 75.0              # N s/m
    k_s: float = 3100.0          # N/m
    z0: float = 0.110            # m, free spring length (washlab holds it)
    spring_length_mid: float = 0.072   # m (washlab's rig assumption, data/fit/rigs.toml)
    cell_offset: float = 4.0     # N, what the load cell reads with nothing on it

    def force(self, z, v):
        spring = self.k_s * (self.z0 - (self.spring_length_mid - z))
        return spring + self.F0 * np.tanh(v / self.v0) + self.C * v + self.cell_offset

    def mean_z(self, amp: float) -> float:
        return 0.0


@dataclass
class Bushing:
    """A rubber bushing on a static rig: T = K theta + Tf tanh(omega / w0), a little
    hysteresis (the rig sweeps slowly), about one axis (`axis`, x' or y')."""
    K: float = 95.0              # N m/rad
    friction: float = 0.03       # N m
    w0: float = 2e-3             # rad/s
    axis: str = "x'"
    kind: str = "upper"

    def force(self, z, v):
        return self.K * z + self.friction * np.tanh(v / self.w0)

    def mean_z(self, amp: float) -> float:
        return 0.0


@dataclass
class Defects:
    on: set = field(default_factory=set)
    taper_periods: float = 3.0
    short_periods: int = 7
    steady_periods: int = 30
    drift: float = 20e-6          # m over the record
    noise_x: float = 0.5e-6       # m
    noise_f: float = 0.4          # N
    spike_f: float = 60.0         # N, height of force spikes
    spike_x: float = 0.2e-3       # m, height of displacement spikes
    n_spikes: int = 4
    dropout: float = 0.015        # s held
    transient: float = 0.4        # of the amplitude, at t = 0
    transient_tau: float = 0.25   # s
    lead: float = 0.3             # s of rest before the excitation (not with "midcycle")


def excitation(freq: float, amp: float, rate: float, d: Defects, rng):
    """(t, displacement about its mean, velocity, steady mask) of the drive, noise free."""
    steady = d.short_periods if "short" in d.on else d.steady_periods
    ramp = d.taper_periods if "taper" in d.on else 0.0
    phase0 = rng.uniform(0.15, 0.85) if "midcycle" in d.on else 0.0
    lead = 0.0 if "midcycle" in d.on else d.lead
    tail = 0.0 if "midcycle" in d.on else d.lead
    duration = lead + (2 * ramp + steady) / freq + tail
    t = np.arange(int(np.ceil(duration * rate))) / rate
    s = (t - lead) * freq + phase0                    # excitation periods since its start
    w = 2 * np.pi * freq
    total = 2 * ramp + steady + phase0
    env = np.ones_like(t)
    denv = np.zeros_like(t)
    if ramp > 0:
        up = np.clip(s / ramp, 0.0, 1.0)
        down = np.clip((total - s) / ramp, 0.0, 1.0)
        env = 0.5 - 0.5 * np.cos(np.pi * np.minimum(up, down))
        env_dot_up = np.where((s > 0) & (s < ramp), 0.5 * np.pi * np.sin(np.pi * up) * freq / ramp, 0.0)
        env_dot_dn = np.where((s > total - ramp) & (s < total),
                              -0.5 * np.pi * np.sin(np.pi * down) * freq / ramp, 0.0)
        denv = env_dot_up + env_dot_dn
    on = (s >= 0) & (s <= total)
    env = np.where(on, env, 0.0)
    x = amp * env * np.sin(2 * np.pi * s)
    v = amp * (env * w * np.cos(2 * np.pi * s) + denv * np.sin(2 * np.pi * s))
    v = np.where(on, v, 0.0)
    if "transient" in d.on:
        wt = 2 * np.pi * 2.7 * freq
        decay = np.exp(-t / d.transient_tau)
        x = x + d.transient * amp * decay * np.sin(wt * t)
        v = v + d.transient * amp * decay * (wt * np.cos(wt * t) - np.sin(wt * t) / d.transient_tau)
    mask = on & (s >= ramp) & (s <= total - ramp)
    return t, x, v, mask


def record(spec, freq: float, amp: float, rate: float, defects: Defects | None = None,
           seed: int = 0) -> dict:
    """The measured displacement and force (SI, with the defects) and their truth."""
    d = defects or Defects()
    rng = np.random.default_rng(seed)
    t, x, v, mask = excitation(freq, amp, rate, d, rng)
    z = spec.mean_z(amp) + x
    f_true = spec.force(z, v)
    z_meas, f_meas = z.copy(), f_true.copy()
    if "drift" in d.on:
        u = t / t[-1]
        z_meas += d.drift * (0.6 * u + 0.4 * u ** 2)
    if "noise" in d.on:
        z_meas += d.noise_x * rng.standard_normal(t.size)
        f_meas += d.noise_f * rng.standard_normal(t.size)
    if "spikes" in d.on:
        where = np.flatnonzero(mask)
        picks = rng.choice(where, size=2 * d.n_spikes, replace=False)
        signs = rng.choice([-1.0, 1.0], size=picks.size)
        f_meas[picks[:d.n_spikes]] += signs[:d.n_spikes] * d.spike_f
        z_meas[picks[d.n_spikes:]] += signs[d.n_spikes:] * d.spike_x
    if "dropout" in d.on:
        where = np.flatnonzero(mask)
        i0 = where[where.size // 2]
        n = max(2, int(d.dropout * rate))
        z_meas[i0:i0 + n] = z_meas[i0 - 1]
    return {"t": t, "z": z_meas, "f": f_meas, "z_true": z, "f_true": f_true, "steady": mask,
            "rate": rate, "freq": freq, "amp": amp}


def truth_cycle(spec, freq: float, amp: float, n: int = 256) -> tuple[np.ndarray, np.ndarray]:
    """Noise-free steady cycle (z, F) at phases j / n, phase 0 an upward crossing."""
    phase = np.arange(n) / n
    w = 2 * np.pi * freq
    z = spec.mean_z(amp) + amp * np.sin(2 * np.pi * phase)
    v = amp * w * np.cos(2 * np.pi * phase)
    return z, spec.force(z, v)


# ------------------------------------------------------------------ the foreign lab's files

# How the foreign lab records: channel name, unit, raw = (si / unit) * sign - zero.
FOOT_LAB = {"group": "Pruefstand 3",
            "displacement": ("Weg Laser", "um", 1.0, -350.0),     # laser zero 350 um into the foot
            "force": ("Kraft KMD", "lbf", -1.0, 0.0)}              # tension positive
STRUT_LAB = {"group": "Daempfer",
             "displacement": ("Hub", "inch", -1.0, 0.0),           # extension positive
             "force": ("Kraft", "kN", 1.0, 0.0)}
BUSHING_LAB = {"group": "Torsion",
               "displacement": ("Winkel", "deg", 1.0, 0.02),        # encoder zero 0.02 deg off
               "force": ("Moment", "N mm", -1.0, 0.0)}             # the other way round
_FACTOR = {"um": 1e-6, "inch": INCH, "in": INCH, "lbf": LBF, "kN": 1e3, "mm": 1e-3, "N": 1.0,
           "deg": np.pi / 180, "N mm": 1e-3}
_LABS = {"foot": FOOT_LAB, "strut": STRUT_LAB, "bushing": BUSHING_LAB}
_SIGNALS = {"bushing": ("angle", "torque")}


def lab_map(rig: str, *, fmt: str = "tdms") -> str:
    """The foreign lab's channel map (TOML) for `rig` ("foot" or "strut")."""
    lab = _LABS[rig]
    lines = [f'rig = "{rig}"']
    if fmt == "tdms":
        lines.append(f'group = "{lab["group"]}"')
    for sig, canonical in zip(("displacement", "force"), _SIGNALS.get(rig, ("displacement", "force"))):
        name, unit, sign, zero = lab[sig]
        # raw = si / factor * sign - zero  ->  si = (raw * sign + zero * sign) * factor
        lines += ["", f"[signals.{canonical}]", f'channel = "{name}"', f'unit = "{unit}"',
                  f"scale = {sign}", f"offset = {zero * sign}"]
    lines += ["", "[conditions]", 'specimen = { property = "Probe", default = "unknown" }']
    if rig == "bushing":
        lines += ['bushing_type = { property = "Lager" }', 'bushing_axis = { property = "Achse" }']
    else:
        lines += ['excitation_frequency = { property = "Frequenz", unit = "Hz" }',
                  'excitation_amplitude = { property = "Amplitude", unit = "mm" }']
    if rig == "foot":
        lines.append('preload = { property = "Vorlast", unit = "N" }')
    return "\n".join(lines) + "\n"


def _raw(rig: str, rec: dict) -> dict[str, tuple[str, np.ndarray]]:
    lab = _LABS[rig]
    out = {}
    for sig, key in (("displacement", "z"), ("force", "f")):
        name, unit, sign, zero = lab[sig]
        out[sig] = (name, unit, rec[key] / _FACTOR[unit] * sign - zero)
    return out


def _properties(rec: dict, spec) -> dict:
    if isinstance(spec, Bushing):
        return {"Probe": "B-2", "Lager": spec.kind, "Achse": spec.axis}
    props = {"Frequenz": float(rec["freq"]), "Amplitude": float(rec["amp"] * 1e3),
             "Probe": "F-17" if isinstance(spec, Foot) else "D-4"}
    if isinstance(spec, Foot):
        props["Vorlast"] = float(spec.preload)
    return props


def write_tdms(path: Path, rig: str, rec: dict, spec) -> Path:
    """The recording as the foreign lab's TDMS file."""
    lab = _LABS[rig]
    channels = []
    for name, unit, values in _raw(rig, rec).values():
        channels.append(ChannelObject(lab["group"], name, values.astype(np.float64), properties={
            "wf_increment": 1.0 / rec["rate"], "wf_start_offset": 0.0,
            "wf_start_time": np.datetime64("2026-11-03T14:05:00"), "unit_string": unit}))
    with TdmsWriter(str(path)) as w:
        w.write_segment([RootObject(properties=_properties(rec, spec)),
                         GroupObject(lab["group"]), *channels])
    return path


def write_csv(path: Path, rig: str, rec: dict, spec, *, time_column: bool = False) -> Path:
    """The recording as CSV with a TOML sidecar (units, sample rate or a time column in ms)."""
    raw = _raw(rig, rec)
    names = [v[0] for v in raw.values()]
    cols = [v[2] for v in raw.values()]
    side = []
    if time_column:
        names = ["Zeit"] + names
        cols = [rec["t"] * 1e3] + cols
        side.append('time_column = "Zeit"')
    else:
        side.append(f"sample_rate = {rec['rate']}")
    side.append("[units]")
    if time_column:
        side.append('Zeit = "ms"')
    side += [f'"{name}" = "{unit}"' for name, unit, _ in raw.values()]
    side.append("[conditions]")
    for k, v in _properties(rec, spec).items():
        side.append(f"{k} = {v!r}" if not isinstance(v, str) else f'{k} = "{v}"')
    table = np.column_stack(cols)
    with open(path, "w", encoding="utf-8") as fh:
        fh.write(",".join(names) + "\n")
        np.savetxt(fh, table, delimiter=",", fmt="%.9g")
    Path(str(path) + ".toml").write_text("\n".join(side) + "\n", encoding="utf-8")
    return path
