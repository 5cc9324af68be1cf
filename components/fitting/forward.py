"""What a rig measures, in terms of the component laws: the forward model of a fit.

A rig cannot always measure one law alone. The strut rig measures the damper together
with the strut spring (Section 4.2: "it was not possible to test only the damper element
inside") plus its load cell's offset; the bushing rig sweeps one axis at a time. A
`Component` says which family is identified on a rig, which companion models are fitted
jointly with it, which rig-only (nuisance) parameters are needed, and how the measured
force is composed.

Cycles enter as `CycleData` (plain arrays; the averaging stage's `Cycle` converts with
`CycleData.from_cycle`). Evaluation is batched: parameter values are arrays of shape (B,)
and the forces come back as (B, M, N) for M cycles of N samples, so one call serves a grid
of starting points or the columns of a finite-difference Jacobian.
"""
from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from washlab.components.errors import ModelInputError
from washlab.components.params import ModelSpec, Param, lookup
from washlab.components.registry import OFFSET, get_model


@dataclass
class CycleData:
    """One averaged cycle as the fitter sees it (SI): a uniform grid over one period."""

    name: str
    z: np.ndarray           # displacement (bushing: angle), (N,)
    force: np.ndarray       # force (bushing: torque), (N,)
    dt: float               # sample step, s
    conditions: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.z = np.asarray(self.z, dtype=float)
        self.force = np.asarray(self.force, dtype=float)
        if self.z.ndim != 1 or self.z.shape != self.force.shape or self.z.size < 8:
            raise ModelInputError(f"cycle '{self.name}': displacement and force must be equal "
                                  f"1-D arrays of at least 8 samples")
        if not (np.all(np.isfinite(self.z)) and np.all(np.isfinite(self.force))):
            raise ModelInputError(f"cycle '{self.name}': non-finite displacement or force")
        if not (self.dt > 0 and np.isfinite(self.dt)):
            raise ModelInputError(f"cycle '{self.name}': sample step must be positive")

    @property
    def v(self) -> np.ndarray:
        """Rate of z (m/s): the periodic spectral derivative of z over the harmonics that
        stand above the noise floor (see `denoised_velocity`)."""
        return denoised_velocity(self.z, self.dt)

    @property
    def n(self) -> int:
        return self.z.size

    @classmethod
    def from_cycle(cls, cycle: Any) -> "CycleData":
        """From an averaged `Cycle` (rigs/signals/cycles.py): its phase grid must be uniform."""
        phase = np.asarray(cycle.phase, dtype=float)
        n = phase.size
        if n < 8:
            raise ModelInputError(f"cycle '{cycle.name}': only {n} phase points")
        steps = np.diff(np.append(phase, phase[0] + 1.0))
        if np.max(np.abs(steps - 1.0 / n)) > 1e-6 / n:
            raise ModelInputError(f"cycle '{cycle.name}': the phase grid is not uniform over "
                                  f"one period; the fitter needs a uniform grid")
        if not cycle.frequency > 0:
            raise ModelInputError(f"cycle '{cycle.name}': frequency must be positive")
        return cls(cycle.name, cycle.displacement, cycle.force, 1.0 / (cycle.frequency * n),
                   dict(cycle.conditions or {}))


