"""Sensor chains and the tachometer pulse train."""
import tomllib
from pathlib import Path

import numpy as np
import pytest

from washlab.rigs.archive.read import read_recording
from washlab.rigs.canonical import RIGS
from washlab.rigs.ingest.stage import run_ingest
from washlab.rigs.signals.tacho import pulse_times, speed_from_pulses
from washlab.rigs.virtual.benches import GROUP, SENSORS, run_machine
from washlab.rigs.virtual.sensors import RATES, Sensor, Tachometer
from washlab.rigs.virtual.writers import write_tdms


def test_laser_resolution_and_adc_steps():
    # a 1 um laser read by a 24-bit channel: samples sit on the 1 um grid (in mm)
    laser = Sensor("L", "mm", full_scale=5e-3, adc_bits=24, resolution=1e-6)
    true = np.linspace(0.2e-3, 0.4e-3, 1001)
    raw, _ = laser.measure(true, 10_000.0, np.random.default_rng(0))
    steps_um = raw * 1e3
    np.testing.assert_allclose(steps_um, np.round(steps_um), atol=1e-3)
    assert np.max(np.abs(raw * 1e-3 - true)) <= 0.5e-6 + 1e-9
    # a 12-bit ADC on +-10 N: steps of 20/4096 N, clipped at full scale
    cell = Sensor("F", "N", full_scale=10.0, adc_bits=12)
    raw, _ = cell.measure(np.array([-50.0, 0.3, 50.0]), 1.0, np.random.default_rng(0))
    lsb = 20.0 / 4096
    np.testing.assert_allclose(raw / lsb, np.round(raw / lsb), atol=1e-9)
    assert raw[0] == pytest.approx(-10.0) and raw[2] == pytest.approx(10.0)


def test_noise_offset_and_drift_are_as_drawn():
    s = Sensor("F", "N", full_scale=1000.0, adc_bits=24, noise=0.5, offset=2.0, drift=0.1)
    rate = 1000.0
    true = np.zeros(20_000)
    raw, drawn = s.measure(true, rate, np.random.default_rng(3))
    assert abs(drawn["offset"]) <= 2.0 and abs(drawn["drift"]) <= 0.1
    t = np.arange(true.size) / rate
    slope, intercept = np.polyfit(t, raw, 1)
    assert slope == pytest.approx(drawn["drift"], abs=0.005)
    assert intercept == pytest.approx(drawn["offset"], abs=0.05)
    resid = raw - (slope * t + intercept)
    assert np.std(resid) == pytest.approx(0.5, rel=0.05)


def test_rates_of_section_4_1():
    assert RATES["foot"] == 10_000.0         # Sec. 4.1: 10 kHz
    assert RATES["strut"] >= 20 * 30.0       # >= 20 samples per period at 30 Hz


def test_tachometer_pulses_give_the_drum_speed():
    rate = 20_000.0
    t = np.arange(int(2.0 * rate)) / rate
    omega = 2 * np.pi * (300.0 + 200.0 * t) / 60.0      # ramp 300 -> 700 rpm
    angle = np.cumsum(omega) / rate
    tacho = Tachometer(pulses_per_rev=24)
    volts, drawn = tacho.measure(angle, rate, np.random.default_rng(5))
    assert len(drawn["tooth_angles"]) == 24
    assert volts.min() < 0.5 and volts.max() > 4.5
    times = pulse_times(volts, rate)
    rev = angle[-1] / (2 * np.pi)
    assert abs(times.size - 24 * rev) <= 2
    tc, w = speed_from_pulses(times, pulses_per_rev=24)
    expected = np.interp(tc, t, omega)
    assert np.max(np.abs(w - expected) / expected) < 2e-3


def test_tachometer_refuses_more_than_24_pulses():
    with pytest.raises(ValueError, match="24"):
        Tachometer(pulses_per_rev=30)


def test_every_sensor_chain_writes_what_its_channel_map_reads():
    maps = Path(__file__).resolve().parents[3] / "data" / "maps"
    tacho = Tachometer()
    for rig, chains in SENSORS.items():
        cmap = tomllib.loads((maps / f"{rig}.toml").read_text())
        expected = set(cmap["signals"]) - ({"tacho"} if rig == "machine" else set())
        assert set(chains) == expected, rig
        for signal, sensor in chains.items():
            assert sensor.channel == cmap["signals"][signal]["channel"]
            assert sensor.unit == cmap["signals"][signal]["unit"]
        assert set(RIGS[rig].required) <= set(chains) | {"tacho"}
    tacho_map = tomllib.loads((maps / "machine.toml").read_text())["signals"]["tacho"]
    assert (tacho.channel, tacho.unit) == (tacho_map["channel"], tacho_map["unit"])


def test_machine_rig_raw_file_ingests_with_its_map(tmp_path):
    # the sensor and writer side of the virtual machine rig: a steady spin at 600 rpm
    maps = Path(__file__).resolve().parents[3] / "data" / "maps"
    rate = RATES["machine"]
    t = np.arange(int(2.0 * rate)) / rate
    omega = 2 * np.pi * 10.0
    true = {f"force_{c}": 180.0 + 20.0 * np.sin(omega * t + k) for k, c in enumerate(("LF", "LB", "RF", "RB"))}
    true.update({f"acc_{ch}": 0.5 * np.sin(omega * t) for ch in ("a1z", "a2y", "a3x", "a3y", "a3z")})
    true.update({f"disp_{ax}": 2e-3 * np.cos(omega * t) for ax in "xyz"})
    true["motor_speed"] = np.full(t.size, omega)
    run = run_machine(signals=true, drum_angle=omega * t, rate=rate, scenario="steady 600 rpm",
                      unbalance_mass=0.3, unbalance_position=(0.0, -0.167, 0.215),
                      specimen="machine M-1", rng=np.random.default_rng(2))
    path = write_tdms(tmp_path / "raw" / "spin.tdms", group=GROUP, channels=run.channels,
                      file_properties=run.properties, start_time=np.datetime64("2026-06-01T10:00"))
    out = run_ingest([path], "machine", maps / "machine.toml", tmp_path / "mcap")
    assert not out["failed"], out["failed"]
    got = out["ingested"][0]["conditions"]
    assert got["unbalance_y"] == pytest.approx(-0.167) and got["tacho_pulses_per_rev"] == 24
    rec = read_recording(out["ingested"][0]["output"])
    assert rec["force_RF"].values.mean() == pytest.approx(180.0, abs=1.5)
    assert np.ptp(rec["disp_z"].values) == pytest.approx(4e-3, rel=0.05)
    times = pulse_times(rec["tacho"].values, rate)
    _, w = speed_from_pulses(times, pulses_per_rev=24)
    assert np.median(w) == pytest.approx(omega, rel=1e-3)
