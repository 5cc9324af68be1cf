"""Period averaging on synthetic recordings whose steady cycle is known exactly.

The specimen law is a spring, a dashpot and a tanh-smoothed friction force (a hysteresis
loop). Recordings carry what real rigs do: a tapered ramp-in and ramp-out, a quiet lead-in
and tail, an offset and drift on both channels, noise, a period that is not a whole number
of samples and a declared frequency that is off by about 1 %.
"""
from __future__ import annotations

import numpy as np
import pytest

from washlab.rigs.signals.averaging import MIN_PERIODS, average_recording
from washlab.rigs.errors import RecordingError
from washlab.rigs.recording import Recording, Signal
from washlab.rigs.signals.steady import AMPLITUDE_TOL, longest_run

K, C, F0 = 2900.0, 40.0, 25.0          # N/m, N s/m, N: strut-like magnitudes
PHI = 0.7                              # phase of the excitation at t = 0, rad


def force_law(x, v, v0):
    return K * x + C * v + F0 * np.tanh(v / v0)


def envelope(t, t_on, t_in, t_steady, t_out, shape):
    u = np.clip((t - t_on) / t_in, 0, 1)
    d = np.clip((t - t_on - t_in - t_steady) / t_out, 0, 1)
    if shape == "cosine":
        return 0.25 * (1 - np.cos(np.pi * u)) * (1 + np.cos(np.pi * d)), \
            0.5 * np.pi * (np.sin(np.pi * u) / t_in * (1 + np.cos(np.pi * d))
                           - (1 - np.cos(np.pi * u)) * np.sin(np.pi * d) / t_out) / 2
    rising = (u > 0) & (u < 1)
    falling = (d > 0) & (d < 1)
    return u * (1 - d), (np.where(rising, 1 / t_in, 0) * (1 - d)
                         - u * np.where(falling, 1 / t_out, 0))


def synthetic(rate=10_000.0, f=12.3456, declared=12.2, amp=0.01, t_on=0.3, t_in=1.0,
              t_steady=3.0, t_out=1.0, t_after=0.4, shape="cosine", noise_x=2e-5,
              noise_f=2.0, x_off=0.002, f_off=150.0, drift_x=1e-4, drift_f=5.0,
              sharpness=0.05, rig="strut", seed=0, name="synthetic"):
    """A recording and its truth: `sharpness` is the friction's v0 over the peak velocity."""
    rng = np.random.default_rng(seed)
    total = t_on + t_in + t_steady + t_out + t_after
    t = np.arange(int(total * rate)) / rate
    env, denv = envelope(t, t_on, t_in, t_steady, t_out, shape)
    w = 2 * np.pi * f
    v0 = sharpness * amp * w
    x = amp * env * np.sin(w * t + PHI)
    v = amp * (env * w * np.cos(w * t + PHI) + denv * np.sin(w * t + PHI))
    disp = x + x_off + drift_x * (t / total) ** 2 + rng.normal(0, noise_x, t.size)
    force = force_law(x, v, v0) + f_off + drift_f * t / total + rng.normal(0, noise_f, t.size)
    names = ("angle", "torque") if rig == "bushing" else ("displacement", "force")
    units = ("rad", "N m") if rig == "bushing" else ("m", "N")
    conditions = {} if declared is None else {"excitation_frequency": declared}
    rec = Recording(rig, {names[0]: Signal(names[0], disp, rate, units[0]),
                          names[1]: Signal(names[1], force, rate, units[1])},
                    conditions, {"source_file": "raw.tdms"}, name)
    plateau = (t_on + t_in, t_on + t_in + t_steady)
    return rec, dict(f=f, amp=amp, v0=v0, plateau=plateau, total=total, env=(t, env),
                     x_off=x_off, f_off=f_off, drift_x=drift_x, drift_f=drift_f)


def plateau_periods(truth) -> int:
    """Complete periods (upward crossing to upward crossing) inside the plateau."""
    f, (a, b) = truth["f"], truth["plateau"]
    t_ref = -PHI / (2 * np.pi * f)
    return int(np.floor((b - t_ref) * f + 1e-9) - np.ceil((a - t_ref) * f - 1e-9))


