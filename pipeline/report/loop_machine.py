"""The report's machine-level loop part: drawn from `loop/machine/machine_loop.json` and the
figures beside it (pipeline/stages/loop_machine.py).

- the outcome (accepted, unexplained, noise floor) with the loop's message, the base
  model, the recording, how the data were held out;
- E_D, E_F, E_M before and after on the training data, the held-out data and the whole
  run (the loop's own measure: offsets removed, contours on the loop's grid);
- the accepted effects with their parameters and standard errors (the paper's units), and
  how each standard error is made (statistical, convergence, held-out scatter, discretisation);
- after a joint refit (two or more effects, or one with base parameters): the values
  forward selection had given, the joint values, the base parameters refitted with them
  (the variant's value, the refitted one, its standard error), the correlations between
  all their parameters, and how each free base parameter of the variant interacts with
  the effects (the correlation of its column with theirs, the shift freeing it implies);
- every candidate with its screening and held-out scores and the reason it was accepted
  or rejected;
- the residual's signature before (and after);
- the new database variant (or why there is none);
- the residual figures, before beside after.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

from washlab.pipeline.errors import PipelineInputError
from washlab.pipeline.report.html import figure, heading, para, table
from washlab.pipeline.report.sections import display

FIGURES = (("envelope_residual", "Envelope residual against spin speed (displacements, foot forces)"),
           ("residual_orders", "Orders of the raw residual, and its order-1 amplitude against speed"))
ERRORS = (("E_D", "E_D, displacements (Eq. 24) [mm]", 1e3), ("E_F", "E_F, foot forces (Eq. 25) [N]", 1.0),
          ("E_M", "E_M = E_D + k_d E_F (Eq. 23) [mm]", 1e3))


def _get(doc: dict, *keys, default=None):
    for k in keys:
        if not isinstance(doc, dict) or k not in doc:
            return default
        doc = doc[k]
    return doc


def _value(v: Any, scale: float, path: Path, what: str) -> float | None:
    if v is None:
        return None
    try:
        return float(v) * scale
    except (TypeError, ValueError):
        raise PipelineInputError(f"{path}: {what} is not a number ({v!r})") from None


def _pct(v: Any) -> float | None:
    return None if v is None else 100.0 * float(v)


def _display(value: float, unit: str) -> tuple[float, str]:
    v, u = display(value, unit)
    return (value, unit) if v is None else (v, u)


def machine_loop_blocks(doc: dict, path: Path, build: Path) -> list[str]:
    """The blocks for one machine_loop.json (module docstring)."""
    for key in ("status", "message", "before", "candidates"):
        if key not in doc:
            raise PipelineInputError(f"{path}: a machine-level loop summary needs \"{key}\"")
    blocks = [para(f"Machine-level loop on {doc.get('variant', '?')} against "
                   f"{Path(str(doc.get('recording', '?'))).name} (scenario {doc.get('scenario', '?')}): "
                   f"{doc['status']}. {doc['message']}"),
              para(f"Held out: {doc.get('holdout', '?')}", "note")]
    cols = [("training", "before"), ("training", "after"), ("held_out", "before"), ("held_out", "after")]
    whole = doc.get("whole_run") or {}
    rows = []
    for key, label, scale in ERRORS:
        row = [label]
        for part, when in cols:
            src = doc.get(when)
            row.append(_value(_get(src, part, key), scale, path, f"{when}.{part}.{key}"))
        for when in ("before", "after"):
            row.append(_value(_get(whole, when, key), scale, path, f"whole_run.{when}.{key}"))
        rows.append(row)
    blocks.append(table(("error", "training before", "training after", "held-out before", "held-out after",
                         "whole run before", "whole run after"), rows,
                        "Errors before and after the accepted effect(s) (after: - when none was accepted)"))
    prow = []
    for e in doc.get("accepted") or []:
        for name, p in (e.get("params") or {}).items():
            v, u = _display(float(p["value"]), p.get("unit", ""))
            se = None if p.get("stderr") is None else _display(float(p["stderr"]), p.get("unit", ""))[0]
            prow.append((e.get("label"), e.get("level"), name, v, se, u,
                         _pct(e.get("held_out_gain")), _pct(e.get("held_out_E_M_gain"))))
    if prow:
        blocks.append(table(("effect", "level", "parameter", "value", "std. error", "unit",
                             "held-out residual removed [%]", "held-out E_M gain [%]"), prow,
                            "Accepted effects with their parameters (standard error: the statistical "
                            "error from blocks of the run, the fit's convergence, the scatter between "
                            "the training and the held-out data and the solver step's discretisation "
                            "together, docs/loop.md)"))
        blocks += _uncertainty_blocks(doc)
    blocks += _joint_blocks(doc)
    crow = [(c.get("round"), c.get("label"), c.get("level"), c.get("n_params"), _pct(c.get("screening_gain")),
             c.get("screening_score"), _pct(c.get("held_out_gain")), _pct(c.get("held_out_E_M_gain")),
             c.get("rank_score"), c.get("reason")) for c in doc["candidates"]]
    blocks.append(table(("round", "candidate", "level", "parameters", "screening gain [%]", "screening score",
                         "held-out gain [%]", "held-out E_M gain [%]", "rank score", "decision"), crow,
                        "Candidates: accepted or rejected, with their scores (penalty per parameter "
                        f"{_get(doc, 'options', 'penalty', default='?')})"))
    checks = doc.get("check_runs") or []
    if checks:
        blocks.append(para("Check runs (the same machine, each with its own declared unbalance; an accepted "
                           "effect must remove residual there too): " + "; ".join(
                               f"{Path(str(c.get('recording', '?'))).name} ({c.get('scenario', '?')}, "
                               f"{c.get('declared_unbalance_kg', '?')} kg declared)" for c in checks), "note"))
        krow = [(c.get("label"), Path(str(r.get("recording", "?"))).name, _pct(r.get("gain")),
                 _value(_get(r, "errors_before", "E_M"), 1e3, path, "check_runs.errors_before.E_M"),
                 _value(_get(r, "errors_after", "E_M"), 1e3, path, "check_runs.errors_after.E_M"))
                for c in doc["candidates"] for r in c.get("check_runs") or []]
        if krow:
            blocks.append(table(("candidate", "check run", "residual removed [%]", "E_M before [mm]",
                                 "E_M after [mm]"), krow, "Candidates on the check runs"))
    for when in ("before", "after"):
        features = _get(doc, f"signature_{when}", "features")
        if features:
            blocks.append(heading(f"Residual signature {when}", 4))
            blocks += [para(str(f)) for f in features]
    w = doc.get("variant_written")
    if w:
        blocks.append(para(f"Augmented model stored as database variant '{w.get('variant')}' "
                           f"(derived from '{w.get('base')}'; effect records {w.get('records')}"
                           + ("; written by an earlier run, unchanged" if w.get("unchanged") else "")
                           + f") in {Path(str(w.get('db'))).name}: washlab simulate/eigen/validate "
                             f"--variant '{w.get('variant')}' use it."))
    elif doc.get("accepted"):
        blocks.append(para("Not stored as a database variant (no --write-variant, or a machine file as "
                           "the base); the record is augmented_model.json.", "note"))
    else:
        blocks.append(para("No effect accepted: no augmented model, no new variant.", "note"))
    blocks += _figures(path.parent)
    return blocks


def _uncertainty_blocks(doc: dict) -> list[str]:
    """How each accepted parameter's standard error is made up."""
    rows = []
    for e in doc.get("accepted") or []:
        parts = _get(e, "uncertainty", "parts_external") or {}
        for name, p in (e.get("params") or {}).items():
            unit = p.get("unit", "")
            vals = [None if _get(parts, k, name) is None else _display(float(parts[k][name]), unit)[0]
                    for k in ("statistical", "convergence", "held_out_scatter", "discretisation")]
            if any(v is not None for v in vals):
                rows.append((e.get("label"), name, *vals, _display(1.0, unit)[1]))
    if not rows:
        return []
    return [table(("effect", "parameter", "statistical", "convergence", "held-out scatter", "discretisation",
                   "unit"), rows, "The parts of each standard error (combined as covariances; discretisation: "
                  "twice the fit's change from the solver step to half of it)")]


