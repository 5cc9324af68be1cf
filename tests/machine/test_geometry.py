"""The paper's machine file read into a MachineSpec: values in SI against the paper's
tables, the assumptions it records, and refusal of bad machine files."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from washlab.machine.errors import MachineInputError
from washlab.machine.linear.free_set import load_free_set
from washlab.machine.linear.modal_target import load_target
from washlab.machine.model.spec import BODY_NAMES, SLOT_FAMILIES, axis_angles, rotation_zxz
from washlab.machine.model.machine_file import load_machine_toml
from washlab.components.laws.feet import foot_elastic

PAPER = Path(__file__).resolve().parents[2] / "data" / "machines" / "paper.toml"
DEG = math.pi / 180.0


@pytest.fixture(scope="module")
def spec():
    return load_machine_toml(PAPER)


def test_every_slot_and_body_is_filled(spec):
    assert spec.missing() == []
    assert list(spec.bodies) == list(BODY_NAMES)
    for slot, choice in spec.components.items():
        assert choice.family == SLOT_FAMILIES[slot]


def test_table4_bodies_in_si(spec):
    # Table 4: drum 6.68 kg, I_d = (2.1, 1.9, 2.2) 10^5 kg mm^2, x_d = (0, 79, 438) mm
    drum = spec.bodies["drum"]
    assert drum.mass == pytest.approx(6.68)
    assert drum.inertia == pytest.approx((0.21, 0.19, 0.22))
    assert drum.com == pytest.approx((0.0, 0.079, 0.438))
    # Table 4: tub theta_t = (-24.9, -0.7, -0.1) deg, I_t = (2.3, 1.7, 1.9) 10^6 kg mm^2
    tub = spec.bodies["tub"]
    assert tub.orientation == pytest.approx((-24.9 * DEG, -0.7 * DEG, -0.1 * DEG))
    assert tub.inertia == pytest.approx((2.3, 1.7, 1.9))
    # Table 4: housing 26.8 kg at (2, -80, 348) mm; motor rotor I_m = (3600, 3100, 3600) kg mm^2
    assert spec.bodies["housing"].com == pytest.approx((0.002, -0.080, 0.348))
    assert spec.bodies["motor_rotor"].inertia == pytest.approx((3.6e-3, 3.1e-3, 3.6e-3))
    # Table 4: unbalance 0.3 kg at (0, -167, 215) mm, a point mass
    unb = spec.bodies["unbalance"]
    assert (unb.mass, unb.inertia) == (pytest.approx(0.3), (0.0, 0.0, 0.0))
    # docs/paper-readings.md: the masses sum to about 73 kg with 8 strut parts
    assert sum(b.mass for b in spec.bodies.values()) == pytest.approx(73.32, abs=0.01)


def test_inertia_tensor_keeps_principal_moments(spec):
    tub = spec.bodies["tub"]
    j = tub.inertia_tensor()
    assert np.allclose(j, j.T)
    assert np.sort(np.linalg.eigvalsh(j)) == pytest.approx(np.sort(tub.inertia))
    # the -24.9 deg turn about z couples x and y
    assert abs(j[0, 1]) > 0.1 * abs(j[0, 0] - j[1, 1]) > 0


def test_table5_to_7_components_in_si(spec):
    c = spec.components
    # Table 5: k_s = 2.9 N/mm, z0 = 110 mm; k_t = 1.5 N/mm, x0 = 134 mm
    assert c["strut_RB.spring"].params == pytest.approx({"k_s": 2900.0, "z0": 0.110})
    assert c["top_spring_back"].params == pytest.approx({"k_t": 1500.0, "x0": 0.134})
    # Table 6: each strut damper its own haversine values (N, Ns/mm, mm/s)
    table6 = {"LF": (15.9, 51.0, 0.0125), "LB": (18.2, 61.0, 0.0135),
              "RF": (25.2, 72.0, 0.0142), "RB": (27.1, 77.0, 0.0121)}
    for strut, (f0, cc, vsat) in table6.items():
        d = c[f"strut_{strut}.damper"]
        assert d.model == "haversine"
        assert d.params == pytest.approx({"F0": f0, "C": cc, "v_sat": vsat})
    # Table 7 by its row labels (footnotes swapped): lower K_x' = 28 Nm/deg, upper 2.0 Nm/deg
    lower, upper = c["strut_LF.bushing_lower"].params, c["strut_RB.bushing_upper"].params
    assert lower["K_x"] == pytest.approx(28 * 180 / math.pi)
    assert lower["C_y"] == pytest.approx(0.04 * 180 / math.pi)
    assert upper["K_y"] == pytest.approx(2.4 * 180 / math.pi)
    # Table 7 foot: k0 = 168 N/mm, k1 = -1870 N/mm^2, k3 = -413 N/mm^4, k4 = 1160 N/mm
    foot = c["foot_RF"].params
    assert foot["k0"] == pytest.approx(1.68e5)
    assert foot["k1"] == pytest.approx(-1.87e9)
    assert foot["k3"] == pytest.approx(-4.13e14)
    assert foot["k4"] == pytest.approx(1.16e6)
    assert foot["k_x"] == pytest.approx(6.58e5)


def test_foot_stiffness_polynomial_matches_reading_notes(spec):
    p = spec.components["foot_LB"].params

    def elastic(z):
        return foot_elastic(z, **{k: p[k] for k in ("k0", "k1", "k2", "k3")})
    # docs/paper-readings.md: z K(z) is about 20 N at 0.13 mm and about 810 N at 0.43 mm
    assert elastic(0.13e-3) == pytest.approx(20.0, rel=0.05)
    assert elastic(0.43e-3) == pytest.approx(810.0, rel=0.01)


def test_foot_c0_choice_damps_the_housing_bounce_plausibly(spec):
    """The chosen c0 gives the housing's bounce on its four feet an ordinary damping ratio;
    the printed 33.8 Ns/mm overdamps it (docs/paper-readings.md)."""
    p = spec.components["foot_LF"].params
    assert p["c0"] == pytest.approx(spec.assumption("foot_c0")) == pytest.approx(33.8)
    g = 9.80665
    load = sum(b.mass for b in spec.bodies.values()) * g / 4
    zs = np.linspace(1e-6, 1e-3, 20001)
    force = foot_elastic(zs, **{k: p[k] for k in ("k0", "k1", "k2", "k3")})
    z_static = zs[np.argmin(abs(force - load))]
    assert 0.25e-3 < z_static < 0.30e-3          # docs/paper-readings.md: about 0.28 mm
    k_tan = np.gradient(force, zs)[np.argmin(abs(force - load))]
    m = spec.bodies["housing"].mass + sum(spec.bodies[f"cylinder_{s}"].mass for s in ("LF", "LB", "RF", "RB"))
    omega = math.sqrt(4 * k_tan / m)
    tau = p["c1"] / p["k4"]

    def zeta(c0):
        c_eff = c0 + p["c1"] / (1 + (omega * tau) ** 2)
        return 4 * c_eff / (2 * math.sqrt(4 * k_tan * m))
    assert 0.05 < zeta(p["c0"]) < 0.3
    assert zeta(33.8e3) > 1.0                      # as printed: overdamped

    def loss_factor(c0, f):
        """Linearised foot at the static compression: loss / storage modulus."""
        w = 2 * math.pi * f
        maxwell = p["k4"] * (w * tau) ** 2 / (1 + (w * tau) ** 2), p["k4"] * w * tau / (1 + (w * tau) ** 2)
        return (maxwell[1] + w * c0) / (k_tan + maxwell[0])
    # docs/paper-readings.md: a loss factor of 0.1-0.2 over the foot rig's band is what rubber gives
    assert all(0.08 < loss_factor(p["c0"], f) < 0.25 for f in (20, 50, 100, 150, 200))
    assert loss_factor(33.8e3, 100) > 1.0


def test_table8_points_and_open_z_rows(spec):
    # Table 8: Q_LF = (-207, -130, 247) mm, P_RB = (249, 111, -8) mm, R_LB = (-260, 206, .) mm
    assert spec.point("Q_LF") == pytest.approx([-0.207, -0.130, 0.247])
    assert spec.point("P_RB") == pytest.approx([0.249, 0.111, -0.008])
    assert spec.point("R_LB")[:2] == pytest.approx([-0.260, 0.206])
    z_foot = spec.assumption("foot_point_z")
    assert all(spec.point(f"R_{s}")[2] == z_foot for s in ("LF", "LB", "RF", "RB"))
    assert z_foot < spec.point("P_LF")[2] < 0.0   # feet below the plate and the strut mounts
    # top springs horizontal along y, both stretched beyond x0 = 134 mm (pre-loaded)
    x0 = spec.components["top_spring_front"].params["x0"]
    for end in ("F", "B"):
        s, t = spec.point(f"S_{end}"), spec.point(f"T_{end}")
        assert s[0] == t[0] == 0.0 and s[2] == t[2]
        assert abs(s[1] - t[1]) > x0
    assert abs(spec.point("S_F")[1] - spec.point("T_F")[1]) == pytest.approx(0.171)
    assert abs(spec.point("S_B")[1] - spec.point("T_B")[1]) == pytest.approx(0.177)


def test_strut_parts_on_their_struts_by_symmetry(spec):
    # Table 4's piston (-221, 111, 159) mm and cylinder (-240, 111, 46) mm are the LB strut's
    assert spec.bodies["piston_LB"].com == pytest.approx((-0.221, 0.111, 0.159), abs=1e-3)
    assert spec.bodies["cylinder_LB"].com == pytest.approx((-0.240, 0.111, 0.046), abs=1e-3)
    for s in ("LF", "LB", "RF", "RB"):
        p, q = spec.point(f"P_{s}"), spec.point(f"Q_{s}")
        axis = (q - p) / np.linalg.norm(q - p)
        for part in ("piston", "cylinder"):
            body = spec.bodies[f"{part}_{s}"]
            off = np.asarray(body.com) - p
            assert np.linalg.norm(off - (off @ axis) * axis) < 1e-9     # on the strut line
            r = body.rotation()
            assert r @ [0, 0, 1] == pytest.approx(axis)                  # z' along the strut
            assert r @ [0, 1, 0] == pytest.approx([0, 1, 0], abs=1e-12)  # y' parallel to y
    lf, rf = spec.bodies["piston_LF"].com, spec.bodies["piston_RF"].com
    assert rf == pytest.approx((-lf[0], lf[1], lf[2]))
    # tilt from Table 8: atan(42 / 255) = 9.35 deg
    assert spec.bodies["cylinder_RB"].orientation[1] == pytest.approx(math.atan2(42, 255))


def test_strut_spring_preload_holds_the_suspended_mass(spec):
    """With spring length = |Q - P| - offset, the four strut springs carry the suspended
    bodies' weight at the Table 4/8 configuration."""
    offset = spec.assumption("strut_spring_length_offset")
    lift = 0.0
    for s in ("LF", "LB", "RF", "RB"):
        p = spec.components[f"strut_{s}.spring"].params
        d = spec.point(f"Q_{s}") - spec.point(f"P_{s}")
        length = np.linalg.norm(d) - offset
        assert 0.0 < length < p["z0"]                  # compressed, never lifted off
        lift += p["k_s"] * (p["z0"] - length) * d[2] / np.linalg.norm(d)
    suspended = ["tub", "drum", "motor_rotor", "unbalance"] + [f"piston_{s}" for s in ("LF", "LB", "RF", "RB")]
    weight = sum(spec.bodies[b].mass for b in suspended) * 9.80665
    assert lift == pytest.approx(weight, rel=2e-3)


