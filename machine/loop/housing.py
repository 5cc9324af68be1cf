"""The housing_mode candidate of the machine-level loop, and its surrogate.

`HousingSurrogate` predicts, without a simulation, what flexible housing corners
(washlab.machine.forces.corner) change in a simulation of the base model: the housing as
a rigid body (vertical, roll, pitch) on its four feet, driven by the load the base run's
foot forces imply, its feet made series with the corners (a linear, frequency-domain
model). The loop uses it to screen the candidate and for the fit's first estimate only:
it leaves out the tub's coupling to the housing (the corners change the tub's P_TC motion
at 800 rpm from 1.4 to 0.5 mm on the housing run) and reads a simulated 45 kN/m corner as
10.5 kN/m, so the fit itself runs on simulations (washlab.machine.loop.lsq).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import math

import numpy as np
from scipy.optimize import minimize

from washlab.machine.forces.corner import FEET, with_housing_corners
from washlab.machine.forces.elements import Foot, preload_compression
from washlab.machine.loop.lstsq_tools import clip
from washlab.machine.model.effects import HOUSING

GRAVITY = 9.80665


@dataclass
class HousingSurrogate:
    """The housing (vertical z, roll theta_x, pitch theta_y) on its four feet as a linear
    model, driven by the load that a base run's foot forces imply (module docstring)."""

    mass_matrix: np.ndarray          # 3 x 3: M, I about the housing's centre of mass
    B: np.ndarray                    # 4 x 3: vertical displacement at foot i per (z, tx, ty)
    T: np.ndarray                    # 3 x 3: housing displacement at the P_TC mount per (z, tx, ty)
    k_f: np.ndarray                  # (4,) foot tangent stiffness at the preload (N/m)
    c_f: np.ndarray                  # (4,) foot tangent damping (N s/m)
    info: dict = field(default_factory=dict)

    @classmethod
    def from_spec(cls, spec, mount_point: str = "P_TC") -> "HousingSurrogate":
        h = spec.bodies["housing"]
        c = np.asarray(h.com, float)
        J = h.inertia_tensor()
        Mq = np.zeros((3, 3))
        Mq[0, 0] = h.mass
        Mq[1:, 1:] = J[:2, :2]
        total = sum(b.mass for b in spec.bodies.values())
        B, k, cf = [], [], []
        for s in FEET:
            r = spec.point(f"R_{s}") - c
            B.append([1.0, r[1], -r[0]])
            choice = spec.components[f"foot_{s}"]
            foot = Foot(choice, preload_compression(choice, total * GRAVITY / 4.0))
            K, C = foot.tangent()
            k.append(K[2])
            cf.append(C[2])
        rp = spec.point(mount_point) - c
        T = np.array([[0.0, 0.0, rp[2]], [0.0, -rp[2], 0.0], [1.0, rp[1], -rp[0]]])
        return cls(Mq, np.array(B), T, np.array(k), np.array(cf),
                   {"housing_mass_kg": float(h.mass), "foot_stiffness_N_per_m": [float(x) for x in k]})

    def prepare(self, forces: np.ndarray, dt: float, decimate: int = 4) -> dict:
        """What `change` needs of a base run (foot forces (4, N) at step dt), computed once:
        the forces averaged over blocks of `decimate` samples (the housing's response lies
        far below the grid's Nyquist frequency), their spectra, the base housing motion and
        the load on the housing."""
        f = np.asarray(forces, float)
        f = f - f[:, :1]                                  # dynamic part (the run starts at rest)
        n = f.shape[1]
        m = n // decimate
        fc = f[:, :m * decimate].reshape(4, m, decimate).mean(axis=2)
        h = dt * decimate
        nfft = int(2 ** np.ceil(np.log2(2 * m)))
        F = np.fft.rfft(fc, nfft, axis=1)
        w = 2.0 * np.pi * np.fft.rfftfreq(nfft, h)
        kb = self.k_f[:, None] + 1j * w[None, :] * self.c_f[:, None]
        Qb = np.linalg.pinv(self.B) @ (-F / kb)            # (3, nf): base housing motion
        W2 = (w ** 2)[:, None, None] * self.mass_matrix[None]
        Kb = np.einsum("ia,if,ib->fab", self.B, kb, self.B)
        P = np.einsum("fab,bf->fa", Kb - W2, Qb)            # the load on the housing
        t_c = (np.arange(m) * decimate + 0.5 * (decimate - 1)) * dt
        return {"n": n, "m": m, "nfft": nfft, "w": w, "kb": kb, "Qb": Qb, "W2": W2, "P": P,
                "t_c": t_c, "t": np.arange(n) * dt}

    def change(self, base: dict, k_c: float, c_c: float) -> tuple[np.ndarray, np.ndarray]:
        """(foot-force change (4, N), P_TC displacement change (3, N)) that corners
        (k_c, c_c) make to a base run prepared by `prepare`."""
        w, kb = base["w"], base["kb"]
        kc = k_c + 1j * w * c_c
        kn = 1.0 / (1.0 / kb + 1.0 / kc[None, :])
        B = self.B
        Kn = np.einsum("ia,if,ib->fab", B, kn, B)
        Qn = np.linalg.solve(Kn - base["W2"], base["P"][..., None])[..., 0].T
        Qb = base["Qb"]
        dF = -(kn * (B @ Qn)) + kb * (B @ Qb)
        dX = -(self.T @ (Qn - Qb))
        m, nfft = base["m"], base["nfft"]
        dF = np.fft.irfft(dF, nfft, axis=1)[:, :m]
        dX = np.fft.irfft(dX, nfft, axis=1)[:, :m]
        t, t_c = base["t"], base["t_c"]
        return (np.array([np.interp(t, t_c, x) for x in dF]),
                np.array([np.interp(t, t_c, x) for x in dX]))

    def frequencies(self, k_c: float | None = None) -> list[float]:
        """Undamped frequencies (Hz) of the housing's bounce, roll and pitch on its feet
        (in series with corners k_c, if given), ascending."""
        k = self.k_f if k_c is None else 1.0 / (1.0 / self.k_f + 1.0 / k_c)
        K = self.B.T @ np.diag(k) @ self.B
        lam = np.linalg.eigvals(np.linalg.solve(self.mass_matrix, K)).real
        return [float(x) for x in np.sort(np.sqrt(np.abs(lam)) / (2 * np.pi))]


