"""The truth laws are not members of the identification library.

Steady truth cycles (noise-free) are fitted with the library's models (components/). The
best fit must leave a residual E_M (Eq. 19) well above the noise floor, the E_M that the
sensor noise alone leaves in a cycle averaged over the default campaign's 30 steady
periods. A control shows the fitter is not the reason: the fitted library model's own
output, fitted again from the default start, comes back to (almost) zero error.
"""
import numpy as np
import pytest

from washlab.components.fitting.forward import CycleData
from washlab.components.fitting.fit import FitOptions, fit_model
from washlab.components.registry import FAMILIES
from washlab.rigs.virtual.benches import SENSORS
from washlab.rigs.virtual.truth import DEG, FootTruth, StrutTruth, bushing_truth

PERIODS = 30                     # steady periods of the default campaign
# lmfit's covariance of an exact (zero-residual) control fit can be singular
pytestmark = pytest.mark.filterwarnings("ignore:invalid value encountered in sqrt")
OPTIONS = FitOptions(loo=False)


def truth_cycle(law, frequency, amplitude, offset=0.0, n=128, periods=4, **conditions):
    """The last of `periods` periods of the law's response to a sine (steady state)."""
    dt = 1.0 / (frequency * n)
    t = np.arange(n * periods) * dt
    w = 2 * np.pi * frequency
    z = offset + amplitude * np.sin(w * t)
    v = amplitude * w * np.cos(w * t)
    f = law(z, v, dt)
    return CycleData(f"{frequency:g}Hz_{amplitude:g}m", z[-n:], f[-n:], dt, conditions)


def noise_floor(cycles, rig, signal="force"):
    sigma = SENSORS[rig][signal].noise / np.sqrt(PERIODS)
    return float(np.mean([sigma / np.std(c.force) for c in cycles]))


def strut_cycles():
    s = StrutTruth()
    return [truth_cycle(s.force, f, a) for a, f in ((25e-3, 1.0), (5e-3, 7.5), (2e-3, 30.0))]


def foot_cycles():
    foot = FootTruth()
    zp = foot.compression_at(180.0)
    return [truth_cycle(foot.force, f, a, zp) for a, f in
            ((0.2e-3, 5.0), (0.1e-3, 20.0), (0.1e-3, 100.0), (0.05e-3, 200.0), (0.02e-3, 50.0))]


def control(component, model, fit, cycles):
    member = [CycleData(c.name, c.z, fit.model_force[c.name], c.dt, c.conditions) for c in cycles]
    return fit_model(component, model, member, options=OPTIONS).E_M


def assert_misses(component, model, cycles, factor):
    """Fit `model` to the truth cycles: its E_M must exceed `factor` x the noise floor,
    while the control (the fit's own output, fitted again) comes back under the floor.
    Returns the fit."""
    floor = noise_floor(cycles, component)
    fit = fit_model(component, model, cycles, options=OPTIONS)
    assert fit.E_M > factor * floor
    assert control(component, model, fit, cycles) < floor
    return fit


def test_strut_truth_is_not_an_iwan_damper():
    # Iwan (Eq. 9-10) is the paper's best damper model (Table 2) and the best here
    assert_misses("strut", "iwan", strut_cycles(), 5)


def test_foot_truth_is_not_a_maxwell_foot():
    cycles = foot_cycles()
    fit = assert_misses("foot", "foot_maxwell", cycles, 3)
    linear = fit_model("foot", "foot_linear", cycles, options=OPTIONS)
    assert linear.E_M > fit.E_M          # Table 3: the linear foot is the worse model


def test_bushing_truth_is_not_linear():
    for key in (("lower", "x'"), ("upper", "y'")):
        b = bushing_truth(*key)
        cycle = truth_cycle(b.torque, 0.1, 6 * DEG, bushing_axis=key[1])
        floor = noise_floor([cycle], "bushing", "torque")
        fit = fit_model("bushing", "bushing", [cycle], options=OPTIONS)
        assert fit.E_M > 10 * floor
        # the identified static stiffness lies around the Table 7 slope
        k = fit.values["K_x" if key[1] == "x'" else "K_y"]
        assert 1.0 < k / b.stiffness < 1.4


def test_no_strut_damper_model_reaches_the_noise_floor():
    cycles = strut_cycles()
    floor = noise_floor(cycles, "strut")
    errors = {m: fit_model("strut", m, cycles, options=OPTIONS).E_M for m in FAMILIES["strut_damper"]}
    assert min(errors.values()) > 5 * floor
    # the ranking has the paper's shape (Table 2): Coulomb worst, Iwan among the best two
    ranked = sorted(errors, key=errors.get)
    assert ranked[-1] == "coulomb" and "iwan" in ranked[:2]
