"""The contour function of Fig. 20 on signals whose envelope is known."""
import numpy as np
import pytest

from washlab.machine.validation.contour import MAX_PASSES, PERIODS_PER_SEGMENT, TOL, contour
from washlab.machine.validation.envelope import load_validation_settings
from washlab.machine.errors import MachineInputError


def _eq21(n=20001):
    """Eq. 21: y = sin(t) sin(2 pi t^2), t in [0, 10]; carrier frequency 2t Hz."""
    t = np.linspace(0.0, 10.0, n)
    return t, np.sin(t) * np.sin(2 * np.pi * t ** 2), 4 * np.pi * t


def _above_chords(t, y, c):
    """Largest height of any sample between the contour's ends above the contour's chords."""
    i0, i1 = c.index[0], c.index[-1]
    return np.max(y[i0:i1 + 1] - np.interp(t[i0:i1 + 1], c.t, c.values))


def test_eq21_without_noise_follows_abs_sin():
    # Fig. 21a: the envelope of sin(t) sin(2 pi t^2) is |sin t| (upper) and -|sin t| (lower)
    t, y, w = _eq21()
    up, lo = contour(t, y, w), contour(t, y, w, lower=True)
    env = np.abs(np.sin(t))
    # contour points are samples of the signal, so never outside the true envelope
    assert np.all(up.values <= np.abs(np.sin(up.t)) + 1e-12)
    assert np.all(lo.values >= -np.abs(np.sin(lo.t)) - 1e-12)
    assert np.array_equal(up.values, y[up.index])
    m = (t > 1.0) & (t < up.t[-1]) & (t < lo.t[-1])
    # linear chords over the cusps of |sin t| at pi, 2 pi, 3 pi overshoot by at most about
    # half a carrier period times the slope: 0.15 is that bound at t = pi
    assert np.max(np.abs(up.at(t[m]) - env[m])) < 0.15
    assert np.max(np.abs(lo.at(t[m]) + env[m])) < 0.15
    assert np.sqrt(np.mean((up.at(t[m]) - env[m]) ** 2)) < 0.03
    assert np.sqrt(np.mean((lo.at(t[m]) + env[m]) ** 2)) < 0.03
    assert up.converged and lo.converged
    # one segment per carrier period: phase t^2 reaches 100 periods at t = 10 (the
    # one-sample remainder at t = 10 joins the last segment)
    assert up.n_segments == 100


def test_eq22_with_noise_rides_on_the_noise():
    # Fig. 21b: r(t) uniform in [0, 1): upper contour ~ |sin t| + 1, lower ~ -|sin t|
    t, y, w = _eq21()
    r = np.random.default_rng(22).random(t.size)
    yn = y + r
    up, lo = contour(t, yn, w), contour(t, yn, w, lower=True)
    env = np.abs(np.sin(t))
    m = (t > 1.0) & (t < up.t[-1]) & (t < lo.t[-1])
    assert np.sqrt(np.mean((up.at(t[m]) - (env[m] + 1.0)) ** 2)) < 0.1
    assert np.sqrt(np.mean((lo.at(t[m]) + env[m]) ** 2)) < 0.1
    # the refinement leaves no noise sample above (below) a chord
    assert _above_chords(t, yn, up) <= 1e-12
    assert _above_chords(t, -yn, type(lo)(lo.t, -lo.values, lo.index, lo.omega, True,
                                          lo.n_segments, lo.passes, lo.converged)) <= 1e-12


@pytest.mark.parametrize("ratio", [1.0, 0.7, 0.4])
def test_constant_sine_contour_is_the_amplitude(ratio):
    # segments of one revolution of a drum turning at `ratio` times the signal frequency:
    # longer segments skip peaks, the contour still holds the amplitude
    fs, f, amp = 2000.0, 13.0, 2.5e-3
    t = np.arange(0.0, 3.0, 1.0 / fs)
    x = amp * np.sin(2 * np.pi * f * t + 0.3)
    w = np.full(t.size, 2 * np.pi * f * ratio)
    up, lo = contour(t, x, w), contour(t, x, w, lower=True)
    sampling = amp * (1 - np.cos(np.pi * f / fs))     # worst sampled peak
    assert np.all(np.abs(up.values - amp) <= sampling + 1e-15)
    assert np.all(np.abs(lo.values + amp) <= sampling + 1e-15)
    # the contour spans the signal to within one segment at either end
    seg = 1.0 / (f * ratio)
    assert up.t[0] < seg and up.t[-1] > 3.0 - 2 * seg


def test_short_segments_pull_the_contour_down():
    # the documented limit: segments shorter than the oscillation hold no peak
    fs, f = 2000.0, 5.0
    t = np.arange(0.0, 2.0, 1.0 / fs)
    x = np.sin(2 * np.pi * f * t)
    up = contour(t, x, np.full(t.size, 2 * np.pi * f * 4.0))
    assert np.min(up.values) < 0.5


