"""Foot recordings with a friction hysteresis that no foot law has, written here (not by
the virtual lab): K(z) cubic, a viscous term, one Maxwell branch, and a Jenkins element
(a spring to a slip contact, 4e6 N/m, slipping at 8 N).

Of ten experiments one is at 100 Hz, the highest frequency; held out, the base model
predicts it worst (45 %), and a moving mass (a term growing with f^2) once lowered that
one to 14 % while leaving the other nine at 26.9 -> 26.4 %. The loop once accepted
"inertia" (0.52 kg) on that. Now an effect whose held-out gain rests on one experiment is
refused (tests/components/test_loop_evidence.py tests that rule on its own), and the foot
has a friction candidate (rubber_friction), which names the element and recovers it; with
a true plate mass beside the friction both are named, in turn.

With the scale-free foot fit the mass no longer helps f09 held out (47.9 -> 51.3 %,
measured by J2b), so the fluke this campaign once showed is gone, and the first test below
can no longer check the "rests on one experiment" refusal; it checks that the mass is
refused and that no gain over the other nine follows it. The fluke cannot be planted here
instead: a mass in f09 alone is charged by the leave-one-out itself (fits to the other
nine carry no mass, fits with f09 carry its mass into the others, so the held-out E_M
rises and the candidate is refused for "no gain" before the rest-on-one test is reached:
tests/components/test_loop_evidence.py::test_an_effect_in_one_experiment_only_is_refused).
That refusal is tested on its own in test_loop_evidence.py
(test_a_gain_carried_by_one_experiment_rests_on_it).
"""
import json

import numpy as np
import pytest
from click.testing import CliRunner
from nptdms import ChannelObject, GroupObject, RootObject, TdmsWriter

from washlab.components.loop.selection import gain_without_best
from washlab.pipeline.cli import main as cli

ROOT = __import__("pathlib").Path(__file__).resolve().parents[2]
FOOT_MAP = ROOT / "data" / "maps" / "foot.toml"
RATE = 10_000.0
CASES = [(0.5, 5), (0.2, 5), (0.05, 5), (0.3, 10), (0.1, 10), (0.2, 20), (0.02, 20),
         (0.1, 50), (0.05, 50), (0.1, 100)]          # (amplitude mm, frequency Hz)
MASS = 0.5                                            # kg, the plate of the inertia case


def _foot_force(z: np.ndarray, slip: float, mass: float) -> np.ndarray:
    """A foot's force (N) for compression z (m) sampled at RATE."""
    k1, k3, c0, km, cm, kj = 1.5e5, 2e10, 60.0, 8e4, 150.0, 4e6
    dt = 1.0 / RATE
    zd = np.gradient(z, dt)
    dz = np.diff(z, prepend=z[0])
    s = np.empty_like(z)            # Maxwell spring extension: c_m (zd - s') = k_m s
    fj = np.empty_like(z)           # Jenkins element's force, |fj| <= slip
    si = fi = 0.0
    for i, d in enumerate(dz):
        si = (si + d) / (1.0 + km * dt / cm)
        fi = min(max(fi + kj * d, -slip), slip)
        s[i], fj[i] = si, fi
    return k1 * z + k3 * z ** 3 + c0 * zd + km * s + fj + mass * np.gradient(zd, dt)


