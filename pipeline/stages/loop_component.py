"""The loop stage, component level (issue 9): a fit and its cycles -> the residual's
signature, the candidate effects ranked on held-out experiments, the accepted one.

`run_loop_component(fit_path, out_dir, cycle_paths=None, model=None)` reads
`fits/<component>.fit.json` (contracts.md), the model's cycles (by default the fit's own
inputs) and runs `washlab.components.loop.search.run_loop`. Without `model` it starts from
the best entry by E_M among those with at least 3 experiments (a bushing entry
`bushing_<type>` covers that type's cycles); with fewer it raises `TooFewExperiments`
(bad input, exit 2; `washlab run` records the loop as not run). It writes, atomically,

- `<out>/loop/component_<component>.json`: the summary (what the report's loop section
  shows): base errors (Eq. 18-20, training and held out), the signature, every candidate
  with its signature score, first estimate, fitted parameters and uncertainties, held-out
  errors and the reason it was accepted or rejected, and the status;
- `<out>/loop/<component>.<model>+<effect>.model.json` for an accepted effect: the
  augmented model as a fit-document entry. The model registry holds only the paper's
  laws, so the augmented model is a record of its own (base model, effect, parameters),
  not a registry entry or database variant;
- `<out>/loop/<component>.residual.png` (before and after) and `...signature.png`.

The recording sequence (for warm-up drift) is the order of the cycles' raw source files
(`provenance.raw_source`, the rig's running number: digits compare as numbers), else of
their names.
"""
from __future__ import annotations

import json
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from washlab.components.fitting.forward import CycleData, get_component
from washlab.components.loop.effects import MACHINE_CANDIDATES, describe as describe_effect
from washlab.components.loop.signature import describe, signature
from washlab.components.loop.augmented import augmented_spec
from washlab.components.loop.candidate import LoopOptions
from washlab.components.loop.search import run_loop
from washlab.components.registry import get_model, sized_model
from washlab.pipeline.errors import PipelineInputError
from washlab.pipeline.stages.fit import expand_cycle_paths
from washlab.pipeline.stages.progress import status, ticking
from washlab.rigs.checksums import verify_checksum
from washlab.rigs.fileio import washlab_version, write_text_atomic
from washlab.rigs.signals.cycles import load_cycle
from washlab.pipeline.figures.loop import plot_residuals, plot_signature




class TooFewExperiments(PipelineInputError):
    """Fewer than 3 experiments of the model: nothing to hold out (bad input at the CLI;
    `washlab run` leaves the loop of that component out and says so)."""


def _cycles_of(component: str, key: str, cycles: list) -> list:
    """The cycles a fit entry covers: a bushing entry `bushing_<type>` one type's."""
    if component == "bushing" and key.startswith("bushing_"):
        kind = key[len("bushing_"):]
        return [c for c in cycles if str(c.conditions.get("bushing_type", "")).strip() == kind]
    return list(cycles)


def _running(name: str) -> tuple:
    """Sort key reading the runs of digits in a name as numbers: a rig's running number
    without zero padding (run_9 before run_10)."""
    return tuple((0, int(part), "") if part.isdigit() else (1, 0, part)
                 for part in re.split(r"(\d+)", str(name)) if part)


def _load_fit(path: Path) -> dict:
    """The fit document at `path`; its checksum checked (a hand-edited fit: exit 2)."""
    try:
        doc = json.loads(Path(path).read_text(encoding="utf-8"))
        doc["models"], doc["component"]
    except FileNotFoundError:
        raise PipelineInputError(f"{path}: no such fit file") from None
    except (json.JSONDecodeError, KeyError, TypeError) as exc:
        raise PipelineInputError(f"{path}: not a fit document ({exc})") from None
    verify_checksum(doc, path, "washlab fit")
    return doc


def _spec_of(entry: dict):
    """The fit entry's model; a law built of elements with the entry's number of them."""
    spec = get_model(entry.get("family"), entry.get("model"))
    return sized_model(spec, entry.get("n_elements", spec.extra.get("n_elements")))


def _values_of(entry: dict) -> tuple[dict[str, float], dict[str, bool]]:
    values, vary = {}, {}
    groups = [entry.get("params", {}), entry.get("rig_params", {})]
    groups += [c.get("params", {}) for c in entry.get("companions", {}).values()]
    for g in groups:
        for n, p in g.items():
            values[n] = float(p["value"])
            vary[n] = bool(p.get("vary", True))
    return values, vary


