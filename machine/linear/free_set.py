"""The free parameters of a model update and what a modal target tells about them.

An update file (TOML; data/updates/appendix_a.toml is one, the format is in
docs/machine.md, "washlab update") names the target and declares the free parameters:

    [update]
    name = "appendix-a"
    target = "../published/appendix_a.toml"     # relative to this file

    [[free]]
    label = "K_x' lower"
    target = "strut_*.bushing_lower.K_x"        # addresses (washlab.machine.linear.addresses):
    range = [0.5, 60]                           #   set together, to one value
    unit = "Nm/deg"
    start = 2.8                                 # optional: where to start (default: the base)

    [[free]]
    label = "foot K(z)"
    target = ["foot_*.k0", "foot_*.k1", "foot_*.k2", "foot_*.k3"]
    factors = [0.02, 2.0]                       # one factor on each target's base value

Each free parameter is identified as one coordinate x: the log of the factor (`factors`),
the log of the value (`range` of positive values) or the value itself in SI (a `range`
that reaches zero or below, such as a coordinate). `FreeSet.setting(x)` gives the
concrete addresses' SI values; `identifiability` what the Jacobian of a target's residual
says about x: standard errors, correlations, and which parameters the target cannot see.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from washlab.machine.errors import MachineInputError
from washlab.machine.model.toml_input import read_input_toml
from washlab.machine.linear.addresses import apply_setting, expand_target
from washlab.machine.model.quantities import lookup, same_unit
from washlab.rigs.fileio import sha256_file

# A parameter the target cannot see: its standard error spans more than a quarter of its
# declared range (+-2 sigma would cover all of it), i.e. the target tells less about it
# than the range declared before the update did.
RANGE_SIGMAS = 4.0
# Two parameters the target cannot tell apart: |correlation| above this (their combination
# is determined, each alone is not; the usual 0.95 of identification practice).
CORRELATED = 0.95
# A direction of the parameters the target does not see: moving across the whole declared
# range along it changes the residual by less than one stated standard uncertainty.
UNSEEN = 1.0


@dataclass(frozen=True)
class FreeParameter:
    label: str
    targets: tuple[str, ...]        # concrete addresses
    base: tuple[float, ...]         # their base values, SI
    unit: str                       # SI unit of the values ("1" for factors)
    scale: str                      # "factor" (x = log factor), "log" (x = log value), "linear"
    lo: float                       # bounds of x
    hi: float
    x0: float | None = None         # where the update starts (None: the base machine)
    display: tuple[str, float] = ("", 1.0)    # the unit the file gave, and its SI factor

    def in_display(self, value: float | None) -> float | None:
        """A shown value (or its standard error) in the unit the update file gave."""
        return None if value is None else value / self.display[1]

    def values(self, x: float) -> tuple[float, ...]:
        if self.scale == "factor":
            return tuple(b * math.exp(x) for b in self.base)
        v = math.exp(x) if self.scale == "log" else x
        return tuple(v for _ in self.base)

    def start(self) -> float:
        """x where the update starts: the declared start, else the base machine's."""
        if self.x0 is not None:
            return self.x0
        if self.scale == "factor":
            return 0.0
        return math.log(self.base[0]) if self.scale == "log" else self.base[0]

    def shown(self, x: float) -> float:
        """The value shown for x: the factor, or the first target's SI value."""
        return math.exp(x) if self.scale == "factor" else self.values(x)[0]


@dataclass
class FreeSet:
    name: str
    path: str
    sha256: str
    target_path: Path
    note: str
    params: list[FreeParameter]

    @property
    def labels(self) -> list[str]:
        return [p.label for p in self.params]

    def start(self) -> np.ndarray:
        return np.array([p.start() for p in self.params])

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        return np.array([p.lo for p in self.params]), np.array([p.hi for p in self.params])

    def setting(self, x) -> dict[str, float]:
        out = {}
        for p, xi in zip(self.params, np.asarray(x, float)):
            out.update(zip(p.targets, p.values(float(xi))))
        return out

    def apply(self, spec, x):
        """`spec` with the free parameters at x."""
        return apply_setting(spec, None, self.setting(x))[0]

    def provenance(self) -> list[dict]:
        return [{"label": p.label, "targets": list(p.targets), "base": list(p.base), "unit": p.unit,
                 "scale": p.scale, "bounds": [p.shown(p.lo), p.shown(p.hi)]} for p in self.params]


