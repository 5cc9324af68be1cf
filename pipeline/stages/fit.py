"""The fit stage: averaged cycles of one component -> identified models (Section 4.2).

`run_fit(cycle_paths, component, models, out_dir)` loads the cycles, fits every requested
model of the component's family (`washlab.components.fitting.fit`), writes
`<out_dir>/<component>.fit.json` atomically in the form of contracts.md and the loop
figures (Fig. 16-18) beside it, and returns a summary with the Table 2/3-style table.

For the bushing rig the cycles are grouped by their `bushing_type` condition (upper,
lower); each type gives one entry `bushing_<type>` of model `bushing`.

Each parameter is written with the bounds the fit used (`min`, `max`: the model table's
bounds resolved from the cycles' data scales, null where unbounded) and `at_bound`
("lower", "upper" or null); the fit's notes name every parameter that ended on a bound.

The cycles' checksums are checked as they are read (`load_cycle`), and the fit file carries
the checksum of its own content (rigs/checksums.py) for the stages that read it: `washlab
db add-fit` and the db stage (pipeline/stages/db.py), the loop and the report.
"""
from __future__ import annotations

import json
import math
from collections.abc import Sequence
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from washlab.components.fitting.forward import CycleData, get_component
from washlab.components.fitting.fit import FitOptions, ModelFit, fit_model
from washlab.components.registry import FAMILIES, get_model, sized_model
from washlab.pipeline.errors import PipelineInputError
from washlab.pipeline.stages.progress import count, ticking
from washlab.rigs.checksums import with_checksum
from washlab.rigs.fileio import sha256_file, washlab_version, write_text_atomic
from washlab.rigs.signals.cycles import load_cycle
from washlab.pipeline.figures.fit import plot_fits


def run_fit(cycle_paths: Sequence[str | Path], component: str, models: str | Sequence[str],
            out_dir: str | Path, *, iwan_elements: int = 5, loo: bool = True,
            plots: bool = True, progress: bool = True) -> dict[str, Any]:
    """Fit `models` ("all" or names of the component family) to the cycles; see module."""

    comp = get_component(component)
    paths = expand_cycle_paths(cycle_paths)
    cycles, inputs = [], []
    for path in paths:
        cycle = load_cycle(path)
        if cycle.rig != component:
            raise PipelineInputError(f"{path}: a {cycle.rig} rig cycle, but --component is "
                                     f"{component}")
        cycles.append(cycle)
        inputs.append({"path": str(path), "sha256": sha256_file(path)})
    names = [c.name for c in cycles]
    dupes = sorted({n for n in names if names.count(n) > 1})
    if dupes:
        raise PipelineInputError(f"cycle name(s) {', '.join(dupes)} given more than once")
    data = {c.name: CycleData.from_cycle(c) for c in cycles}
    specs = _model_specs(comp.family, models, iwan_elements)
    jobs = _jobs(component, specs, list(data.values()))
    opts = FitOptions(loo=loo)
    fits: dict[str, ModelFit] = {}
    # one step per model, and the figures (a third of the stage's time on the strut's six)
    with count(len(jobs) + int(plots), f"fit {component}", "step", enabled=progress) as bar:
        for key, spec, group, _ in jobs:
            bar.set_description_str(f"fit {component}: {key} ({bar.n + 1} of {len(jobs)})")
            with ticking(bar):
                fits[key] = fit_model(component, spec, group, options=opts)
            bar.update(1)
        out_dir = Path(out_dir)
        out_dir.mkdir(parents=True, exist_ok=True)
        doc = fit_document(component, comp.family, inputs, fits)
        fit_path = out_dir / f"{component}.fit.json"
        write_text_atomic(fit_path, json.dumps(with_checksum(doc), indent=1, allow_nan=False))
        figures = []
        if plots:
            bar.set_description_str(f"fit {component}: drawing the loops of {len(fits)} model(s)")
            with ticking(bar):
                figures = [str(p) for p in plot_fits(component, fits, data, out_dir)]
            bar.update(1)
    kinds = {key: kind for key, _, _, kind in jobs}
    table = [{"model": key, "law": f.spec.name, "kind": kinds[key], "equation": f.spec.equation,
              "E_M": f.E_M, "E_E": _finite(f.E_E), "loo_E_M": f.loo_E_M,
              "n_varied": sum(f.vary.values()), "success": f.success} for key, f in fits.items()]
    best = min(fits, key=lambda k: fits[k].E_M)
    return {"component": component, "family": comp.family, "n_cycles": len(cycles),
            "cycles": names, "fit_file": str(fit_path), "figures": figures, "table": table,
            "best_model": best, "best": best_models(table),
            "params": {k: {n: f.values[n] for n, _ in _own(f)} for k, f in fits.items()},
            "notes": {k: f.notes for k, f in fits.items() if f.notes},
            "at_bound": {k: dict(f.at_bound) for k, f in fits.items() if f.at_bound},
            "switched_off": {k: list(f.switched_off) for k, f in fits.items() if f.switched_off},
            "specimen": doc.get("specimen")}