def test_assumptions_all_have_notes(spec):
    for a in spec.assumptions.values():
        assert len(a.note) > 30, a.name
    for name in ("foot_point_z", "top_spring_z", "strut_spring_length_offset", "foot_c0",
                 "bushing_footnotes_swapped", "unbalance_fixed_to_drum", "strut_orientation"):
        assert name in spec.assumptions


def test_axis_angles_round_trip():
    for d in ([0.3, -0.2, 0.9], [-0.1, 0.0, 1.0], [0.0, 0.0, 1.0], [0.5, 0.5, -0.2]):
        r = rotation_zxz(axis_angles(d))
        assert r @ [0, 0, 1] == pytest.approx(np.array(d) / np.linalg.norm(d))
        assert np.allclose(r @ r.T, np.eye(3))


BAD_EDITS = [
    ('params.k_s = { value = 2.9, unit = "N/mm" }', 'params.k_s = { value = 2.9, unit = "lb/in" }',
     "unknown unit 'lb/in'"),
    ('params.z0 = { value = 110, unit = "mm" }', '', "lacks parameter(s) z0"),
    ('model = "haversine"\nsource = "paper, Table 6"\nparams.F0 = { value = 15.9',
     'model = "haversyne"\nsource = "paper, Table 6"\nparams.F0 = { value = 15.9', "haversyne"),
    ('params.c0 = { assumption = "foot_c0" }', 'params.c0 = { assumption = "foot_c9" }', "foot_c9"),
    ('R_LF = [-260, -206, "foot_point_z"]', 'R_LF = [-260, -206, "foot_z"]', "points.R_LF.z"),
    ('slots = ["strut_LB.damper"]', 'slots = ["strut_LF.damper"]', "given twice"),
    ('slots = ["strut_LF.damper"]', 'slots = ["foot_LF"]', "takes family 'foot'"),
    ('mass = { value = 6.68, unit = "kg" }', 'mass = { value = 6.68, unit = "mm" }', "bodies.drum.mass"),
    ('[bodies.drum]', '[bodies.drumm]', "unknown body"),
    ('params.K_y = { value = 2.8, unit = "Nm/deg" }', 'params.K_y = { value = 2.8, unit = "N/mm" }',
     "is given in 'N/m' but the model takes 'N m/rad'"),
    ('[machine]', '[machine\n', "not valid TOML"),
]


