"""The update stage: a machine's free parameters identified from modal data (`washlab update`).

`run_update(update_file, ...)` reads an update file (the modal target and the declared free
parameters: washlab.machine.linear.free_set) against a base machine, and finds the free
parameters x whose undamped standstill linearisation (washlab.machine.linear) best matches
the target, by least squares on the target's residual (washlab.machine.linear.modal_target:
log frequency ratios and 1 - MAC, each over its stated uncertainty):

- each iteration takes the central-difference Jacobian J at x (2 linearisations per free
  parameter, evaluated at once on Dask through washlab.pipeline.cluster.resumable_map: a
  linearisation takes about 0.5 s, so the 2p of an iteration are where spreading pays),
  then the Levenberg-Marquardt steps -(J^T J + lambda diag J^T J)^-1 J^T r for each lambda
  of LM_DAMPING, clipped to the declared ranges, evaluated together; the best becomes the
  new x if it lowers the cost; otherwise the dampings grow tenfold, up to MAX_DAMPING;
- it stops when a step gains less than FTOL of the cost or moves no coordinate by more
  than XTOL of its range (converged), or after MAX_ITER iterations;
- at the result, the Jacobian gives the Gauss-Newton sensitivities of
  washlab.machine.validation.identifiability and the standard errors, correlations and
  the parameters the target cannot see or tell apart (free_set.identifiability).

It writes OUT/update.json (start and result per mode, the identification), and with a
database the updated variant (washlab.machine.database.updates) and its machine file
OUT/<variant>.toml. Every linearisation is stored as it finishes (OUT/update_work/), so an
interrupted update resumes.
"""
from __future__ import annotations

import contextlib
import functools
import time
from pathlib import Path
from typing import Any

import numpy as np

from washlab.machine.database.connection import init_db
from washlab.machine.database.export import export_variant
from washlab.machine.database.updates import store_updated_variant, update_digest
from washlab.machine.database.variants import import_machine
from washlab.machine.errors import MachineInputError
from washlab.machine.linear.addresses import apply_setting
from washlab.machine.linear.free_set import identifiability, load_free_set, stderr_of_value
from washlab.machine.linear.linearise import linearise
from washlab.machine.linear.modal_target import load_target, observe, residuals
from washlab.machine.validation.envelope import finite_or_none
from washlab.machine.validation.identifiability import gauss_newton
from washlab.pipeline.cluster import dask_client, point_key, resumable_map
from washlab.pipeline.errors import PipelineInputError
from washlab.pipeline.machines import load_machine
from washlab.rigs.fileio import write_json_atomic
from washlab.rigs.names import safe_name

WORK = "update_work"
H_LOG = 0.01        # central-difference step of a log coordinate (1 %): the frequencies move by
                    # up to ~0.3 %; the derivative is the same (to 1e-3) at steps of 1e-2 to 1e-4,
                    # and the linearisation's own scatter (~1e-8 relative) shows only below
H_LINEAR = 0.01     # of a linear coordinate: 1 % of its declared range
LM_DAMPING = (0.0, 0.01, 0.1, 1.0)    # tried side by side after each Jacobian
MAX_DAMPING = 1e4   # the smallest damping of a round grows tenfold up to this, then stop
MAX_ITER = 40
FTOL = 1e-6         # converged: a step gains less than this fraction of the cost ...
XTOL = 1e-4         # ... or moves no coordinate by more than this fraction of its range


def evaluate_update_point(point: dict) -> dict:
    """One linearisation: point = {"machine_file" or "db" + "variant", "setting": {address:
    SI value}, "target": path}; returns the target's quantities on that machine (plain
    JSON), or {"error": message} for a machine that cannot be assembled or balanced there.
    Module level, so that Dask workers can import it."""
    spec = load_machine(point.get("machine_file"), point.get("db"), point.get("variant"))
    target = _target(point["target"], point["target_sha256"])
    try:
        spec = apply_setting(spec, None, point["setting"])[0]
        obs = observe(linearise(spec, damping=False), target)
    except MachineInputError as exc:
        return {"error": str(exc)}
    return {"frequencies": obs["frequencies"].tolist(),
            "blocks": {b: f.tolist() for b, f in obs.get("blocks", {}).items()},
            "shapes": None if "shapes" not in obs else obs["shapes"].tolist()}


