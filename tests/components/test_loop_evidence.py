"""The component loop's acceptance rule on evidence (issues 18, 24), both ways, on
averaged strut cycles written here from truth mechanisms of their own
(tests/components/loop_truths.py): a real effect worth only a few percent of the held-out
E_M is accepted, because it removes much of the residual where it acts and does so in
every experiment it acts in; noise, a model-form residual no candidate has, and a
one-experiment fluke are refused, each for the reason the rule gives. A parameter at an
end of its range refuses its candidate with a message saying what to widen or record.

The candidate pool is fixed per test (`LoopOptions.effects`), so that candidates added to
the registry later do not change what these cases test."""
from __future__ import annotations

import numpy as np
import pytest

from loop_truths import averaged, gap_damper, mounted_mass, sine
from washlab.components.fitting.fit import FitOptions, fit_model
from washlab.components.fitting.forward import CycleData
from washlab.components.loop.candidate import LoopOptions
from washlab.components.loop.evidence import FOOTPRINT_FRACTION, Z_SUPPORT, evidence
from washlab.components.loop.search import run_loop

N = 128
POOL = ("inertia", "missing_viscous", "rate_dependence", "breakaway", "warmup")
# (frequency Hz, half stroke m): the strut rig's range
CAMPAIGN = [(2.0, 0.005), (2.0, 0.01), (2.0, 0.02), (4.0, 0.008), (7.5, 0.005),
            (7.5, 0.01), (7.5, 0.02), (13.0, 0.003), (13.0, 0.006), (13.0, 0.012)]
# mostly slow strokes, where a fixture mass cannot show: it acts in the three fast ones
SLOW_MOSTLY = [(2.0, 0.005), (2.0, 0.01), (2.0, 0.02), (3.0, 0.008), (3.0, 0.015),
               (4.0, 0.006), (4.0, 0.012), (13.0, 0.003), (13.0, 0.006), (13.0, 0.012)]


def _tight_spot(height: float, width: float, centre: float = 3e-3):
    """Friction higher over a stretch of the bore (N, m): a residual odd in the rate at
    one position, which no candidate describes."""
    return lambda z, zd, dt, f, a: height * np.sign(zd) * np.exp(-((z - centre) / width) ** 2)


def _cycles(campaign, *, mass=0.0, extra=None, only=None, seed=0, noise=0.3):
    """Averaged cycles of a Coulomb-plus-dashpot damper (40 N, 300 N s/m, a stiff pin
    contact) and the strut spring, plus a fixture mass on a 150 Hz mount (kg) and `extra`
    (z, zdot, dt, f, a) -> N; `only`: the one (f, a) that has the mass."""
    rng = np.random.default_rng(seed)
    cycles, sds = [], {}
    for k, (f, a) in enumerate(campaign):
        z, zd, dt = sine(a, f, N, phase=0.5)
        F = gap_damper(a, f, N, friction=40.0, viscous=300.0, gap=0.0, contact=1e8, sub=16,
                       phase=0.5) + 2900.0 * z
        if mass and (only is None or only == (f, a)):
            F = F + mounted_mass(z, dt, mass, 150.0, 0.1)
        if extra is not None:
            F = F + extra(z, zd, dt, f, a)
        c, sd = averaged(f"s{k:02d}", z, F, f, rng, noise=noise)
        cycles.append(c)
        sds[c.name] = sd
    return cycles, sds


def _loop(cycles, sds, model="bingham", **options):
    fit = fit_model("strut", model, cycles, options=FitOptions(loo=False))
    opts = {"effects": POOL, "max_effects": 1, "max_joint": 3, **options}
    return run_loop("strut", fit.spec, fit.values, fit.vary, cycles,
                    list(range(len(cycles))), noise_sd=sds, options=LoopOptions(**opts))


def _fitted(res, name):
    return next(c for c in res["candidates"] if c.effect.name == name and c.fitted)


