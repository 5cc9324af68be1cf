"""The balancer carrier condensed from a machine variant (machine/balancer/condense.py): its
frequencies against the machine's, its damping, its file and the tree that reads it."""
import dataclasses
import math
from pathlib import Path

import exudyn as exu
import numpy as np
import pytest

from washlab.machine.balancer.condense import (carrier_text, condense_machine, equivalent_dampers,
                                               rigid_mass)
from washlab.machine.balancer.carrier import load_carrier_toml
from washlab.machine.balancer.case import load_scenario_toml
from washlab.machine.errors import MachineInputError
from washlab.machine.model.machine_file import load_machine_toml

DATA = Path(__file__).resolve().parents[2] / "data"
SHIPPED = DATA / "carriers" / "paper_condensed.toml"
_trapz = getattr(np, "trapezoid", None) or np.trapz


@pytest.fixture(scope="module")
def paper():
    return load_machine_toml(DATA / "machines" / "paper.toml")


@pytest.fixture(scope="module")
def condensed(paper):
    speed = load_carrier_toml_value(SHIPPED, "friction_speed")
    return condense_machine(paper, friction_speed=speed)


def load_carrier_toml_value(path, name):
    import tomllib

    return float(tomllib.loads(path.read_text())["assumptions"][name]["value"])


def test_carrier_frequencies_are_the_machines_suspension_frequencies(condensed):
    """The six frequencies of the condensed stiffness with the carrier's rigid parts (+ the
    Table 4 unbalance, as in the machine's linearisation) are within 3 % of the machine's six
    lowest standstill frequencies. What differs: the housing follows statically (its own
    modes are at 19 Hz and up), the cylinders are left out, the pistons ride on the tub."""
    assert np.all(condensed.machine_hz < 10.0)  # the six suspension modes of the 12
    assert condensed.carrier_hz == pytest.approx(condensed.machine_hz, rel=0.03)
    # with the machine's own mass condensed the same way, the only difference left is the
    # housing's inertia: closer still
    assert condensed.guyan_hz == pytest.approx(condensed.machine_hz, rel=0.01)


def test_condensed_stiffness_is_symmetric_and_positive_and_coupled(condensed):
    K = condensed.stiffness
    assert np.allclose(K, K.T)
    assert np.all(np.linalg.eigvalsh(K) > 0)
    # a full 6 x 6: the struts' lever arms couple translations and rotations
    off = np.abs(K[:3, 3:]).max() / np.sqrt(np.abs(np.diag(K)[:3]).max() * np.abs(np.diag(K)[3:]).max())
    assert off > 0.05
    assert np.all(np.linalg.eigvalsh(condensed.damping) > -1e-9)


def test_friction_equivalent_is_harmonic_balance(paper):
    """A haversine damper F0 ysat(v / v_sat) + C v over one cycle of a harmonic stroke of speed
    amplitude v_a dissipates what c = C + 4 F0 / (pi v_a) does (v_a >> v_sat), and the
    equivalent falls as 1 / v_a."""
    from washlab.components.registry import get_model

    _, c1 = equivalent_dampers(paper, 0.2)
    _, c2 = equivalent_dampers(paper, 0.4)
    choice = paper.components["strut_RB.damper"]
    law = get_model("strut_damper", "haversine").law
    omega, v_a = 2 * math.pi * 5.0, 0.2
    t = np.linspace(0.0, 2 * math.pi / omega, 20001)
    v = v_a * np.cos(omega * t)
    dissipated = _trapz(law(v, **choice.params) * v, t)
    assert _trapz(c1["RB"] * v * v, t) == pytest.approx(dissipated, rel=0.02)
    friction = lambda c: c - choice.params["C"]  # noqa: E731
    assert friction(c1["RB"]) == pytest.approx(2 * friction(c2["RB"]), rel=1e-12)
    with pytest.raises(MachineInputError, match="positive"):
        equivalent_dampers(paper, 0.0)


