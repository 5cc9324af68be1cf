"""Effects of real friction dampers and their rigs on the strut bench (issue 24, 18):
each a physical mechanism of its own, not the component loop's candidate law for it.

- `ContactGap` (damper_link hook): a gap between the rod and the piston closed by a
  Hunt-Crossley contact, F = k d^1.5 (1 + lambda d'), d the penetration: stiffening
  and damped, unlike a linear spring. The piston end is massless: each sample its
  position is solved so that the contact force equals the damper's (distributed friction
  and grease) force. (The loop's candidate: a linear contact behind a dead zone.)
- `DirectionalFriction` (friction hook): every Jenkins element slips at (1 + a) F_k one
  way and (1 - a) F_k the other, and the grease term is (1 + a sgn v) C |v|^q: a sealing
  lip pressed harder one way. (The loop's candidate scales the law's output force.)
- `VelocityWeakening` (friction hook): every element's slip force weakens with the
  sliding speed, F_k (1 + (r - 1) exp(-(v / v_s)^2)): the distributed friction yields at
  a Stribeck curve. (The loop's candidates add an excess term or a bristle.)
- `FixtureMass` (load_cell hook of the coupled kind): the specimen's far end on a fixture
  mass m that rests on the load cell through k_f, c_f, integrated with the specimen as
  one ODE (the specimen's deflection is the rod's less the mass's motion). The load cell
  reads k_f u + c_f u'. (The loop's candidate: a linear filter on the specimen force.)
- `Servo` (actuator hook): the actuator follows the recorded command through a second-
  order servo, x'' = w^2 (x_c - x) - 2 zeta w x'; the displacement channel records the
  command. (The loop's candidate: a pure delay.)
"""
from __future__ import annotations

import math

import numpy as np
from scipy import signal

from washlab.rigs.virtual.truth import StrutTruth


# ---------------------------------------------------------------- friction modifiers
class DirectionalFriction:
    """Slip limits (1 + a) F_k in compression, (1 - a) F_k in extension; the grease term
    scaled by 1 + a sgn(v). `masing` reads `asymmetry` for the limits."""

    def __init__(self, asymmetry: float):
        self.asymmetry = asymmetry

    def reset(self, n_elements: int) -> None:
        pass

    def friction_scale(self, stuck, slip, dx) -> float:
        return 1.0

    def viscous_sign_scale(self, v: float) -> float:
        return 1.0 + self.asymmetry * (1.0 if v > 0 else -1.0 if v < 0 else 0.0)

    def viscous_scale(self) -> float:
        return 1.0

    def dissipate(self, power: float, dt: float) -> None:
        pass


class VelocityWeakening:
    """Slip forces times 1 + (ratio - 1) exp(-(v / v_s)^2) at the sliding speed v, the
    imposed step over the sample step (`sample_step`, set by the bench)."""

    def __init__(self, ratio: float, stribeck_speed: float):
        self.ratio, self.v_s = ratio, stribeck_speed
        self.sample_step = 1.0

    def reset(self, n_elements: int) -> None:
        pass

    def friction_scale(self, stuck, slip, dx) -> float:
        v = abs(dx) / self.sample_step
        return 1.0 + (self.ratio - 1.0) * math.exp(-(v / self.v_s) ** 2)

    def viscous_scale(self) -> float:
        return 1.0

    def dissipate(self, power: float, dt: float) -> None:
        pass