def test_evidence_counts_support_against_the_scatter_and_marks_the_footprint():
    n = 64
    ph = np.arange(n) / n
    cycles, ref, cand, sd = [], {}, {}, {}
    for k, size in enumerate((1.0, 1.0, 1.0, 0.0)):
        miss = size * np.exp(-((ph - 0.3) / 0.05) ** 2)          # what the effect explains
        force = np.sin(2 * np.pi * ph) * 10 + miss
        c = CycleData(f"e{k}", np.sin(2 * np.pi * ph), force, 1e-3)
        cycles.append(c)
        ref[c.name] = force - miss
        # the candidate explains the miss in the first two, half of it in the third, and
        # adds a bump of its own to the fourth, which has none
        cand[c.name] = ref[c.name] + (miss if k < 2 else 0.5 * miss if k == 2
                                      else np.exp(-((ph - 0.3) / 0.05) ** 2))
        sd[c.name] = np.full(n, 0.01)
    ev = evidence(cycles, ref, cand, sd)
    assert ev.acting == ["e0", "e1", "e2", "e3"]
    assert ev.supporting == ["e0", "e1", "e2"] and ev.harming == ["e3"]
    assert ev.z["e0"] > Z_SUPPORT and ev.z["e3"] < -Z_SUPPORT
    # in e0, e1 the whole miss, in e2 three quarters of its energy, in e3 a loss as large
    assert ev.footprint_gain_j["e0"] == pytest.approx(1.0)
    assert ev.footprint_gain_j["e2"] == pytest.approx(0.75)
    # the footprint: the points where the change is at least a quarter of its peak
    bump = np.exp(-((ph - 0.3) / 0.05) ** 2)
    assert ev.footprint_share["e0"] == pytest.approx(np.mean(bump >= FOOTPRINT_FRACTION))
    # z is the improvement over its noise along the change D: for D a share s of the miss
    # it is (2 - s) |miss| / (2 sigma), so the half explanation (s = 1/2) is 1.5 times as
    # far beyond the scatter as the whole one (it moves the prediction less)
    assert ev.z["e2"] == pytest.approx(1.5 * ev.z["e0"])
    assert ev.z["e3"] == pytest.approx(-ev.z["e0"])
    # with a hundred times the scatter (sigma as large as the miss) nothing is beyond it:
    # |z| = |miss| / (2 sigma) = 1 for e0, e3, 1.5 for e2, all below Z_SUPPORT
    loud = evidence(cycles, ref, cand, {k: 100 * v for k, v in sd.items()})
    assert loud.z["e0"] == pytest.approx(ev.z["e0"] / 100)
    assert loud.supporting == [] and loud.harming == []
    # the footprint is the change's shape, whatever the scatter; but an experiment acts
    # only where the change could be told from the scatter: its reach (the z if the change
    # were exactly the miss) is |miss| / (2 sigma) = 1 in e0, below Z_SUPPORT
    assert ev.reach["e0"] == pytest.approx(ev.z["e0"])
    assert loud.reach["e0"] == pytest.approx(ev.reach["e0"] / 100)
    assert loud.reach["e0"] == pytest.approx(1.0, rel=0.01) and loud.reach["e0"] < Z_SUPPORT
    assert loud.footprint_share == ev.footprint_share and loud.acting == []