def noise_sd(cycles) -> dict[str, np.ndarray] | None:
    """Per cycle, the standard error of the averaged force at each phase point: its spread
    over the periods / sqrt(periods). None when a cycle carries no spread (one period, or
    an older file without it): the loop then cannot judge its evidence against the noise
    and says so."""
    out = {}
    for c in cycles:
        sd = np.asarray(c.force_std, dtype=float)
        if int(c.n_periods) < 2 or sd.shape != np.shape(c.force) or not np.any(sd > 0):
            return None
        out[c.name] = sd / np.sqrt(int(c.n_periods))
    return out


def noise_errors(cycles) -> dict[str, float]:
    """E_j that the averaged noise alone would leave: rms of force_std / sqrt(n_periods)
    over the cycle, normalised like Eq. (18)."""
    out = {}
    for c in cycles:
        sd = np.asarray(c.force_std, dtype=float) / np.sqrt(max(int(c.n_periods), 1))
        out[c.name] = float(np.sqrt(np.mean(sd ** 2)) / np.std(c.force))
    return out


def run_loop_component(fit_path: str | Path, out_dir: str | Path, *,
                       cycle_paths: Sequence[str | Path] | None = None, model: str | None = None,
                       options: LoopOptions | None = None, plots: bool = True,
                       progress: bool = True) -> dict[str, Any]:

    fit_path = Path(fit_path)
    doc = _load_fit(fit_path)
    component = doc["component"]
    get_component(component)              # an unknown component: ModelInputError, exit 2
    models = doc["models"]
    if not models:
        raise PipelineInputError(f"{fit_path}: no fitted models")
    if model is not None and model not in models:
        raise PipelineInputError(f"{fit_path}: no model '{model}'; fitted: {', '.join(models)}")
    paths = expand_cycle_paths(cycle_paths or [i["path"] for i in doc.get("inputs", [])])
    every = [load_cycle(p) for p in paths]
    wrong = [c.name for c in every if c.rig != component]
    if wrong:
        raise PipelineInputError(f"cycle(s) {', '.join(wrong)} are not {component} cycles")
    # by default the best fit by E_M among those the loop can hold experiments out of (a
    # bushing entry covers one bushing type's cycles only)
    usable = [k for k in models if len(_cycles_of(component, k, every)) >= 3]
    key = model or min(usable or models, key=lambda k: models[k]["errors"]["E_M"])
    entry = models[key]
    spec = _spec_of(entry)
    values, vary = _values_of(entry)
    raw = _cycles_of(component, key, every)
    if len(raw) < 3:
        raise TooFewExperiments(f"{fit_path}: the loop holds one experiment out at a time "
                                f"and needs at least 3 cycles of '{key}', got {len(raw)}")
    raw.sort(key=lambda c: (_running(c.provenance.get("raw_source") or ""), _running(c.name)))
    _check_not_flat(raw)
    cycles = [CycleData.from_cycle(c) for c in raw]
    order = list(range(len(cycles)))
    with status(f"loop {component}", enabled=progress) as bar, ticking(bar):
        def say(text: str) -> None:
            bar.set_description_str(f"loop {component}: {text}")
        res = run_loop(component, spec, values, vary, cycles, order, noise_errors(raw),
                       options=options, progress=say, noise_sd=noise_sd(raw))
        best = res["final"]
        after_forces = best.model_force if best else res["base"]["model_force"]
        sig_before = signature(cycles, res["base"]["model_force"], order)
        sig_after = signature(cycles, after_forces, order) if best else None
        loop_dir = Path(out_dir) / "loop"
        loop_dir.mkdir(parents=True, exist_ok=True)
        summary = _summary(component, key, fit_path, res, sig_before, sig_after)
        for stale in loop_dir.glob(f"{component}.*.model.json"):
            stale.unlink()                    # an earlier run's augmented model of this component
        if best:
            record = _augmented_record(component, key, entry, spec, res, fit_path)
            rec_path = loop_dir / f"{component}.{key}+{best.composite.name}.model.json"
            write_text_atomic(rec_path, _json(record))
            summary["augmented_model"] = str(rec_path)
        figures = []
        if plots:
            say("drawing the residual and signature figures")
            figures.append(str(plot_residuals(component, key, cycles, res, loop_dir)))
            figures.append(str(plot_signature(component, sig_before, sig_after, loop_dir)))
    summary["figures"] = figures
    out_path = loop_dir / f"component_{component}.json"
    write_text_atomic(out_path, _json(summary))
    summary["summary_file"] = str(out_path)
    return summary


