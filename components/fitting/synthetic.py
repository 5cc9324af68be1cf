"""Synthetic averaged cycles from known parameters: round trips, benchmarks, demos.

`synthetic_cycles(component, model, truth, campaign)` evaluates the component's forward
model (`forward.COMPONENTS`, e.g. damper + strut spring + force offset) with the true
parameters over sinusoidal strokes, then adds white noise to force and displacement, as
an averaged rig cycle would carry. The campaigns mimic the paper's rigs: 10 strut
excitations (0-30 Hz, strokes up to 25 mm; Fig. 16-17 are at 7.5 and 13 Hz) and 12 foot
excitations (5-200 Hz, amplitudes up to 0.5 mm around the static compression under a
quarter of the machine's weight, about 0.28 mm with Table 7).
"""
from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from washlab.components.fitting.forward import CycleData, get_component
from washlab.components.fitting.problem import Problem
from washlab.components.registry import get_model

# (half stroke m, frequency Hz, mean displacement m)
STRUT_CAMPAIGN: tuple[tuple[float, float, float], ...] = tuple(
    (a * 1e-3, f, 0.0) for a, f in ((5, 2.0), (10, 2.0), (20, 2.0), (5, 7.5), (10, 7.5),
                                    (20, 7.5), (3, 13.0), (6, 13.0), (12, 13.0), (8, 4.0)))
FOOT_CAMPAIGN: tuple[tuple[float, float, float], ...] = tuple(
    (a * 1e-3, f, 0.28e-3) for a in (0.05, 0.12) for f in (5.0, 10.0, 20.0, 50.0, 100.0, 200.0))
BUSHING_CAMPAIGN: tuple[tuple[float, float, float], ...] = tuple(
    (np.deg2rad(a), 0.05, 0.0) for a in (2.0, 5.0))


def synthetic_cycles(component: str, model: str, truth: Mapping[str, float],
                     campaign: Sequence[tuple[float, float, float]], *, n_phase: int = 256,
                     force_noise: float = 0.01, displacement_noise: float = 1e-3,
                     seed: int = 0, conditions: Sequence[Mapping] | None = None,
                     prefix: str = "exp") -> list[CycleData]:
    """Cycles of `component` whose force is the forward model with parameters `truth`
    (model, companions and rig parameters by name; unnamed ones take their table values).

    Noise: force + force_noise * std(force) * N(0, 1), displacement +
    displacement_noise * amplitude * N(0, 1), independent per sample.
    """
    rng = np.random.default_rng(seed)
    comp = get_component(component)
    spec = get_model(comp.family, model)
    clean = []
    for i, (amp, freq, mean) in enumerate(campaign):
        phase = np.arange(n_phase) / n_phase
        z = mean + amp * np.sin(2 * np.pi * phase)
        cond = dict(conditions[i]) if conditions else {}
        cond.setdefault("excitation_frequency", freq)
        cond.setdefault("excitation_amplitude", amp)
        clean.append(CycleData(f"{prefix}{i + 1:02d}", z, np.cos(2 * np.pi * phase),
                               1.0 / (freq * n_phase), cond))
    problem = Problem(comp, spec, clean, truth)
    forces = problem.cycle_forces(problem.values)
    out = []
    for c, f, (amp, _, _) in zip(clean, forces, campaign):
        f_noisy = f + force_noise * np.std(f) * rng.standard_normal(f.size)
        z_noisy = c.z + displacement_noise * amp * rng.standard_normal(f.size)
        out.append(CycleData(c.name, z_noisy, f_noisy, c.dt, c.conditions))
    return out


def true_forces(component: str, model: str, truth: Mapping[str, float],
                cycles: Sequence[CycleData]) -> list[np.ndarray]:
    """The noise-free forward model over the given cycles' displacements."""
    comp = get_component(component)
    problem = Problem(comp, get_model(comp.family, model), list(cycles), truth)
    return problem.cycle_forces(problem.values)