# ---------------------------------------------------------------- a stepped damper
class SteppedDamper:
    """The truth strut's damper (distributed friction + grease, with the friction-hook
    effects, `truth.masing`'s rules) one step at a time, for effects that couple it to
    other dynamics: `begin(dx)` the coming step's slip limits (the friction effects told
    the step dx, once), `trial(y, v)` the force at end position y and rate v without
    committing, `commit(y, v, dt)` the sliders' update."""

    def __init__(self, truth: StrutTruth, y0: float, modifiers=()):
        k, f = truth.elements()
        self.mods = tuple(modifiers)
        for m in self.mods:                  # effects that bring friction elements of their own
            extra = getattr(m, "elements", None)
            if extra is not None:
                k_x, f_x = extra()
                k, f = np.concatenate([k, k_x]), np.concatenate([f, f_x])
        self.k, self.f, self.truth = k, f, truth
        for m in self.mods:
            m.reset(k.size)
        self.a = next((float(m.asymmetry) for m in self.mods if hasattr(m, "asymmetry")), 0.0)
        self.slider = np.full(k.size, y0)
        self.stuck = np.ones(k.size, dtype=bool)
        self.slip = np.zeros(k.size)
        self.lower, self.upper = -f, f

    def begin(self, dx: float) -> None:
        limit = self.f
        for m in self.mods:
            limit = limit * m.friction_scale(self.stuck, self.slip, dx)
        self.upper, self.lower = limit * (1.0 + self.a), -limit * (1.0 - self.a)

    def _viscous(self, v: float) -> float:
        visc = self.truth.viscous_coefficient * math.copysign(abs(v) ** self.truth.viscous_exponent, v)
        for m in self.mods:
            visc *= m.viscous_scale()
            if hasattr(m, "viscous_sign_scale"):
                visc *= m.viscous_sign_scale(v)
        return visc

    def trial(self, y: float, v: float) -> float:
        return float(np.clip(self.k * (y - self.slider), self.lower, self.upper).sum()) + \
            self._viscous(v)

    def commit(self, y: float, v: float, dt: float) -> None:
        trial = self.k * (y - self.slider)
        force = np.clip(trial, self.lower, self.upper)
        new = y - force / self.k
        self.slip = np.abs(new - self.slider)
        self.stuck = (trial <= self.upper) & (trial >= self.lower)
        self.slider = new
        total = float(force.sum()) + self._viscous(v)
        for m in self.mods:
            m.dissipate(abs(total * v), dt)


def _illinois(h, lo: float, hi: float, tol: float, iterations: int = 100) -> float:
    """The root of the rising function h in [lo, hi] (h(lo) <= 0 <= h(hi)): false
    position with the Illinois modification, which halves the weight of an end kept twice
    (it converges superlinearly on a smooth function and does not stall at a kink)."""
    f_lo, f_hi = h(lo), h(hi)
    side = 0
    for _ in range(iterations):
        if hi - lo <= tol:
            break
        x = hi - f_hi * (hi - lo) / (f_hi - f_lo) if f_hi != f_lo else 0.5 * (lo + hi)
        if not lo < x < hi:
            x = 0.5 * (lo + hi)
        f = h(x)
        if f == 0.0:
            return x
        if f < 0:
            lo, f_lo = x, f
            if side == -1:
                f_hi *= 0.5
            side = -1
        else:
            hi, f_hi = x, f
            if side == 1:
                f_lo *= 0.5
            side = 1
    return 0.5 * (lo + hi) if hi - lo <= tol else (lo if -f_lo < f_hi else hi)


# ---------------------------------------------------------------- damper link: contact gap
class ContactGap:
    """A gap of total width `gap` between the rod and the piston, closed on either side
    by a Hunt-Crossley contact F = k d^1.5 (1 + lambda d') of penetration d; the piston
    end massless (solved each sample by bisection: the contact force falls and the
    damper force rises with the end's position)."""

    def __init__(self, gap: float, stiffness: float, damping: float):
        self.half, self.k, self.lam = 0.5 * gap, stiffness, damping

    def contact(self, e: float, e_rate: float) -> float:
        d = abs(e) - self.half
        if d <= 0.0:
            return 0.0
        side = 1.0 if e > 0 else -1.0
        return side * max(0.0, self.k * d ** 1.5 * (1.0 + self.lam * side * e_rate))

    def force(self, truth: StrutTruth, x: np.ndarray, v: np.ndarray, dt: float,
              modifiers=()) -> np.ndarray:
        """The force the rod transmits (N) for the rod path x, v."""
        step = self.stepper(truth, float(x[0]), modifiers)
        return np.array([step(xi, dt) for xi in x.tolist()])

    def stepper(self, truth: StrutTruth, x0: float, modifiers=()):
        """A function (rod position, time step) -> transmitted force, one step at a time."""
        damper = SteppedDamper(truth, x0, modifiers)
        state = {"y": x0, "x": x0, "e": 0.0}

        def step(xi: float, dt: float) -> float:
            y_prev, e_prev = state["y"], state["e"]
            damper.begin(xi - state["x"])      # the end moves with the rod, or rests

            def h(yy):
                e = xi - yy
                return damper.trial(yy, (yy - y_prev) / dt) - self.contact(e, (e - e_prev) / dt)
            # the end either rests or follows the rod: bracket the root between the two,
            # widening by doubling where it lies outside
            a, b = sorted((y_prev, y_prev + (xi - state["x"])))
            width = max(b - a, 1e-9 * (abs(xi) + self.half + 1e-6))
            lo, hi = a - 1e-3 * width, b + 1e-3 * width
            while h(lo) > 0:
                lo, width = lo - width, 2 * width
            while h(hi) < 0:
                hi, width = hi + width, 2 * width
            y = _illinois(h, lo, hi, 1e-12 * (abs(xi) + self.half + 1e-6))
            e = xi - y
            force = self.contact(e, (e - e_prev) / dt)
            damper.commit(y, (y - y_prev) / dt, dt)
            state.update(y=y, x=xi, e=e)
            return force

        return step


