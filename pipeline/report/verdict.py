"""The report's first section: how good the model is, and what it is missing, on one screen.

Everything in it is read from the build folder, the same files the detail sections draw
(each part links down to its section):

- per component the best model by E_M beside the paper's E_M for it (Tables 2-3,
  data/paper_results.toml), and the model the machine's variant holds in its slot;
- per validation run E_D, E_F, E_M beside the paper's (data/validation.toml), and, where
  the build holds them, the residual against the sensor noise (the machine-level loop)
  and the spread of E_M between runs of the same variant and scenario;
- the natural frequencies' worst mismatch to Appendix A, and the eigen stage's diagnosis
  of what moves it;
- what each loop accepted (effect, parameters with units) or why nothing;
- the biggest open gap in one sentence, and a comment on each large gap: a model whose E_M
  is `LARGE_GAP` times the paper's or more, a channel whose peak-to-peak error is over
  `LARGE_PP_ERROR`.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

from washlab.pipeline.errors import PipelineInputError
from washlab.pipeline.report.html import Section, esc, fmt, link, para, table
from washlab.pipeline.report.sections import COMPONENTS, component_order, display, paper_results, read_json
from washlab.pipeline.report.summaries import number_of
from washlab.pipeline.report.validation import ERROR_ROWS, errors_of, is_errors, paper_validation, run_name

LARGE_GAP = 2.0          # a model's E_M at least this times the paper's is commented on
LARGE_PP_ERROR = 1.0     # a channel's peak-to-peak error above 100 % is commented on


def _fit_docs(build: Path) -> dict[str, dict]:
    docs = {}
    for path in sorted((build / "fits").glob("*.fit.json")) if (build / "fits").is_dir() else []:
        doc = read_json(path)
        if not isinstance(doc, dict) or not isinstance(doc.get("models"), dict):
            raise PipelineInputError(f"{path}: not a fit result (no \"models\" object)")
        docs[str(doc.get("component", path.name.split(".")[0]))] = doc
    return docs


def _em(entry: Any) -> float | None:
    errors = entry.get("errors") if isinstance(entry, dict) else None
    v = errors.get("E_M") if isinstance(errors, dict) else None
    return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else None


def _paper_em() -> dict[str, float]:
    """model -> the paper's E_M [%] (Tables 2 and 3)."""
    out = {}
    for key in ("table_2", "table_3"):
        t = paper_results()[key]
        out.update(zip(t["models"], t["E_M"]))
    return out


def _machine_models(build: Path) -> dict[str, str]:
    """family -> the models the run's variant holds in its slots of that family (db/)."""
    chain, summary = build / "db" / "chain.json", build / "db" / "summary.json"
    if not (chain.is_file() and summary.is_file()):
        return {}
    variant = (read_json(chain) or {}).get("variant")
    slots = ((read_json(summary) or {}).get("variants") or {}).get(variant) or {}
    out: dict[str, dict[str, str]] = {}       # family -> label -> the slot it is in
    for slot, r in slots.items():
        if isinstance(r, dict) and "/" in str(r.get("model", "")):
            family, model = str(r["model"]).split("/", 1)
            em = r.get("E_M")
            label = model + (f" ({fmt(100 * em, 3)} %)" if isinstance(em, (int, float)) else "")
            out.setdefault(family, {}).setdefault(label, str(slot).split(".")[-1])
    # records of one family in differently named slots (the upper and lower bushing): say which
    return {f: ", ".join(label if len(v) == 1 else f"{where}: {label}" for label, where in v.items())
            for f, v in out.items()}