def _joint_blocks(doc: dict) -> list[str]:
    """The joint refit of the accepted effects and the base parameters they interact with:
    values before and after, correlations, the screening of the base parameters."""
    j = doc.get("joint_refit")
    if not isinstance(j, dict) or not j.get("names"):
        if isinstance(j, dict) and j.get("reason"):
            return [para(f"Joint refit of the accepted effects not done: {j['reason']}", "note")] + \
                _screening_blocks(j.get("base_screening"))
        return []
    names = list(j["names"])
    flat_before = [v for prm in j.get("before") or [] for v in prm.values()]
    flat_after = [v for prm in j.get("after") or [] for v in prm.values()]
    flat_se = [v for prm in j.get("stderr") or [] for v in prm.values()]
    rows = [(n, b, a, se) for n, b, a, se in zip(names, flat_before, flat_after, flat_se)]
    rows += [(q.get("name"), q.get("nominal"), q.get("value"), q.get("stderr")) for q in j.get("base") or []]
    with_base = ", ".join(q.get("name", "?") for q in j.get("base") or []) or "none"
    blocks = [heading("Joint refit of the accepted effects", 4),
              para(f"All accepted effects ({', '.join(j.get('effects') or [])}) and the base parameters "
                   f"they interact with ({with_base}) refitted together by simulation "
                   f"({j.get('simulations', '?')} simulations, stopped: {j.get('stopped', '?')}); SI units. "
                   "A base parameter's first column is the variant's value.", "note"),
              table(("parameter", "forward selection / variant", "joint refit", "std. error"), rows,
                    "Each effect's parameters before and after the joint refit, and the base parameters "
                    "refitted with them")]
    for key, caption in (("correlation", "Correlations of the jointly refitted parameters (all terms of "
                                         "the standard errors: a shared discretisation or held-out shift "
                                         "correlates the parameters it moves together)"),
                         ("correlation_statistical", "Correlations of the statistical term alone (what "
                                                     "the data say about the parameters together)")):
        corr = j.get(key)
        if corr:
            blocks.append(table(("",) + tuple(names), [(n, *row) for n, row in zip(names, corr)], caption))
    return blocks + _screening_blocks(j.get("base_screening"))


