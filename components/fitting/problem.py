"""The least-squares problem of one model on one component's cycles (Eq. 18-19).

A `Problem` holds the parameter table of the fit (the model's rows, the companions' rows,
e.g. the strut spring fitted with a damper, and the rig's nuisance rows), their current
values and which of them vary, and the forward model over the cycles
(`washlab.components.fitting.forward`). It evaluates, for batched parameter values, the
model force, the residual vector whose sum of squares is sum_j w_j E_j^2 and the errors
E_j of Eq. (18). The global start (`global_start.py`), the polish (`polish.py`), the fit
(`fit.py`) and the loop's augmented problem (`washlab.components.loop.augmented`) all
work on it.

The forward model is the one the cycles' specimen declares (`specimen.declared`: the
strut spring and its geometry, or no spring). The bounds of every row are resolved once
from the data scales of the cycles (`data_scales`; a sub-problem on some of the cycles, as
the leave-one-out fits, is given the full problem's scales so that its bounds stay the
same).
"""
from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from washlab.components.errors import ModelInputError
from washlab.components.fitting.forward import Component, CycleData, evaluate_law, make_groups
from washlab.components.fitting.specimen import declared
from washlab.components.params import ModelSpec, Param

_BAD = 1e3          # residual (in units of the measured spread) of a non-finite model force


class Problem:
    """The parameters and the forward model of one model on one component's cycles."""

    def __init__(self, component: Component, spec: ModelSpec, cycles: Sequence[CycleData],
                 start: Mapping[str, float] | None = None,
                 scales: Mapping[str, float] | None = None):
        if spec.family != component.family:
            raise ModelInputError(f"model '{spec.name}' is a {spec.family} model; component "
                                  f"'{component.name}' identifies {component.family} models")
        if not cycles:
            raise ModelInputError(f"component '{component.name}': no cycles to fit")
        self.spec, self.cycles = spec, list(cycles)
        component, self.specimen = declared(component, self.cycles)
        self.component = component
        if spec.extra.get("inputs") == "axis":
            for c in self.cycles:
                axis = str(c.conditions.get("bushing_axis", "")).strip().lower().rstrip("'")
                if axis not in ("x", "y"):
                    raise ModelInputError(f"cycle '{c.name}': condition bushing_axis must be "
                                          f"x' or y' for a bushing fit, got "
                                          f"{c.conditions.get('bushing_axis')!r}")
        self.groups = make_groups(self.cycles)
        # per-cycle normalisation of Eq. (18): sqrt(N_j) times the spread of F_exp
        self.norm = np.array([np.sqrt(c.n) * np.std(c.force) for c in self.cycles])
        if np.any(self.norm <= 0):
            bad = [c.name for c, s in zip(self.cycles, self.norm) if s <= 0]
            raise ModelInputError(f"cycle(s) {', '.join(bad)}: constant force, nothing to fit")
        self._scales = dict(scales) if scales is not None else data_scales(self.cycles)
        rows: list[tuple[str, str, Param]] = [("model", p.name, p) for p in spec.params]
        for cspec in component.companion_specs():
            rows += [(cspec.name, p.name, p) for p in cspec.params]
        rows += [("rig", p.name, p) for p in component.rig_params]
        names = [r[1] for r in rows]
        if len(set(names)) != len(names):
            raise ModelInputError(f"parameter names of {spec.name} and its companions clash")
        self.rows = [(owner, n, p.resolve(self._scales)) for owner, n, p in rows]
        self.rules = {n: p for _, n, p in rows}        # the declared rows, bounds as rules
        # a default is no start (the global start sets every varying parameter); resolving
        # moved it inside the bounds the data give
        self.values = {n: p.default for _, n, p in self.rows}
        if self.specimen is not None:
            self.values.update(self.specimen.held)
        self.vary = {n: p.vary for _, n, p in self.rows}
        for name, value in (start or {}).items():
            if name not in self.values:
                raise ModelInputError(f"start value for unknown parameter '{name}'; "
                                      f"parameters: {', '.join(self.values)}")
            self.values[name] = float(value)
        self.linear = tuple(spec.extra.get("linear", ())) + component.linear_extra()
        self.weights = np.ones(len(self.cycles))

    # -- evaluation
    def forces(self, batch: Mapping[str, np.ndarray]) -> list[np.ndarray]:
        """Model force per group, (B, M_g, N_g), for batched values (arrays of shape (B,))."""
        out = []
        for g in self.groups:
            with np.errstate(over="ignore", invalid="ignore"):
                f = evaluate_law(self.spec, batch, g) + self.component.extra_force(batch, g)
            out.append(f)
        return out

    def residuals(self, batch: Mapping[str, np.ndarray]) -> np.ndarray:
        """Weighted residuals (B, n_data): sum of squares = sum_j w_j E_j^2."""
        parts = []
        for g, f in zip(self.groups, self.forces(batch)):
            scale = np.sqrt(self.weights[g.index]) / self.norm[g.index]
            r = (f - g.force[None]) * scale[None, :, None]
            parts.append(r.reshape(r.shape[0], -1))
        r = np.concatenate(parts, axis=1)
        return np.where(np.isfinite(r), r, _BAD)

    def batch_of(self, list_of_values: Sequence[Mapping[str, float]]) -> dict[str, np.ndarray]:
        return {n: np.array([v[n] for v in list_of_values], dtype=float) for n in self.values}

    def cycle_forces(self, values: Mapping[str, float]) -> list[np.ndarray]:
        """Model force of every cycle (campaign order) for one parameter set."""
        out: list[np.ndarray | None] = [None] * len(self.cycles)
        for g, f in zip(self.groups, self.forces(self.batch_of([values]))):
            for k, i in enumerate(g.index):
                out[i] = f[0, k]
        return out  # type: ignore[return-value]

    def errors(self, values: Mapping[str, float]) -> np.ndarray:
        """E_j (Eq. 18) of every cycle for one parameter set."""
        return self.errors_batch([values])[0]

    def errors_batch(self, list_of_values: Sequence[Mapping[str, float]]) -> np.ndarray:
        """E_j of every cycle for several parameter sets at once, (B, M); inf where the
        model force is not finite."""
        out = np.empty((len(list_of_values), len(self.cycles)))
        for g, f in zip(self.groups, self.forces(self.batch_of(list_of_values))):
            meas = g.force[None]
            spread = np.sqrt(np.mean((meas - meas.mean(axis=-1, keepdims=True)) ** 2, axis=-1))
            with np.errstate(invalid="ignore", over="ignore"):
                e = np.sqrt(np.mean((f - meas) ** 2, axis=-1)) / spread
            out[:, g.index] = np.where(np.isfinite(e), e, np.inf)
        return out

    def probes(self, names: Sequence[str]) -> np.ndarray:
        """A value per linear parameter at which its effect on the force is measured: the
        magnitude of its widest bound (1 if unbounded). A unit value would not do: the
        foot's k3 (N/m^4) times z^4 at a compression of 0.3 mm is 1e-14 N, below the
        rounding of a force of a hundred newtons, and looked like no effect at all."""
        out = []
        for n in names:
            p = next(p for _, name, p in self.rows if name == n)
            mag = max(abs(p.lower), abs(p.upper))
            out.append(mag if np.isfinite(mag) and mag > 0 else 1.0)
        return np.array(out, dtype=float)

    def scales(self) -> dict[str, float]:
        """The data scales of this problem's bounds and start grids (`data_scales`)."""
        return dict(self._scales)