def _components(build: Path, gaps: list[tuple[float, str]], comments: list[str]) -> list[str]:
    docs = _fit_docs(build)
    if not docs:
        return [para("Components: not run (no fits/ in the build folder).", "note")]
    paper, in_machine = _paper_em(), _machine_models(build)
    rows = []
    order = {c: i for i, c in enumerate(COMPONENTS)}
    for comp, doc in sorted(docs.items(), key=lambda kv: (order.get(kv[0], len(order)), kv[0])):
        fitted = {n: (m, _em(m)) for n, m in doc["models"].items() if _em(m) is not None}
        if not fitted:
            rows.append((comp, "no model fitted", None, None, None, in_machine.get(doc.get("family"), "")))
            continue
        name, (entry, em) = min(fitted.items(), key=lambda kv: kv[1][1])
        model = str(entry.get("model", name))
        label = model if name == model else f"{model} ({name})"
        ref = paper.get(model)
        paper_best = min(((m, paper[m]) for m in {str(e.get("model", n)) for n, (e, _) in fitted.items()}
                          if m in paper), key=lambda x: x[1], default=None)
        rows.append((comp, label, 100 * em, ref,
                     None if paper_best is None else f"{paper_best[0]} {fmt(paper_best[1])} %",
                     in_machine.get(str(doc.get("family", comp)), "")))
        if ref:
            gaps.append((100 * em / ref, f"the {comp}'s best model ({model}) has E_M {fmt(100 * em, 3)} % "
                                         f"against the paper's {fmt(ref)} %"))
        for n, (e, v) in fitted.items():
            m = str(e.get("model", n))
            if paper.get(m) and 100 * v >= LARGE_GAP * paper[m]:
                comments.append(f"{m} ({comp}): E_M {fmt(100 * v, 3)} % against the paper's {fmt(paper[m])} % "
                                f"({fmt(100 * v / paper[m], 2)}x)")
    return [table(("component", "best model (by E_M)", "E_M [%]", "paper's E_M for it [%]",
                   "paper's best", "in the machine's variant (E_M)"), rows,
                  "Components (Tables 2-3)", more="fits")]


def _validation_runs(build: Path) -> list[tuple[str, dict, dict]]:
    """(run name, its errors with E_D, E_F, E_M as numbers, the whole file) per validation
    errors file."""
    folder = build / "validation"
    runs = []
    for path in sorted(folder.rglob("*.json")) if folder.is_dir() else []:
        doc = read_json(path)
        errors = errors_of(path)
        name = run_name(doc, path) if isinstance(doc, dict) else path.stem
        if isinstance(doc, dict) and is_errors(doc.get("after")):
            errors, name = doc["after"], f"{name} (after the identification)"
        if is_errors(errors) and isinstance(doc, dict):
            numbers = {k: number_of(errors[k], path, k) for k, *_ in ERROR_ROWS}
            runs.append((name, {**errors, **numbers}, doc))
    return runs


def _machine_loop(build: Path) -> dict | None:
    path = build / "loop" / "machine" / "machine_loop.json"
    doc = read_json(path) if path.is_file() else None
    return doc if isinstance(doc, dict) else None


def _validation(build: Path, gaps: list[tuple[float, str]], comments: list[str]) -> list[str]:
    runs = _validation_runs(build)
    if not runs:
        return [para("Validation: not run (no validation/ errors in the build folder).", "note")]
    paper = paper_validation()
    large: dict[str, list[float]] = {}
    rows = [("paper (Section 4.3)", *(paper[k] for k, *_ in ERROR_ROWS), "1x", "")]
    for name, e, doc in runs:
        vals = [float(e[k]) * scale for k, _, scale, _ in ERROR_ROWS]
        ratio = vals[2] / paper["E_M"] if paper.get("E_M") else None
        channels = e.get("channels") if isinstance(e.get("channels"), dict) else {}
        worst = max(((ch, abs(float(c["peak_to_peak_relative"]))) for ch, c in channels.items()
                     if isinstance(c, dict) and isinstance(c.get("peak_to_peak_relative"), (int, float))),
                    key=lambda x: x[1], default=None)
        rows.append((name, *vals, None if ratio is None else f"{fmt(ratio, 2)}x",
                     "" if worst is None else f"{worst[0]} {fmt(100 * worst[1], 3)} %"))
        if ratio:
            gaps.append((ratio, f"E_M of the machine is {fmt(ratio, 2)}x the paper's ({fmt(vals[2], 3)} mm "
                                f"against {fmt(paper['E_M'])} mm, run {name})"))
        if worst and worst[1] > LARGE_PP_ERROR:
            large.setdefault(worst[0], []).append(100 * float(channels[worst[0]]["peak_to_peak_relative"]))
    for ch, errs in large.items():
        span = fmt(min(map(abs, errs)), 3) + ("" if len(errs) == 1 else f"-{fmt(max(map(abs, errs)), 3)}")
        more = errs[0] > 0
        comments.append(f"{ch}'s simulated contour spans {span} % {'more' if more else 'less'} than the "
                        f"measured one ({len(errs)} of {len(runs)} runs): "
                        + ("the model responds too strongly there (too little damping, or a "
                           "resonance the machine does not have)" if more
                           else "the model responds too weakly there (too much damping, or a "
                           "resonance of the machine it misses)"))
    blocks = [table(("run", "E_D [mm]", "E_F [N]", "E_M [mm]", "E_M / paper's", "worst p-p error"),
                    rows, "Machine against the machine rig (E_M = E_D + k_d E_F, Eq. 23)", more="validation")]
    notes = []
    ml = _machine_loop(build)
    if ml and isinstance(ml.get("noise_ratio"), (int, float)):
        notes.append(f"the residual is {fmt(float(ml['noise_ratio']), 3)}x the sensor noise (machine-level "
                     "loop): the gap is the model's")
    same: dict[tuple, list[float]] = {}
    for name, e, doc in runs:
        same.setdefault((doc.get("variant"), doc.get("scenario")), []).append(float(e["E_M"]) * 1e3)
    for (variant, scenario), ems in same.items():
        if len(ems) > 1 and variant and scenario:
            notes.append(f"E_M spreads {fmt(max(ems) - min(ems), 2)} mm between the {len(ems)} runs of "
                         f"{scenario}")
    if notes:
        blocks.append(para("; ".join(notes) + ".", "note"))
    return blocks


