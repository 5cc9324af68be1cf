"""The truth machine of the virtual machine rig: the Exudyn assembly with truth laws.

`truth_spec(base, xi)` turns a MachineSpec (the paper's machine file: bodies, points,
assumptions) into the machine the virtual rig runs. In place of the identification models
of the variant it carries the virtual lab's truth component laws (truth.py):

- strut dampers: `StrutTruth`'s distributed Iwan/Masing friction (200 Jenkins elements)
  plus its power-law grease term, through `StrutDamperLaw`;
- strut springs: Eq. (2) with `StrutTruth`'s k_s and z0 (the truth's spring is Eq. 2);
- feet: `FootTruth`'s progressive contact law with three relaxation branches and its
  parallel dashpot, through `FootLaw`; the lateral Eq. (11) part of the feet, which no
  rig measures, keeps the base machine's values;
- bushings: Eq. (15) with the truth values `xi` of the six parameters of Eq. (23)
  (C_x', C_y' lower and upper, K_x', K_y' upper) and Table 7's lower stiffnesses.
  `BushingTruth`'s sinh progression and its 3 % rubber hysteresis are left out: the
  assembly runs the bushings as Exudyn's native linear connectors, and at the strut
  angles of a spin run (well below 1 deg, where sinh departs from its slope by < 0.1 %)
  the progression would not show.

The laws plug into washlab.machine.forces.elements through its `choice.law` hook: a `TruthChoice`
carries the law object, with the step interface of the registry's stateful laws.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from washlab.rigs.virtual.truth import DEG, TABLE7_BUSHINGS, FootTruth, StrutTruth
from washlab.machine.model.spec import ComponentChoice

STRUTS = ("LF", "LB", "RF", "RB")
# the six parameters of Eq. (23): (bushing type, parameter of the Eq. 15 law)
XI = (("lower", "C_x"), ("lower", "C_y"), ("upper", "C_x"), ("upper", "C_y"),
      ("upper", "K_x"), ("upper", "K_y"))


def xi_name(kind: str, param: str) -> str:
    """'C_x_lower' etc.: the name of one xi parameter in files and tables."""
    return f"{param}_{kind}"


XI_NAMES = tuple(xi_name(k, p) for k, p in XI)


@dataclass
class TruthChoice:
    """A component slot filled by a truth law (the `law` hook of machine.forces)."""

    family: str
    model: str
    params: dict
    law: object
    source: str = "virtual lab truth"


class StrutDamperLaw:
    """`StrutTruth`'s friction damper (compression z, velocity v; force resisting
    compression) with the step interface: state = the Jenkins sliders' positions, advanced
    by the play operator (rate independent), plus the power-law viscous term."""

    def __init__(self, truth: StrutTruth):
        self.truth = truth
        k, f = truth.elements()
        self.k, self.delta = k, f / k
        self.C, self.q = truth.viscous_coefficient, truth.viscous_exponent

    def initial_state(self, params=None, z: float = 0.0):
        return np.full(self.k.size, float(z))

    def update(self, state, z, params=None):
        return np.clip(state, z - self.delta, z + self.delta)

    def force(self, state, z, v, params=None):
        v = float(v)
        viscous = self.C * math.copysign(abs(v) ** self.q, v) if v else 0.0
        return float(np.dot(self.k, z - state)) + viscous


class FootLaw:
    """`FootTruth` with the step interface: state = the three branches' relaxed forces w_i
    and the elastic force at the committed step; `exact_update` is the first-order-hold
    recursion of FootTruth.force (exact for F_el linear in time over the step)."""

    def __init__(self, truth: FootTruth):
        self.truth = truth
        self.ratio = np.asarray(truth.branch_ratio, float)
        self.tau = np.asarray(truth.branch_tau, float)

    def _fe(self, z) -> float:
        return float(self.truth.elastic_force(np.asarray(z, float)))

    def initial_state(self, params=None, z: float = 0.0):
        return np.full(self.tau.size, self._fe(z))

    def exact_update(self, state, z_old, z_new, dt, params=None):
        a = np.exp(-dt / self.tau)
        g = self.tau * (1.0 - a) / dt
        return a * state + (1.0 - g) * self._fe(z_new) + (g - a) * self._fe(z_old)

    def force(self, state, z, v, params=None):
        fe = self._fe(z)
        total = fe + self.truth.c0 * float(v) + float(np.dot(self.ratio, fe - np.asarray(state)))
        return total if total > 0.0 else 0.0


def paper_xi(spec) -> dict[str, float]:
    """The six xi values (SI) of a MachineSpec's bushing slots (the LF struts'; all four
    struts share them in the paper)."""
    return {xi_name(kind, p): float(spec.components[f"strut_LF.bushing_{kind}"].params[p])
            for kind, p in XI}


def truth_xi(spec, factors: dict[str, float]) -> dict[str, float]:
    """The truth xi: the base machine's values times the stated `factors` (by xi name)."""
    base = paper_xi(spec)
    unknown = sorted(set(factors) - set(base))
    if unknown:
        raise KeyError(f"unknown xi parameter(s) {', '.join(unknown)}; valid: {', '.join(base)}")
    return {n: v * float(factors.get(n, 1.0)) for n, v in base.items()}


@dataclass
class TruthMachine:
    spec: object
    strut: StrutTruth = field(default_factory=StrutTruth)
    foot: FootTruth = field(default_factory=FootTruth)
    xi: dict = field(default_factory=dict)


def truth_spec(base, xi: dict[str, float], *, strut: StrutTruth | None = None,
               foot: FootTruth | None = None) -> TruthMachine:
    """The truth machine built on `base` (a MachineSpec) with the truth xi (SI)."""

    strut, foot = strut or StrutTruth(), foot or FootTruth()
    comps = dict(base.components)
    damper = StrutDamperLaw(strut)
    foot_law = FootLaw(foot)
    for s in STRUTS:
        comps[f"strut_{s}.damper"] = TruthChoice("strut_damper", "truth_strut", {}, damper)
        comps[f"strut_{s}.spring"] = ComponentChoice(
            "strut_spring", "strut_spring", {"k_s": strut.k_s, "z0": strut.z0}, "virtual lab truth")
        lateral = {k: float(base.components[f"foot_{s}"].params[k]) for k in ("k_x", "k_y", "c_x", "c_y")}
        comps[f"foot_{s}"] = TruthChoice("foot", "truth_foot", {"c0": foot.c0, **lateral}, foot_law)
        for kind in ("lower", "upper"):
            k_tab = {"K_x": TABLE7_BUSHINGS[(kind, "x'")][0] / DEG,
                     "K_y": TABLE7_BUSHINGS[(kind, "y'")][0] / DEG}
            params = {p: float(xi.get(xi_name(kind, p), k_tab.get(p, math.nan)))
                      for p in ("K_x", "K_y", "C_x", "C_y")}
            comps[f"strut_{s}.bushing_{kind}"] = ComponentChoice("bushing", "bushing", params,
                                                                 "virtual lab truth")
    spec = dataclasses.replace(base, name="truth", components=comps)
    return TruthMachine(spec, strut, foot, dict(xi))