@pytest.fixture(scope="module")
def coarser(paper):
    """The same condensation with Exudyn's finite-difference step 10x larger (the
    linearisation's K and D are numerical derivatives): how far the result moves with its
    own numerical settings."""
    speed = load_carrier_toml_value(SHIPPED, "friction_speed")
    plain = exu.SimulationSettings

    class Coarser(plain):
        def __init__(self):
            super().__init__()
            for nd in (self.staticSolver.newton.numericalDifferentiation,
                       self.timeIntegration.newton.numericalDifferentiation):
                nd.relativeEpsilon *= 10.0

    exu.SimulationSettings = Coarser
    try:
        return condense_machine(paper, friction_speed=speed)
    finally:
        exu.SimulationSettings = plain


def test_shipped_carrier_is_the_paper_variant_condensed(condensed, coarser):
    """data/carriers/paper_condensed.toml is what the paper variant condenses to now (a change
    of data/machines/paper.toml or of the condensation fails here: regenerate the file),
    with its provenance and the friction assumption in it.

    Tolerance: the condensation's own accuracy. K and D come from finite differences, and
    the Guyan step subtracts nearly equal stiffnesses, so the small entries carry that
    error relative to the matrix's largest; a 10x larger step moves entries by about 1e-7
    of it (measured 2026-12-22), other numpy/scipy/Exudyn builds by about 2e-9. The file must
    agree within twice the move of the coarser step (and never looser than 1e-6 of the
    scale: a real change of the machine moves entries by percent)."""
    carrier = load_carrier_toml(SHIPPED)
    for name in ("stiffness", "damping"):
        now, ref = getattr(condensed, name), getattr(coarser, name)
        scale = np.abs(now).max()
        accuracy = max(float(np.abs(ref - now).max()), 1e-12 * scale)
        assert accuracy < 1e-6 * scale, (name, accuracy / scale)
        assert np.abs(getattr(carrier, name) - now).max() <= 2.0 * accuracy, (
            name, np.abs(getattr(carrier, name) - now).max() / scale, accuracy / scale)
    assert carrier.suspension_point == pytest.approx(condensed.point, abs=1e-12)
    assert [r.name for r in carrier.rotors] == ["motor_rotor"] and carrier.rotors[0].ratio == 11.0
    text = SHIPPED.read_text()
    for word in ("variant:", "source:", "created:", "[assumptions.friction_speed]"):
        assert word in text


def test_shipped_carrier_names_the_code_that_made_it():
    """The header names washlab's version, the sha256 of the code the condensation ran
    (washlab.components, .machine, .rigs) and the git commit it was made at, and the
    command that regenerates it exists."""
    import re

    header = [line for line in SHIPPED.read_text().splitlines() if line.startswith("#")]
    fields = dict(re.match(r"#\s+(\w+):\s+(.*)", line).groups() for line in header
                  if re.match(r"#\s+(variant|source|created|washlab|code|commit):", line))
    assert set(fields) == {"variant", "source", "created", "washlab", "code", "commit"}
    assert re.fullmatch(r"sha256 [0-9a-f]{64} \(Python source of washlab.components, .machine, .rigs\)",
                        fields["code"])
    assert re.fullmatch(r"[0-9a-f]{40}( \+ uncommitted changes)?|none \(not run from a git checkout\)",
                        fields["commit"])
    assert ".ci/regenerate-carrier" in SHIPPED.read_text()
    assert (DATA.parent / ".ci" / "regenerate-carrier").is_file()


def test_carrier_text_names_this_code(condensed):
    """What carrier_text writes as the code version is the pipeline's hash of the same
    packages (a stage manifest's), and the checkout's commit when there is one."""
    import shutil
    import subprocess

    from washlab.machine.balancer.condense import CODE
    from washlab.pipeline.orchestrator import code_hash

    text = carrier_text(condensed, variant="paper", source="test", created="2026-12-22T00:00:00Z")
    assert f"#   code:     sha256 {code_hash(CODE)} " in text
    git = shutil.which("git")
    head = subprocess.run([git, "-C", str(DATA.parent), "rev-parse", "HEAD"], capture_output=True,
                          text=True).stdout.strip() if git else ""
    if head:
        assert f"#   commit:   {head}" in text
    else:
        assert "#   commit:   none (not run from a git checkout)" in text


