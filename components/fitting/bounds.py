"""Which parameters of a fit ended on a bound, and what the fit says about them.

A value that ends on a bound is not an estimate: the solver stopped because the table
(or the fit's internal coordinates, such as the Iwan slip displacements) would not let
it go on. The fit names each one in its notes, the fit document marks it (`at_bound`),
and `washlab fit` and the report show it. A term whose lower bound is the physical 0 of
a force, a stiffness or a damping and that ends there is different: the law's domain
ends at 0 (no negative friction, no negative dashpot), so 0 is the value the data give,
the term absent (an Iwan element fewer, no dashpot). It is listed apart (`switched_off`)
and noted as such, not marked as on a bound: no range chosen by washlab held it back. An
internal coordinate at a vanishing lower end is the model's own limit (`LIMIT`: noted,
not marked). "On a bound" is within 1e-6 of the parameter's
range (`Param.at_bound`; for a data-scaled bound the range the data scales give, before
the bound's safety factor): the solver's own tolerance on a bounded coordinate is far
below that, and a value a millionth of its range away from a bound is not
distinguishable from one on it in any table the report prints.
"""
from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from washlab.components.params import Param

AT_BOUND_REL = 1e-6
# An internal coordinate whose lower bound is at most this fraction of its upper one
# (the Iwan slip displacements: 1e-9 of the smallest half stroke) stands for a limit the
# model reaches continuously: at 1e-9 of the stroke an element's force is that of a rigid
# slider to 1e-9, so ending there is noted but is no bound that held the fit back.
LIMIT = 1e-6


def bound_hits(rows: list[tuple[str, str, Param]], rules: Mapping[str, Param],
               values: Mapping[str, float], vary: Mapping[str, bool],
               final: Any) -> tuple[dict[str, str], list[str], list[str]]:
    """({parameter: "lower" | "upper"}, [parameters switched off], notes) for the varying
    parameters of `rows` (resolved bounds; `rules` the declared rows, for the wording) and
    the internal coordinates of the last solver pass `final` (lmfit MinimizerResult)."""
    hits: dict[str, str] = {}
    switched_off: list[str] = []
    notes: list[str] = []
    params = getattr(final, "params", {}) or {}
    for _, name, p in rows:
        derived = name in params and bool(params[name].expr)
        if not vary.get(name, False) or derived:
            continue
        rule = rules.get(name, p)
        side = p.at_bound(values[name], AT_BOUND_REL, rule.safety)
        if side == "lower" and float(p.lower) == 0.0:
            switched_off.append(name)
            notes.append(_note(name, values[name], p.unit, side, p, rule))
        elif side:
            hits[name] = side
            notes.append(_note(name, values[name], p.unit, side, p, rule))
    by_name = {n: (p, rules.get(n, p)) for _, n, p in rows}

    def off(u: str) -> bool:          # a term on its lower bound 0: switched off
        p, rule = by_name[u]
        return float(p.lower) == 0.0 and p.at_bound(values[u], AT_BOUND_REL, rule.safety) == "lower"

    for name in params:
        if name in values or params[name].expr or not params[name].vary:
            continue
        users = [n for n in params if params[n].expr and name in params[n].expr]
        if users and all(u in by_name and off(u) for u in users):
            continue           # a coordinate of terms that carry nothing: arbitrary
        q = params[name]
        row = Param(name, "", float(q.value), float(q.min), float(q.max))
        side = row.at_bound(float(q.value), AT_BOUND_REL)
        how = "; ".join(f"{u} = {params[u].expr}" for u in users)
        label = f"{name} (internal: {how})" if how else name
        if side == "lower" and 0.0 < q.min <= LIMIT * q.max:
            notes.append(f"{label} = {q.value:.4g} ends at its lower end, a vanishing "
                         f"{q.min / q.max:.0e} of its range: the limit the model reaches "
                         f"continuously (an Iwan element without compliance: a Coulomb "
                         f"slider), not a bound that holds the fit back")
        elif side:
            hits[name] = side
            notes.append(_note(label, float(q.value), "", side, row, row))
    return hits, switched_off, notes


def _note(label: str, value: float, unit: str, side: str, row: Param, rule: Param) -> str:
    bound = float(row.lower if side == "lower" else row.upper)
    declared = rule.lower if side == "lower" else rule.upper
    u = f" {unit}" if unit else ""
    how = f"{bound:.4g}{u}" + (f" = {declared}" if not isinstance(declared, (int, float)) else "")
    if side == "lower" and bound == 0.0:
        return (f"{label} = {value:.4g}{u} ends on its lower bound 0: the fit switched this "
                f"term off")
    return (f"{label} = {value:.4g}{u} ends on its {side} bound ({how}): the fit would go "
            f"{'beyond' if side == 'upper' else 'below'} it, so the model does not describe "
            f"these cycles inside its range (docs/fitting.md, 'Bounds')")
