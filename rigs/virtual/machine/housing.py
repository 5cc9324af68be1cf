"""The virtual machine rig's flexible housing: a bottom plate whose corners have mass.

The paper sees a strong foot-force resonance near 800 rpm with little tub motion and
reports that "the forces come from motion of the housing, possibly due to flexion of the
housing structure" (Section 4.3; Section 5: "many modes originating from flexible body
motion of the different plates of the housing can be observed"). The truth here is a
flexible bottom plate in lumped form, written independently of the machine-level loop's
candidate (massless corners, equal at all four feet, washlab.machine.forces.corner):

- each foot stands under a corner region of the plate that has a modal mass `m_plate`
  (kg), taken out of the rigid housing body so that the housing and its four corner masses
  together keep Table 4's mass, centre of mass and inertia;
- the plate joins each corner mass to the rigid housing frame by its bending stiffness
  and a viscous loss (`c_plate`, N s/m); the front corners, weakened by the door cut-out
  of the front panel, are softer (`k_front`, N/m) than the back ones (`k_back`);
- the load cell under a foot measures the foot's force on the corner mass, not the
  plate's force on the housing: they differ by the corner mass's inertia and weight.

So the plate has three things the candidate does not: corner inertia (a load cell reads
m_plate a more than the housing feels), front and back corners that differ (bounce and
pitch are not scaled alike), and a housing body lighter than Table 4's.

`PlateCornerFoot` is the series law (the step interface of the registry's stateful laws,
plugged in through the `law` hook of washlab.machine.forces.elements); its force is the
plate's force on the housing. `LoadCells` records the feet's own forces after every
accepted step of a simulation (a step hook of the assembled machine) and puts them in
place of the assembly's foot forces, which are the forces on the housing.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import brentq

from washlab.machine.forces.chord import chord_root
from washlab.machine.forces.elements import Foot, make_law, preload_compression
from washlab.machine.model.spec import Body
from washlab.machine.solve.rig_signals import output_grid, resample, simulated

FEET = ("LF", "LB", "RF", "RB")
GRAVITY = 9.80665


@dataclass
class PlateChoice:
    """A foot slot filled by `PlateCornerFoot` (the `law` hook of machine.forces.elements)."""

    family: str
    model: str
    params: dict
    law: object
    source: str = "virtual lab truth: flexible bottom plate"


class PlateCornerFoot:
    """A foot under a corner of a flexible bottom plate: housing frame -(k, c)- corner mass
    m -(foot law)- ground.

    z, v: compression (m) and its rate at the housing point R, as the assembly gives a foot.
    State: (z_p, v_p, v_h, foot state...), z_p the foot's own compression, v_p its rate and
    v_h the housing compression rate the step used. Each step solves the corner mass's
    balance m (v_p - v_p,old) / dt = m g + F_plate - F_foot(z_p, v_p), backward Euler in
    both rates (L-stable: the corner on the stiff foot relaxes within a step), with
    F_plate = k (z - z_p) + c (v_h - v_p); `force` is F_plate (what the housing feels),
    `cell_force` the foot's force F_foot (what the load cell under it reads). Without a
    corner mass the two are one force and the law is the series spring of the loop's
    housing candidate; the truth campaigns simulate it at a finer step than the loop.

    >>> from washlab.machine.model.spec import ComponentChoice
    >>> foot = ComponentChoice("foot", "foot_linear", dict(k_z=1e6, c_z=0.0, k_x=0.0,
    ...                        k_y=0.0, c_x=0.0, c_y=0.0), "")
    >>> law = PlateCornerFoot(foot, m=1.0, k=1e6, c=0.0)
    >>> s = law.initial_state(None, 2e-4)     # equal springs: the corner's weight on the foot only
    >>> round(law.force(s, 2e-4, 0.0), 3), round(law.cell_force(s), 3)
    (95.097, 104.903)
    """

    def __init__(self, base_choice, *, m: float, k: float, c: float):
        if not (m >= 0 and k > 0 and c >= 0):
            raise ValueError(f"plate corner: m >= 0, k > 0, c >= 0 (got {m}, {k}, {c})")
        self.base, self.stateful = make_law(base_choice)
        self.params = dict(base_choice.params)
        self.m, self.k, self.c = float(m), float(k), float(c)

    def _foot_state(self, z):
        if not self.stateful:
            return np.zeros(0)
        return np.atleast_1d(np.asarray(self.base.initial_state(self.params, z), float))

    def _foot(self, s_old, zp_old, zp, vp, dt):
        """(force, state) of the foot law over a step from zp_old to zp, ending at rate vp."""
        if not self.stateful:
            return float(self.base(zp, vp, **self.params)), s_old
        b = self.base
        if hasattr(b, "exact_update"):
            s = b.exact_update(s_old, zp_old, zp, dt, self.params)
        elif hasattr(b, "update"):
            s = b.update(s_old, zp, self.params)
        else:
            s = s_old + dt * b.state_derivative(s_old, zp, vp, self.params)
        s = np.atleast_1d(np.asarray(s, float))
        return float(b.force(s, zp, vp, self.params)), s

    def _static(self, zp):
        if not self.stateful:
            return float(self.base(zp, 0.0, **self.params))
        return float(self.base.force(self._foot_state(zp), zp, 0.0, self.params))

    def initial_state(self, params=None, z: float = 0.0):
        """Static balance at housing compression z: k (z - z_p) = F_static(z_p) - m g."""
        z, w = float(z), self.m * GRAVITY

        def g(zp):
            return self.k * (z - zp) - self._static(zp) + w

        lo = z - (abs(self._static(z)) + w) / self.k - 1e-6
        zp = z if g(z) >= 0 else float(brentq(g, lo, z, xtol=1e-15))
        return np.concatenate(([zp, 0.0, 0.0], self._foot_state(zp)))

    def exact_update(self, state, z_old, z_new, dt, params=None):
        zp0, vp0 = float(state[0]), float(state[1])
        s0 = np.asarray(state[3:], float)
        v_h = (z_new - z_old) / dt
        m, k, c = self.m, self.k, self.c

        def g(zp):
            vp = (zp - zp0) / dt
            f, s = self._foot(s0, zp0, zp, vp, dt)
            return m * (vp - vp0) / dt - m * GRAVITY - k * (z_new - zp) - c * (v_h - vp) + f, (vp, s)

        zp, (vp, s) = chord_root(g, zp0 + 0.5 * (z_new - z_old))
        return np.concatenate(([zp, vp, v_h], s))

    def force(self, state, z, v, params=None):
        """The plate's force on the housing (N, compression positive), at the rates the
        step balanced (the assembly's own v is not used: its Newton matrix gets the damping
        through z, as for the loop's corner law)."""
        return self.k * (float(z) - float(state[0])) + self.c * (float(state[2]) - float(state[1]))

    def cell_force(self, state) -> float:
        """The foot's force on the corner mass: what the load cell under the foot reads."""
        zp, vp = float(state[0]), float(state[1])
        if not self.stateful:
            return float(self.base(zp, vp, **self.params))
        return float(self.base.force(np.asarray(state[3:], float), zp, vp, self.params))


def corner_stiffness(corner: str, k_front: float, k_back: float) -> float:
    """The plate's stiffness at a corner: the front (door side, negative y) or the back."""
    return float(k_front if corner.endswith("F") else k_back)


def housing_without_corners(body: Body, corners: list[np.ndarray], m: float) -> Body:
    """The rigid housing body with point masses m at `corners` (global, m) taken out: the
    body and the masses together have the original mass, centre of mass and inertia."""
    M, c = body.mass, np.asarray(body.com, float)
    rest = M - m * len(corners)
    if rest <= 0.0:
        raise ValueError(f"plate corner masses {m * len(corners)} kg outweigh the housing's {M} kg")
    E = np.eye(3)

    def about_origin(mass, r):
        return mass * (float(r @ r) * E - np.outer(r, r))

    I_o = body.inertia_tensor() + about_origin(M, c) - sum(about_origin(m, r) for r in corners)
    c_new = (M * c - m * sum(corners)) / rest
    I_c = I_o - about_origin(rest, c_new)
    values, vectors = np.linalg.eigh(I_c)
    if np.linalg.det(vectors) < 0:
        vectors[:, 0] = -vectors[:, 0]
    return Body(body.name, rest, tuple(float(x) for x in values), tuple(float(x) for x in c_new),
                zxz_angles(vectors), f"{body.source}, less the bottom plate's corner masses")


def zxz_angles(R: np.ndarray) -> tuple[float, float, float]:
    """z-x'-z'' angles (rad) of rotation matrix R (inverse of machine.model.spec.rotation_zxz)."""
    b = math.acos(max(-1.0, min(1.0, float(R[2, 2]))))
    if abs(math.sin(b)) < 1e-12:
        return (math.atan2(float(R[1, 0]), float(R[0, 0])), b, 0.0)
    return (math.atan2(float(R[0, 2]), float(-R[1, 2])), b, math.atan2(float(R[2, 0]), float(R[2, 1])))


def with_flexible_plate(spec, *, m_plate: float, k_front: float, k_back: float, c_plate: float):
    """A copy of MachineSpec `spec` whose feet stand under the corners of a flexible bottom
    plate (module docstring)."""
    comps = dict(spec.components)
    for s in FEET:
        base = comps[f"foot_{s}"]
        k = corner_stiffness(s, k_front, k_back)
        comps[f"foot_{s}"] = PlateChoice("foot", f"{base.model}+flexible_plate",
                                         {**dict(base.params), "m_plate": m_plate, "k_plate": k,
                                          "c_plate": c_plate},
                                         PlateCornerFoot(base, m=m_plate, k=k, c=c_plate))
    bodies = dict(spec.bodies)
    bodies["housing"] = housing_without_corners(spec.bodies["housing"],
                                                [spec.point(f"R_{s}") for s in FEET], m_plate)
    return dataclasses.replace(spec, components=comps, bodies=bodies)


class LoadCells:
    """What the load cells under the feet read in a simulation of a machine with plate
    corners: `attach` (the `on_assembled` hook of washlab.machine.solve.simulate.run) adds
    a step hook that records every foot's `cell_force` at each accepted step; `signals`
    resamples them onto the scenario's output grid as the recording's foot forces."""

    def __init__(self):
        self.log: list[tuple[float, list[float]]] = []
        self.machine = None

    def attach(self, machine) -> None:
        self.machine = machine
        machine.hooks.append(self._record)

    def _laws(self):
        return [(s, self.machine.feet[s].vertical) for s in FEET]

    def _record(self, t: float) -> None:
        self.log.append((float(t), [e.law.cell_force(e.history.state) for _, e in self._laws()]))

    def signals(self, recording, scenario, end: float, start_forces) -> dict:
        """The foot-force signals the load cells give: the recorded cell forces, the static
        start (t = 0: the assembly's force on the housing plus the corner's weight)."""
        grid = output_grid(end, scenario.rate)
        laws = self._laws()
        t = np.array([0.0] + [x for x, _ in self.log])
        first = [float(f) + e.law.m * GRAVITY for f, (_, e) in zip(start_forces, laws)]
        f = np.array([first] + [row for _, row in self.log])
        out = {}
        for j, (s, _) in enumerate(laws):
            old = recording[f"force_{s}"]
            out[f"force_{s}"] = simulated(f"force_{s}", resample(t, f[:, j], grid), scenario.rate, old.unit,
                                          "exudyn:load_cell_under_plate_corner")
        return out


def plate_modes(spec, *, m_plate: float, k_front: float, k_back: float, c_plate: float) -> dict:
    """Undamped frequencies (Hz) of the housing (vertical, roll, pitch) and its four corner
    masses on the feet (their tangent stiffness at the preload), the plate's stiffnesses
    between: the truth's housing modes, to compare with a fitted housing_mode's
    (washlab.machine.loop.housing.HousingSurrogate.frequencies). Lowest three first."""
    flex = with_flexible_plate(spec, m_plate=m_plate, k_front=k_front, k_back=k_back, c_plate=c_plate)
    h = flex.bodies["housing"]
    c = np.asarray(h.com, float)
    J = h.inertia_tensor()
    total = sum(b.mass for b in spec.bodies.values())
    n = 3 + len(FEET)
    M = np.zeros((n, n))
    K = np.zeros((n, n))
    M[0, 0] = h.mass
    M[1:3, 1:3] = J[:2, :2]
    for i, s in enumerate(FEET):
        r = spec.point(f"R_{s}") - c
        b = np.array([1.0, r[1], -r[0]])
        choice = spec.components[f"foot_{s}"]
        foot = Foot(choice, preload_compression(choice, total * GRAVITY / 4.0))
        k_f = foot.tangent()[0][2]
        k_p = corner_stiffness(s, k_front, k_back)
        j = 3 + i
        M[j, j] = m_plate
        # housing point R_s moves b . q; corner mass j: spring k_p to R_s, foot k_f to ground
        K[:3, :3] += k_p * np.outer(b, b)
        K[:3, j] -= k_p * b
        K[j, :3] -= k_p * b
        K[j, j] += k_p + k_f
    if m_plate <= 0.0:            # massless corners: condensed onto the housing
        K = K[:3, :3] - K[:3, 3:] @ np.linalg.solve(K[3:, 3:], K[3:, :3])
        M = M[:3, :3]
    lam = np.linalg.eigvals(np.linalg.solve(M, K)).real
    f = np.sort(np.sqrt(np.abs(lam)) / (2.0 * np.pi))
    return {"housing_hz": [float(x) for x in f[:3]], "corner_masses_hz": [float(x) for x in f[3:]]}