def _json(doc) -> str:
    """The document as JSON, a non-finite number (an error of a parameter the data do not
    determine) written as null."""
    def clean(x):
        if isinstance(x, float):
            return x if np.isfinite(x) else None
        if isinstance(x, dict):
            return {k: clean(v) for k, v in x.items()}
        if isinstance(x, (list, tuple)):
            return [clean(v) for v in x]
        return x
    return json.dumps(clean(doc), indent=1, allow_nan=False)


def _check_not_flat(cycles) -> None:
    """The residual is normalised by each cycle's force spread and stroke: a cycle without
    either (a dead channel, a rig that did not move) cannot be analysed."""
    for c in cycles:
        source = c.provenance.get("source") or c.name
        for what, x in (("force", c.force), ("displacement", c.displacement)):
            x = np.asarray(x, dtype=float)
            if not np.all(np.isfinite(x)) or np.ptp(x) <= 0.0:
                raise PipelineInputError(f"{source}: cycle '{c.name}' has a flat or non-finite "
                                         f"{what}; the loop cannot normalise its residual")


def _mean(d: dict) -> float:
    return float(np.mean(list(d.values())))


def _finite(x):
    return None if x is None or not np.isfinite(x) else float(x)


def _candidate_row(c) -> dict[str, Any]:
    """One candidate of the summary: its scores, fit, evidence and the reason."""
    row = {"effect": c.effect.name, "round": c.round, "signature_score": c.score,
           "estimate": c.estimate, "fitted": c.fitted, "accepted": c.accepted,
           "reason": c.reason, "description": c.effect.description}
    if not c.fitted:
        return row
    unc = c.uncertainty
    units = {p.name: p.unit for p in c.composite.params}
    row.update({
        "params": {n: {"value": c.values[n], "stderr": c.stderr.get(n), "unit": units[n],
                       "range": list(c.bounds[n])}
                   for n in c.effect.param_names},
        "E_M": _mean(c.E_j), "held_out_E_M": _mean(c.loo_E_j), "held_out_gain": c.gain,
        "improved_share": c.improved_share, "held_out_E_j": c.loo_E_j,
        "held_out_gain_without_best": (None if c.gain_without_best is None else
                                       {"experiment": c.gain_without_best[0],
                                        "gain": c.gain_without_best[1]}),
        "held_out_param_spread": c.loo_spread,
        "evidence": c.evidence.as_dict() if c.evidence is not None else None,
        "at_range_end": (None if c.at_range_end is None else
                         {"param": c.at_range_end[0], "end": c.at_range_end[1]}),
        "strongest_correlation": (None if c.correlation is None else
                                  {"params": list(c.correlation[:2]),
                                   "r": c.correlation[2]}),
        "residual_autocorrelation_points": unc.tau if unc else None})
    return row


# a correlation between an effect parameter and a base one is listed in the joint fit
# from this magnitude (every pair of effect parameters is): weaker ones do not change how
# the effect's value may be read
LISTED_CORRELATION = 0.3


def joint_fit(final, effects: list[str]) -> dict[str, Any] | None:
    """The final model's joint fit: every free parameter with its calibrated standard error
    and the parts it is made of, and the correlations of the effects' parameters with each
    other and with the base parameters they interact with."""
    if final is None or final.uncertainty is None:
        return None
    unc = final.uncertainty
    effect_names = set(final.composite.param_names)
    params = {}
    for n in list(unc.stderr):
        params[n] = {"value": final.values[n], "stderr": unc.stderr[n],
                     "stderr_within_experiments": unc.within[n],
                     "stderr_between_experiments": unc.between[n],
                     "unit": unc.units.get(n, ""), "of": "effect" if n in effect_names else "base"}
    corr = [{"params": [a, b], "r": r} for (a, b), r in unc.correlation.items()
            if (a in effect_names and b in effect_names)
            or ((a in effect_names or b in effect_names) and abs(r) >= LISTED_CORRELATION)]
    return {"effects": effects, "params": params,
            "correlations": corr, "at_bound": unc.at_bound,
            "residual_autocorrelation_points": unc.tau, "experiments": unc.experiments,
            "note": "stderr: the larger of the Gauss-Newton error inflated by the residual's "
                    "autocorrelation over the phase and the between-experiment error (the "
                    "larger of the leave-one-experiment-out jackknife and the cluster "
                    "sandwich, times the Student factor of that many experiments); "
                    "correlations from the Gauss-Newton covariance (docs/loop.md)"}


