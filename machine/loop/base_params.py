"""The base parameters an accepted machine-level effect interacts with, chosen from data.

An effect fitted on a base model whose own parameters are off absorbs what it can of their
error: a housing corner in series with a foot whose damping is wrong takes some of that
damping into its own. So the joint refit (washlab.machine.loop.joint) frees, beside the
accepted effects, the few base parameters they interact with. Which ones is decided by the
data, not by a list:

- the candidates (`free_base_params`): every parameter of the variant's component records
  that its model's registry entry lets vary in a fit (`components.params.Param.vary`), one
  per record: the four feet of one foot record are one k0, not four. A parameter whose
  nominal value is zero or whose model the registry does not know (a foot already made a
  flexible corner by an effect) is left out;
- their sensitivity columns: one training-window simulation each at +3 % (`h` of the
  joint coordinates, below), side by side, together with the effects' own columns (which
  the refit's first Jacobian then re-uses: washlab.machine.loop.lsq `J0`);
- `interaction` of a base parameter with the effects: how much of its column lies in the
  span of the effects' columns (`correlation`, the multiple correlation R of its column on
  theirs) and how far the effects' parameters would move, to first order, were it freed
  beside them (`shift_sigma`: the effects' part of the Gauss-Newton step on [effects,
  base] at the fitted point, in units of their standard errors, the largest of them).
  The shift is the omitted-variable bias the effects carry from holding the parameter: it
  needs both a correlation with them and a residual that asks for the parameter;
- chosen (`choose`), in turn as forward selection: each round, among the parameters with
  R >= `joint_base_min_correlation` on the columns already free and a shift of at least
  `joint_base_min_shift` standard errors, the one whose freeing removes the most of the
  training residual (linearised), at most `joint_base_max`. On an extra unbalance fitted
  on a variant with its strut springs 15 % stiff, the largest shifts were the bushings'
  K_x (2.93, 2.56 standard errors) and the springs' k_s (2.49): taking the largest shifts
  freed the bushings, which stood in for the springs and left the unbalance's angle 6
  standard errors off; the residual removed picks the spring itself. Never one the
  columns already free explain to R > `SEPARABLE_R` = 0.95 (a variance inflation
  1 / (1 - R^2) above 10, regression's usual mark of a collinearity the data cannot
  part): freed it is not determined and drags the effects with it. On a housing fitted
  beside the paper feet the foot law's k2, k3 (R 0.988, 0.994) went to the end of their
  range in the refit and the corner stiffness's standard error grew fivefold.

Coordinates: a base parameter's internal coordinate is its relative change from the
variant's value, u = (v - v0) / |v0|, within [-0.75, +0.75] and the registry's fixed bounds
(the same units as the effects' log coordinates: 0.03 is 3 %).
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from washlab.components.errors import ModelInputError
from washlab.components.params import Scaled
from washlab.components.registry import get_model
from washlab.machine.model.spec import ComponentChoice

# a base parameter may move by at most this share of its value in the joint refit
BOX = 0.75
# a column the effects' columns explain this well cannot be told from them (module docstring)
SEPARABLE_R = 0.95


@dataclass(frozen=True)
class BaseParam:
    """One free parameter of one component record, shared by the slots that hold it."""

    group: str                 # the slots as one name: "foot_*", "strut_LF.damper"
    slots: tuple[str, ...]
    param: str
    nominal: float
    unit: str
    lower: float               # internal coordinates
    upper: float

    @property
    def name(self) -> str:
        return f"base:{self.group}.{self.param}"

    def value(self, u: float) -> float:
        return self.nominal + float(u) * abs(self.nominal)


def _group_name(slots: list[str]) -> str:
    """The slots' name with their position (LF, front, ...) as `*` where that leaves one
    name (foot_LF ... foot_RB: foot_*), else the slots joined by `+`."""
    if len(slots) == 1:
        return slots[0]
    masked = set()
    for s in slots:
        for tag in ("LF", "LB", "RF", "RB", "front", "back"):
            s = s.replace(tag, "*")
        masked.add(s)
    return masked.pop() if len(masked) == 1 else "+".join(slots)


def _fixed(bound) -> float | None:
    return None if isinstance(bound, Scaled) or bound is None else float(bound)


def free_base_params(spec) -> list[BaseParam]:
    """Every parameter of `spec`'s component records that its registry entry lets vary
    (module docstring), in slot order."""
    groups: dict = {}
    for slot, c in spec.components.items():
        key = (c.family, c.model, tuple(sorted(c.params.items())), c.source)
        groups.setdefault(key, []).append(slot)
    names = [_group_name(slots) for slots in groups.values()]
    # two records whose slots mask alike (the front struts on one damper, the back on
    # another: both strut_*) are named by their slots, so that every name is one record
    names = [n if names.count(n) == 1 else "+".join(slots)
             for n, slots in zip(names, groups.values())]
    out = []
    for ((family, model, params, _), slots), group in zip(groups.items(), names):
        try:
            entry = get_model(family, model)
        except (ModelInputError, KeyError):
            continue
        values = dict(params)
        for p in entry.params:
            v0 = values.get(p.name)
            if not p.vary or v0 is None or not math.isfinite(v0) or v0 == 0.0:
                continue
            lo, hi = -BOX, BOX
            a, z = _fixed(p.lower), _fixed(p.upper)
            if a is not None and math.isfinite(a):
                lo = max(lo, (a - v0) / abs(v0))
            if z is not None and math.isfinite(z):
                hi = min(hi, (z - v0) / abs(v0))
            if hi - lo <= 0.0:
                continue
            out.append(BaseParam(group, tuple(slots), p.name, float(v0), p.unit, lo, hi))
    return out


def with_base(spec, base: list[BaseParam], u) -> object:
    """A copy of `spec` with each base parameter at its internal coordinate in `u`."""
    if not base:
        return spec
    comps = dict(spec.components)
    for b, ui in zip(base, np.asarray(u, float)):
        for slot in b.slots:
            c = comps[slot]
            comps[slot] = ComponentChoice(c.family, c.model, {**c.params, b.param: b.value(ui)}, c.source)
    return dataclasses.replace(spec, components=comps)


def _fit(A: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, float]:
    """(Gauss-Newton step, residual sum of squares left) of the linearised fit r + A d."""
    d = -np.linalg.lstsq(A, r, rcond=None)[0]
    return d, float(np.sum((r + A @ d) ** 2))


def interaction(J_e: np.ndarray, j_b: np.ndarray, r: np.ndarray, sigma_e: np.ndarray,
                J_held: np.ndarray | None = None) -> dict:
    """(module docstring) R of the base column j_b on the columns already free (the effects'
    J_e, then the base columns chosen before, `J_held`), the effects' first-order shift (in
    their standard errors sigma_e) were it freed beside them, and the share of the residual r
    that freeing it removes (linearised)."""
    n_e = J_e.shape[1]
    cur = J_e if J_held is None or J_held.size == 0 else np.column_stack([J_e, J_held])
    nb = float(j_b @ j_b)
    if not (nb > 0.0 and math.isfinite(nb)):
        return {"correlation": 0.0, "shift_sigma": 0.0, "gain": 0.0, "identifiable": False,
                "reason": "no sensitivity"}
    coef = np.linalg.lstsq(cur, j_b, rcond=None)[0]
    r2 = float(np.clip(1.0 - np.sum((j_b - cur @ coef) ** 2) / nb, 0.0, 1.0))
    d0, sse0 = _fit(cur, r)
    d1, sse1 = _fit(np.column_stack([cur, j_b]), r)
    shift = np.abs(d1[:n_e] - d0[:n_e]) / np.maximum(np.asarray(sigma_e, float), 1e-300)
    return {"correlation": math.sqrt(r2), "shift_sigma": float(np.max(shift)),
            "shift_sigma_each": shift.tolist(), "gain": (sse0 - sse1) / max(float(r @ r), 1e-300),
            "base_step_internal": float(d1[-1]), "identifiable": math.sqrt(r2) <= SEPARABLE_R}


def _refused(s: dict, options) -> str | None:
    if not s["identifiable"]:
        return s.get("reason") or (f"correlation {s['correlation']:.3f} > {SEPARABLE_R} with the columns "
                                   "already free: not separable from them on this run")
    if s["correlation"] < options.joint_base_min_correlation:
        return f"correlation {s['correlation']:.2f} < {options.joint_base_min_correlation}"
    if s["shift_sigma"] < options.joint_base_min_shift:
        return (f"freed, it would move the effects by {s['shift_sigma']:.2f} standard errors "
                f"(< {options.joint_base_min_shift})")
    return None


def choose(J_e: np.ndarray, J_b: np.ndarray, r: np.ndarray, sigma_e: np.ndarray, screened: list[dict],
           options) -> list[int]:
    """Indices of the base parameters the refit frees, chosen in turn (module docstring):
    each round, among those that interact with the columns already free and would move the
    effects, the one whose freeing removes the most residual. `screened[k]` (one per column
    of J_b) gets the first round's figures, "chosen", the round it was chosen in and the
    reason for it or against it."""
    chosen: list[int] = []
    for k, s in enumerate(screened):
        s.update(interaction(J_e, J_b[:, k], r, sigma_e))
        s["reason"] = _refused(s, options)
    while len(chosen) < max(int(options.joint_base_max), 0):
        held = J_b[:, chosen] if chosen else None
        best, best_gain = None, 0.0
        for k, s in enumerate(screened):
            if k in chosen:
                continue
            now = interaction(J_e, J_b[:, k], r, sigma_e, held) if chosen else s
            why = _refused(now, options)
            if chosen and why is not None and s["reason"] is None:
                s["reason"] = f"after {', '.join(screened[c]['name'] for c in chosen)}: {why}"
            if why is None and now["gain"] > best_gain:
                best, best_gain = k, now["gain"]
        if best is None:
            break
        chosen.append(best)
        screened[best].update(chosen_round=len(chosen), gain_when_chosen=best_gain)
    for k, s in enumerate(screened):
        s["chosen"] = k in chosen
        if s["chosen"]:
            s["reason"] = f"refitted with the effects (chosen {s['chosen_round']}: it removes the most residual)"
        elif s["reason"] is None:
            s["reason"] = f"interacts, but the {options.joint_base_max} chosen remove more residual"
    return chosen
