"""The component loop on friction dampers of other labs (issues 18, 24): one effect of
real dampers planted by the virtual lab (rigs/virtual/damper_effects.py: a mechanism of
its own, not the candidate's law), at three force scales (20 N, 1 kN, 20 kN), in two
foreign layouts (inch/kip CSV with a sidecar at 1 kHz, kN/um TDMS at 2 kHz, both with a
sign flipped), through ingest -> average -> fit (Iwan) -> loop. The loop must name the
effect and recover its size within the tolerance stated with each case (before the run);
clean records accept nothing.

Records: 2 periods ramping in and out around STEADY steady periods: 6 by default, issue
24's short tests have 3 (REAL_DAMPER_STEADY=3 in the environment; test_real_damper.py runs
the whole chain on such records). docs/loop.md, "Real dampers", gives both runs.
"""
from __future__ import annotations

import os

import pytest

from real_damper_lab import EXPERIMENTS, accepted, campaign_text, chain, param

# issue 24's acceptance on generated foreign dampers: outside the default run (minutes per
# case), python3 -m pytest -m acceptance tests/pipeline/test_loop_real_dampers.py
pytestmark = [pytest.mark.slow, pytest.mark.acceptance]   # each case: generate, ingest, average, fit, loop

STEADY = int(os.environ.get("REAL_DAMPER_STEADY", "6"))
SCALES = [(20.0, "inch_kip_csv"), (1000.0, "kN_um_tdms"), (20000.0, "inch_kip_csv")]
# Two quasi-static tests (peak speeds 3.1 and 3.8 mm/s), as a lab looking for a Stribeck
# curve records: friction that weakens with speed shows only where the damper slides near
# its Stribeck speed. The five tests of EXPERIMENTS slide at 31-100 mm/s peak; with one of
# them slow (31 mm/s) the effect showed in that test alone, and the loop's held-out rule
# (at least two experiments, the evidence not resting on one) could not confirm it
# (docs/notes/loop-component.md, "Velocity weakening with quasi-static tests").
QUASI_STATIC = EXPERIMENTS + [(10.0, 0.05), (6.0, 0.1)]


def _run(tmp_path_factory, effect, params, force, layout, name, experiments=EXPERIMENTS):
    text = campaign_text(name, force, layout, effect, params, steady=STEADY,
                         experiments=experiments)
    return chain(tmp_path_factory.mktemp(name), text, layout)


@pytest.mark.parametrize("force, layout", SCALES)
def test_contact_gap_named_as_backlash_and_gap_recovered(tmp_path_factory, force, layout):
    # the Hunt-Crossley contact sized to penetrate 20 um at the friction force at every
    # scale: k = F / (20 um)^1.5
    gap = 1.5e-3
    summary, _ = _run(tmp_path_factory, "contact_gap",
                      {"gap": gap, "stiffness": force / (20e-6) ** 1.5, "damping": 0.5},
                      force, layout, f"gap_{force:g}")
    names = accepted(summary)
    assert names and names[0] in ("contact_backlash", "backlash"), summary["message"]
    got = param(summary, names[0], "contact_gap" if names[0] == "contact_backlash"
                else "backlash_play")
    # 20 %: the truth's contact is Hertzian (stiffening), the candidate's linear, so the
    # fitted gap takes up part of the contact's first penetration (2 x 20 um = 3 % of
    # the gap) and the Iwan elements' unloading shares the slope after the reversal
    assert got == pytest.approx(gap, rel=0.20)