@pytest.mark.slow
def test_regenerate_command_writes_the_condensation(condensed, tmp_path):
    """.ci/regenerate-carrier (the command the file names) writes what condense_machine
    computes, with the shipped file's friction speed, in a process of its own."""
    import subprocess
    import sys

    out = tmp_path / "carrier.toml"
    subprocess.run([sys.executable, str(DATA.parent / ".ci" / "regenerate-carrier"), "--out", str(out)],
                   check=True, cwd=tmp_path, capture_output=True)
    carrier = load_carrier_toml(out)
    for name in ("stiffness", "damping"):
        now = getattr(condensed, name)
        # the same code on the same machine: equal up to the order of floating-point sums
        assert np.abs(getattr(carrier, name) - now).max() <= 1e-12 * np.abs(now).max(), name
    assert load_carrier_toml_value(out, "friction_speed") == load_carrier_toml_value(SHIPPED, "friction_speed")


def test_carrier_text_round_trips(condensed, tmp_path):
    path = tmp_path / "c.toml"
    path.write_text(carrier_text(condensed, variant="paper", source="test", created="2026-12-14T00:00:00Z"))
    carrier = load_carrier_toml(path)
    assert np.array_equal(carrier.stiffness, condensed.stiffness)
    assert carrier.tub_inertia == pytest.approx(condensed.parts["tub"].inertia, rel=1e-15)
    bad = tmp_path / "bad.toml"
    bad.write_text(path.read_text().replace("stiffness = [", "stiffness = [\n  [1.0, 2.0],", 1))
    with pytest.raises(MachineInputError, match="bad.toml"):
        load_carrier_toml(bad)


def test_tree_on_the_condensed_suspension_vibrates_at_its_frequencies(condensed):
    """The tree formulation built from the shipped carrier (no balancer, no unbalance, drum
    and motor rotor held) linearised at standstill: its six frequencies are those of K_c
    with the carrier's rigid parts, within 0.5 % (gravity on the parts off the suspension
    point adds a small geometric stiffness)."""
    import exudyn as exu
    import scipy.linalg

    from washlab.machine.balancer.tree import add_suspension, build_tree

    carrier = load_carrier_toml(SHIPPED)
    scenario = load_scenario_toml(DATA / "scenarios" / "balancer.toml")
    g = np.array([0.0, 0.0, -9.81])
    sc = exu.SystemContainer()
    mbs = sc.AddSystem()
    model = build_tree(mbs, carrier, scenario, None, unbalance_offset=0.0, unbalance_mass=0.0, gravity=g)
    add_suspension(mbs, model, carrier, None, gravity=g)
    mbs.Assemble()
    M, K = mbs.ComputeLinearizedSystem(exu.SimulationSettings(), projectIntoConstraintNullspace=True)[:2]
    got = np.sort(np.sqrt(np.abs(scipy.linalg.eigvals(np.asarray(K), np.asarray(M)).real)) / (2 * math.pi))
    parts = condensed.parts
    Mc = sum(rigid_mass(parts[n], condensed.point) for n in ("tub", "drum", "motor_rotor"))
    want = np.sqrt(scipy.linalg.eigh(condensed.stiffness, Mc, eigvals_only=True)) / (2 * math.pi)
    assert len(got) == 6
    assert got == pytest.approx(want, rel=0.005)


def test_coupled_carrier_refuses_the_bodies_formulation(tmp_path):
    from washlab.machine.balancer.carrier_case import run_balancer_case
    from washlab.machine.balancer.spec import load_balancer_toml

    carrier = load_carrier_toml(SHIPPED)
    scenario = dataclasses.replace(load_scenario_toml(DATA / "scenarios" / "balancer.toml"), hold=0.0)
    with pytest.raises(MachineInputError, match="tree"):
        run_balancer_case(carrier, scenario, load_balancer_toml(DATA / "balancer.toml"), formulation="bodies",
                          end_time=0.01)
