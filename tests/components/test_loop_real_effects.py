"""The loop's candidates for real dampers (issues 18, 24), law by law, against results
worked out by hand (fast): elastic backlash behind a contact (Coulomb behind a gap has a
closed form; Iwan's exact solve against the Newton path of another law of the same
force), direction-dependent friction, Stribeck and LuGre weakening, a fixture mode and an
actuator lag; and the candidate set covers every shape the residual signature names."""
import numpy as np
import pytest

from washlab.components.fitting.forward import (CycleData, Group, denoised_velocity,
                                                evaluate_law, make_groups)
from washlab.components.fitting.synthetic import synthetic_cycles
from washlab.components.loop.signature import signature
from washlab.components.loop.effects import EFFECTS, effects_for, prepare
from washlab.components.loop.effects_contact import behind_contact, contact_force
from washlab.components.loop.effects_friction import bristle, stribeck_shape
from washlab.components.loop.effects_rig import mode_response
from washlab.components.registry import get_model

N = 256


def _rod(amp=5e-3, f=1.0, n=N):
    z = amp * np.sin(2 * np.pi * np.arange(n) / n)[None]
    dt = np.array([1.0 / (f * n)])
    v = np.stack([denoised_velocity(z[0], dt[0])])
    return z, v, dt


def _group(z, v, dt):
    return Group([0], z, v, dt, np.zeros_like(z), np.array([True]))