def cycle_errors(cycle, truth):
    """Max errors of the averaged cycle against the true steady cycle, relative."""
    p, amp, f = cycle.phase, truth["amp"], truth["f"]
    x = amp * np.sin(2 * np.pi * p)
    force = force_law(x, amp * 2 * np.pi * f * np.cos(2 * np.pi * p), truth["v0"])
    ex = np.max(np.abs(cycle.displacement - cycle.displacement.mean() - x)) / amp
    ef = np.max(np.abs(cycle.force - cycle.force.mean() - (force - force.mean()))) / np.ptp(force)
    return ex, ef


# tol_n: the period that straddles a ramp's end counts when it differs from the steady
# ones by less than the noise can tell: at 25.7 samples a period with 0.2 % noise a period
# half in a cosine ramp (0.5 % low in that half); a period a third into a 55-period linear
# ramp (0.1 % low). Then one period per end.
@pytest.mark.parametrize("rate, f, declared, sharpness, shape, tol_f, tol_n", [
    (10_000.0, 12.3456, 12.2, 0.05, "cosine", 0.015, 1),   # 810.0 samples a period, sharp loop
    (10_000.0, 55.55, 56.1, 0.05, "linear", 0.015, 2),      # 180.02 samples a period
    (1_000.0, 12.3456, 12.47, 0.5, "cosine", 0.015, 1),     # 81.0 samples a period
    (200.0, 7.77, 7.7, 0.5, "cosine", 0.03, 2),             # 25.7 samples a period
])
def test_averaged_cycle_matches_the_known_steady_cycle(rate, f, declared, sharpness, shape,
                                                       tol_f, tol_n):
    rec, truth = synthetic(rate=rate, f=f, declared=declared, sharpness=sharpness, shape=shape)
    cycle = average_recording(rec, n_phase=256).cycle
    # the declared frequency is ~1 % off; the refined one must be within 2e-5
    assert abs(declared / f - 1) > 0.005
    assert abs(cycle.frequency / f - 1) < 2e-5
    # the window lies in the plateau, give or take half a period of the taper's end ...
    a, b = truth["plateau"]
    start, stop = cycle.provenance["window_start"], cycle.provenance["window_stop"]
    assert a - 0.5 / f < start and stop < b + 0.5 / f, (start, stop)
    # ... and holds all of it, right within one period (see tol_n)
    assert abs(cycle.n_periods - plateau_periods(truth)) <= tol_n
    ex, ef = cycle_errors(cycle, truth)
    assert ex < 0.003, ex              # noise 0.2 % of the amplitude per sample
    assert ef < tol_f, ef              # noise 1.5 % of the force range per sample
    # the offsets stay (preload, mid position); only the drift about them is removed
    mid = (start + stop) / 2 / truth["total"]
    assert abs(cycle.force.mean() - (truth["f_off"] + truth["drift_f"] * mid)) < 0.3
    mean_sq = (stop ** 3 - start ** 3) / (3 * (stop - start)) / truth["total"] ** 2
    expected_x = truth["x_off"] + truth["drift_x"] * mean_sq
    assert abs(cycle.displacement.mean() - expected_x) < 1e-6
    assert cycle.amplitude == pytest.approx(truth["amp"], rel=0.003)
    assert np.allclose(cycle.time, cycle.phase / cycle.frequency)
    # the spread is the per-sample noise (2 N), not the drift (5 N over the recording)
    assert np.median(cycle.force_std) == pytest.approx(2.0, rel=0.15)
    assert cycle.provenance["drift"]["force"]["removed_peak_to_peak"] > 1.0


def test_without_drift_removal_the_drift_shows_in_the_spread():
    rec, _ = synthetic(drift_f=40.0, noise_f=0.5)
    with_removal = average_recording(rec).cycle
    without = average_recording(rec, drift_order=0).cycle
    assert np.median(with_removal.force_std) < 0.7
    assert np.median(without.force_std) > 3.0


def test_settling_of_the_force_after_the_ramp_is_skipped():
    rec, truth = synthetic(f=20.0, declared=20.2, noise_f=0.5)
    t = rec["force"].time
    settle_start, tau = truth["plateau"][0], 0.3
    factor = 1 + 0.2 * np.exp(-np.clip(t - settle_start, 0, None) / tau)
    mean = 150.0
    rec["force"].values = (rec["force"].values - mean) * factor + mean
    cycle = average_recording(rec).cycle
    start = cycle.provenance["window_start"]
    # the force amplitude is within 0.5 % of its final value only after tau ln(40)
    assert start > settle_start + tau * np.log(0.2 / 0.005) - 0.1
    _, ef = cycle_errors(cycle, truth)
    assert ef < 0.01