def load_free_set(path, spec) -> FreeSet:
    """Read an update file against the base machine `spec` (its globs expanded there)."""
    path = Path(path)

    def fail(key, msg):
        raise MachineInputError(f"{path}: {key}: {msg}")
    doc = read_input_toml(path, "update file")
    unknown = sorted(set(doc) - {"update", "free"})
    if unknown:
        fail(unknown[0], "unknown section; the sections are: update, free")
    head = doc.get("update")
    if not isinstance(head, dict) or not isinstance(head.get("target"), str):
        fail("update.target", "missing: the modal target file (relative to this file)")
    raw = doc.get("free")
    if not isinstance(raw, list) or not raw or not all(isinstance(e, dict) for e in raw):
        fail("free", "expected one or more [[free]] tables")
    params = [_parameter(e, f"free[{i}]", spec, fail) for i, e in enumerate(raw)]
    seen: dict[str, str] = {}
    for p in params:
        for a in p.targets:
            if a in seen:
                fail("free", f"'{a}' is freed by both '{seen[a]}' and '{p.label}'")
            seen[a] = p.label
    return FreeSet(str(head.get("name") or path.stem), str(path), sha256_file(path),
                   (path.parent / head["target"]).resolve(), str(head.get("note", "")), params)


def _parameter(raw: dict, where: str, spec, fail) -> FreeParameter:
    extra = sorted(set(raw) - {"label", "target", "range", "factors", "unit", "start"})
    if extra:
        fail(where, f"unknown key(s) {', '.join(extra)}")
    targets = raw.get("target")
    targets = [targets] if isinstance(targets, str) else targets
    if not (isinstance(targets, list) and targets and all(isinstance(t, str) for t in targets)):
        fail(f"{where}.target", "expected an address or a list of addresses")
    found = []
    for t in targets:
        if t.startswith("scenario."):
            fail(f"{where}.target", f"'{t}': the modes are at standstill, without a scenario")
        try:
            found += expand_target(t, spec)
        except ValueError as exc:
            fail(f"{where}.target", f"'{t}': {exc}")
    addresses = tuple(a for a, _, _ in found)
    base = tuple(b for _, b, _ in found)
    label = str(raw.get("label", ", ".join(targets)))
    given = [k for k in ("range", "factors") if k in raw]
    if len(given) != 1:
        fail(where, "give exactly one of range (values) or factors (of the base values)")
    pair = raw[given[0]]
    if not (isinstance(pair, list) and len(pair) == 2 and all(
            isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in pair)
            and pair[0] < pair[1]):
        fail(f"{where}.{given[0]}", f"expected [low, high] with low < high, got {pair!r}")
    start = raw.get("start")
    if start is not None and (isinstance(start, bool) or not isinstance(start, (int, float))
                              or not pair[0] <= start <= pair[1]):
        fail(f"{where}.start", f"expected a number within {given[0]} {pair}, got {start!r}")
    if given[0] == "factors":
        if "unit" in raw:
            fail(f"{where}.unit", "factors have no unit")
        if pair[0] <= 0 or not pair[0] < 1.0 < pair[1]:
            fail(f"{where}.factors", "the factors must be positive and bracket 1 (the base machine)")
        if any(b == 0.0 for b in base):
            fail(f"{where}.factors", "a factor of a zero base value changes nothing; give a range")
        return FreeParameter(label, addresses, base, "1", "factor", math.log(pair[0]), math.log(pair[1]),
                             None if start is None else math.log(start), ("factor", 1.0))
    units = {u for _, _, u in found}
    if len(units) != 1 or len(set(base)) != 1:
        fail(f"{where}.target", "a range sets all its targets to one value: they need one unit and "
                                "one base value (use factors otherwise)")
    unit = units.pop()
    factor = 1.0
    if "unit" in raw:
        try:
            si, factor = lookup(str(raw["unit"]))
        except KeyError as exc:
            fail(f"{where}.unit", str(exc.args[0]))
        if not same_unit(si, unit):
            fail(f"{where}.unit", f"'{raw['unit']}' is {si}; the target is in {unit}")
    lo, hi = pair[0] * factor, pair[1] * factor
    if not lo <= base[0] <= hi:
        fail(f"{where}.range", f"the base machine's value {base[0]:g} {unit} is outside it")
    x0 = None if start is None else start * factor
    display = (str(raw.get("unit", unit)), factor)
    if lo > 0:
        return FreeParameter(label, addresses, base, unit, "log", math.log(lo), math.log(hi),
                             None if x0 is None else math.log(x0), display)
    return FreeParameter(label, addresses, base, unit, "linear", lo, hi, x0, display)


