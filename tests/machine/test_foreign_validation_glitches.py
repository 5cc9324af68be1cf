"""Single-sample glitches in a measured machine-rig channel (machine/validation/glitches.py)
and their effect on the measured contours (machine/validation.measured)."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from washlab.machine.solve.scenarios import load_scenario
from washlab.machine.validation.compare import measured
from washlab.machine.validation.glitches import remove_glitches
from washlab.rigs.archive.write import write_recording
from washlab.rigs.recording import Recording, Signal

ROOT = Path(__file__).resolve().parents[2]
CHANNELS = ("disp_x", "disp_y", "disp_z", "force_LF", "force_LB", "force_RF", "force_RB")


def _response(rate=2048.0, seconds=3.0, spikes=None):
    """A machine-rig archive's worth of signals following validation_short's first seconds:
    each channel a once-per-revolution response growing with speed, forces on their static
    load, sensor noise quantised as by a 16-bit DAQ; spikes {channel: (time s, size SI)}."""
    sc = load_scenario(ROOT / "data" / "scenarios" / "validation_short.toml")
    t = np.arange(int(seconds * rate)) / rate
    phi, w = sc.angle(t), sc.speed(t)
    rng = np.random.default_rng(5)
    sig = {}
    for k, c in enumerate(CHANNELS):
        force = c.startswith("force")
        amp, static, noise, lsb = (60.0, 190.0, 0.3, 0.0305) if force else (2e-3, 0.0, 1e-5, 6e-6)
        x = static + amp * (w / w.max()) ** 2 * np.sin(phi + k) + noise * rng.normal(size=t.size)
        x = np.round(x / lsb) * lsb
        for ch, (when, size) in (spikes or {}).items():
            if ch == c:
                x[int(round(when * rate))] += size
        sig[c] = Signal(c, x, rate, "N" if force else "m")
    pitch = phi * 24 / (2 * np.pi)
    sig["tacho"] = Signal("tacho", np.where(pitch % 1.0 < 0.5, 24.0, 0.0), rate, "V")
    cond = {**sc.conditions(), "tacho_pulses_per_rev": 24}
    return Recording("machine", sig, cond, {}, "glitchy")


def test_a_spike_is_found_and_replaced_noise_and_steps_are_not():
    rng = np.random.default_rng(1)
    t = np.arange(20_000) / 5000.0
    x = 200.0 + 50 * np.sin(2 * np.pi * 9.0 * t) + 0.3 * rng.normal(size=t.size)
    x = np.round(x / 0.0305) * 0.0305
    x[12_345] += 4000.0
    x[15_000:15_002] -= 800.0                      # a two-sample dropout
    x[17_000:] += 30.0                             # the cell's zero jumps and stays
    clean, where = remove_glitches(x)
    assert list(where) == [12_345, 15_000, 15_001]
    assert abs(clean[12_345] - (200.0 + 50 * np.sin(2 * np.pi * 9.0 * t[12_345]))) < 3.0
    keep = np.setdiff1d(np.arange(x.size), where)
    assert np.array_equal(clean[keep], x[keep])   # nothing else touched: noise, the step
    # a noise-free channel (a simulation) has nothing taken out
    assert remove_glitches(200.0 + 50 * np.sin(2 * np.pi * 9.0 * t))[1].size == 0


def test_one_spike_does_not_become_a_contour_point(tmp_path):
    """Before, a single 4 kN sample on one foot was that revolution's upper contour point
    (on a foreign 13 s run it raised E_F from 5 N to 364 N)."""
    clean = write_recording(_response(), tmp_path / "clean.mcap")
    spiky = write_recording(_response(spikes={"force_LB": (2.3, 4000.0), "disp_z": (1.7, -0.01)}),
                            tmp_path / "spiky.mcap")
    rec_c, meas_c = measured(str(clean))
    rec_s, meas_s = measured(str(spiky))
    for c in ("force_LB", "disp_z"):
        a, b = meas_c[c], meas_s[c]
        for side in ("upper", "lower"):
            ca, cb = getattr(a, side), getattr(b, side)
            grid = np.linspace(max(ca.t[0], cb.t[0]), min(ca.t[-1], cb.t[-1]), 500)
            scale = np.ptp(ca.values)
            assert np.max(np.abs(cb.at(grid) - ca.at(grid))) < 0.02 * scale, (c, side)
    assert rec_c.metadata["glitches"] == {}
    assert rec_s.metadata["glitches"] == {"disp_z": [pytest.approx(1.7, abs=1e-3)],
                                          "force_LB": [pytest.approx(2.3, abs=1e-3)]}
