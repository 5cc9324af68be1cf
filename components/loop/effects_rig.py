"""Effects of the rig between the specimen and the sensors (issue 24): a fixture or
actuator mode that rings after a reversal, and an actuator that lags the displacement
the rig records.

- `fixture_mode`: a mass on a spring and damper between the specimen and the load cell
  (the specimen's far end on a fixture mass m that rests on the load cell through k_f,
  c_f). Where the specimen moves the mass little, the load cell reads the specimen's
  force through the mode's transfer function
      H(s) = (w_n^2 + 2 zeta w_n s) / (s^2 + 2 zeta w_n s + w_n^2),
  evaluated per cycle on its harmonics (periodic steady state, exact): a sudden change of
  the force (a friction damper's reversal) rings at f_n.
- `actuator_lag`: the specimen sees the recorded displacement delayed by tau,
  x(t - tau), shifted per cycle on its harmonics.

Both act on the whole specimen (the rig's companions, the strut spring, too), since the
fixture carries and the actuator drives all of it; the rig's offsets stay as they are.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from washlab.components.fitting.forward import COMPONENTS, Group
from washlab.components.loop.effect_base import Effect, grid_of, grid_product, periodic_shift
from washlab.components.params import Param, scaled


def companions_force(family: str, values, g: Group) -> np.ndarray:
    """The rig's companion forces (the strut spring, ...) of the component identifying
    `family`, (B, M, N); zero where it has none."""
    out = 0.0
    for comp in COMPONENTS.values():
        if comp.family == family:
            for spec in comp.companion_specs():
                out = out + comp.companion_force(spec, values, g)
    return out


def mode_response(f_n: np.ndarray, zeta: np.ndarray, n: int, dt: np.ndarray) -> np.ndarray:
    """H at the harmonics of cycles of n samples at steps dt (M,), for natural
    frequencies f_n (Hz) and damping ratios zeta (B,): (B, M, n // 2 + 1)."""
    w = 2.0 * np.pi * np.arange(n // 2 + 1)[None, None, :] / (n * np.asarray(dt)[None, :, None])
    wn = 2.0 * np.pi * np.asarray(f_n, dtype=float)[:, None, None]
    z = np.asarray(zeta, dtype=float)[:, None, None]
    s = 1j * w
    return (wn ** 2 + 2.0 * z * wn * s) / (s ** 2 + 2.0 * z * wn * s + wn ** 2)


def fixture_mode(damper, values, g, aux):
    rig = companions_force("strut_damper", values, g)
    total = damper(g) + rig
    n = g.z.shape[-1]
    H = mode_response(values["fixture_frequency"], values["fixture_damping"], n, g.dt)
    return np.fft.irfft(np.fft.rfft(total, axis=-1) * H, n, axis=-1) - rig


def actuator_lag(damper, values, g, aux):
    tau = np.asarray(values["actuator_delay"], dtype=float)
    rig = companions_force("strut_damper", values, g)
    out = None
    n = g.z.shape[-1]
    for u in np.unique(tau):
        idx = np.flatnonzero(tau == u)
        frac = np.full((1, g.z.shape[0]), u) / (n * g.dt[None, :])
        gz = dataclasses.replace(g, z=periodic_shift(g.z, frac)[0], v=periodic_shift(g.v, frac)[0])
        sub = {k: np.asarray(v)[idx] for k, v in values.items()}
        f = damper(gz, sub) + companions_force("strut_damper", sub, gz) - (
            rig[idx] if np.ndim(rig) else rig)
        if out is None:
            out = np.empty((tau.size,) + f.shape[1:])
        out[idx] = f
    return out


RIG_EFFECTS = (
    Effect("fixture_mode",
           "a fixture or actuator mode: a mass on a spring and damper between the specimen "
           "and the load cell, natural frequency fixture_frequency, damping ratio "
           "fixture_damping; the load cell reads the specimen force through it",
           "ringing after each reversal (where a friction force changes fast) at one "
           "frequency in every experiment, a few periods of it: concentrated after "
           "reversals, larger at higher frequencies",
           (Param("fixture_frequency", "Hz", 100.0, scaled(1.0, f_min=1), scaled(500.0, f_max=1),
                  doc="natural frequency of the mode"),
            Param("fixture_damping", "1", 0.1, 1e-3, 2.0, doc="damping ratio of the mode")),
           fixture_mode,
           grid=grid_product(
               fixture_frequency=lambda s: np.geomspace(3.0, 60.0, 7) * s["f_max"],
               fixture_damping=lambda s: [0.03, 0.1, 0.3]),
           families=("strut_damper",),
           notes=("the whole specimen force (strut spring included) passes the mode",)),
    Effect("actuator_lag",
           "actuator lag: the specimen sees the recorded displacement delayed, "
           "x(t - actuator_delay) (a servo that follows its command, recorded as the "
           "displacement)",
           "a residual like minus the delay times the force's rate: largest where the force "
           "changes fast (after reversals), growing with the frequency",
           (Param("actuator_delay", "s", 1e-3, 0.0, scaled(0.25, f_max=-1),
                  doc="delay of the specimen's motion behind the recorded displacement "
                      "(within a quarter of the shortest period)"),),
           actuator_lag,
           grid=grid_of("actuator_delay", lambda s: np.geomspace(1e-3, 1e-1, 7) / s["f_max"]),
           families=("strut_damper",), neutral={"actuator_delay": 0.0},
           notes=("the whole specimen (strut spring included) sees the delayed motion",)),
)