def identifiability(J: np.ndarray, free: FreeSet, chi2_reduced: float) -> dict:
    """What the target's residual Jacobian J (rows: residuals in units of their stated
    uncertainty; columns: the free coordinates x) says about x.

    The covariance of x is (J^T J)^-1, scaled by the reduced chi-square where the model
    misses the target by more than its stated uncertainty (lmfit's scale_covar); a direction
    J does not see has no finite variance. Per parameter: the standard error of x and of
    its shown value, whether the target can see it (RANGE_SIGMAS), the correlations, the
    pairs it cannot tell apart (CORRELATED) and the unseen directions (UNSEEN)."""
    lo, hi = free.bounds()
    width = hi - lo
    U, s, Vt = np.linalg.svd(J, full_matrices=False)
    scale = max(1.0, float(chi2_reduced))
    tol = s[0] * 1e-12 if s.size and s[0] > 0 else 0.0
    seen = s > tol
    var = np.full(len(free.params), 0.0)
    for k in range(s.size):
        contrib = Vt[k] ** 2
        if seen[k]:
            var = var + contrib / s[k] ** 2
        else:
            var = np.where(contrib > 1e-12, np.inf, var)
    sigma_x = np.sqrt(var * scale)
    Vs, ss = Vt[seen], s[seen]
    cov = (Vs.T / ss ** 2) @ Vs * scale
    d = np.sqrt(np.clip(np.diag(cov), 1e-300, None))
    corr = cov / np.outer(d, d)
    names = free.labels
    unseen = []
    for k in range(s.size):
        extent = float(np.abs(Vt[k]) @ width)          # the range box's extent along v_k
        if s[k] * extent < UNSEEN:
            unseen.append({"singular_value": float(s[k]), "direction": dict(zip(names, Vt[k].round(4).tolist()))})
    params = {}
    for i, p in enumerate(free.params):
        sx = float(sigma_x[i])
        finite = math.isfinite(sx)
        params[p.label] = {
            "sigma_x": sx if finite else None, "scale": p.scale,
            "identifiable": bool(finite and RANGE_SIGMAS * sx <= width[i]),
            "correlated_with": [names[j] for j in range(len(names)) if j != i and finite
                                and math.isfinite(sigma_x[j]) and abs(corr[i, j]) > CORRELATED]}
    pairs = [[names[i], names[j], float(corr[i, j])] for i in range(len(names)) for j in range(i + 1, len(names))
             if math.isfinite(sigma_x[i]) and math.isfinite(sigma_x[j]) and abs(corr[i, j]) > CORRELATED]
    return {"parameters": params, "singular_values": s.tolist(), "chi2_reduced": float(chi2_reduced),
            "covariance_scale": scale,
            "correlation": {f"{a}|{b}": float(corr[i, j]) for i, a in enumerate(names)
                            for j, b in enumerate(names) if j > i},
            "not_identifiable": [p.label for p in free.params if not params[p.label]["identifiable"]],
            "cannot_tell_apart": pairs, "unseen_directions": unseen}


def stderr_of_value(p: FreeParameter, x: float, sigma_x: float | None) -> float | None:
    """The standard error of the shown value (factor or SI value) from that of x."""
    if sigma_x is None:
        return None
    if p.scale == "linear":
        return float(sigma_x)
    return float(p.shown(x) * sigma_x)          # log coordinates: relative error sigma_x