def _frequencies(build: Path, gaps: list[tuple[float, str]]) -> list[str]:
    path = next((build / d / "eigen.json" for d in ("machine", "eigen") if (build / d / "eigen.json").is_file()),
                None)
    if path is None:
        return [para("Natural frequencies: not run (no machine/eigen.json).", "note")]
    doc = read_json(path)
    modes = _modes(doc)
    if not modes:
        return [para(f"Natural frequencies: {path.name} holds no standstill frequencies.", "note")]
    ref = paper_results()["appendix_a"]["frequencies_hz"]
    pairs = [(i + 1, f, ref[i], shape) for i, (f, shape) in enumerate(modes) if i < len(ref)]
    mode, f, fa, shape = max(pairs, key=lambda p: abs(p[1] / p[2] - 1))
    gaps.append((max(f / fa, fa / f), f"mode {mode} is {fmt(100 * (f / fa - 1), 3)} % off Appendix A "
                                      f"({fmt(f, 3)} Hz against {fmt(fa, 3)} Hz)"))
    text = (f"Natural frequencies: worst mismatch to Appendix A mode {mode}{f' ({shape})' if shape else ''}, "
            f"{fmt(f, 3)} Hz against "
            f"{fmt(fa, 3)} Hz ({fmt(100 * (f / fa - 1), 3):s} %).")
    d = doc.get("diagnosis")
    if isinstance(d, dict) and d.get("what_moves_it"):
        moves = [m for m in d["what_moves_it"] if isinstance(m, dict)]
        best = {}
        for m in moves:
            best.setdefault(m.get("modes"), m)
        text += " What moves it: " + "; ".join(
            f"{m['modes']}: {m.get('candidate')} (RMS log f/f_A {fmt(m.get('rms_before'), 2)} -> "
            f"{fmt(m.get('rms_after'), 2)})" for m in best.values()) + "."
    elif isinstance(d, dict) and d.get("largest_changes"):
        text += (" The housing sits on flexible corners: the mismatch measures them as much as the "
                 "assumptions.")
    return [f'<p>{esc(text)} {link("machine", "details")}</p>']


def _modes(doc: Any) -> list[tuple[float, str]]:
    """(frequency [Hz], shape) of the standstill modes, ascending: the eigen stage's
    "standstill" rows, or a plain "frequencies_hz" list."""
    if not isinstance(doc, dict):
        return []
    rows = doc.get("standstill")
    if isinstance(rows, list):
        return [(float(m["f_hz"]), str(m.get("shape", ""))) for m in rows
                if isinstance(m, dict) and isinstance(m.get("f_hz"), (int, float))]
    freqs = doc.get("frequencies_hz")
    if isinstance(freqs, list):
        return [(float(f), "") for f in sorted(x for x in freqs if isinstance(x, (int, float)))]
    return []