def test_glitches_are_left_out_of_the_average():
    rec, truth = synthetic(noise_f=0.5)
    clean = average_recording(rec).cycle
    rng = np.random.default_rng(9)
    spikes = rng.choice(np.arange(15_000, 40_000), 6, replace=False)   # in the steady part
    rec["force"].values[spikes] += 400.0                              # 800 noise sigmas
    glitched = average_recording(rec).cycle
    assert glitched.n_periods == clean.n_periods
    # single-sample spikes are found and repaired before averaging (rigs/signals/glitches.py)
    assert glitched.provenance["glitches"]["force"]["spikes"] == 6
    assert clean.provenance["glitches"]["force"]["spikes"] == 0
    assert np.max(np.abs(glitched.force - clean.force)) < 0.3
    # without the repair, the robust average at each phase point leaves them out
    guarded = average_recording(rec, repair_glitches=False).cycle
    assert guarded.provenance["outliers"]["force"] >= 6
    assert clean.provenance["outliers"]["force"] == 0
    assert np.max(np.abs(guarded.force - clean.force)) < 0.3          # 400 N / 37 unguarded
    assert guarded.force_std.max() < 2 * clean.force_std.max()
    kept = average_recording(rec, outlier_sigmas=None, repair_glitches=False).cycle
    assert np.max(np.abs(kept.force - clean.force)) > 5.0


def test_a_warming_damper_is_averaged_only_within_the_amplitude_band():
    # friction falls 0.3 % a period over the whole test (a damper warming up)
    rec, truth = synthetic(f=10.0, declared=10.0, t_steady=3.0, noise_f=0.3)
    t = rec["force"].time
    scale = 1 - 0.003 * 10.0 * np.clip(t - truth["plateau"][0], 0, None)
    rec["force"].values = (rec["force"].values - 150.0) * scale + 150.0
    win = average_recording(rec).window
    half = win.tolerances["force amplitude"]           # AMPLITUDE_TOL, or wider if noisy
    assert AMPLITUDE_TOL <= half < 1.2 * AMPLITUDE_TOL
    inside = (t >= win.start) & (t <= win.stop)
    span = np.log(scale[inside].max() / scale[inside].min())
    assert span <= 2 * half + 2 * 0.003                # the band, + half a period each end
    assert win.n_periods >= 2 * half / 0.003 - 1       # and not much less than it allows


def test_a_frequency_ramp_of_the_drive_is_skipped():
    rate, f, amp = 5_000.0, 15.0, 0.005
    t = np.arange(int(6.0 * rate)) / rate
    # the frequency converter runs up from 5 to 15 Hz in 2 s at full stroke
    inst = np.where(t < 2.0, 5.0 + 5.0 * t, 15.0)
    phase = 2 * np.pi * np.cumsum(inst) / rate
    x = amp * np.sin(phase)
    rng = np.random.default_rng(1)
    rec = Recording("strut", {
        "displacement": Signal("displacement", x + rng.normal(0, 1e-5, t.size), rate, "m"),
        "force": Signal("force", 3000 * x + rng.normal(0, 0.5, t.size), rate, "N")},
        {"excitation_frequency": 15.0}, {}, "run-up")
    cycle = average_recording(rec).cycle
    assert cycle.provenance["window_start"] > 1.95
    assert abs(cycle.frequency - 15.0) < 1e-4
    assert abs(cycle.n_periods - 60) <= 1


