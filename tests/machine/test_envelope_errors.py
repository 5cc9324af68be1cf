"""E_D, E_F, E_M (Eq. 23-25) and the per-channel contour errors, on hand-made contours."""
import json
import math
from dataclasses import replace

import numpy as np
import pytest

from washlab.machine.validation.contour import Contour
from washlab.machine.validation.envelope import (
    ChannelContours, channel_contours, channel_error, envelope_errors, load_validation_settings,
    plot_contours, save_envelope_errors, speed_branches)
from washlab.machine.errors import MachineInputError

DISP = ("disp_x", "disp_y", "disp_z")
FORCE = ("force_LF", "force_LB", "force_RF", "force_RB")


def _c(t, values, omega=None, lower=False):
    t = np.asarray(t, float)
    values = np.broadcast_to(np.asarray(values, float), t.shape).copy()
    omega = np.full(t.shape, 50.0) if omega is None else np.asarray(omega, float)
    return Contour(t, values, np.arange(t.size), omega, lower, 1, 1, True)


def _chan(name, t, up, lo, omega=None):
    return ChannelContours(name, _c(t, up, omega), _c(t, lo, omega, lower=True))


def _runs(offsets_up, offsets_lo, t_sim=None, t_meas=None):
    """Measured contours +-A (A = 2 mm or 100 N); simulated ones shifted by given offsets."""
    t_sim = np.linspace(0.0, 10.0, 301) if t_sim is None else t_sim
    t_meas = np.linspace(0.0, 10.0, 457) if t_meas is None else t_meas
    sim, meas = {}, {}
    for name in DISP + FORCE:
        a = 2e-3 if name in DISP else 100.0
        meas[name] = _chan(name, t_meas, a, -a)
        sim[name] = _chan(name, t_sim, a + offsets_up.get(name, 0.0), -a + offsets_lo.get(name, 0.0))
    return sim, meas


def test_k_d_is_read_in_si_from_the_data_file():
    s = load_validation_settings()
    assert s.k_d == pytest.approx(1e-4)          # 0.1 mm/N
    assert s.displacement_channels == DISP and s.force_channels == FORCE


def test_constant_offsets_give_known_errors():
    s = load_validation_settings()
    sim, meas = _runs({c: 1e-3 for c in DISP} | {c: 10.0 for c in FORCE},
                      {c: -10.0 for c in FORCE})
    e = envelope_errors(sim, meas, settings=s)
    # "sum over 3 channels and over both contours": 3 x 1 mm; 4 x (10 + 10) N
    assert e.E_D == pytest.approx(3e-3, rel=1e-9)
    assert e.E_F == pytest.approx(80.0, rel=1e-9)
    assert e.E_M == pytest.approx(3e-3 + 1e-4 * 80.0, rel=1e-9)
    assert e.channels["disp_y"].rms_upper == pytest.approx(1e-3)
    assert e.channels["disp_y"].rms_lower == pytest.approx(0.0, abs=1e-15)
    # the same differences combined as the printed Eq. 24-25 (root of the mean square)
    r = envelope_errors(sim, meas, settings=replace(s, combine="rms"))
    assert r.E_D == pytest.approx(math.sqrt(3 * 1e-6 / 6), rel=1e-9)
    assert r.E_F == pytest.approx(10.0, rel=1e-9)


def test_the_papers_figures_with_the_corrected_eq23():
    # Section 4.3: E_D = 2.7 mm and E_F = 39 N give E_M = 6.6 only as E_D + k_d E_F
    sim, meas = _runs({"disp_x": 2.7e-3, "force_LF": 39.0}, {})
    e = envelope_errors(sim, meas)
    assert e.E_D == pytest.approx(2.7e-3) and e.E_F == pytest.approx(39.0)
    assert e.to_dict()["E_M_mm"] == pytest.approx(6.6)