@functools.lru_cache(maxsize=8)
def _target(path: str, sha256: str):
    return load_target(path)


class _Update:
    """One update's state: the free set, the target, the current x with its residual, and
    every evaluation so far."""

    def __init__(self, free, target, context: dict, *, work: Path, workers: int, progress: bool):
        self.free, self.target, self.context = free, target, context
        self.work, self.workers, self.progress = work, workers, progress
        self.lo, self.hi = free.bounds()
        self.evaluations, self.iterations, self.converged = 0, 0, False
        self.history: list[dict] = []

    def residual(self, xs: list[np.ndarray], client, role: str) -> list[tuple[np.ndarray | None, list]]:
        """(residual vector, per-mode table) at each x; (None, error) where the machine fails."""
        points = [{**self.context, "setting": {a: float(f"{v:.10g}") for a, v in self.free.setting(x).items()}}
                  for x in xs]
        keys = [point_key(p) for p in points]
        unique = list({k: p for k, p in zip(keys, points)}.items())   # x at a bound: one point twice
        done = resumable_map(evaluate_update_point, [p for _, p in unique], self.work, client=client,
                             workers=self.workers, progress=self.progress, description=f"update ({role})")
        by_key = dict(zip((k for k, _ in unique), done))
        records = [by_key[k] for k in keys]
        self.evaluations += len(unique)
        out = []
        for x, rec in zip(xs, records):
            res = rec["result"]
            if "error" in res:
                out.append((None, res["error"]))
                continue
            obs = {"frequencies": np.asarray(res["frequencies"]),
                   "blocks": {b: np.asarray(f) for b, f in res["blocks"].items()},
                   "shapes": None if res["shapes"] is None else np.asarray(res["shapes"])}
            r, table = residuals(self.target, obs)
            out.append((r, table))
            self.history.append({"role": role, "x": x.tolist(), "cost": 0.5 * float(r @ r)})
        return out

    def steps(self) -> np.ndarray:
        """The central-difference step of each coordinate (H_LOG, H_LINEAR)."""
        return np.array([H_LOG if p.scale != "linear" else H_LINEAR * (p.hi - p.lo) for p in self.free.params])

    def jacobian(self, x: np.ndarray, client) -> np.ndarray:
        """Central differences, one-sided where x sits at a bound."""
        h = self.steps()
        plus = [np.where(np.arange(x.size) == i, np.minimum(x + h, self.hi), x) for i in range(x.size)]
        minus = [np.where(np.arange(x.size) == i, np.maximum(x - h, self.lo), x) for i in range(x.size)]
        res = self.residual(plus + minus, client, "jacobian")
        cols = []
        for i in range(x.size):
            (rp, ep), (rm, em) = res[i], res[x.size + i]
            if rp is None or rm is None:
                raise PipelineInputError(f"update: the machine cannot be linearised next to "
                                         f"{self.free.params[i].label} = {self.free.params[i].shown(x[i]):.4g} "
                                         f"({ep if rp is None else em}); narrow its range")
            cols.append((rp - rm) / (plus[i][i] - minus[i][i]))
        return np.column_stack(cols)

    def run(self, client) -> tuple[np.ndarray, np.ndarray, np.ndarray, list]:
        """Iterate from the base machine; (x*, r*, J at x*, table at x*)."""
        x = np.clip(self.free.start(), self.lo, self.hi)
        (r, table), = self.residual([x], client, "start")
        if r is None:
            raise PipelineInputError(f"update: the base machine cannot be linearised ({table})")
        self.start = (x.copy(), r.copy(), table)
        damping = 1.0
        J = self.jacobian(x, client)
        while self.iterations < MAX_ITER:
            self.iterations += 1
            cost = 0.5 * float(r @ r)
            best = self.best_step(x, r, J, damping, client)
            if best is None or best[1] >= cost:
                damping *= 10.0
                if damping * LM_DAMPING[1] > MAX_DAMPING:
                    self.converged = True          # no damping finds a lower cost: a minimum
                    break
                continue
            x_new, cost_new, r_new, table_new = best
            moved = np.max(np.abs(x_new - x) / (self.hi - self.lo))
            x, r, table = x_new, r_new, table_new
            damping = max(damping / 10.0, 1.0)
            if cost - cost_new < FTOL * cost or moved < XTOL:
                self.converged = True
                break
            J = self.jacobian(x, client)
        J = self.jacobian(x, client)          # at x*: what the result's uncertainty is read from
        return x, r, J, table

    def best_step(self, x, r, J, damping, client):
        """The Levenberg-Marquardt candidates of one round, evaluated together: the best
        (x, cost, r, table), or None if every one fails."""
        H, g = J.T @ J, J.T @ r
        xs = []
        for lam in LM_DAMPING:
            step = -np.linalg.lstsq(H + lam * damping * np.diag(np.diag(H)), g, rcond=None)[0]
            xs.append(np.clip(x + step, self.lo, self.hi))
        found = [(xc, 0.5 * float(rc @ rc), rc, tc) for xc, (rc, tc) in zip(xs, self.residual(xs, client, "step"))
                 if rc is not None]
        return min(found, key=lambda c: c[1]) if found else None


