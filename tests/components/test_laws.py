"""Physics checks of the force laws and of their step interfaces (the machine's view)."""
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from washlab.components.fitting.measures import loop_area
from washlab.components.laws.feet import (MaxwellFoot, foot_elastic, foot_elastic_tangent,
                                          foot_maxwell_unloaded, foot_stiffness)
from washlab.components.laws.friction import coulomb_damper, haversine_sign
from washlab.components.laws.hysteresis import BoucWenDamper, IwanDamper, play_operator_periodic
from washlab.components.laws.ops import FLOAT
from washlab.components.published import published
from washlab.components.registry import FAMILIES
from washlab.components.laws.springs import strut_spring, top_spring

N = 512
PHASE = np.arange(N) / N


def test_coulomb_loop_area_is_4_F0_a():
    a, F0 = 0.012, 25.6
    z = a * np.sin(2 * np.pi * PHASE)
    v = np.cos(2 * np.pi * PHASE)
    area = loop_area(z, coulomb_damper(v, F0=F0))
    assert area == pytest.approx(4 * F0 * a, rel=2e-3)


def test_haversine_sign_saturates_and_is_odd_and_monotone():
    v_sat = 0.0365
    v = np.linspace(-0.2, 0.2, 4001)
    y = haversine_sign(v, v_sat)
    assert np.all(y[v >= v_sat] == 1.0) and np.all(y[v <= -v_sat] == -1.0)
    assert np.allclose(y, -y[::-1], atol=1e-12)
    assert np.all(np.diff(y) >= -1e-15)
    # the printed (unclipped) form would fall again above v_sat: this one does not
    assert haversine_sign(3 * v_sat, v_sat) == 1.0


def test_strut_spring_lifts_off_and_top_spring_pulls_when_stretched():
    assert strut_spring(0.100, k_s=2900.0, z0=0.110) == pytest.approx(29.0)
    assert strut_spring(0.115, k_s=2900.0, z0=0.110) == 0.0
    assert top_spring(0.171, k_t=1500.0, x0=0.134) < 0


def _bw_params():
    return published("section_4_2", "bouc_wen").params


def test_bouc_wen_paper_values_saturate_at_the_friction_level():
    """Section 4.2: with alpha = 10.6 N/mm, A = 10.6, beta + gamma = 5.73 1/mm the
    hysteretic force saturates at alpha A / (beta + gamma) = 19.6 N, the friction level
    the other models find (Coulomb 25.6 N, haversine 20.0 N)."""
    p = _bw_params()
    z = 0.01 * np.sin(2 * np.pi * PHASE)
    x = BoucWenDamper().hysteretic_state(z, A=p["A"], gamma=p["gamma"], beta=p["beta"], n=1.0)
    assert p["alpha"] * x.max() == pytest.approx(19.6, rel=5e-3)
    assert p["alpha"] * x.min() == pytest.approx(-19.6, rel=5e-3)


def test_bouc_wen_periodic_force_matches_time_integration_of_the_step_interface():
    p = _bw_params()
    law = BoucWenDamper()
    f_hz, a = 5.0, 0.008
    z = lambda t: a * np.sin(2 * np.pi * f_hz * t)
    zd = lambda t: 2 * np.pi * f_hz * a * np.cos(2 * np.pi * f_hz * t)
    sol = solve_ivp(lambda t, s: law.state_derivative(s, z(t), zd(t), p), (0, 3 / f_hz),
                    law.initial_state(p), max_step=1e-4, rtol=1e-9, atol=1e-12,
                    dense_output=True)
    t = (2 + PHASE) / f_hz          # third period: steady
    ode = np.array([law.force(sol.sol(ti), z(ti), zd(ti), p) for ti in t])
    per = law.periodic_force(z(t), zd(t), 1 / (f_hz * N), **p)
    assert np.max(np.abs(ode - per)) < 1e-3 * np.ptp(per)


def test_bouc_wen_rk4_path_agrees_with_exact_path():
    p = _bw_params()
    z = 0.006 * np.sin(2 * np.pi * PHASE)
    law = BoucWenDamper()
    exact = law.hysteretic_state(z, A=p["A"], gamma=p["gamma"], beta=p["beta"], n=1.0)
    rk4 = law.hysteretic_state(z, A=p["A"], gamma=p["gamma"], beta=p["beta"], n=1.0 + 1e-9)
    assert np.max(np.abs(exact - rk4)) < 1e-4 * np.ptp(exact)


def _iwan_params():
    return published("section_4_2", "iwan").params