def data_scales(cycles: Sequence[CycleData]) -> dict[str, float]:
    """The data scales of a fit (washlab.components.params.DATA_SCALES) from its cycles:
    half strokes (amp_min, amp_max), peak rates (v_min, v_max), frequencies (f_min,
    f_max), the largest force amplitude (force), force magnitude (force_peak) and
    displacement magnitude (z_peak). A cycle without motion is refused by name."""
    amps = np.array([0.5 * np.ptp(c.z) for c in cycles])
    if np.any(amps <= 0):
        bad = [c.name for c, a in zip(cycles, amps) if a <= 0]
        raise ModelInputError(f"cycle(s) {', '.join(bad)}: no displacement amplitude")
    vmax = np.array([np.max(np.abs(c.v)) for c in cycles])
    freq = np.array([1.0 / (c.n * c.dt) for c in cycles])
    return {"amp_min": float(amps.min()), "amp_max": float(amps.max()),
            "v_min": float(vmax.min()), "v_max": float(vmax.max()),
            "f_min": float(freq.min()), "f_max": float(freq.max()),
            "force": float(max(0.5 * np.ptp(c.force) for c in cycles)),
            "force_peak": float(max(np.max(np.abs(c.force)) for c in cycles)),
            "z_peak": float(max(np.max(np.abs(c.z)) for c in cycles))}


def probe_batch(base: Mapping[str, float], names: Sequence[str],
                probe: np.ndarray) -> list[dict[str, float]]:
    """`base` with every parameter in `names` at 0, then once per parameter with that one
    at its probe value: for a model affine in those parameters, the residuals of this
    batch are the constant part and (less the constant) one column per parameter."""
    batch = []
    for j in range(len(names) + 1):
        v = dict(base)
        for k, name in enumerate(names):
            v[name] = probe[k] if k + 1 == j else 0.0
        batch.append(v)
    return batch


def unidentifiable(problem: Problem) -> list[str]:
    """Varying linear parameters whose column is zero: the cycles carry no information on
    them (e.g. a bushing stiffness about an axis no cycle turns about)."""
    lin = [n for n in problem.linear if problem.vary[n]]
    r = problem.residuals(problem.batch_of(probe_batch(problem.values, lin,
                                                       problem.probes(lin))))
    # exactly no effect: parameter scales differ by many decades, so no relative threshold
    return [n for k, n in enumerate(lin) if np.array_equal(r[k + 1], r[0])]