def _write_campaign(folder, slip: float, mass: float) -> None:
    folder.mkdir()
    rng = np.random.default_rng(3)
    for k, (amp, f) in enumerate(CASES):
        ramp_in, steady, ramp_out, settle = 3, 12, 3, 0.5
        total = (ramp_in + steady + ramp_out) / f + settle
        t = np.arange(int(total * RATE)) / RATE
        tt = np.clip(t - settle, 0.0, None)
        env = np.clip(np.minimum(tt * f / ramp_in, (total - settle - tt) * f / ramp_out), 0, 1)
        z = 1.2e-3 * np.clip(t / settle, 0, 1) + amp * 1e-3 * (0.5 - 0.5 * np.cos(np.pi * env)) \
            * np.sin(2 * np.pi * f * tt)
        force = _foot_force(z, slip, mass) + 0.3 * rng.normal(size=t.size)
        laser = np.round((z * 1e3 + 5e-4 * rng.normal(size=t.size)) * 1000) / 1000   # mm, 1 um
        props = {"Excitation_Frequency": float(f), "Excitation_Amplitude": amp,
                 "Preload": float(force[int(settle * RATE)]), "Specimen": "foot X"}
        channel = lambda name, data, unit: ChannelObject("Measurement", name, data, properties={
            "unit_string": unit, "wf_increment": 1.0 / RATE, "wf_start_offset": 0.0})
        with TdmsWriter(folder / f"f{k:02d}_{amp}mm_{f}Hz.tdms") as w:
            w.write_segment([RootObject(props), GroupObject("Measurement"),
                             channel("Laser_Displacement", laser, "mm"),
                             channel("Load_Cell_Force", force, "N")])


def _loop(tmp, slip: float, mass: float) -> dict:
    _write_campaign(tmp / "raw", slip, mass)
    runner = CliRunner()
    for args in (["ingest", str(tmp / "raw"), "--rig", "foot", "--map", str(FOOT_MAP),
                  "--out", str(tmp / "rec")],
                 ["average", str(tmp / "rec"), "--out", str(tmp / "cyc"), "--no-figures"],
                 ["fit", str(tmp / "cyc"), "--component", "foot", "--models", "foot_maxwell",
                  "--out", str(tmp / "fits"), "--no-loo", "--no-figures"]):
        r = runner.invoke(cli, args)
        assert r.exit_code == 0, r.output
    r = runner.invoke(cli, ["loop", str(tmp / "fits" / "foot.fit.json"), "--out", str(tmp / "out"),
                            "--no-figures", "--json"])
    assert r.exit_code == 0, r.output
    return json.loads(r.stdout.strip().splitlines()[-1])


def test_gain_without_best_drops_the_most_improved_experiment():
    ref = {"a": 0.20, "b": 0.20, "c": 0.20, "d": 0.60}
    loo = {"a": 0.19, "b": 0.20, "c": 0.21, "d": 0.20}
    name, gain = gain_without_best(loo, ref)
    assert name == "d"
    assert gain == pytest.approx(0.0)             # a, b, c: 0.20 -> 0.20 on average
    spread = {"a": 0.10, "b": 0.10, "c": 0.10, "d": 0.30}
    assert gain_without_best(spread, ref)[1] == pytest.approx(0.5)
    assert gain_without_best({"a": 0.1, "b": 0.1}, {"a": 0.2, "b": 0.2}) is None


def _params(summary: dict, effect: str) -> dict[str, float]:
    return {n: p["value"] for n, p in summary["accepted_params"][effect].items()}


def test_friction_hysteresis_is_named_and_not_taken_for_a_plate_mass(tmp_path):
    s = _loop(tmp_path, slip=8.0, mass=0.0)
    assert s["accepted"] == ["rubber_friction"], s["message"]
    got = _params(s, "rubber_friction")
    assert got["slip_force"] == pytest.approx(8.0, rel=0.05)
    assert got["slip_travel"] == pytest.approx(8.0 / 4e6, rel=0.15)
    assert s["after"]["held_out_E_M"] < 0.1 * s["before"]["held_out_E_M"]
    inertia = next(c for c in s["candidates"] if c["effect"] == "inertia" and c["round"] == 1)
    assert inertia["fitted"] and not inertia["accepted"]
    assert "inertia" not in s["accepted"] and "inertia" not in s["accepted_params"]
    # whatever the mass does to the 100 Hz test held out, the others do not follow it
    rest = inertia["held_out_gain_without_best"]
    assert rest["gain"] < 0.05


def test_friction_and_a_true_plate_mass_are_both_named(tmp_path):
    s = _loop(tmp_path, slip=8.0, mass=MASS)
    assert s["accepted"] == ["rubber_friction", "inertia"], s["message"]
    assert _params(s, "inertia")["moving_mass"] == pytest.approx(MASS, rel=0.05)
    assert _params(s, "rubber_friction")["slip_force"] == pytest.approx(8.0, rel=0.05)