def test_iwan_periodic_force_equals_the_step_interface_in_steady_state():
    p = _iwan_params()
    law = IwanDamper(5)
    rng = np.random.default_rng(3)
    z = 0.005 * np.sin(2 * np.pi * PHASE) + 2e-6 * rng.standard_normal(N)
    v = np.gradient(z)
    state = law.initial_state(p, z.mean())
    for _ in range(3):                      # three periods through the step interface
        forces = []
        for zi, vi in zip(z, v):
            state = law.update(state, zi, p)
            forces.append(law.force(state, zi, vi, p))
    assert np.allclose(forces, law.periodic_force(z, v, None, **p), atol=1e-12, rtol=0)


def test_iwan_large_stroke_carries_the_total_slip_force():
    p = _iwan_params()
    z = 0.02 * np.sin(2 * np.pi * PHASE)
    f = IwanDamper(5).periodic_force(z, np.zeros(N), None, **p)
    total = sum(p[f"F_f{k}"] for k in range(1, 6))
    assert f.max() == pytest.approx(total, rel=1e-6)
    assert f.min() == pytest.approx(-total, rel=1e-6)


def test_play_operator_is_periodic_after_one_period():
    rng = np.random.default_rng(0)
    z = np.sin(2 * np.pi * PHASE) + 0.1 * np.sin(6 * np.pi * PHASE) + 0.01 * rng.standard_normal(N)
    delta = np.array([0.01, 0.3, 0.9, 2.0])
    s = play_operator_periodic(z, delta)
    # one more period from the last state reproduces the same history
    again = np.empty_like(s)
    state = s[:, -1]
    for i in range(N):
        state = np.clip(state, z[i] - delta, z[i] + delta)
        again[:, i] = state
    assert np.array_equal(again, s)
    assert np.all(np.abs(z - s) <= delta[:, None] + 1e-15)


def _maxwell_params():
    return published("table_7", "foot").params


def test_maxwell_foot_tends_to_the_elastic_curve_at_low_frequency():
    p = _maxwell_params()
    law = MaxwellFoot()
    z = 2.8e-4 + 1e-4 * np.sin(2 * np.pi * PHASE)
    elastic = z * foot_stiffness(z, k0=p["k0"], k1=p["k1"], k2=p["k2"], k3=p["k3"])
    gaps = []
    for f_hz in (100.0, 1.0, 0.01):
        v = 2 * np.pi * f_hz * 1e-4 * np.cos(2 * np.pi * PHASE)
        gaps.append(np.max(np.abs(law.periodic_force(z, v, 1 / (f_hz * N), **p) - elastic)))
    assert gaps[0] > gaps[1] > gaps[2]
    assert gaps[2] < 1e-3 * np.ptp(elastic)


def test_maxwell_branch_stiffens_by_k4_at_high_frequency():
    p = dict(_maxwell_params(), c0=0.0)
    z = 2.8e-4 + 1e-6 * np.sin(2 * np.pi * PHASE)
    f_hz = 1e4                    # tau = c1 / k4 = 1.9 ms >> period
    v = 2 * np.pi * f_hz * 1e-6 * np.cos(2 * np.pi * PHASE)
    F = MaxwellFoot().periodic_force(z, v, 1 / (f_hz * N), **p)
    zc = 2.8e-4
    tangent = foot_elastic_tangent(zc, k0=p["k0"], k1=p["k1"], k2=p["k2"], k3=p["k3"])
    slope = np.polyfit(z - zc, F, 1)[0]
    assert slope == pytest.approx(tangent + p["k4"], rel=0.02)


def test_foot_elastic_tangent_is_the_derivative_of_z_K():
    # Table 7's cubic over the compressions the feet see, against central differences of
    # z K(z) itself (K from foot_stiffness, the product rule K + z K' written out here)
    p = {k: _maxwell_params()[k] for k in ("k0", "k1", "k2", "k3")}
    z = np.linspace(0.0, 5e-4, 51)
    h = 1e-9
    fd = (foot_elastic(z + h, **p) - foot_elastic(z - h, **p)) / (2 * h)
    tangent = foot_elastic_tangent(z, **p)
    assert np.allclose(tangent, fd, rtol=1e-6, atol=1e-6 * np.max(np.abs(fd)))
    product_rule = foot_stiffness(z, **p) + z * (p["k1"] + 2 * p["k2"] * z + 3 * p["k3"] * z ** 2)
    assert np.allclose(tangent, product_rule, rtol=1e-12, atol=1e-12 * np.max(np.abs(fd)))
    assert np.array_equal(foot_elastic(z, **p), z * foot_stiffness(z, **p))


