"""Truth models of the virtual lab: the specimens the virtual rigs load.

A truth model is deliberately richer than any model of the identification library
(components/), so that identification can be judged against a truth it cannot represent
exactly:

- `StrutTruth`: the strut spring of Eq. (2) in parallel with a friction damper made of a
  distributed-friction (Iwan/Masing) law of many Jenkins elements whose yield
  displacements follow a log-normal distribution, plus a power-law (shear-thinning grease)
  velocity part. The library's Iwan model (Eq. 9-10) has 5 elements and a linear dashpot.
- `FootTruth`: a progressive, non-polynomial elastic law with a smooth lift-off, plus three
  relaxation branches in the form of quasi-linear viscoelasticity (each branch relaxes the
  elastic force, so its stiffness follows the tangent stiffness through the cycle) and a
  small parallel dashpot. The library's Maxwell foot (Eq. 12-14) has a cubic K(z) and one
  branch of constant stiffness.
- `BushingTruth`: a progressive sinh angle-torque curve whose slope at zero is the Table 7
  value, a little rubber hysteresis (Masing elements) and the Table 7 viscous term.

All laws take SI units and the rig's conventions (rigs/canonical.py): displacement positive
in compression of the specimen, force positive pushing on it. States are integrated per
sample (vectorised over elements / branches); the rig is kinematic, so every law maps an
imposed displacement history onto a force history.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Protocol

import numpy as np
from scipy import optimize, signal, special

DEG = np.pi / 180.0


class FrictionModifier(Protocol):
    """A physical effect acting inside the friction integration (see strut_effects.py)."""

    def reset(self, n_elements: int) -> None: ...

    def friction_scale(self, stuck: np.ndarray, slip: np.ndarray, dx: float) -> np.ndarray | float:
        """Factor on each element's slip force for the coming sample.

        stuck: elements that did not slip in the last sample; slip: |slider motion| (m)
        of each element in the last sample; dx: the imposed displacement's step (m) into
        the coming sample."""
        ...

    def viscous_scale(self) -> float: ...

    def dissipate(self, power: float, dt: float) -> None:
        """Power (W) dissipated by the damper over the last sample of length dt (s)."""
        ...


def lognormal_quantiles(median: float, spread: float, n: int) -> np.ndarray:
    """n deterministic quantiles (mid-probability points) of a log-normal distribution."""
    p = (np.arange(n) + 0.5) / n
    return median * np.exp(spread * special.ndtri(p))


def masing(x: np.ndarray, *, stiffness: np.ndarray, slip_force: np.ndarray,
           modifiers: tuple[FrictionModifier, ...] = (), velocity: np.ndarray | None = None,
           viscous: np.ndarray | None = None, dt: float = 1.0) -> np.ndarray:
    """Force history (N) of parallel Jenkins elements (spring + Coulomb slider) driven by x.

    x: displacement history (m), starting relaxed at x[0]; stiffness (N/m) and slip_force
    (N): one value per element. Each sample, every element's trial force k (x - s) is
    clipped to its slip force and the slider s follows when it slips (Eq. 9 applied to
    many elements). `viscous` (N), if given, is a rate-dependent force added in parallel.
    `modifiers` (effects) scale the slip forces and the viscous force per sample; they are
    told the power dissipated, the total force times `velocity` (m/s).

    >>> f = masing(np.array([0.0, 1e-3, 2e-3, 0.0]), stiffness=np.array([1e4]),
    ...            slip_force=np.array([15.0]))
    >>> f.tolist()
    [0.0, 10.0, 15.0, -5.0]
    """
    x = np.asarray(x, dtype=np.float64)
    k = np.asarray(stiffness, dtype=np.float64)
    f_slip = np.asarray(slip_force, dtype=np.float64)
    for mod in modifiers:
        mod.reset(k.size)
    slider = np.full(k.size, x[0])
    out = np.empty(x.size)
    if not modifiers and viscous is None:
        # the plain law: a slipping element's slider sits where its force is the limit
        for i, xi in enumerate(x.tolist()):
            f = np.clip(k * (xi - slider), -f_slip, f_slip)
            slider = xi - f / k
            out[i] = f.sum()
        return out
    stuck = np.ones(k.size, dtype=bool)
    slip = np.zeros(k.size)
    previous = x[0]
    # a direction-dependent friction: slip limits (1 + a) F up, (1 - a) F down
    a = next((float(m.asymmetry) for m in modifiers if hasattr(m, "asymmetry")), 0.0)
    for i, xi in enumerate(x):
        limit = f_slip
        for mod in modifiers:
            limit = limit * mod.friction_scale(stuck, slip, xi - previous)
        previous = xi
        trial = k * (xi - slider)
        upper, lower = limit * (1.0 + a), -limit * (1.0 - a)
        over = (trial > upper) | (trial < lower)
        new_slider = np.where(trial > upper, xi - upper / k,
                              np.where(trial < lower, xi - lower / k, slider))
        slip = np.abs(new_slider - slider)
        slider = new_slider
        stuck = ~over
        out[i] = np.clip(trial, lower, upper).sum()
        if viscous is not None:
            scale = 1.0
            for mod in modifiers:
                scale *= mod.viscous_scale()
                if velocity is not None and hasattr(mod, "viscous_sign_scale"):
                    scale *= mod.viscous_sign_scale(velocity[i])
            out[i] += scale * viscous[i]
        if modifiers and velocity is not None:
            for mod in modifiers:
                mod.dissipate(abs(out[i] * velocity[i]), dt)
    return out


@dataclass(frozen=True)
class StrutTruth:
    """Truth strut: Eq. (2) spring + distributed Iwan friction + power-law viscous part."""

    k_s: float = 2900.0              # N/m, strut spring (Table 5: 2.9 N/mm)
    z0: float = 0.110                # m, unloaded spring length (Table 5: 110 mm)
    installation_length: float = 0.072   # m, spring length at the rig's mid position
    # (38 mm of compression: the ~110 N static load per strut of docs/paper-readings.md)
    n_elements: int = 200            # Jenkins elements of the distributed friction
    friction_force: float = 18.0     # N, sum of all slip forces (the friction plateau)
    yield_median: float = 6.0e-5     # m, median yield displacement of the elements
    yield_spread: float = 1.1        # 1, log-standard deviation of the yield displacements
    viscous_coefficient: float = 60.0    # N (s/m)^q, power-law grease term C |v|^q
    viscous_exponent: float = 0.65   # 1, q < 1: shear-thinning grease (not a linear dashpot)

    def elements(self) -> tuple[np.ndarray, np.ndarray]:
        """(stiffness N/m, slip force N) of every Jenkins element (equal stiffness)."""
        d = lognormal_quantiles(self.yield_median, self.yield_spread, self.n_elements)
        k_e = self.friction_force / d.sum()
        return np.full(d.size, k_e), k_e * d

    def spring_force(self, z: np.ndarray) -> np.ndarray:
        """Eq. (2) with the spring length L = installation_length - z."""
        return self.k_s * np.maximum(0.0, self.z0 - self.installation_length + np.asarray(z))

    def viscous_force(self, v: np.ndarray) -> np.ndarray:
        v = np.asarray(v, dtype=np.float64)
        return self.viscous_coefficient * np.sign(v) * np.abs(v) ** self.viscous_exponent

    def damper_force(self, z: np.ndarray, v: np.ndarray, dt: float,
                     modifiers: tuple[FrictionModifier, ...] = ()) -> np.ndarray:
        """Friction damper force (N) for the damper stroke z (m) and velocity v (m/s)."""
        k, f_slip = self.elements()
        viscous = self.viscous_force(v)
        if not modifiers:
            return masing(z, stiffness=k, slip_force=f_slip) + viscous
        for mod in modifiers:       # effects that bring friction elements of their own
            extra = getattr(mod, "elements", None)
            if extra is not None:
                k_x, f_x = extra()
                k, f_slip = np.concatenate([k, k_x]), np.concatenate([f_slip, f_x])
        return masing(z, stiffness=k, slip_force=f_slip, modifiers=modifiers, velocity=v,
                      viscous=viscous, dt=dt)

    def force(self, z: np.ndarray, v: np.ndarray, dt: float) -> np.ndarray:
        """Total strut force (N): spring + damper, both seeing the same stroke."""
        return self.spring_force(z) + self.damper_force(z, v, dt)

    def manifest(self) -> dict:
        k, f = self.elements()
        return {"law": "Eq. (2) spring + log-normal Iwan/Masing friction + power-law viscous",
                **asdict(self), "element_stiffness": float(k[0]),
                "element_slip_force_min": float(f.min()), "element_slip_force_max": float(f.max())}


@dataclass(frozen=True)
class FootTruth:
    """Truth foot: progressive elastic law with lift-off + three QLV relaxation branches."""

    reference_force: float = 180.0       # N, static force at reference_compression
    reference_compression: float = 0.28e-3   # m (docs/paper-readings.md: ~0.28 mm under ~180 N)
    exponent: float = 3.2            # 1, power of the progressive contact law (non-integer)
    liftoff_smoothing: float = 15e-6     # m, width of the smooth lift-off at zero compression
    branch_ratio: tuple[float, ...] = (0.15, 0.20, 0.25)   # 1, relaxation strength per branch
    branch_tau: tuple[float, ...] = (5e-3, 1e-3, 2e-4)     # s, relaxation times (32-800 Hz)
    c0: float = 100.0                # N s/m, small parallel dashpot (0.1 Ns/mm)

    def _contact(self, z: np.ndarray) -> np.ndarray:
        """Smooth ramp max(0, z) of width liftoff_smoothing (softplus)."""
        w = self.liftoff_smoothing
        return w * np.logaddexp(0.0, np.asarray(z, dtype=np.float64) / w)

    def elastic_force(self, z: np.ndarray) -> np.ndarray:
        """Static force (N) at compression z (m): F_ref (s(z)/z_ref)^p."""
        return self.reference_force * (self._contact(z) / self.reference_compression) ** self.exponent

    def tangent_stiffness(self, z: np.ndarray) -> np.ndarray:
        """dF_el/dz (N/m)."""
        z = np.asarray(z, dtype=np.float64)
        s = self._contact(z) / self.reference_compression
        return (self.exponent * self.reference_force / self.reference_compression
                * s ** (self.exponent - 1.0) * special.expit(z / self.liftoff_smoothing))

    def compression_at(self, force: float) -> float:
        """The static compression (m) that carries `force` (N): the preload point."""
        return float(optimize.brentq(lambda z: self.elastic_force(z) - force, -1e-3, 5e-3,
                                     xtol=1e-15))

    def force(self, z: np.ndarray, v: np.ndarray, dt: float) -> np.ndarray:
        """Foot force (N) for a compression history z (m), velocity v (m/s), step dt (s).

        Each branch i relaxes the elastic force: tau_i dw_i/dt = F_el(z) - w_i, exact for a
        piecewise-linear F_el between samples (a first-order-hold recursion, run sample by
        sample by lfilter), and adds ratio_i (F_el - w_i). Starts relaxed at z[0]. The
        contact is unilateral: when unloading is faster than relaxation the foot lifts
        off its plate and the force is zero.
        """
        fe = self.elastic_force(z)
        out = fe + self.c0 * np.asarray(v)
        for ratio, tau in zip(self.branch_ratio, self.branch_tau):
            b, a = _relaxation_filter(tau, dt)
            w, _ = signal.lfilter(b, a, fe, zi=signal.lfilter_zi(b, a) * fe[0])
            out = out + ratio * (fe - w)
        # the foot rests on the load-cell plate: contact carries no tension
        return np.maximum(out, 0.0)

    def stepper(self, dt: float, z_start: float) -> "FootStepper":
        return FootStepper(self, dt, z_start)

    def manifest(self) -> dict:
        return {"law": "power-law contact with smooth lift-off + 3 QLV relaxation branches "
                       "+ parallel dashpot", **asdict(self)}


def _relaxation_filter(tau: float, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """lfilter coefficients of tau dw/dt = x - w with x linear between samples (exact)."""
    a = np.exp(-dt / tau)
    g = tau * (1.0 - a) / dt
    return np.array([1.0 - g, g - a]), np.array([1.0, -a])


@dataclass
class FootStepper:
    """The foot law one step at a time, for effects that couple it to other dynamics."""

    law: FootTruth
    dt: float
    z_start: float
    _w: np.ndarray = field(init=False)
    _fe: float = field(init=False)

    def __post_init__(self) -> None:
        # plain floats: this runs once per integration substep, where numpy calls cost
        law = self.law
        self._fe = float(law.elastic_force(self.z_start))
        self._w = [self._fe] * len(law.branch_tau)
        self._a = [math.exp(-self.dt / tau) for tau in law.branch_tau]
        self._g = [tau * (1.0 - a) / self.dt for tau, a in zip(law.branch_tau, self._a)]
        self._ratio = list(law.branch_ratio)
        self._k = (law.reference_force, law.liftoff_smoothing, law.reference_compression,
                   law.exponent, law.c0)

    def step(self, z: float, v: float) -> float:
        """Advance to compression z (m) with velocity v (m/s); the force (N) there."""
        f_ref, w, z_ref, p, c0 = self._k
        u = z / w
        contact = w * (u + math.log1p(math.exp(-u)) if u > 0 else math.log1p(math.exp(u)))
        fe = f_ref * (contact / z_ref) ** p
        total = fe + c0 * v
        for i, (a, g, r) in enumerate(zip(self._a, self._g, self._ratio)):
            self._w[i] = a * self._w[i] + (1.0 - g) * fe + (g - a) * self._fe
            total += r * (fe - self._w[i])
        self._fe = fe
        return total if total > 0.0 else 0.0


@dataclass(frozen=True)
class BushingTruth:
    """Truth bushing about one axis: sinh angle-torque curve, rubber hysteresis, viscous."""

    stiffness: float                 # N m/rad, slope at zero angle (Table 7)
    damping: float                   # N m s/rad (Table 7)
    progression_angle: float = 6.0 * DEG   # rad, T_el = K theta_p sinh(theta/theta_p)
    hysteresis: float = 0.03         # 1, total slip torque / (K theta_p)
    n_elements: int = 20
    yield_median: float = 0.4 * DEG  # rad
    yield_spread: float = 0.8

    def elastic_torque(self, theta: np.ndarray) -> np.ndarray:
        p = self.progression_angle
        return self.stiffness * p * np.sinh(np.asarray(theta) / p)

    def torque(self, theta: np.ndarray, omega: np.ndarray, dt: float) -> np.ndarray:
        """Torque (N m) for an angle history theta (rad) and rate omega (rad/s)."""
        d = lognormal_quantiles(self.yield_median, self.yield_spread, self.n_elements)
        k_e = self.hysteresis * self.stiffness * self.progression_angle / d.sum()
        friction = masing(theta, stiffness=np.full(d.size, k_e), slip_force=k_e * d)
        return self.elastic_torque(theta) + friction + self.damping * np.asarray(omega)

    def manifest(self) -> dict:
        return {"law": "sinh progressive torque + Masing hysteresis + viscous", **asdict(self)}


# Table 7 (Nm/deg, Nms/deg), rows as printed (docs/paper-readings.md: the footnotes are swapped).
TABLE7_BUSHINGS = {
    ("lower", "x'"): (28.0, 0.04),
    ("lower", "y'"): (2.8, 0.04),
    ("upper", "x'"): (2.0, 0.02),
    ("upper", "y'"): (2.4, 0.02),
}


def bushing_truth(bushing_type: str, axis: str, **overrides) -> BushingTruth:
    """The truth bushing for a type ("upper"/"lower") and axis ("x'"/"y'"), SI units."""
    try:
        k_deg, c_deg = TABLE7_BUSHINGS[(bushing_type, axis)]
    except KeyError:
        valid = ", ".join(f"{t}/{a}" for t, a in TABLE7_BUSHINGS)
        raise KeyError(f"no bushing '{bushing_type}' about '{axis}'; valid: {valid}") from None
    return BushingTruth(stiffness=k_deg / DEG, damping=c_deg / DEG, **overrides)