def test_linear_difference_on_different_time_grids_and_the_common_span():
    # meas upper 1 + 0.1 t on [2, 12], sim upper 1 + 0.2 t on [0, 10], sampled on other
    # grids: the common span is [2, 10] and the RMS of 0.1 t there is
    # 0.1 sqrt((10^3 - 2^3) / (3 (10 - 2)))
    ts, tm = np.linspace(0.0, 10.0, 37), np.linspace(2.0, 12.0, 101)
    sim = _chan("disp_x", ts, 1 + 0.2 * ts, -1.0)
    meas = _chan("disp_x", tm, 1 + 0.1 * tm, -1.0)
    ce = channel_error(sim, meas, abscissa="time", grid_points=20001)
    assert ce.span == pytest.approx((2.0, 10.0))
    assert ce.rms_upper == pytest.approx(0.1 * math.sqrt(992 / 24), rel=1e-4)
    assert ce.rms_lower == pytest.approx(0.0, abs=1e-14)
    # peak-to-peak: the largest upper - lower over the span, at t = 10
    assert ce.peak_to_peak_sim == pytest.approx(4.0)
    assert ce.peak_to_peak_meas == pytest.approx(3.0)
    assert ce.peak_to_peak_relative == pytest.approx(1 / 3)


def test_peak_to_peak_error_of_25_percent():
    t = np.linspace(0.0, 5.0, 50)
    ce = channel_error(_chan("disp_x", t, 2.5e-3, -2.5e-3), _chan("disp_x", t, 2e-3, -2e-3))
    assert ce.peak_to_peak_error == pytest.approx(1e-3)
    assert ce.peak_to_peak_relative == pytest.approx(0.25)


def _up_down(t, shift=0.0):
    """A run-up to 600 rpm in 10 s and a run-down in 10 s, `shift` s late."""
    tt = np.clip(t - shift, 0.0, 20.0)
    return np.where(tt < 10.0, 6.2832 * tt, 6.2832 * (20.0 - tt))   # rad/s


def test_speed_abscissa_ignores_a_time_shift_and_keeps_branches_apart():
    t = np.linspace(0.0, 21.0, 2101)
    w_meas, w_sim = _up_down(t), _up_down(t, shift=0.7)
    # the amplitude is a function of speed; on the run-down the simulation is 2 mm high
    amp = lambda w: 1e-3 + 1e-5 * w
    down_sim = np.gradient(w_sim) < 0
    meas = ChannelContours("disp_z", _c(t, amp(w_meas), w_meas), _c(t, -amp(w_meas), w_meas, True))
    sim = ChannelContours("disp_z", _c(t, amp(w_sim) + 2e-3 * down_sim, w_sim),
                          _c(t, -amp(w_sim), w_sim, True))
    on_speed = channel_error(sim, meas, abscissa="speed", grid_points=4000, speed_hysteresis=2.0)
    # the two branches cover the same speeds: the RMS over speed is 2 mm / sqrt(2)
    assert on_speed.rms_upper == pytest.approx(2e-3 / math.sqrt(2), rel=0.02)
    assert on_speed.rms_lower == pytest.approx(0.0, abs=1e-6)
    on_time = channel_error(sim, meas, abscissa="time")
    assert on_time.rms_lower > 1e-5              # the shift shows on the time abscissa
    assert [d for d, _, _ in speed_branches(meas.upper, 2.0)] == [1, -1]


def test_speed_profiles_of_different_shape_are_refused():
    t = np.linspace(0.0, 20.0, 400)
    ramp = 6.0 * t
    meas = ChannelContours("disp_x", _c(t, 1.0, _up_down(t)), _c(t, -1.0, _up_down(t), True))
    sim = ChannelContours("disp_x", _c(t, 1.0, ramp), _c(t, -1.0, ramp, True))
    with pytest.raises(MachineInputError, match="speed profiles differ"):
        channel_error(sim, meas, abscissa="speed")


def test_missing_channel_and_disjoint_runs_are_refused():
    sim, meas = _runs({}, {})
    del sim["force_RB"]
    with pytest.raises(MachineInputError, match="simulated run lacks the channel.*force_RB"):
        envelope_errors(sim, meas)
    a = _chan("disp_x", np.linspace(0, 1, 10), 1.0, -1.0)
    b = _chan("disp_x", np.linspace(2, 3, 10), 1.0, -1.0)
    with pytest.raises(MachineInputError, match="share no time span"):
        channel_error(a, b)