def test_coulomb_behind_a_gap_unloads_crosses_the_gap_and_reengages():
    """Coulomb F0 behind a gap g and a contact k_c: after the top reversal the damper
    sticks, the contact unloads with slope k_c over F0 / k_c of rod travel, then carries
    nothing over g, then loads the other way with slope k_c until -F0 slides it."""
    F0, g, k = 10.0, 1e-3, 2e4          # F0 / k = 0.5 mm
    z, v, dt = _rod()
    f = behind_contact(get_model("strut_damper", "coulomb"), {"F0": np.array([F0])}, z, v, dt,
                       np.array([g]), np.array([k]))[0, 0]
    top = int(np.argmax(z[0]))
    s = z[0, top] - z[0]                        # rod travel back from the top
    down = (np.arange(N) >= top) & (np.arange(N) < top + N // 2)
    expected = np.where(s <= F0 / k, F0 - k * s,
                        np.where(s <= F0 / k + g, 0.0, np.maximum(-k * (s - F0 / k - g), -F0)))
    # the end's rate is a second-order backward difference, which registers a stop one
    # sample late: the end creeps on by half its last step before the reversal, at most
    # A (pi / N)^2 / 2 = 0.4 um here, k_c times that 0.15 % of F0
    np.testing.assert_allclose(f[down], expected[down], atol=2e-3 * F0)
    # the flat part: rod travel g at zero force
    flat = down & (np.abs(f) < 1e-9)
    assert np.ptp(z[0, flat]) == pytest.approx(g, abs=2 * np.max(np.abs(np.diff(z[0]))))


def test_iwan_exact_solve_agrees_with_the_newton_path_on_one_element():
    """Iwan with one Jenkins element (k_1, F_f1) and no dashpot is a Coulomb slider behind
    a spring: in series with a contact k_c it is Coulomb behind the series stiffness. The
    Iwan path (exact breakpoints) and the Coulomb path (Newton) must give one force."""
    spec = get_model("strut_damper", "iwan").extra["sized"](1)
    k1, kc, F, g = 5e4, 2e4, 10.0, 1e-3
    z, v, dt = _rod()
    f_iwan = behind_contact(spec, {"F_f1": np.array([F]), "k_1": np.array([k1]),
                                   "c0": np.array([0.0])}, z, v, dt, np.array([g]),
                            np.array([kc]))
    f_coul = behind_contact(get_model("strut_damper", "coulomb"), {"F0": np.array([F])},
                            z, v, dt, np.array([g]), np.array([k1 * kc / (k1 + kc)]))
    # the Coulomb path's late stop (previous test): 0.15 % of F
    np.testing.assert_allclose(f_iwan, f_coul, atol=2e-3 * F)


def test_bouc_wen_behind_a_rigid_contact_is_the_law():
    spec = get_model("strut_damper", "bouc_wen")
    z, v, dt = _rod(f=2.0)
    vals = {"c": 50.0, "alpha": 2e4, "A": 1.0, "gamma": 0.0, "beta": 2e3, "n": 1.0}
    vals = {k: np.array([x]) for k, x in vals.items()}
    ref = evaluate_law(spec, vals, _group(z, v, dt))
    got = behind_contact(spec, vals, z, v, dt, np.array([0.0]), np.array([1e12]))
    # the rate by second-order backward differences against the spectral one: 0.5 %
    np.testing.assert_allclose(got, ref, atol=5e-3 * np.abs(ref).max())


def test_contact_force_is_a_dead_zone_times_the_stiffness():
    f, df = contact_force(np.array([-2.0, -0.5, 0.0, 0.4, 1.5]), np.array(0.5), np.array(10.0))
    np.testing.assert_allclose(f, [-15.0, 0.0, 0.0, 0.0, 10.0])
    np.testing.assert_allclose(df, [10.0, 0.0, 0.0, 0.0, 10.0])


def _apply(name, values, z, v, dt, spec_name="bingham"):
    spec = get_model("strut_damper", spec_name)
    g = _group(z, v, dt)
    aux = prepare(g, np.zeros(1))
    vals = {k: np.atleast_1d(np.asarray(x, dtype=float)) for k, x in values.items()}
    return EFFECTS[name].apply(
        lambda gg, vv=None: evaluate_law(spec, vals if vv is None else vv, gg), vals, g, aux)


RIG = {"k_s": 0.0, "z0": 0.11, "spring_length_mid": 0.072}


def test_asymmetric_friction_scales_pushing_and_pulling():
    z, v, dt = _rod()
    base = _apply("asymmetric_friction", {"F0": 10.0, "C": 0.0, "friction_asymmetry": 0.0},
                  z, v, dt)[0, 0]
    got = _apply("asymmetric_friction", {"F0": 10.0, "C": 0.0, "friction_asymmetry": 0.25},
                 z, v, dt)[0, 0]
    assert got.max() == pytest.approx(12.5) and got.min() == pytest.approx(-7.5)
    np.testing.assert_allclose(got, base * np.where(base > 0, 1.25, 0.75))


def test_stribeck_excess_at_rest_and_gone_at_speed():
    assert stribeck_shape(np.array([0.0]), 6e-3)[0] == 1.0
    assert stribeck_shape(np.array([6e-3]), 6e-3)[0] == pytest.approx(np.exp(-1.0))
    z, v, dt = _rod(amp=10e-3, f=2.0)         # peak rate 126 mm/s
    f = _apply("stribeck", {"F0": 10.0, "C": 0.0, "stribeck_force": 6.0,
                            "stribeck_speed": 6e-3}, z, v, dt)[0, 0]
    fast = np.abs(v[0]) > 0.1
    np.testing.assert_allclose(np.abs(f[fast]), 10.0, atol=1e-6)
    slow = (np.abs(v[0]) < 1e-3) & (np.abs(v[0]) > 0)
    assert np.all(np.abs(f[slow]) > 15.0)


def test_lugre_bristle_unloads_smoothly_and_slides_on_the_static_curve():
    z, v, dt = _rod(amp=10e-3, f=2.0)
    w = bristle(z, v, np.array([6e-3]), np.array([1e-4]))[0, 0]
    static = np.sign(v[0]) * stribeck_shape(v[0], 6e-3)
    fast = np.abs(v[0]) > 0.03
    np.testing.assert_allclose(w[fast], static[fast], atol=1e-3)
    # |w| <= 1, and after a reversal it passes through zero without a jump larger than the
    # step's share of the presliding travel allows
    assert np.all(np.abs(w) <= 1.0 + 1e-12)
    top = int(np.argmax(z[0]))
    step = np.abs(np.diff(w[top:top + 20]))
    ds = np.abs(np.diff(z[0, top:top + 20]))
    assert np.all(step <= 2.0 * ds / 1e-4 + 1e-12)


def test_fixture_mode_passes_slow_forces_and_rings_at_its_frequency():
    H = mode_response(np.array([40.0]), np.array([0.05]), N, np.array([1.0 / N]))[0, 0]
    assert H[0] == pytest.approx(1.0)
    assert abs(H[40]) > 5.0 and abs(H[200 if 200 < H.size else -1]) < 0.2
    # a Coulomb force (square wave) through the mode: ringing at 40 Hz after each reversal
    z, v, dt = _rod(f=1.0)
    vals = {"F0": 10.0, "C": 0.0, "fixture_frequency": 40.0, "fixture_damping": 0.05, **RIG}
    f = _apply("fixture_mode", vals, z, v, dt)[0, 0]
    spectrum = np.abs(np.fft.rfft(f - np.sign(v[0]) * 10.0))
    assert 35 <= int(np.argmax(spectrum[2:])) + 2 <= 45


def test_actuator_lag_delays_the_motion_the_specimen_sees():
    z, v, dt = _rod(f=1.0)
    tau = 20e-3
    vals = {"F0": 0.0, "C": 100.0, "actuator_delay": tau, **RIG}
    f = _apply("actuator_lag", vals, z, v, dt)[0, 0]
    t = np.arange(N) * dt[0]
    expected = 100.0 * 5e-3 * 2 * np.pi * np.cos(2 * np.pi * (t - tau))
    np.testing.assert_allclose(f, expected, atol=1e-6 * np.abs(expected).max())


def _signature_of(name, values, model="bingham"):
    """The residual signature the effect leaves on a Bingham strut's cycles: its force
    change taken as the residual of the base law."""
    cycles = synthetic_cycles("strut", model, BASE, CAMPAIGN, n_phase=128, force_noise=0.0,
                              displacement_noise=0.0)
    g = make_groups(cycles)[0]
    spec = get_model("strut_damper", model)
    vals = {k: np.array([float(x)]) for k, x in {**BASE, **RIG_MID, **values}.items()}
    aux = prepare(g, np.arange(len(cycles)))
    law = lambda gg, vv=None: evaluate_law(spec, vals if vv is None else vv, gg)
    delta = EFFECTS[name].apply(law, vals, g, aux)[0] - law(g)[0]
    model_f = {c.name: c.force for c in cycles}
    shifted = [CycleData(c.name, c.z, c.force + delta[k], c.dt, c.conditions)
               for k, c in enumerate(cycles)]
    return signature(shifted, model_f, list(range(len(cycles))))


def _features(sig) -> set[str]:
    """The shapes signature.describe names, from a signature."""
    out = set()
    if sig["reversal_concentration"] > 1.5:
        out.add("after reversals")
    across = sig["across_experiments"]
    for key in ("E_j~frequency", "friction_level~frequency"):
        rho = across[key]
        if rho is not None and rho >= 0.8:
            out.add("rises with frequency")
    rho = across["friction_level~speed"]
    if rho is not None and rho <= -0.8:
        out.add("falls with speed")
    odd, even = np.abs(sig["odd_in_rate"]).max(), np.abs(sig["even_in_rate"]).max()
    out.add("odd in the rate" if odd > even else "even in the rate")
    return out


BASE = {"F0": 20.0, "C": 100.0}
RIG_MID = {"k_s": 2900.0, "z0": 0.110, "spring_length_mid": 0.072, "force_offset": 0.0}
CAMPAIGN = [(2e-3, 13.0, 0.0), (5e-3, 7.5, 0.0), (8e-3, 3.0, 0.0), (12e-3, 1.0, 0.0),
            (3e-3, 20.0, 0.0)]
SHAPED = {   # each candidate at a size that shows, and the shapes it must leave
    "contact_backlash": ({"contact_gap": 1e-3, "contact_stiffness": 1e5},
                         {"after reversals", "even in the rate"}),
    "asymmetric_friction": ({"friction_asymmetry": 0.25}, {"even in the rate"}),
    "stribeck": ({"stribeck_force": 12.0, "stribeck_speed": 6e-3},
                 {"after reversals", "odd in the rate", "falls with speed"}),
    "lugre": ({"bristle_force": 12.0, "bristle_speed": 6e-3, "bristle_travel": 2e-5},
              {"after reversals", "odd in the rate", "falls with speed"}),
    # its share of a cycle rises with frequency, but not monotonically: a harmonic of the
    # faster experiments can meet the mode
    "fixture_mode": ({"fixture_frequency": 120.0, "fixture_damping": 0.05},
                     {"after reversals"}),
    "actuator_lag": ({"actuator_delay": 5e-3}, {"rises with frequency"}),
}


@pytest.mark.parametrize("name", list(SHAPED))
def test_each_real_damper_candidate_leaves_its_stated_shape(name):
    values, shapes = SHAPED[name]
    got = _features(_signature_of(name, values))
    assert shapes <= got, (name, got)


def test_the_strut_candidates_cover_every_shape_the_signature_names():
    names = {"after reversals", "rises with frequency", "falls with speed",
             "odd in the rate", "even in the rate"}
    covered = set().union(*(s for _, s in SHAPED.values()))
    assert covered == names
    assert set(SHAPED) <= {e.name for e in effects_for("strut_damper")}