@contextlib.contextmanager
def _client(workers: int, scheduler: str | None):
    """One Dask client for the whole update (none with workers = 0 and no scheduler)."""
    if workers == 0 and not scheduler:
        yield None
        return
    with dask_client(workers, scheduler) as client:
        yield client


def run_update(update_file, *, out_dir, machine_file=None, db_path=None, variant: str | None = None,
               store: bool = False, name: str | None = None, workers: int = 2, scheduler: str | None = None,
               progress: bool = True) -> dict[str, Any]:
    """Run the update of the module docstring; returns its summary (JSON-ready). The base
    machine is `machine_file`, or `variant` of `db_path`; with `store` the result becomes a
    variant of `db_path` (a machine file is imported there first, as its own variant)."""
    if (machine_file is None) == (variant is None):
        raise PipelineInputError("give exactly one of --machine FILE or --variant NAME (with --db)")
    if store and db_path is None:
        raise PipelineInputError("storing the updated variant needs --db")
    out_dir = Path(out_dir)
    spec = load_machine(None if machine_file is None else str(machine_file),
                        None if db_path is None else str(db_path), variant)
    free = load_free_set(update_file, spec)
    target = load_target(free.target_path)
    context = {"machine_file": None if machine_file is None else str(Path(machine_file).resolve()),
               "db": None if machine_file is not None else str(Path(db_path).resolve()),
               "variant": variant, "target": str(free.target_path), "target_sha256": target.sha256}
    t0 = time.perf_counter()
    work = _Update(free, target, context, work=out_dir / WORK, workers=workers, progress=progress)
    with _client(workers, scheduler) as client:
        x, r, J, table = work.run(client)
    # JSON (the file, the records) has no inf: an unseen direction's condition number
    summary = finite_or_none(_summary(work, spec, x, r, J, table, time.perf_counter() - t0))
    summary["base"] = {"machine": spec.name, "machine_file": context["machine_file"],
                       "db": context["db"], "variant": variant}
    summary["update_file"] = {"path": str(update_file), "sha256": free.sha256}
    if store:
        summary["stored"] = _store(db_path, machine_file, variant, spec, free, target, summary, name, out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    write_json_atomic(out_dir / "update.json", summary, sort_keys=True)
    summary["out"] = str(out_dir / "update.json")
    return summary


def _summary(work: _Update, spec, x, r, J, table, wall: float) -> dict[str, Any]:
    """The update's result: values, standard errors, identifiability, per-mode tables."""
    free, target = work.free, work.target
    n, p = r.size, x.size
    chi2 = float(r @ r)
    ident = identifiability(J, free, chi2 / max(n - p, 1))
    sigma = {lab: ident["parameters"][lab]["sigma_x"] for lab in free.labels}
    stderr, stderr_setting = {}, {}
    for q, xi in zip(free.params, x):
        stderr[q.label] = stderr_of_value(q, float(xi), sigma[q.label])
        for a, v in zip(q.targets, q.values(float(xi))):
            s = sigma[q.label]
            stderr_setting[a] = None if s is None else (s if q.scale == "linear" else abs(v) * s)
    gn = gauss_newton(free.labels, r, [r + J[:, i] for i in range(p)], [r - J[:, i] for i in range(p)], 1.0,
                      n_blocks=1, n_eff=max(n, p + 1), combine="rms")
    x0, r0, table0 = work.start
    freq = [row for row in table if row["quantity"] == "frequency"]
    return {
        "update": free.name, "target": target.provenance(), "free": free.provenance(),
        "start": {"values": dict(zip(free.labels, (q.shown(float(v)) for q, v in zip(free.params, x0)))),
                  "rms_residual": float(np.sqrt(np.mean(r0 ** 2))), "modes": table0},
        "values": dict(zip(free.labels, (q.shown(float(v)) for q, v in zip(free.params, x)))),
        "shown": {q.label: {"start": q.in_display(q.shown(float(v0))), "value": q.in_display(q.shown(float(v))),
                            "stderr": q.in_display(stderr[q.label]), "unit": q.display[0]}
                  for q, v0, v in zip(free.params, x0, x)},
        "units": {q.label: ("factor" if q.scale == "factor" else q.unit) for q in free.params},
        "stderr": stderr, "setting": free.setting(x), "stderr_setting": stderr_setting,
        "modes": table, "rms_residual": float(np.sqrt(np.mean(r ** 2))), "chi2": chi2,
        "max_frequency_error": float(max(abs(row["ratio"] - 1.0) for row in freq)),
        "identifiability": ident,
        "gauss_newton": {k: gn[k] for k in ("sensitivity", "singular_values", "condition",
                                            "gauss_newton_step_log")},
        "x": x.tolist(), "x_start": x0.tolist(), "at_bound": [q.label for q, xi in zip(free.params, x)
                                                             if xi <= q.lo + 1e-12 or xi >= q.hi - 1e-12],
        "iterations": work.iterations, "evaluations": work.evaluations, "converged": work.converged,
        "wall_s": wall, "workers": work.workers, "history": work.history}


def _store(db_path, machine_file, variant, spec, free, target, summary, name, out_dir) -> dict[str, Any]:
    """The updated machine as a variant of `db_path`, and its machine file in out_dir."""
    init_db(db_path)
    base = variant if machine_file is None else import_machine(db_path, machine_file)["variant"]
    updated = apply_setting(spec, None, summary["setting"])[0]
    name = name or f"{base}+update:{free.name}"
    per_mode = {"modal_residual": {"target": target.name, "rms_residual": summary["rms_residual"],
                                   "max_frequency_error": summary["max_frequency_error"],
                                   "modes": summary["modes"]}}
    extra = {k: summary[k] for k in ("update", "target", "free", "values", "units", "stderr", "setting",
                                     "stderr_setting", "identifiability", "rms_residual", "iterations",
                                     "converged", "at_bound")}
    source = (f"washlab update {Path(free.path).name} (sha256 {free.sha256[:12]}) against "
              f"{target.name} (sha256 {target.sha256[:12]})")
    stored = store_updated_variant(
        db_path, base=base, spec=updated, name=name, setting=summary["setting"],
        stderr=summary["stderr_setting"], source=source, errors=per_mode, extra=extra,
        inputs=[{"path": free.path, "sha256": free.sha256}, {"path": target.path, "sha256": target.sha256}],
        note=f"{base} updated against {target.name} ({', '.join(free.labels)}); digest "
             f"{update_digest(base, summary['setting'])}")
    file_name = _file_name(safe_name(stored["variant"], "variant", db_path))
    stored["exported"] = export_variant(db_path, stored["variant"], Path(out_dir) / f"{file_name}.toml")["out"]
    return stored


def _file_name(variant: str) -> str:
    return "".join(ch if ch.isalnum() or ch in "-_." else "_" for ch in variant)