def test_contours_of_signals_carry_an_amplitude_error_through():
    # measured x = A(t) sin, simulated 1.1 A(t) sin on the same ramp: upper and lower
    # errors are each 0.1 RMS(A) over the span
    fs = 2000.0
    t = np.arange(0.0, 6.0, 1.0 / fs)
    w = 2 * np.pi * (3.0 + 2.0 * t)
    amp = 1e-3 * (1 + 0.3 * np.sin(0.8 * t))
    x = amp * np.sin(2 * np.pi * (3.0 * t + t ** 2))
    s = load_validation_settings()
    meas = channel_contours("disp_y", t, x, w, settings=s)
    sim = channel_contours("disp_y", t, 1.1 * x, w, settings=s)
    ce = channel_error(sim, meas, grid_points=s.grid_points)
    lo, hi = ce.span
    m = (t >= lo) & (t <= hi)
    want = 0.1 * np.sqrt(np.mean(amp[m] ** 2))
    assert ce.rms_upper == pytest.approx(want, rel=0.05)
    assert ce.rms_lower == pytest.approx(want, rel=0.05)


def test_saved_errors_are_valid_json(tmp_path):
    sim, meas = _runs({"disp_x": 1e-3}, {})
    meas["disp_z"] = _chan("disp_z", np.linspace(0, 10, 40), 0.0, 0.0)   # p2p 0: relative is nan
    e = envelope_errors(sim, meas)
    path = save_envelope_errors(e, tmp_path / "validation" / "errors.json", {"variant": "paper"})
    doc = json.loads(path.read_text(), parse_constant=lambda c: pytest.fail(f"{c} in JSON"))
    assert doc["E_D"] == pytest.approx(e.E_D) and doc["variant"] == "paper"
    assert doc["channels"]["disp_z"]["peak_to_peak_relative"] is None
    assert [p.name for p in path.parent.iterdir()] == ["errors.json"]


def test_plot_contours_writes_a_png(tmp_path):
    t = np.linspace(0.0, 10.0, 200)
    w = 60.0 * t
    pairs = {c: (_chan(c, t, 2e-3 + 1e-4 * t, -2e-3, w), _chan(c, t, 2e-3, -2e-3, w)) for c in DISP}
    path = plot_contours(pairs, tmp_path / "fig22.png", title="P_TC", scale=1e3, unit="mm")
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    width, height = int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")
    assert width == 770 and height > 3 * 200        # 7 in at 110 dpi; three panels
    with pytest.raises(MachineInputError):
        plot_contours({}, tmp_path / "empty.png")


def test_bad_settings_file_is_named(tmp_path):
    bad = tmp_path / "validation.toml"
    text = load_validation_settings().source
    bad.write_text(open(text).read().replace('combine = "sum"', 'combine = "median"'))
    with pytest.raises(MachineInputError, match=f"{bad}.*combine 'median'"):
        load_validation_settings(bad)


from hypothesis import given, settings, strategies as st  # noqa: E402


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**31 - 1), st.sampled_from(["time", "speed"]))
def test_errors_vanish_for_identical_runs_and_are_symmetric(seed, abscissa):
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 20.0, 300)
    w = np.where(t < 10, 8.0 * t, 8.0 * (20 - t)) + 5.0
    a = ChannelContours("disp_x", _c(t, 1 + rng.random(t.size), w), _c(t, -1 - rng.random(t.size), w, True))
    b = ChannelContours("disp_x", _c(t, 1 + rng.random(t.size), w), _c(t, -1 - rng.random(t.size), w, True))
    same = channel_error(a, a, abscissa=abscissa)
    assert same.rms_upper == 0 and same.rms_lower == 0 and same.peak_to_peak_error == 0
    ab, ba = channel_error(a, b, abscissa=abscissa), channel_error(b, a, abscissa=abscissa)
    assert ab.rms_upper == pytest.approx(ba.rms_upper) and ab.rms_lower == pytest.approx(ba.rms_lower)
    assert ab.peak_to_peak_error == pytest.approx(-ba.peak_to_peak_error)
    assert ab.rms_upper > 0
