"""Check runs of the machine-level loop: other runs of the same machine.

The loop fits its candidates on its first recording (run-up for training, run-down held
out). Every further recording is a run of the same machine under its own scenario
(another declared unbalance, another speed profile): a check run. A candidate the first
run would accept must carry over to each check run:

- the same physical effect (`MachineCandidate.transfer`: an extra mass stays where it is on
  the drum when the declared unbalance moves; a sensor fault or housing corners stay as
  they are), simulated under the check run's scenario, must remove some of that run's
  residual (the E_M-weighted sum of squares of measured - simulated over the whole run,
  each channel's offset taken over its run-up, as on the first run), and
- none of the run's E_D, E_F, E_M may grow by more than `LoopMachineOptions.E_M_growth`.

An extra unbalance needs a check run whose declared unbalance differs from the first
run's (`DIFFERENT_UNBALANCE`) unless `LoopMachineOptions.unbalance_needs_second_run` is
off. On one run it cannot be told from a model error. The machine only sees the resultant
unbalance, so an extra mass is the same as another declared unbalance, and a model whose
unbalance response is too large by a common factor asks for just such a change. Across
runs they part: the mass stays on the drum, the error follows the declared unbalance (on
the shipped validation run the fitted variant, with no extra mass in its truth, had an
extra 0.094 kg accepted: held-out residual -59 %, E_M -34 %, the same on the slower and
the faster half of the run).

Each check run costs one simulation of the base model per round and one per machine
candidate checked. Candidates are checked in rank order until one carries over.
"""
from __future__ import annotations


import numpy as np

from washlab.machine.loop import residual as lr
from washlab.machine.loop.unbalance import declared_moment
from washlab.machine.loop.context import Context, Model

# runs whose declared unbalance moments (mass x radius, a vector in the drum plane) differ
# by less than this share of the first run's are one load case for the unbalance test
DIFFERENT_UNBALANCE = 0.05