def denoised_velocity(z: np.ndarray, dt: float, threshold: float = 5.0) -> np.ndarray:
    """d z / d t of one period of z sampled at step dt, without amplifying noise.

    Differentiating an averaged cycle sample by sample multiplies its residual noise by
    roughly 1 / (omega_Nyquist dt); friction laws then see a flickering sign. Here z is
    differentiated in the Fourier domain, keeping the fundamental and every harmonic whose
    magnitude exceeds `threshold` times the noise floor, the median magnitude of the upper
    half of the spectrum (where a periodic displacement history carries only noise).
    A noise-free signal keeps all of its harmonics.
    """
    z = np.asarray(z, dtype=float)
    n = z.size
    Z = np.fft.rfft(z)
    mag = np.abs(Z)
    floor = np.median(mag[max(2, Z.size // 2):]) if Z.size > 4 else 0.0
    keep = mag > threshold * floor
    keep[0] = False
    keep[1] = True
    k = np.arange(Z.size)
    omega = 2.0 * np.pi * k / (n * dt)
    dZ = np.where(keep, 1j * omega * Z, 0.0)
    if n % 2 == 0:
        dZ[-1] = 0.0          # the Nyquist term has no well-defined derivative
    return np.fft.irfft(dZ, n)


@dataclass
class Group:
    """Cycles of equal length stacked for vectorised evaluation."""

    index: list[int]          # positions of these cycles in the campaign
    z: np.ndarray             # (M, N)
    v: np.ndarray             # (M, N)
    dt: np.ndarray            # (M,)
    force: np.ndarray         # (M, N)
    axis_x: np.ndarray        # (M,) bool: bushing cycles about x'


def make_groups(cycles: Sequence[CycleData]) -> list[Group]:
    by_n: dict[int, list[int]] = {}
    for i, c in enumerate(cycles):
        by_n.setdefault(c.n, []).append(i)
    groups = []
    for idx in by_n.values():
        cs = [cycles[i] for i in idx]
        groups.append(Group(idx, np.stack([c.z for c in cs]), np.stack([c.v for c in cs]),
                            np.array([c.dt for c in cs]), np.stack([c.force for c in cs]),
                            np.array([_is_x_axis(c) for c in cs])))
    return groups


def _is_x_axis(c: CycleData) -> bool:
    axis = str(c.conditions.get("bushing_axis", "x'")).strip().lower().rstrip("'")
    return axis != "y"


def evaluate_law(spec: ModelSpec, values: Mapping[str, np.ndarray], g: Group) -> np.ndarray:
    """The law of `spec` over the cycles of `g`: (B, M, N) for values of shape (B,)."""
    inputs = spec.extra["inputs"]
    if inputs in ("v", "z,v"):
        p = {k: np.asarray(values[k], dtype=float)[:, None, None] for k in spec.param_names}
        return (spec.law(g.v[None], **p) if inputs == "v"
                else spec.law(g.z[None], g.v[None], **p))
    if inputs == "z,v,dt":
        p = {k: np.asarray(values[k], dtype=float)[:, None] for k in spec.param_names}
        return spec.law.periodic_force(g.z, g.v, g.dt, **p)
    if inputs == "axis":   # a bushing cycle turns about one axis (its conditions say which)
        p = {k: np.asarray(values[k], dtype=float)[:, None, None] for k in spec.param_names}
        # Eq. (15) is uncoupled: a cycle about x' is the law's x' torque, one about y' its y'
        t_x, t_y = spec.law(g.z[None], g.z[None], g.v[None], g.v[None], **p)
        return np.where(g.axis_x[None, :, None], t_x, t_y)
    raise ModelInputError(f"model '{spec.name}': unknown law inputs '{inputs}'")


@dataclass(frozen=True)
class Component:
    """A rig's forward model: family identified, companions fitted with it, rig terms."""

    name: str
    family: str
    companions: tuple[tuple[str, str], ...]     # (family, model) fitted jointly
    rig_params: tuple[Param, ...]
    description: str
    # the rig parameter holding a companion's length at the rig's mid position (z = 0),
    # for a companion whose law takes a length (inputs "length"); z shortens it
    companion_length: str = ""
    # that companion's parameter for its unloaded length (held: the specimen declares it)
    companion_free_length: str = ""
    # the registry's component this one was declared from (specimen.declared), if any
    original: "Component | None" = field(default=None, compare=False, repr=False)

    def companion_specs(self) -> list[ModelSpec]:
        return [get_model(f, m) for f, m in self.companions]

    def extra_force(self, values: Mapping[str, np.ndarray], g: Group) -> np.ndarray:
        """Companions plus rig terms, (B, M, N)."""
        B = len(np.atleast_1d(values[self.rig_params[0].name])) if self.rig_params else 1
        out = np.zeros((B,) + g.z.shape)
        for spec in self.companion_specs():
            out = out + self.companion_force(spec, values, g)
        for p in self.rig_params:
            if p.name.endswith("_offset"):
                out = out + values[p.name][:, None, None]
        return out

    def companion_force(self, spec: ModelSpec, values: Mapping[str, np.ndarray],
                        g: Group) -> np.ndarray:
        """One companion's force at the rig's kinematics, (B, M, N), by its law's inputs."""
        if spec.extra["inputs"] == "length" and self.companion_length:
            length = values[self.companion_length][:, None, None] - g.z[None]
            return spec.law(length, **{k: values[k][:, None, None] for k in spec.param_names})
        raise ModelInputError(f"component '{self.name}': no rule for companion '{spec.name}' "
                              f"(its law takes '{spec.extra['inputs']}')")

    def linear_extra(self) -> tuple[str, ...]:
        """Companion and rig parameters the measured force is affine in."""
        names = [n for spec in self.companion_specs() for n in spec.extra.get("linear", ())]
        return tuple(names) + tuple(p.name for p in self.rig_params if p.name.endswith("_offset"))


COMPONENTS: dict[str, Component] = {
    "strut": Component(
        "strut", "strut_damper", (("strut_spring", "strut_spring"),),
        (Param("force_offset", "N", 0.0, *OFFSET,
               doc="load-cell offset plus the spring preload not explained by k_s"),
         Param("spring_length_mid", "m", 0.072, 0.0, float("inf"), vary=False,
               doc="strut spring length at the rig's mid position (the specimen's "
                   "declaration, see specimen.py)")),
        "strut rig: damper + strut spring (Eq. 2) + force offset",
        companion_length="spring_length_mid", companion_free_length="z0"),
    "foot": Component(
        "foot", "foot", (), (),
        "foot rig: vertical foot force from the foot compression"),
    "bushing": Component(
        "bushing", "bushing", (),
        (Param("torque_offset", "N m", 0.0, *OFFSET, doc="torque transducer offset"),),
        "bushing rig: torque about one axis (conditions: bushing_axis)"),
}


def get_component(name: str) -> Component:
    return lookup(COMPONENTS, name, "component", "components")