def _screening_blocks(screening) -> list[str]:
    """How each free base parameter interacts with the accepted effects: the refitted ones
    first, in the order they were chosen, then the others by their shift of the effects."""
    if not isinstance(screening, dict) or not screening.get("candidates"):
        return []
    cands = sorted(screening["candidates"],
                   key=lambda c: (not c.get("chosen"), c.get("chosen_round") or 0,
                                  -(c.get("shift_sigma") or 0.0)))
    rows = [(c.get("name"), c.get("correlation"), c.get("shift_sigma"), "yes" if c.get("chosen") else "",
             c.get("reason", "")) for c in cands]
    crit = screening.get("criteria") or {}
    return [table(("base parameter", "correlation R", "effects' shift [std. errors]", "refitted", "reason"), rows,
                  f"The variant's free base parameters against the accepted effects ({screening.get('simulations', '?')} "
                  f"simulations): R of each one's sensitivity column on the effects' columns, and how far "
                  f"freeing it would move them to first order; refitted: R >= {crit.get('min_correlation', '?')}, "
                  f"shift >= {crit.get('min_shift_sigma', '?')}, at most {crit.get('max', '?')}")]


def _figures(folder: Path) -> list[str]:
    blocks = []
    for stem, caption in FIGURES:
        for suffix, when in (("", "before"), ("_after", "after")):
            png = folder / f"{stem}{suffix}.png"
            if not png.is_file():
                continue
            data = png.read_bytes()
            if data[:8] != b"\x89PNG\r\n\x1a\n":
                raise PipelineInputError(f"{png}: not a PNG image")
            blocks.append(figure(data, f"{caption}, {when} ({png.name})"))
    return blocks