@pytest.mark.parametrize("old,new,message", BAD_EDITS)
def test_bad_machine_file_is_refused_naming_file_and_key(tmp_path, old, new, message):
    text = PAPER.read_text(encoding="utf-8")
    assert old in text
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace(old, new, 1), encoding="utf-8")
    with pytest.raises(MachineInputError) as err:
        load_machine_toml(bad)
    assert str(bad) in str(err.value)
    assert message in str(err.value)


def test_incomplete_machine_file_is_refused_naming_what_is_missing(tmp_path):
    text = PAPER.read_text(encoding="utf-8")
    start = text.index('[[component]]\nslots = ["strut_RB.damper"]')
    end = text.index("[[component]]", start + 10)
    partial = tmp_path / "partial.toml"
    partial.write_text(text[:start] + text[end:], encoding="utf-8")   # no RB damper
    with pytest.raises(MachineInputError) as err:
        load_machine_toml(partial)
    assert str(partial) in str(err.value) and "strut_RB.damper" in str(err.value)
    assert "strut_LB.damper" not in str(err.value)
    assert "strut_RB.damper" not in load_machine_toml(partial, complete=False).components


def test_missing_file_is_refused(tmp_path):
    with pytest.raises(MachineInputError, match="no such machine file"):
        load_machine_toml(tmp_path / "nope.toml")


@pytest.mark.parametrize("reader", ["machine", "modal target", "update"])
def test_an_input_that_is_no_regular_file_is_refused_naming_it(tmp_path, reader):
    """A folder (or a FIFO, whose read would wait forever) where a machine, modal target or
    update file belongs: an input error naming the path, before anything is opened."""
    read = {"machine": load_machine_toml, "modal target": load_target,
            "update": lambda p: load_free_set(p, None)}[reader]
    folder = tmp_path / "paper.toml"
    folder.mkdir()
    with pytest.raises(MachineInputError, match="folder, not a regular file") as err:
        read(folder)
    assert str(folder) in str(err.value)