def test_bushing_sweep_without_declared_frequency():
    rate, f = 200.0, 0.0517                          # a slow static sweep, 3868.5 samples a period
    t = np.arange(int(8 / f * rate)) / rate
    # triangular angle sweep of +-2 deg, torque of a stiff bushing with a little hysteresis
    tri = 2 / np.pi * np.arcsin(np.sin(2 * np.pi * f * t))
    angle = np.radians(2.0) * tri
    rng = np.random.default_rng(2)
    stiffness = np.degrees(28.0)                     # 28 N m/deg (Table 7, lower bushing)
    torque = stiffness * angle + 0.05 * np.sign(np.cos(2 * np.pi * f * t)) \
        + rng.normal(0, 0.01, t.size)
    rec = Recording("bushing", {"angle": Signal("angle", angle, rate, "rad"),
                                "torque": Signal("torque", torque, rate, "N m")},
                    {"bushing_type": "lower", "bushing_axis": "x'"}, {}, "bushing-lower-x")
    cycle = average_recording(rec).cycle
    assert cycle.provenance["declared_frequency"] is None
    assert abs(cycle.frequency / f - 1) < 1e-4
    assert cycle.n_periods == 7          # 7.9999 periods recorded
    assert cycle.amplitude == pytest.approx(np.radians(2.0), rel=2e-3)
    expected = np.radians(2.0) * 2 / np.pi * np.arcsin(np.sin(2 * np.pi * cycle.phase))
    assert np.max(np.abs(cycle.displacement - expected)) < 0.01 * np.radians(2.0)
    # the static stiffness is the slope of torque over angle
    slope = np.polyfit(cycle.displacement, cycle.force, 1)[0]
    assert slope == pytest.approx(stiffness, rel=0.01)


def test_all_ramp_is_refused_naming_the_file():
    rec, _ = synthetic(t_in=2.5, t_steady=0.0, t_out=2.5, shape="linear")
    with pytest.raises(RecordingError, match=r"ramps\.mcap.*fewer than the minimum") as info:
        average_recording(rec, source="recordings/ramps.mcap")
    assert "steady" in str(info.value)


def test_too_few_steady_periods_is_refused_and_the_minimum_is_overridable():
    # ~2 periods: fewer than the default minimum of 3 (it was 5, with a ~4-period plateau)
    rec, truth = synthetic(t_steady=2.3 / 12.3456, t_in=0.3, t_out=0.3)
    assert plateau_periods(truth) < MIN_PERIODS
    with pytest.raises(RecordingError, match=r"short\.mcap: only \d complete steady period"):
        average_recording(rec, source="short.mcap")
    cycle = average_recording(rec, source="short.mcap", min_periods=1).cycle
    assert abs(cycle.n_periods - plateau_periods(truth)) <= 1


def test_noise_without_excitation_is_refused():
    rng = np.random.default_rng(4)
    rec = Recording("foot", {"displacement": Signal("displacement", rng.normal(0, 1e-6, 20000),
                                                    1e4, "m"),
                             "force": Signal("force", rng.normal(180, 1, 20000), 1e4, "N")},
                    {"excitation_frequency": 50.0}, {}, "idle")
    with pytest.raises(RecordingError, match=r"idle\.mcap: no periodic excitation found"):
        average_recording(rec, source="idle.mcap")


def test_a_declared_frequency_far_from_the_data_is_refused():
    rec, _ = synthetic(declared=2 * 12.3456)
    with pytest.raises(RecordingError, match="within 10% of the declared"):
        average_recording(rec, source="wrong.mcap")


def test_missing_signal_and_wrong_rig_are_refused():
    rec, _ = synthetic()
    del rec.signals["force"]
    with pytest.raises(RecordingError, match="channel 'force'.*needs signal 'force'"):
        average_recording(rec, source="x.mcap")
    machine = Recording("machine", {}, {}, {}, "m")
    with pytest.raises(RecordingError, match="not a periodically excited component rig"):
        average_recording(machine, source="m.mcap")


def test_force_on_its_own_time_base_is_resampled():
    rec, truth = synthetic(rate=5_000.0, noise_f=0.5)
    force = rec["force"]
    # the force channel at half the rate, starting half a sample later
    t_half = force.time[1::2] + 0.5 / 5_000.0
    values = np.interp(t_half, force.time, force.values)
    rec.signals["force"] = Signal("force", values, 2_500.0, "N", t0=float(t_half[0]))
    cycle = average_recording(rec).cycle
    _, ef = cycle_errors(cycle, truth)
    assert ef < 0.015


def test_longest_run_finds_the_longest_stretch_inside_the_band():
    s = np.array([0, 0, 5, 5.1, 5.05, 4.98, 5.02, 9, 9.01, 9.0, 8.99])
    valid = np.ones(s.size, dtype=bool)
    assert longest_run([s], [0.2], valid) == (2, 7)
    valid[4] = False
    assert longest_run([s], [0.2], valid) == (7, 11)