# ---------------------------------------------------------------- load cell: fixture mass
class FixtureMass:
    """The specimen's far end on a fixture mass m resting on the load cell through k_f
    (natural frequency f_n of m on k_f) and c_f (damping ratio zeta): m u'' = F_spec -
    k_f u - c_f u', the specimen driven by x - u; symplectic Euler with `substeps` per
    sample, the damper stepped with it. The load cell reads k_f u + c_f u'."""

    def __init__(self, mass: float, natural_frequency: float, damping_ratio: float,
                 substeps: float):
        w = 2.0 * math.pi * natural_frequency
        self.m, self.k, self.c = mass, mass * w * w, 2.0 * damping_ratio * mass * w
        self.substeps = int(substeps)

    def reading(self, truth: StrutTruth, x: np.ndarray, v: np.ndarray, dt: float,
                modifiers=(), link=None) -> np.ndarray:
        """The load cell's reading for the rod path x, v; `link` (a ContactGap) between
        the rod and the damper if given."""
        n = self.substeps
        h = dt / n
        damper = SteppedDamper(truth, float(x[0]), modifiers)
        gap = link.stepper(truth, float(x[0]), modifiers) if link is not None else None
        for m in modifiers:                  # a speed is a substep's travel over its length
            if hasattr(m, "sample_step"):
                m.sample_step = h
        u = ud = 0.0
        x_rel = float(x[0])
        out = np.empty(x.size)
        xs, vs = x.tolist(), v.tolist()
        for i in range(x.size):
            x0, v0 = (xs[i - 1], vs[i - 1]) if i else (xs[0], vs[0])
            for j in range(1, n + 1):
                s = j / n
                xr = x0 + (xs[i] - x0) * s - u
                vr = v0 + (vs[i] - v0) * s - ud
                if gap is not None:
                    f = gap(xr, h) + float(truth.spring_force(np.array(xr)))
                else:
                    damper.begin(xr - x_rel)
                    f = damper.trial(xr, vr) + float(truth.spring_force(np.array(xr)))
                    damper.commit(xr, vr, h)
                x_rel = xr
                ud += h * (f - self.k * u - self.c * ud) / self.m
                u += h * ud
            out[i] = self.k * u + self.c * ud
        return out


# ---------------------------------------------------------------- actuator: servo
class Servo:
    """Second-order servo x'' = w^2 (x_c - x) - 2 zeta w x' from the recorded command
    x_c, discretised exactly for a command linear between samples (first-order hold).
    Its delay at low frequency is 2 zeta / w."""

    def __init__(self, natural_frequency: float, damping_ratio: float):
        self.w, self.zeta = 2.0 * math.pi * natural_frequency, damping_ratio

    def follow(self, x_c: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(position, rate, acceleration) of the actuator for the command x_c, starting at
        rest on the first command."""
        w, z = self.w, self.zeta
        sys = signal.lti([[0.0, 1.0], [-w * w, -2.0 * z * w]], [[0.0], [w * w]],
                         np.eye(2), np.zeros((2, 1)))
        t = np.arange(x_c.size) * dt
        _, y, _ = signal.lsim(sys, x_c, t, X0=[x_c[0], 0.0], interp=True)
        pos, rate = y[:, 0], y[:, 1]
        acc = w * w * (x_c - pos) - 2.0 * z * w * rate
        return pos, rate, acc