def test_the_footprint_is_per_experiment_so_a_small_real_effect_acts_everywhere_it_shows():
    """An effect ten times larger in one experiment than in three others, beyond the
    scatter in all four (a mass in one fast test and three slower ones): it acts in all
    four, each on its own footprint, not only in the one where it is largest."""
    n = 64
    ph = np.arange(n) / n
    bump = np.exp(-((ph - 0.3) / 0.05) ** 2)
    cycles, ref, cand, sd, own = [], {}, {}, {}, {}
    for k, size in enumerate((10.0, 1.0, 1.0, 1.0)):
        force = np.sin(2 * np.pi * ph) * 10 + size * bump
        c = CycleData(f"e{k}", np.sin(2 * np.pi * ph), force, 1e-3)
        cycles.append(c)
        ref[c.name], cand[c.name] = force - size * bump, force - 0.1 * size * bump
        own[c.name], sd[c.name] = 0.9 * size * bump, np.full(n, 0.01)
    ev = evidence(cycles, ref, cand, sd, own)
    assert ev.acting == ["e0", "e1", "e2", "e3"] and ev.supporting == ev.acting
    assert ev.footprint_share["e1"] == pytest.approx(ev.footprint_share["e0"])
    # each removes 1 - 0.1^2 of its footprint residual; without e0 the rest keeps it
    assert ev.footprint_gain == pytest.approx(0.99)
    assert ev.best == "e0" and ev.gain_without_best == pytest.approx(0.99)
    # with a scatter a hundred times larger the three small ones are within it (reach
    # 0.9 |bump| / (2 sigma) = 0.9), the large one not (9): only e0 acts
    quiet = evidence(cycles, ref, cand, {k: 100 * v for k, v in sd.items()}, own)
    assert quiet.acting == ["e0"]


def test_a_real_effect_worth_a_few_percent_is_accepted():
    """A fixture mass that shows mostly in the three fast experiments of ten, under a
    larger friction miss no candidate describes: overall the held-out E_M falls by a few
    percent, which a penalty of 5 % per parameter refused; where the mass acts it removes a
    good share of the residual, in each of the three fast ones."""
    # the tight spot (30 N) makes the mass worth < 5 % overall (measured 4.5 %; at 15 N
    # it was worth 12.5 %, no longer "a few percent")
    res = _loop(*_cycles(SLOW_MOSTLY, mass=0.3, extra=_tight_spot(30.0, 5e-3)))
    inertia = _fitted(res, "inertia")
    assert [a.effect.name for a in res["accepted"]] == ["inertia"], inertia.reason
    assert 0.0 < inertia.gain < 0.05
    ev = inertia.evidence
    # its force is beyond the scatter in every test (reach measured 9-86 in the seven slow
    # ones, 228-910 in the fast), so it acts in all ten; the three fast ones, where it is
    # large, support it, and the supporting less the harmed are more than half (measured
    # 8 and 2: held out, the slow ones' predictions move with the base's friction terms)
    assert ev.footprint_gain > 0.2 and {"s07", "s08", "s09"} <= set(ev.supporting)
    assert len(ev.supporting) - len(ev.harming) > len(ev.acting) / 2
    # the mass itself, within its calibrated 2-sigma interval (its mount adds < 1 %)
    m, se = res["final"].values["moving_mass"], res["final"].stderr["moving_mass"]
    assert abs(m - 0.3) <= 2 * se


def test_noise_alone_is_refused_with_the_floor_shortcut_off():
    """A mass far below the averaged cycles' scatter: its held-out change is noise. With
    the noise-floor shortcut off every candidate is fitted, and none is accepted."""
    res = _loop(*_cycles(CAMPAIGN, mass=0.002, noise=2.0), noise_factor=0.0, min_score=0.0,
                max_joint=len(POOL))
    assert res["accepted"] == [] and res["status"] == "unexplained"
    inertia = _fitted(res, "inertia")
    assert len(inertia.evidence.supporting) <= len(inertia.evidence.acting) / 2, inertia.reason


def test_a_model_form_residual_no_candidate_has_is_refused():
    """A tight spot in the bore: a breakaway with a decay longer than most strokes takes
    part of it, lowering the held-out E_M in nine experiments of ten, but where it acts it
    removes only a small share of the residual."""
    res = _loop(*_cycles(CAMPAIGN, extra=_tight_spot(25.0, 8e-3)))
    assert res["accepted"] == [] and res["status"] == "unexplained"
    brk = _fitted(res, "breakaway")
    assert brk.gain > 0.03 and len(brk.evidence.supporting) > len(brk.evidence.acting) / 2
    assert brk.evidence.footprint_gain < 0.2
    assert "where it acts it removes" in brk.reason


