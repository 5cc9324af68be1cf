"""The flexible housing of the machine-level loop: the housing's corners in series with its feet.

Section 4.3 of the paper sees a strong foot-force resonance near 800 rpm with little tub
motion and blames "motion of the housing, possibly due to flexion of the housing
structure"; the rigid-body model's housing sits on its stiff rubber feet (about 2300 N/mm
each), so its bounce and rocking modes lie far above the spin speeds. The lumped form
used here: each foot carries the housing through a flexible bottom-plate corner, a
spring k_c (N/m) with a dashpot c_c (N s/m) in parallel, in series with the foot law. The
corner is massless (the plate's own mass stays in the housing body), so the force the
load cell under the foot measures is the force the corner puts into the housing, which
is what the assembly reports for a foot. Soft corners bring the housing's bounce and
rocking on its feet down into the spin range; the resonance then shows in the foot forces
and barely in the tub's motion.

- `CornerFoot`: the series law with the step interface of the registry's stateful laws,
  plugged into the assembly through the `law` hook of `washlab.machine.forces.elements.make_law`
  (the same hook as the virtual lab's truth laws): `with_housing_corners(spec, k_c, c_c)`.
- `HousingSurrogate`: the same change predicted without a simulation, from a simulation
  of the base model: the housing as a rigid body (vertical, roll, pitch) on its four feet,
  driven by the load the base run's foot forces imply, its feet made series with the
  corners (a linear, frequency-domain model). The loop uses it to screen the candidate and
  for the fit's first estimate only: it leaves out the tub's coupling to the housing (the
  corners change the tub's P_TC motion at 800 rpm from 1.4 to 0.5 mm on the housing run)
  and reads a simulated 45 kN/m corner as 10.5 kN/m, so the fit itself runs on
  simulations (washlab.machine.loop.lsq).
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from washlab.machine.errors import MachineInputError
from washlab.machine.forces.elements import make_law, Foot, preload_compression
from washlab.components.laws.feet import MaxwellFoot

FEET = ("LF", "LB", "RF", "RB")
GRAVITY = 9.80665


@dataclass
class CornerChoice:
    """A foot slot filled by `CornerFoot` (the `law` hook of washlab.machine.forces.elements)."""

    family: str
    model: str
    params: dict
    law: object
    source: str = "washlab loop: flexible housing corner"


class CornerFoot:
    """A foot law in series with a flexible housing corner (k_c, c_c in parallel).

    z, v: compression (m) and its rate at the housing point R (as the assembly gives a
    foot); state = (z_m, v_m, base foot state...), z_m the foot's own compression. Each
    step solves the series balance k_c (z - z_m) + c_c (v - v_m) = F_foot(z_m, v_m) with
    backward-Euler rates over the step (`exact_update`); the force is the foot's, which
    equals the corner's.

    >>> from washlab.machine.model.spec import ComponentChoice
    >>> foot = ComponentChoice("foot", "foot_linear", dict(k_z=1e6, c_z=0.0, k_x=0.0,
    ...                        k_y=0.0, c_x=0.0, c_y=0.0), "")
    >>> law = CornerFoot(foot, k_c=1e6, c_c=0.0)
    >>> s = law.initial_state(None, 2e-4)       # two equal springs in series share z
    >>> round(float(s[0]) * 1e6, 6), round(law.force(s, 2e-4, 0.0), 6)
    (100.0, 100.0)
    """

    def __init__(self, base_choice, *, k_c: float, c_c: float):

        if not (k_c > 0 and c_c >= 0):
            raise MachineInputError(f"housing corner: k_c must be > 0 and c_c >= 0 (got {k_c}, {c_c})")
        self.base, self.stateful = make_law(base_choice)
        self.params = dict(base_choice.params)
        self.k_c, self.c_c = float(k_c), float(c_c)
        # the paper's Maxwell foot (Eq. 12-14) gets a closed-form Newton step in plain floats:
        # this law runs inside every residual evaluation of the solver
        self.maxwell = isinstance(self.base, MaxwellFoot)
        if self.maxwell:
            q = self.params
            self._k = tuple(float(q[n]) for n in ("k0", "k1", "k2", "k3", "k4", "c1", "c0"))

    # -- the base foot
    def _base_state(self, z):
        if not self.stateful:
            return np.zeros(0)
        return np.atleast_1d(np.asarray(self.base.initial_state(self.params, z), float))

    def _foot(self, s_old, zm_old, zm, dt):
        vm = (zm - zm_old) / dt
        if not self.stateful:
            return float(self.base(zm, vm, **self.params)), s_old
        b = self.base
        if hasattr(b, "exact_update"):
            s = b.exact_update(s_old, zm_old, zm, dt, self.params)
        elif hasattr(b, "update"):
            s = b.update(s_old, zm, self.params)
        else:       # implicit Euler would need the law's Jacobian; one explicit step is enough
            s = s_old + dt * b.state_derivative(s_old, zm, vm, self.params)
        return float(b.force(s, zm, vm, self.params)), np.atleast_1d(np.asarray(s, float))

    def _static(self, zm):
        if not self.stateful:
            return float(self.base(zm, 0.0, **self.params))
        return float(self.base.force(self._base_state(zm), zm, 0.0, self.params))

    # -- step interface
    def initial_state(self, params=None, z: float = 0.0):
        """Static series balance at housing compression z: k_c (z - z_m) = F_static(z_m)."""
        from scipy.optimize import brentq

        z = float(z)
        f_z = self._static(z)
        lo = z - abs(f_z) / self.k_c - 1e-6

        def g(zm):
            return self.k_c * (z - zm) - self._static(zm)

        zm = z if g(z) >= 0 else float(brentq(g, lo, z, xtol=1e-15))
        return np.concatenate(([zm, 0.0], self._base_state(zm)))

    def _maxwell_update(self, state, z_old, z_new, dt):
        k0, k1, k2, k3, k4, c1, c0 = self._k
        zm_old, u_old = float(state[0]), float(state[2])
        kc, cc = self.k_c, self.c_c
        tau = c1 / k4
        a = math.exp(-dt / tau)
        b = tau * (1.0 - a) / dt               # w = a (zm_old - u_old) + b (zm - zm_old)
        w0 = a * (zm_old - u_old)
        rhs = kc * z_new + cc * (z_new - z_old) / dt
        zm = zm_old + 0.5 * (z_new - z_old)
        for _ in range(20):
            d = zm - zm_old
            el = zm * (k0 + zm * (k1 + zm * (k2 + zm * k3)))
            g = rhs - kc * zm - cc * d / dt - el - c0 * d / dt - k4 * (w0 + b * d)
            dg = -kc - (cc + c0) / dt - (k0 + zm * (2 * k1 + zm * (3 * k2 + 4 * k3 * zm))) - k4 * b
            step = -g / dg
            zm += step
            if abs(step) < 1e-15:
                break
        w = w0 + b * (zm - zm_old)
        return np.array([zm, (zm - zm_old) / dt, zm - w])

    def exact_update(self, state, z_old, z_new, dt, params=None):
        if self.maxwell:
            return self._maxwell_update(state, z_old, z_new, dt)
        zm_old, s_old = float(state[0]), np.asarray(state[2:], float)
        v_h = (z_new - z_old) / dt
        kc, cc = self.k_c, self.c_c

        def g(zm):
            f, s = self._foot(s_old, zm_old, zm, dt)
            return kc * (z_new - zm) + cc * (v_h - (zm - zm_old) / dt) - f, s

        zm = zm_old + (z_new - z_old) * 0.5
        h = 1e-9
        r, s = g(zm)
        slope = (g(zm + h)[0] - r) / h                 # chord method: one slope per step
        for _ in range(60):
            dz = -r / slope
            zm += dz
            r, s = g(zm)
            if abs(dz) < 1e-14:
                break
        return np.concatenate(([zm, (zm - zm_old) / dt], s))

    def force(self, state, z, v, params=None):
        zm, vm = float(state[0]), float(state[1])
        if self.maxwell:
            k0, k1, k2, k3, k4, c1, c0 = self._k
            return zm * (k0 + zm * (k1 + zm * (k2 + zm * k3))) + c0 * vm + k4 * (zm - float(state[2]))
        if not self.stateful:
            return float(self.base(zm, vm, **self.params))
        return float(self.base.force(np.asarray(state[2:], float), zm, vm, self.params))


def with_housing_corners(spec, k_c: float, c_c: float, name: str | None = None):
    """A copy of MachineSpec `spec` whose four feet carry the housing through flexible
    corners (k_c N/m, c_c N s/m each)."""
    comps = dict(spec.components)
    for s in FEET:
        base = comps[f"foot_{s}"]
        law = CornerFoot(base, k_c=k_c, c_c=c_c)
        comps[f"foot_{s}"] = CornerChoice("foot", f"{base.model}+housing_corner",
                                          {**dict(base.params), "k_c": float(k_c), "c_c": float(c_c)},
                                          law)
    return dataclasses.replace(spec, components=comps, name=name or f"{spec.name}+housing_corner")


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
