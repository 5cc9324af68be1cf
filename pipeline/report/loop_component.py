"""The report's component-level loop part: one `loop/component_<component>.json` (written by
pipeline/stages/loop_component.py) and the component's figures beside it
(`loop/<component>.*.png`), as designed tables rather than the summary's nesting:

- the outcome (accepted, unexplained, noise floor, not run) and the loop's message;
- E_M, E_E and the held-out E_M before and after, in %, beside the noise floor;
- the accepted effects' parameters with standard errors in the paper's units;
- the fitted candidates with their held-out scores and the decision, and in one line the
  candidates whose signature was too weak to fit;
- folded away: the joint fit's parameters and correlations, E_j per experiment;
- the residual's signature in words, the machine-level effects to try when the component
  has none, and the figures.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

from washlab.pipeline.errors import PipelineInputError
from washlab.pipeline.report.html import FOLDED_WIDTH, details, fmt, heading, para, table
from washlab.pipeline.report.sections import display, read_png, rel
from washlab.pipeline.report.html import figure

STRONG_CORRELATION = 0.9     # |r| from which a pair of jointly fitted parameters is listed


def is_component_loop(doc: Any) -> bool:
    return isinstance(doc, dict) and doc.get("level") == "component" and "status" in doc


def _pct(v: Any, path: Path, what: str) -> float | None:
    if v is None:
        return None
    try:
        return 100.0 * float(v)
    except (TypeError, ValueError):
        raise PipelineInputError(f"{path}: {what} is not a number ({v!r})") from None


def _dict(doc: dict, key: str, path: Path) -> dict:
    v = doc.get(key) or {}
    if not isinstance(v, dict):
        raise PipelineInputError(f"{path}: \"{key}\" is not an object")
    return v


def _param_row(name: str, p: Any, path: Path, *extra) -> tuple:
    if not isinstance(p, dict) or "value" not in p:
        raise PipelineInputError(f"{path}: parameter {name} has no value")
    unit = str(p.get("unit", ""))
    value, shown = display(p["value"], unit)
    stderr, _ = display(p.get("stderr"), unit)
    return (*extra, name, value, stderr, shown)


def component_loop_blocks(doc: dict, path: Path, build: Path) -> list[str]:
    """The blocks of one component loop summary (module docstring)."""
    comp = str(doc.get("component", path.stem.removeprefix("component_")))
    status = str(doc["status"])
    base = f"Base model {doc['model']} " if doc.get("model") else ""
    blocks = [heading(f"Component {comp}: {status}"),
              para(f"{base}({rel(path, build)}). {doc.get('message', '')}")]
    if status == "not run":
        return blocks
    before, after = _dict(doc, "before", path), _dict(doc, "after", path)
    noise = _pct(doc.get("noise_E_M"), path, "noise_E_M")
    rows = [(label, _pct(before.get(k), path, f"before.{k}"), _pct(after.get(k), path, f"after.{k}"))
            for k, label in (("E_M", "E_M (Eq. 18)"), ("E_E", "E_E (Eq. 20)"),
                             ("held_out_E_M", "held-out E_M"))]
    rows.append(("noise floor E_M (the sensor noise alone)", noise, None))
    blocks.append(table(("error [%]", "before", "after the accepted effect(s)"), rows,
                        "Errors before and after (after: - when nothing was accepted)"))
    prow = []
    for effect, params in _dict(doc, "accepted_params", path).items():
        for name, p in (params or {}).items():
            prow.append(_param_row(name, p, path, effect))
    if prow:
        blocks.append(table(("effect", "parameter", "value", "std. error", "unit"), prow,
                            "Accepted effects and their parameters (paper's units)"))
    blocks += _candidate_blocks(doc, path)
    blocks += _joint_blocks(doc, path)
    blocks += _experiment_blocks(before, after, path)
    features = _dict(doc, "signature", path).get("features") or []
    if features:
        blocks.append(para("Residual signature: " + "; ".join(str(f) for f in features) + "."))
    hints = doc.get("machine_level")
    if status != "accepted" and isinstance(hints, dict) and hints:
        blocks.append(para("Not in the component, perhaps at the machine level: "
                           + "; ".join(str(h) for h in hints.values()) + ".", "note"))
    if doc.get("augmented_model"):
        blocks.append(para(f"Augmented model: {Path(str(doc['augmented_model'])).name} (in loop/).", "note"))
    # the residual per experiment runs to thousands of pixels: folded away, the numbers
    # above say what it shows
    pngs = sorted((build / "loop").glob(f"{comp}.*.png")) if (build / "loop").is_dir() else []
    if pngs:
        blocks.append(details(f"Figures of the {comp} loop: " + ", ".join(p.name for p in pngs), [
            figure(read_png(p), f"Loop figure, {comp}: {rel(p, build)}", FOLDED_WIDTH) for p in pngs]))
    return blocks


def _candidate_blocks(doc: dict, path: Path) -> list[str]:
    cands = doc.get("candidates") or []
    if not isinstance(cands, list) or not all(isinstance(c, dict) for c in cands):
        raise PipelineInputError(f"{path}: \"candidates\" is not a list of objects")
    fitted = [c for c in cands if c.get("fitted")]
    rows = [(c.get("round"), c.get("effect"), c.get("signature_score"),
             _pct(c.get("held_out_E_M"), path, "held_out_E_M"),
             _pct(c.get("held_out_gain"), path, "held_out_gain"),
             "accepted" if c.get("accepted") else "rejected", c.get("reason", ""))
            for c in fitted]
    blocks = []
    if rows:
        blocks.append(table(("round", "candidate", "signature score", "held-out E_M [%]",
                             "held-out gain [%]", "decision", "why"), rows,
                            "Fitted candidates, with their held-out scores"))
    weak = [c for c in cands if not c.get("fitted")]
    if weak:
        by_round: dict[Any, list[str]] = {}
        for c in weak:
            by_round.setdefault(c.get("round"), []).append(
                f"{c.get('effect')} {fmt(c.get('signature_score'), 2)}")
        blocks.append(para("Not fitted, their signature score below the threshold: " + "; ".join(
            f"round {r}: {', '.join(names)}" for r, names in by_round.items()) + ".", "note"))
    return blocks


def _joint_blocks(doc: dict, path: Path) -> list[str]:
    j = doc.get("joint_fit")
    if not isinstance(j, dict) or not isinstance(j.get("params"), dict):
        return []
    rows = []
    for name, p in j["params"].items():
        row = _param_row(name, p, path, p.get("of", "") if isinstance(p, dict) else "")
        within = display(p.get("stderr_within_experiments"), str(p.get("unit", "")))[0]
        between = display(p.get("stderr_between_experiments"), str(p.get("unit", "")))[0]
        rows.append((*row[:4], within, between, row[4]))
    inner = [table(("of", "parameter", "value", "std. error", "within experiments",
                    "between experiments", "unit"), rows,
                   f"Joint fit of the base model and {', '.join(map(str, j.get('effects') or []))} "
                   f"({j.get('experiments', '?')} experiments; paper's units)")]
    corr = [(" and ".join(map(str, c.get("params", []))), c.get("r")) for c in j.get("correlations") or []
            if isinstance(c, dict) and isinstance(c.get("r"), (int, float))
            and abs(c["r"]) >= STRONG_CORRELATION]
    if corr:
        inner.append(table(("parameters", "correlation"), corr,
                           f"Strongly correlated (|r| >= {STRONG_CORRELATION})"))
    if j.get("at_bound"):
        inner.append(para("On a bound (no estimate): " + ", ".join(map(str, j["at_bound"])) + ".", "note"))
    if j.get("note"):
        inner.append(para(str(j["note"]), "note"))
    return [details(f"Joint fit: {len(rows)} parameters", inner)]


def _experiment_blocks(before: dict, after: dict, path: Path) -> list[str]:
    names = list(before.get("E_j") or {})
    if not names:
        return []
    rows = [(n, _pct((before.get("E_j") or {}).get(n), path, f"before.E_j.{n}"),
             _pct((after.get("E_j") or {}).get(n), path, f"after.E_j.{n}"),
             _pct((before.get("held_out_E_j") or {}).get(n), path, f"before.held_out_E_j.{n}"),
             _pct((after.get("held_out_E_j") or {}).get(n), path, f"after.held_out_E_j.{n}"))
            for n in names]
    return [details(f"Error per experiment ({len(rows)})", [table(
        ("experiment", "E_j before [%]", "E_j after [%]", "held-out E_j before [%]",
         "held-out E_j after [%]"), rows)])]
