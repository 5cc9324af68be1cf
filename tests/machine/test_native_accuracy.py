"""The benchmark's accuracy measures: the running envelope moves by no more than the
signals differ; the Fig. 20 contour can jump for a tiny change (why both are reported)."""
import numpy as np

from washlab.machine.validation.accuracy import envelope_deviations, running_envelope

RATE = 1000.0


def speed(t):
    return np.full(np.shape(t), 2.0 * np.pi * 10.0)          # 10 revolutions per second


def signals(amplitude_decay=0.0, seed=0, n=6000):
    t = np.arange(n) / RATE
    rng = np.random.default_rng(seed)
    x = np.minimum(t, 1.0) * (1.0 - amplitude_decay * t) * np.cos(2.0 * np.pi * (10.0 * t - 0.96)) \
        + 0.2 * np.sin(2.0 * np.pi * 37.0 * t) + 0.01 * rng.normal(size=n)
    return t, x


def test_running_envelope_bounds_the_signal_locally():
    t, x = signals()
    at = np.arange(1.0, 5.0, 0.05)
    up, lo = running_envelope(t, x, speed(t), at), running_envelope(t, x, speed(t), at, lower=True)
    for a, u, l in zip(at, up, lo):
        inner = x[np.abs(t - a) < 0.05 - 1e-9]                 # half a revolution either side,
        outer = x[np.abs(t - a) <= 0.05 + 1e-9]                # with or without its end samples
        assert inner.max() <= u <= outer.max() and outer.min() <= l <= inner.min()


def test_envelope_measure_is_bounded_by_the_signal_difference():
    t, x = signals()
    rng = np.random.default_rng(3)
    for scale in (1e-4, 1e-2):
        y = x + scale * rng.normal(size=x.size)
        ref = {n: x for n in ("force_LF", "disp_z")}
        test = {n: y for n in ("force_LF", "disp_z")}
        err = envelope_deviations(test, ref, RATE, speed, signals=("force_LF", "disp_z"))
        span = np.max(np.abs(running_envelope(t, x, speed(t), np.arange(1.0, t[-1] - 0.5, 0.02)) - x[0]))
        bound = np.max(np.abs(y - x)) / span
        assert 0.0 < err["force_LF"][0] <= bound + 1e-15


def test_contour_measure_can_jump_where_the_envelope_does_not():
    # a peak just before each segment boundary (phase 0.96) and a falling amplitude (after
    # a rise from the static value 0): a segment's largest sample is either the flank at
    # its start or the peak at its end. Where the two are nearly equal a change of 1e-4 of
    # the decay rate switches the anchor, and the contour moves by part of the flank's drop
    t = np.arange(6000) / RATE

    def x(decay):
        return np.minimum(t, 1.0) * np.maximum(1.0 - decay * t, 0.05) * np.cos(2.0 * np.pi * (10.0 * t - 0.96))

    ref, test = {"disp_z": x(0.1525)}, {"disp_z": x(0.1526)}
    difference = np.max(np.abs(test["disp_z"] - ref["disp_z"]))       # 6e-4 of the unit amplitude
    env = envelope_deviations(test, ref, RATE, speed, signals=("disp_z",))["disp_z"][0]
    con = envelope_deviations(test, ref, RATE, speed, measure="contour", signals=("disp_z",))["disp_z"][0]
    assert env <= 1.2 * difference
    assert con > 10.0 * env