def _model_specs(family: str, models: str | Sequence[str], iwan_elements: int):
    names = (list(FAMILIES[family]) if models == "all" or list(models) == ["all"]
             else [m.strip() for m in (models.split(",") if isinstance(models, str) else models)
                   if m.strip()])
    if not names:
        raise PipelineInputError("no models given")
    specs = [get_model(family, n) for n in names]      # unknown names: ModelInputError
    # a law built of elements (the registry's entry says how many it holds) is fitted with
    # the number asked for
    return [sized_model(s, iwan_elements) for s in specs]


def best_models(table: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The model with the lowest E_M, per kind of specimen (a bushing type; one kind, None,
    for a strut or foot): [{"kind", "law", "model" (the entry), "E_M"}], kinds in order."""
    best: dict[Any, dict[str, Any]] = {}
    for row in table:
        kind = row.get("kind")
        if kind not in best or row["E_M"] < best[kind]["E_M"]:
            best[kind] = {"kind": kind, "law": row.get("law", row["model"]), "model": row["model"],
                          "E_M": row["E_M"]}
    return list(best.values())


def best_text(best: list[dict[str, Any]]) -> str:
    """"iwan (E_M 3.21 %)", or per bushing type "lower: bushing (E_M 4.0 %), upper: ..."."""
    return ", ".join((f"{b['kind']}: " if b["kind"] else "") + f"{b['law']} (E_M {100 * b['E_M']:.3g} %)"
                     for b in best)


def _jobs(component: str, specs, cycles: list[CycleData]):
    """(entry name, model, its cycles, kind of specimen) per fit: a bushing's per type."""
    if component != "bushing":
        return [(s.name, s, cycles, None) for s in specs]
    by_type: dict[str, list[CycleData]] = {}
    for c in cycles:
        by_type.setdefault(str(c.conditions.get("bushing_type", "")).strip(), []).append(c)
    return [(f"{s.name}_{t}" if t else s.name, s, group, t or None)
            for s in specs for t, group in sorted(by_type.items())]


def fit_document(component: str, family: str, inputs: list[dict], fits: dict[str, ModelFit]):
    """The fits/<component>.fit.json document of contracts.md."""
    comp_family = {m: fam for fam, models in FAMILIES.items() for m in models}
    models = {}
    for key, f in fits.items():
        owners = {}
        for owner, name, p in f.param_rows:
            owners.setdefault(owner, {})[name] = {
                "value": f.values[name], "unit": p.unit, "stderr": f.stderr.get(name),
                "vary": bool(f.vary[name]), "min": _finite(float(p.lower)),
                "max": _finite(float(p.upper)), "at_bound": f.at_bound.get(name)}
        companions = {o: {"model": o, "family": comp_family[o], "params": ps}
                      for o, ps in owners.items() if o not in ("model", "rig")}
        models[key] = {
            "model": f.spec.name, "family": f.spec.family, "equation": f.spec.equation,
            "params": owners.get("model", {}), "companions": companions,
            "rig_params": owners.get("rig", {}),
            "errors": {"E_M": f.E_M, "E_E": _finite(f.E_E), "E_j": f.E_j,
                       "E_E_j": {k: _finite(v) for k, v in f.E_E_j.items()},
                       "loo_E_M": f.loo_E_M, "loo_E_j": f.loo_E_j},
            "correlations": f.correlations, "nfev": f.nfev, "success": f.success,
            "message": f.message, "notes": f.notes,
            "at_bound": dict(f.at_bound), "switched_off": list(f.switched_off),
            "scales": dict(f.scales),
            "solver": _solver_record(f),
        }
        if "n_elements" in f.spec.extra:
            models[key]["n_elements"] = f.spec.extra["n_elements"]
    specimen = next((f.specimen for f in fits.values() if f.specimen is not None), None)
    return {"component": component, "family": family,
            "created": datetime.now(timezone.utc).isoformat(timespec="seconds"),
            "washlab_version": washlab_version(), "inputs": inputs,
            **({"specimen": specimen} if specimen is not None else {}), "models": models}


def _solver_record(f: ModelFit) -> dict[str, Any]:
    """What the solver reported, pass by pass, and the global start's best points."""
    passes = []
    for r in f.raw:
        passes.append({"method": r.method, "nfev": int(r.nfev), "success": bool(r.success),
                       "message": str(r.message), "chisqr": _finite(float(r.chisqr)),
                       "ndata": int(r.ndata), "nvarys": int(r.nvarys),
                       "var_names": list(r.var_names),
                       "covar": None if getattr(r, "covar", None) is None
                       else [[_finite(float(x)) for x in row] for row in r.covar]})
    starts = [{k: _finite(float(v)) for k, v in s.items()} for s in f.starts]
    return {"passes": passes, "starts": starts}


def _own(f: ModelFit):
    return [(n, p) for owner, n, p in f.param_rows if owner == "model"]


def _finite(x):
    return x if x is not None and math.isfinite(x) else None


def expand_cycle_paths(paths: Sequence[str | Path]) -> list[Path]:
    """Cycle files, with each folder expanded to its *.cycle.json; bad input named."""
    out = []
    for p in map(Path, paths):
        if p.is_dir():
            found = sorted(p.glob("*.cycle.json"))
            if not found:
                raise PipelineInputError(f"{p}: no *.cycle.json files in this folder")
            out += found
        elif p.exists():
            out.append(p)
        else:
            raise PipelineInputError(f"{p}: no such cycle file")
    if not out:
        raise PipelineInputError("no cycle files given")
    return out