class CheckRuns:
    """The check runs of one loop: their pairs, models and base signals."""

    def __init__(self, runs, spec, options, simulate):
        """`runs`: (archive, scenario) pairs; `simulate(spec, scenario, end=None)`
        returns the loop's simulation recording (washlab.machine.loop.search)."""
        self.options, self._simulate, self._spec = options, simulate, spec
        self.runs = [{"archive": a, "scenario": s, "model": Model(spec, s), "pair": None, "base": None}
                     for a, s in runs]

    def _signals(self, run, spec, scenario) -> dict:
        rec = self._simulate(spec, scenario, raw=True)
        if run["pair"] is None:
            run["pair"] = lr.pair(run["archive"], rec, run["scenario"])
        p = run["pair"]
        return {c: p.on_grid(rec[c].values) for c in p.channels}

    def _context(self, run):
        if run["base"] is None:
            m = run["model"]
            sig = self._signals(run, m.spec, m.scenario)
            ctx = Context(run["pair"], m, sig, self.options, None)
            run["base"] = m.with_sensors(ctx, sig)
        return Context(run["pair"], run["model"], run["base"], self.options, None)

    def moves_unbalance(self, scenario, centre) -> bool:
        """Whether a check run declares an unbalance other than `scenario`'s."""
        d0 = declared_moment(scenario, centre)
        scale = max(float(np.linalg.norm(d0)), 1e-12)
        return any(float(np.linalg.norm(declared_moment(r["scenario"], centre, scenario.axis) - d0))
                   > DIFFERENT_UNBALANCE * scale for r in self.runs if r["scenario"].unbalance_mass > 0)

    def evaluate(self, b: dict, ctx) -> list[dict]:
        """Candidate `b` (fitted on the first run, context `ctx`) on every check run."""
        cand, out = b["cand"], []
        b["_check_signals"] = []
        for run in self.runs:
            if not _applies(cand, run["scenario"]):
                b["_check_signals"].append(None)
                out.append({"recording": str(run["archive"]), "scenario": run["scenario"].name,
                            "declared_unbalance_kg": float(run["scenario"].unbalance_mass),
                            "skipped": "no declared unbalance: an extra mass is fitted as a share of it"})
                continue
            ctx_k = self._context(run)
            params = cand.transfer(ctx, ctx_k, b["params"]) if cand.transfer else dict(b["params"])
            if cand.level == "machine":
                spec_, scenario_ = cand.apply(ctx_k, params, b["target"])
                sig = ctx_k.model.with_sensors(ctx_k, self._signals(run, spec_, scenario_))
            else:
                sig = cand.apply(ctx_k, params, b["target"], sim=ctx_k.base)
            p, whole = ctx_k.pair, np.ones(ctx_k.pair.t.size, bool)
            before = lr.weighted_sse(p, lr.residual(p, ctx_k.base), whole)
            after = lr.weighted_sse(p, lr.residual(p, sig), whole)
            b["_check_signals"].append(sig)
            out.append({"recording": str(run["archive"]), "scenario": run["scenario"].name,
                        "declared_unbalance_kg": float(run["scenario"].unbalance_mass),
                        "declared_unbalance_position_m": [float(x) for x in run["scenario"].unbalance_position],
                        "params": params, "gain": 1.0 - after / before if before > 0 else 0.0,
                        "errors_before": lr.error_measures(p, ctx_k.base, whole),
                        "errors_after": lr.error_measures(p, sig, whole)})
        return out

    def objection(self, b: dict, ctx) -> str | None:
        """Why candidate `b` does not carry over to the check runs, or None (module
        docstring). Records the check runs' results in b["check_runs"]."""
        cand, options = b["cand"], self.options
        centre = ctx.spec.bodies["drum"].com
        if cand.scales_with_declared_unbalance and options.unbalance_needs_second_run \
                and not self.moves_unbalance(ctx.scenario, centre):
            return ("one declared unbalance only: an extra mass and a model error that scales with the "
                    "declared unbalance ask for the same resultant; give a second run with the unbalance "
                    "elsewhere (another --recording) to tell them apart")
        if not self.runs:
            return None
        b["check_runs"] = self.evaluate(b, ctx)
        for r in b["check_runs"]:
            if "skipped" in r:
                continue
            name = r["scenario"] + " (" + r["recording"].rsplit("/", 1)[-1] + ")"
            if r["gain"] <= 0:
                return f"does not carry over to the run {name}: its residual grows by {-r['gain']:.1%}"
            for m in ("E_D", "E_F", "E_M"):
                e_b, e_a = r["errors_before"][m], r["errors_after"][m]
                if e_b > 0 and e_a > e_b * (1.0 + options.E_M_growth):
                    return f"on the run {name} its {m} grows by {e_a / e_b - 1.0:.0%}"
        return None

    def accept(self, b: dict, ctx) -> None:
        """The accepted candidate `b` becomes part of every check run's model."""
        cand = b["cand"]
        for i, run in enumerate(self.runs):
            if not _applies(cand, run["scenario"]):    # (only a check run it does not apply to)
                continue
            ctx_k = self._context(run)
            params = cand.transfer(ctx, ctx_k, b["params"]) if cand.transfer else dict(b["params"])
            m = run["model"]
            if cand.level == "machine":
                spec_, scenario_ = cand.apply(ctx_k, params, b["target"])
                run["model"] = Model(spec_, scenario_, list(m.sensors), list(m.effects))
            else:
                run["model"] = Model(m.spec, m.scenario, m.sensors + [(cand, params, b["target"])],
                                     list(m.effects))
            signals = b.get("_check_signals")
            run["base"] = signals[i] if signals else None

    def refit(self, winners: list[dict], ctx) -> None:
        """The check runs' models rebuilt from their own scenarios with the accepted effects
        at their jointly refitted parameters (washlab.machine.loop.joint); their base
        signals are simulated again when next needed."""
        for run in self.runs:
            run["model"], run["base"] = Model(self._spec, run["scenario"]), None
        for b in winners:
            self.accept({**b, "_check_signals": None}, ctx)

    def summary(self) -> list[dict]:
        return [{"recording": str(r["archive"]), "scenario": r["scenario"].name,
                 "declared_unbalance_kg": float(r["scenario"].unbalance_mass),
                 "declared_unbalance_position_m": [float(x) for x in r["scenario"].unbalance_position]}
                for r in self.runs]


def _applies(cand, scenario) -> bool:
    """Whether candidate `cand` can be carried to a run under `scenario`: an extra mass is
    counted in shares of the declared one, so not to a run without a test mass."""
    return not cand.scales_with_declared_unbalance or scenario.unbalance_mass > 0
