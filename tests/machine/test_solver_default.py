"""The default solver settings hold the 1 % accuracy target (issue 23) on a short ramp:
0 to 1000 rpm in 4 s, the 20 s ramp of Section 5.1 five times faster (the step's
integration error grows with the drum speed times the step). `SolverOptions()` is within
1 % of a fine reference (0.25 ms, Newton tolerances 1e-8) by both measures of
`washlab.machine.validation.accuracy` (measured 2026-12-22: contour 0.41 %, envelope
0.61 %), and the older 1 ms step is not (1.66 %, 1.00 %), so the test tells them apart.
Not covered: a run that starts at speed from the static equilibrium (600 -> 1000 rpm in
3.5 s: 1.8 % at 0.75 ms, 0.44 % at 0.5 ms), and a 0 -> 1000 rpm ramp in 2 s, whose
contour measure jumps by 4 % at every step down to 0.5 ms (docs/notes/machine-speed.md).
The full 20 s ramp and the validation scenario: benchmarks/machine_speed.py."""
import warnings

import pytest

from machine_helpers import paper_spec, spin_scenario
from washlab.machine.solve.simulate import SolverOptions, run
from washlab.machine.validation.accuracy import envelope_deviations

FINE = SolverOptions(step=2.5e-4, newton_relative_tolerance=1e-8, newton_absolute_tolerance=1e-8)


def signals(spec, scenario, options):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        rec, _ = run(spec, scenario, options)
    return {n: rec[n].values for n in rec.signals}


@pytest.fixture(scope="module")
def fast_ramp():
    spec = paper_spec()
    scenario = spin_scenario([0.0, 4.0], [0.0, 1000.0])
    return spec, scenario, signals(spec, scenario, FINE)


def worst(test, ref, scenario, measure):
    err = envelope_deviations(test, ref, scenario.rate, scenario.speed, measure=measure)
    return max(e for e, _ in err.values())


def test_default_step_is_within_one_percent_of_a_fine_reference(fast_ramp):
    spec, scenario, ref = fast_ramp
    test = signals(spec, scenario, SolverOptions())
    for measure in ("contour", "envelope"):
        assert worst(test, ref, scenario, measure) < 0.01, measure


def test_the_older_1ms_step_is_not(fast_ramp):
    spec, scenario, ref = fast_ramp
    test = signals(spec, scenario, SolverOptions(step=1e-3))
    assert max(worst(test, ref, scenario, m) for m in ("contour", "envelope")) > 0.01