def _summary(component, key, fit_path, res, sig_before, sig_after) -> dict[str, Any]:
    base = res["base"]
    best = res["final"]
    before = {"E_M": _mean(base["E_j"]), "E_E": _finite(np.nanmean(list(base["E_E_j"].values()))),
              "held_out_E_M": res["loo_base_E_M"], "E_j": base["E_j"],
              "held_out_E_j": base["loo_E_j"]}
    cands = [_candidate_row(c) for c in res["candidates"]]
    after = None
    if best:
        after = {"E_M": _mean(best.E_j), "E_E": _finite(np.nanmean(list(best.E_E_j.values()))),
                 "held_out_E_M": _mean(best.loo_E_j), "E_j": best.E_j,
                 "held_out_E_j": best.loo_E_j}
    words = describe(sig_before)
    accepted = {}
    for a in res["accepted"]:            # final values: from the final joint fit
        accepted[a.effect.name] = {n: {"value": best.values[n], "stderr": best.stderr.get(n),
                                       "unit": p.unit}
                                   for p, n in zip(a.effect.params, a.effect.param_names)}
    return {"level": "component", "component": component, "model": key,
            "fit_file": str(fit_path), "washlab_version": washlab_version(), "status": res["status"],
            "accepted": [a.effect.name for a in res["accepted"]],
            "accepted_params": accepted,
            "dropped": [a.effect.name for a in res["dropped"]],
            "joint_fit": joint_fit(best, [a.effect.name for a in res["accepted"]]),
            "message": (f"{' and '.join(accepted)} explain(s) the residual: held-out E_M "
                        f"{100 * before['held_out_E_M']:.2f} -> {100 * after['held_out_E_M']:.2f} %"
                        if best else
                        "residual at the noise floor: nothing to explain"
                        if res["status"] == "noise floor" else
                        "unexplained: no candidate explains the residual on held-out "
                        "experiments; signature: " + "; ".join(words)),
            "noise_E_M": res["noise_E_M"], "before": before, "after": after,
            "candidates": cands, "signature": {"before": sig_before, "after": sig_after,
                                                "features": words},
            "machine_level": MACHINE_CANDIDATES}


def _augmented_record(component, key, entry, spec, res, fit_path) -> dict[str, Any]:
    """The augmented model as a fit-document entry: the base model with exactly the
    accepted effects (the final joint fit's composite), their parameters and the base
    parameters refitted with them."""
    best = res["final"]
    eff = best.composite
    aug = augmented_spec(spec, eff)
    params = {n: {"value": best.values[n], "unit": p.unit, "stderr": best.stderr.get(n),
                  "vary": p.vary} for p, n in zip(eff.params, eff.param_names)}
    base_params = {}
    for group in ("params", "rig_params"):
        base_params[group] = {n: {**p, "value": best.values.get(n, p["value"])}
                              for n, p in entry.get(group, {}).items()}
    companions = {o: {**c, "params": {n: {**p, "value": best.values.get(n, p["value"])}
                                      for n, p in c.get("params", {}).items()}}
                  for o, c in entry.get("companions", {}).items()}
    return {"component": component, "base_fit": str(fit_path), "base_model": key,
            "model": aug.name, "family": aug.family, "equation": aug.equation,
            "effects": [describe_effect(a.effect) for a in res["accepted"]],
            "effect_params": params,
            "params": base_params["params"], "rig_params": base_params["rig_params"],
            "companions": companions,
            "errors": {"E_M": _mean(best.E_j), "E_j": best.E_j, "loo_E_M": _mean(best.loo_E_j),
                       "loo_E_j": best.loo_E_j},
            "note": "augmented model: not a registry entry (the registry holds the paper's "
                    "laws); the effect law is washlab.components.loop.effects.EFFECTS"
                    f"['{eff.name}'] composed onto the base law"}