def _accepted(params: Any) -> str:
    shown = []
    for effect, ps in (params or {}).items():
        vals = []
        for n, p in (ps or {}).items():
            if isinstance(p, dict) and isinstance(p.get("value"), (int, float)):
                v, u = display(p["value"], str(p.get("unit", "")))
                vals.append(f"{n} = {fmt(v)}{'' if u in ('', '1') else ' ' + u}")
        shown.append(f"{effect} ({', '.join(vals)})" if vals else str(effect))
    return "; ".join(shown)


def _why(message: Any) -> str:
    """The first clause of a loop's message: what it says before the detail (and without
    the file a "not run" names first)."""
    text = str(message or "")
    head, sep, rest = text.partition(": ")
    if sep and ("/" in head or head.endswith(".json")):
        text = rest
    return text.split(";")[0].split(". ")[0]


def _arrow(before: float | None, after: float | None, unit: str) -> str:
    if before is None:
        return ""
    return fmt(before, 3) + ("" if after is None else f" -> {fmt(after, 3)}") + f" {unit}"


def _loops(build: Path) -> list[str]:
    folder = build / "loop"
    if not folder.is_dir():
        return [para("Loops: not run (no loop/ in the build folder).", "note")]
    rows = []
    for path in sorted(folder.glob("component_*.json"), key=component_order):
        comp = path.stem.removeprefix("component_")
        doc = read_json(path)
        if not isinstance(doc, dict):
            raise PipelineInputError(f"{path}: not a loop summary (not a JSON object)")
        status = str(doc.get("status", "?"))
        before, after = doc.get("before") or {}, doc.get("after") or {}
        em = [None if not isinstance(x, dict) or x.get("held_out_E_M") is None
              else 100 * number_of(x["held_out_E_M"], path, "held_out_E_M") for x in (before, after)]
        what = (_accepted(doc.get("accepted_params")) if status == "accepted"
                else _why(doc.get("message")).removeprefix(f"{status}: "))
        rows.append((comp, status, what, _arrow(em[0], em[1], "%")))
    ml = _machine_loop(build)
    if ml:
        status = str(ml.get("status", "?"))
        acc = _accepted({e.get("label"): e.get("params") for e in ml.get("accepted") or []
                         if isinstance(e, dict)})
        best = [c for c in ml.get("candidates") or [] if isinstance(c, dict)]
        why = _why(ml.get("message")).removeprefix(f"{status}: ")
        if status != "accepted" and best:
            top = max(best, key=lambda c: c.get("held_out_gain") or -1e9)
            why += (f"; the best, {top.get('label')}: "
                    f"{str(top.get('reason', '')).split(';')[-1].split(':')[0].strip()}")
        held = [None if not isinstance(ml.get(w), dict) or not isinstance(ml[w].get("held_out"), dict)
                else ml[w]["held_out"].get("E_M_mm") for w in ("before", "after")]
        rows.append(("machine", status, acc if status == "accepted" else why, _arrow(*held, "mm")))
    if not rows:
        return [para("Loops: no loop summary in loop/.", "note")]
    return [table(("level", "outcome", "accepted (parameters) or why nothing", "held-out E_M"), rows,
                  "Loops: the missing effect", more="loop")]


def summary(build: Path) -> Section:
    """The first section (module docstring)."""
    sec = Section("summary", "Summary: how good is this model, and what is it missing")
    gaps: list[tuple[float, str]] = []
    comments: list[str] = []
    parts = [("fits", _components(build, gaps, comments)), ("validation", _validation(build, gaps, comments)),
             ("machine", _frequencies(build, gaps)), ("loop", _loops(build))]
    if not any(blocks for _, blocks in parts) or all(
            b.startswith('<p class="note">') and "not run" in b for _, blocks in parts for b in blocks):
        sec.not_run = "no fits, validation, eigen or loop results in the build folder"
        return sec
    if gaps:
        _, sentence = max(gaps, key=lambda g: g[0])
        sec.blocks.append(para(f"Biggest open gap: {sentence}.", "lead"))
    for key, blocks in parts:
        sec.blocks += blocks
    if comments:
        sec.blocks.append('<p class="gap">' + esc("Large gaps: " + "; ".join(comments) + ".") + "</p>")
    sec.blocks = [f'<div class="verdict">{"".join(sec.blocks)}</div>']
    return sec