# -- the candidate (washlab.machine.loop.candidates) ------------------------------------

def candidate_surrogate(ctx, params, base=None):
    base = ctx.base if base is None else base
    h = ctx.housing()
    feet = [c for c in ctx.pair.channels if c.startswith("force_")]
    dF, dX = h.change(ctx.housing_base(base, feet), params["k_c"], params["c_c"])
    out = dict(base)
    for i, c in enumerate(feet):
        out[c] = base[c] + dF[i]
    for i, c in enumerate(("disp_x", "disp_y", "disp_z")):
        if c in out:
            out[c] = base[c] + dX[i]
    return out


def candidate_fit(ctx, target, mask, meas=None, base=None):
    """Grid in (log k_c, log c_c), then Nelder-Mead on the surrogate: the screening and
    the first estimate of the least-squares fit on simulations. Reading a
    simulation back (`meas` given: a space mapping, unused by the loop's default fit) searches 20 times beyond the
    bounds and does not clip: the surrogate, which leaves out the tub's coupling to the
    housing, reads a simulated corner softer than it is (on the housing run about 4x),
    and a read-back clipped at the bound would stall the mapping."""
    p = ctx.pair
    readback = meas is not None
    meas = p.meas if meas is None else meas
    kc_p, cc_p = HOUSING
    wide = 20.0 if readback else 1.0

    def sse(x):
        pred = candidate_surrogate(ctx, {"k_c": math.exp(x[0]), "c_c": math.exp(x[1])}, base)
        return sum(float(np.sum((p.weights[c] * ((meas[c] - pred[c])[mask] - (meas[c] - pred[c])[mask].mean())) ** 2))
                   for c in p.channels)

    lk = np.linspace(math.log(kc_p.lower / wide), math.log(kc_p.upper), 22 + (5 if readback else 0))
    lc = np.linspace(math.log(cc_p.lower / wide), math.log(cc_p.upper * wide), 6 + (2 if readback else 0))
    grid = [(a, b) for a in lk for b in lc]
    best = min(grid, key=sse)
    res = minimize(sse, np.array(best), method="Nelder-Mead",
                   options={"xatol": 1e-3, "fatol": 1e-12, "maxfev": 120})
    x = res.x if res.fun <= sse(np.array(best)) else np.array(best)
    if readback:
        params = {"k_c": math.exp(x[0]), "c_c": math.exp(x[1])}
    else:
        params = {"k_c": clip(kc_p, math.exp(x[0])), "c_c": clip(cc_p, math.exp(x[1]))}
    return params, candidate_surrogate(ctx, params, base)


def candidate_apply(ctx, params, target):
    return with_housing_corners(ctx.spec, params["k_c"], params["c_c"], name=ctx.spec.name), ctx.scenario


def candidate_fit_info(ctx, params) -> dict:
    """The fitted housing's modes (the surrogate's bounce, roll, pitch on feet and corners)
    and the run's top drum frequency: a mode the run does not reach is no explanation."""
    return {"housing_frequencies_hz": ctx.housing().frequencies(params["k_c"]),
            "top_drum_hz": float(np.max(np.abs(ctx.pair.speed))) / (2.0 * math.pi)}


def candidate_effect_info(ctx, params) -> dict:
    return {"housing_frequencies_hz": {"rigid_corners": ctx.housing().frequencies(),
                                       "fitted": ctx.housing().frequencies(params["k_c"])}}


def candidate_internal(ctx, params):
    return np.array([math.log(params["k_c"]), math.log(params["c_c"])])


def candidate_external(ctx, x):
    return {"k_c": clip(HOUSING[0], math.exp(x[0])), "c_c": clip(HOUSING[1], math.exp(x[1]))}