def test_an_effect_in_one_experiment_only_is_refused():
    """A loose mass in the one fastest, largest stroke: the inertia lowers that
    experiment's held-out error beyond the scatter, and only that one's. Leave-one-out
    already charges it: a fit to the others (no mass) does not predict s09 better, and fits
    that include s09 carry its mass into the others' predictions, so the held-out E_M
    rises (measured -15 %)."""
    res = _loop(*_cycles(CAMPAIGN, mass=0.5, only=(13.0, 0.012)), min_score=0.0)
    inertia = _fitted(res, "inertia")
    assert not inertia.accepted and res["accepted"] == []
    assert inertia.evidence.best == "s09" and inertia.evidence.supporting == ["s09"]
    assert inertia.gain <= 0 and "no gain" in inertia.reason


def _judged(improved: dict[str, float], noise: float = 0.01):
    """An inertia candidate judged on synthetic held-out predictions: in each experiment
    the current model misses a bump, and the candidate removes the given share of it."""
    from washlab.components.loop.candidate import Candidate
    from washlab.components.loop.effects import get_effect
    from washlab.components.loop.selection import judge
    n = 64
    ph = np.arange(n) / n
    bump = np.exp(-((ph - 0.3) / 0.05) ** 2)
    cycles, ref, cand, sd = [], {}, {}, {}
    for name, share in improved.items():
        force = 10 * np.sin(2 * np.pi * ph) + bump
        cycles.append(CycleData(name, np.sin(2 * np.pi * ph), force, 1e-3))
        ref[name], cand[name], sd[name] = force - bump, force - (1 - share) * bump, np.full(n, noise)
    c = Candidate(get_effect("inertia"), 1.0, {"moving_mass": 0.1}, fitted=True)
    c.loo_forces = cand
    c.loo_E_j = {k: float(np.sqrt(np.mean((cy.force - cand[k]) ** 2)) / np.std(cy.force))
                 for k, cy in zip(improved, cycles)}
    ref_E = {k: float(np.sqrt(np.mean((cy.force - ref[k]) ** 2)) / np.std(cy.force))
             for k, cy in zip(improved, cycles)}
    # the effect's own force has the bump's shape in every experiment: it acts in all four
    c.evidence = evidence(cycles, ref, cand, sd, {k: bump for k in improved})
    return c, judge(c, LoopOptions(), ref_E)


def test_a_gain_carried_by_one_experiment_rests_on_it():
    """Four experiments: one has its miss removed, the others a twentieth of theirs each
    (beyond the tiny scatter, so consistent by count): without the first the footprint
    gain is 10 % (1 - 0.95^2), not half of the 32 % over all."""
    c, reason = _judged({"a": 0.95, "b": 0.05, "c": 0.05, "d": 0.05})
    assert c.gain > 0 and len(c.evidence.supporting) == 4
    assert c.evidence.best == "a"
    assert reason.startswith("its held-out gain rests on one experiment: a"), reason
    # the same gain spread over the experiments passes the test
    c, reason = _judged({"a": 0.6, "b": 0.4, "c": 0.4, "d": 0.4})
    assert reason == "candidate", reason


def test_a_parameter_at_an_end_of_its_range_refuses_the_candidate_and_says_what_to_do():
    """A linear dashpot seen from a Coulomb base: a power law fits it only with its
    exponent at the top of its range."""
    res = _loop(*_cycles(CAMPAIGN), model="coulomb", effects=("rate_dependence",))
    rate = _fitted(res, "rate_dependence")
    assert rate.at_range_end == ("q_rate", "upper", False)
    assert "q_rate" in rate.reason and "upper end of its range" in rate.reason
    assert "Widen the range of q_rate" in rate.reason and "fit.json notes" in rate.reason
    assert not rate.accepted