@pytest.mark.parametrize("force, layout", SCALES)
def test_velocity_weakening_named_and_its_size_recovered(tmp_path_factory, force, layout):
    summary, truth = _run(tmp_path_factory, "velocity_weakening",
                          {"ratio": 1.6, "stribeck_speed": 6e-3}, force, layout,
                          f"stribeck_{force:g}", QUASI_STATIC)
    names = accepted(summary)
    assert names and names[0] in ("stribeck", "lugre"), summary["message"]
    prefix = "stribeck" if names[0] == "stribeck" else "bristle"
    excess = 0.6 * force
    # 40 % on the excess: the truth weakens every element of the distributed friction,
    # the Iwan base absorbs part of the peak in its stiff elements; a factor 2 on the
    # speed, which only the few samples after each reversal fix
    assert param(summary, names[0], f"{prefix}_force") == pytest.approx(excess, rel=0.4)
    v_s = param(summary, names[0], f"{prefix}_speed")
    assert 3e-3 <= v_s <= 12e-3


@pytest.mark.parametrize("force, layout", SCALES)
def test_fixture_mass_named_as_a_fixture_mode(tmp_path_factory, force, layout):
    # the fixture's spring sized with the damper: 0.5 mm of deflection at the friction
    # force at every scale
    k_f = force / 0.5e-3
    f_n = 60.0
    mass = k_f / (2 * 3.141592653589793 * f_n) ** 2
    summary, _ = _run(tmp_path_factory, "fixture_mass",
                      {"mass": mass, "natural_frequency": f_n, "damping_ratio": 0.05,
                       "substeps": 8}, force, layout, f"fixture_{force:g}")
    assert accepted(summary)[:1] == ["fixture_mode"], summary["message"]
    # 25 %: the specimen in series with the fixture's spring stiffens the mode while the
    # damper sticks (up to sqrt(1 + k_damper / k_f)); the candidate filters the force with
    # the mode of the mass on the load cell alone
    assert param(summary, "fixture_mode", "fixture_frequency") == pytest.approx(f_n, rel=0.25)


@pytest.mark.parametrize("force, layout", SCALES)
def test_servo_lag_named_as_actuator_lag(tmp_path_factory, force, layout):
    f_n, zeta = 6.0, 0.7
    summary, _ = _run(tmp_path_factory, "servo_lag",
                      {"natural_frequency": f_n, "damping_ratio": zeta}, force, layout,
                      f"servo_{force:g}")
    assert accepted(summary)[:1] == ["actuator_lag"], summary["message"]
    delay = 2 * zeta / (2 * 3.141592653589793 * f_n)
    # 20 %: 2 zeta / omega is the servo's delay at zero frequency; up to 3 Hz (half its
    # bandwidth) its group delay and amplitude change, which a pure delay cannot follow
    assert param(summary, "actuator_lag", "actuator_delay") == pytest.approx(delay, rel=0.2)


def test_directional_friction_ranks_first_with_its_sign(tmp_path_factory):
    """Direction-dependent slip limits alone are a force offset plus a symmetric law
    (an element clipped at [-(1 - a) F, (1 + a) F] is aF plus one clipped at +-F with its
    slider moved), which the rig's offset takes: only the grease term's asymmetry is left
    to see. The candidate must rank first by its signature and have the sign planted; its
    size is the grease share of a (docs/loop.md), so no size is asserted here. With a gap
    (a zero-force reference) the size shows: test_real_damper.py."""
    summary, _ = _run(tmp_path_factory, "directional_friction", {"asymmetry": 0.2}, 1000.0,
                      "kN_um_tdms", "directional")
    best = max(summary["candidates"], key=lambda c: c["signature_score"])
    assert best["effect"] == "asymmetric_friction"
    assert best["fitted"] and best["params"]["friction_asymmetry"]["value"] > 0


@pytest.mark.parametrize("force, layout", SCALES)
@pytest.mark.parametrize("campaign", ["rig tests", "with quasi-static tests"])
def test_clean_foreign_damper_accepts_nothing(tmp_path_factory, force, layout, campaign):
    experiments = EXPERIMENTS if campaign == "rig tests" else QUASI_STATIC
    summary, _ = _run(tmp_path_factory, None, {}, force, layout,
                      f"clean_{force:g}_{len(experiments)}", experiments)
    assert summary["accepted"] == [] and summary["status"] in ("unexplained", "noise floor"), \
        summary["message"]