def test_chirp_with_known_envelope_and_tachometer_speed():
    # a resonance passage: amplitude A(t) of a 1-dof oscillator on a linear ramp, carrier
    # at the drum speed; the speed comes as a 200 Hz tachometer signal on its own times
    fs = 5000.0
    t = np.arange(0.0, 8.0, 1.0 / fs)
    f = 2.0 + 3.0 * t                                   # Hz
    phase = 2 * np.pi * (2.0 * t + 1.5 * t ** 2)
    r = f / 14.0
    amp = 1e-3 / np.sqrt((1 - r ** 2) ** 2 + (2 * 0.15 * r) ** 2)
    x = amp * np.sin(phase)
    tt = np.arange(0.05, 7.95, 1.0 / 200.0)      # from the first to the last pulse
    up = contour(t, x, 2 * np.pi * (2.0 + 3.0 * tt), omega_t=tt)
    lo = contour(t, x, 2 * np.pi * (2.0 + 3.0 * tt), omega_t=tt, lower=True)
    m = (t > up.t[0]) & (t < up.t[-1]) & (t > lo.t[0]) & (t < lo.t[-1])
    rel_up = np.abs(up.at(t[m]) - amp[m]) / amp[m]
    rel_lo = np.abs(-lo.at(t[m]) - amp[m]) / amp[m]
    assert np.max(rel_up) < 0.03 and np.max(rel_lo) < 0.03
    # the peak of the contour is the resonance peak, at f = 14 Hz (t = 4 s)
    assert abs(up.t[np.argmax(up.values)] - 4.0) < 0.15
    assert np.allclose(up.omega, 2 * np.pi * (2.0 + 3.0 * up.t), rtol=1e-3)


def _bump():
    # four segments of one second each; a smooth bump with a 7 Hz ripple on top
    t = np.linspace(0.0, 4.0, 8001)
    x = 1.0 - ((t - 2.0) / 2.0) ** 2 + 0.02 * np.sin(2 * np.pi * 7 * t)
    return t, x, np.full(t.size, 2 * np.pi * 1.0)


def test_single_pass_is_fig20_and_the_repetition_is_bounded():
    t, x, w = _bump()
    seg = contour(t, x, w, max_passes=0)          # steps 1 and 2 only
    one = contour(t, x, w, max_passes=1)          # Fig. 20 as printed: one pass
    full = contour(t, x, w)
    assert seg.t.size == seg.n_segments == 4
    # one pass adds at most one sample per interval between stored points
    assert seg.t.size < one.t.size <= 2 * seg.t.size - 1
    assert one.passes == 1 and not one.converged
    assert full.converged and 1 < full.passes < 20
    assert _above_chords(t, x, one) > 0.01        # one pass leaves ripple peaks out
    assert _above_chords(t, x, full) <= 0.0       # the fixed point leaves none
    # the converged contour runs over every ripple crest between the first and last
    # segment maxima, as an envelope should; after one pass crests still stick out
    crests = np.flatnonzero((x[1:-1] > x[:-2]) & (x[1:-1] >= x[2:])) + 1
    inside = crests[(crests > full.index[0]) & (crests < full.index[-1])]
    assert inside.size >= 10
    assert np.max(full.at(t[inside]) - x[inside]) < 4e-3      # a fifth of the ripple
    assert np.min(full.at(t[inside]) - x[inside]) >= -1e-12
    assert np.min(one.at(t[inside]) - x[inside]) < -5e-3


def test_tolerance_stops_refinement_early():
    t, x, w = _bump()
    assert contour(t, x, w, tol=0.02).t.size < contour(t, x, w).t.size


def test_spin_reversal_and_standstill():
    # |omega| sets the segments: a reversed drum gives the same contour
    t, y, w = _eq21(5001)
    a, b = contour(t, y, w), contour(t, y, -w)
    assert np.array_equal(a.index, b.index)
    still = contour(t, y, np.zeros(t.size))
    assert still.n_segments == 1


def test_defaults_match_the_data_file():
    s = load_validation_settings()
    assert (s.periods_per_segment, s.tol, s.max_passes) == (PERIODS_PER_SEGMENT, TOL, MAX_PASSES)


@pytest.mark.parametrize("bad, match", [
    (dict(x=np.r_[0.0, np.nan, 1.0, 2.0]), "non-finite"),
    (dict(t=np.r_[0.0, 2.0, 1.0, 3.0]), "strictly increasing"),
    (dict(omega=np.ones(3)), "speed has shape"),
    (dict(omega=np.ones(2), omega_t=np.r_[3.5, 4.0]), "do not overlap"),
])
def test_bad_input_is_refused(bad, match):
    args = dict(t=np.r_[0.0, 1.0, 2.0, 3.0], x=np.r_[0.0, 1.0, 0.0, 1.0], omega=np.ones(4))
    args.update(bad)
    with pytest.raises(MachineInputError, match=match):
        contour(args.pop("t"), args.pop("x"), args.pop("omega"), name="disp_x", **args)


from hypothesis import given, settings, strategies as st  # noqa: E402

from washlab.machine.validation.contour import segment_starts  # noqa: E402


@settings(max_examples=60, deadline=None)
@given(st.integers(20, 400), st.floats(0.5, 40.0), st.integers(0, 2**31 - 1))
def test_contour_properties_on_random_signals(n, rev_per_s, seed):
    rng = np.random.default_rng(seed)
    t = np.cumsum(rng.uniform(0.5e-3, 1.5e-3, n))
    x = np.cumsum(rng.standard_normal(n)) + rng.standard_normal(n)
    w = 2 * np.pi * rev_per_s * rng.uniform(0.5, 1.5, n)
    up = contour(t, x, w)
    starts = segment_starts(t, w)
    ends = np.append(starts[1:], n)
    # step 2: every segment's maximum is a contour point
    firsts = [s + int(np.argmax(x[s:e])) for s, e in zip(starts, ends)]
    assert set(firsts) <= set(up.index)
    # step 3 at its fixed point: no sample lies above the chords
    assert up.converged
    assert _above_chords(t, x, up) <= 1e-9 * (1 + np.max(np.abs(x)))
    # the lower contour is the upper contour of -x, mirrored
    lo = contour(t, x, w, lower=True)
    mirror = contour(t, -x, w)
    assert np.array_equal(lo.index, mirror.index)
    assert np.array_equal(lo.values, -mirror.values)