def test_maxwell_force_is_the_unloaded_foot_plus_the_branch():
    p = _maxwell_params()
    law = MaxwellFoot()
    z, v, u = 3.1e-4, 0.02, 2.9e-4
    unloaded = float(foot_maxwell_unloaded(z, v, **p))
    assert unloaded == pytest.approx(float(foot_elastic(z, k0=p["k0"], k1=p["k1"], k2=p["k2"],
                                                        k3=p["k3"])) + p["c0"] * v, rel=1e-15)
    assert law.force(np.array([u]), z, v, p) == pytest.approx(unloaded + p["k4"] * (z - u),
                                                              rel=1e-15)


def test_maxwell_exact_update_matches_the_state_derivative():
    p = _maxwell_params()
    law = MaxwellFoot()
    z0, z1, dt = 2.8e-4, 3.1e-4, 5e-4
    zf = lambda t: z0 + (z1 - z0) * t / dt
    sol = solve_ivp(lambda t, u: law.state_derivative(u, zf(t), (z1 - z0) / dt, p), (0, dt),
                    np.array([2.7e-4]), rtol=1e-12, atol=1e-15)
    u_exact = law.exact_update(np.array([2.7e-4]), z0, z1, dt, p)
    assert u_exact[0] == pytest.approx(sol.y[0, -1], rel=1e-9)


def test_maxwell_periodic_state_repeats_through_the_step_interface():
    """The closed-form periodic state: one more period of exact steps returns to it."""
    p = _maxwell_params()
    law = MaxwellFoot()
    f_hz = 80.0
    dt = 1 / (f_hz * N)
    z = 2.8e-4 + 1e-4 * np.sin(2 * np.pi * PHASE) + 2e-5 * np.sin(6 * np.pi * PHASE)
    v = np.gradient(z, dt)
    F = law.periodic_force(z, v, dt, **p)
    # recover u at the first sample from the periodic force, then step one period
    elastic0 = z[0] * foot_stiffness(z[0], k0=p["k0"], k1=p["k1"], k2=p["k2"], k3=p["k3"])
    u = np.array([z[0] - (F[0] - elastic0 - p["c0"] * v[0]) / p["k4"]])
    forces = []
    for i in range(N):
        forces.append(law.force(u, z[i], v[i], p))
        u = law.exact_update(u, z[i], z[(i + 1) % N], dt, p)
    assert np.allclose(forces, F, rtol=0, atol=1e-9 * np.ptp(F))


def test_maxwell_exact_update_holds_the_state_over_no_time():
    p = _maxwell_params()
    u = MaxwellFoot().exact_update(np.array([2.7e-4]), 2.8e-4, 3.1e-4, 0.0, p)
    assert u[0] == pytest.approx(2.7e-4, rel=1e-12)      # the dashpot has not moved


# ---------------------------------------------------------------- one body, every ops

def _stateless_cases():
    """(law, state arrays, parameters) of every stateless law of the registry and of every
    native law, at the paper's values where the paper gives them."""
    rng = np.random.default_rng(11)
    v = np.concatenate([np.linspace(-0.3, 0.3, 61), [0.0, 1e-9, -1e-9, 0.0365, -0.0365]])
    cases = []
    for models in FAMILIES.values():
        for spec in models.values():
            p = spec.defaults()
            for law in dict.fromkeys((spec.law, spec.extra.get("native"))):
                if not callable(law) or spec.stateful and law is spec.law:
                    continue
                if spec.extra["inputs"] == "v":
                    args = (v,)
                elif spec.extra["inputs"] == "length":
                    args = (rng.uniform(0.05, 0.2, v.size),)
                elif spec.extra["inputs"] == "axis":
                    args = tuple(rng.uniform(-0.05, 0.05, v.size) for _ in range(4))
                else:
                    args = (rng.uniform(0.0, 5e-4, v.size), v)
                cases.append(pytest.param(law, args, p, id=f"{spec.name}.{law.__name__}"))
    return cases


@pytest.mark.parametrize("law,args,params", _stateless_cases())
def test_one_body_runs_over_numpy_and_over_plain_floats(law, args, params):
    """The same law body, vectorised (numpy, the default) and element by element over the
    plain-float ops the native path and the corner's Newton step use."""
    vec = law(*args, **params)
    vec = vec if isinstance(vec, tuple) else (vec,)
    for i in range(args[0].size):
        one = law(*(float(a[i]) for a in args), **params, ops=FLOAT)
        one = one if isinstance(one, tuple) else (one,)
        for a, b in zip(vec, one):
            assert isinstance(b, float)
            assert b == pytest.approx(float(a[i]), rel=1e-14, abs=0.0)


def test_haversine_sign_is_exactly_zero_at_zero_over_every_ops():
    assert haversine_sign(0.0, 0.0365) == 0.0
    assert haversine_sign(0.0, 0.0365, ops=FLOAT) == 0.0
    assert np.array_equal(haversine_sign(np.array([-0.0, 0.0]), 0.02), [0.0, 0.0])
