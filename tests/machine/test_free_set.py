"""Free parameters of a model update (machine/linear/free_set.py): the update file's checks,
the coordinates, and what a Jacobian says about identifiability."""
import math

import numpy as np
import pytest

from machine_helpers import paper_spec
from washlab.machine.errors import MachineInputError
from washlab.machine.linear.free_set import FreeParameter, FreeSet, identifiability, load_free_set


def _file(tmp_path, free: str):
    path = tmp_path / "update.toml"
    path.write_text('[update]\nname = "t"\ntarget = "target.toml"\n\n' + free)
    return path


@pytest.fixture(scope="module")
def spec():
    return paper_spec()


def test_free_parameters_and_their_coordinates(tmp_path, spec):
    path = _file(tmp_path, '[[free]]\nlabel = "Kx lower"\ntarget = "strut_*.bushing_lower.K_x"\n'
                           'range = [1, 60]\nunit = "Nm/deg"\n\n'
                           '[[free]]\nlabel = "K(z)"\ntarget = ["foot_*.k0", "foot_*.k1"]\nfactors = [0.1, 2]\n\n'
                           '[[free]]\nlabel = "foot z"\ntarget = "points.R_*.z"\nrange = [-100, 0]\nunit = "mm"\n')
    free = load_free_set(path, spec)
    assert [p.scale for p in free.params] == ["log", "factor", "linear"]
    assert len(free.params[0].targets) == 4 and len(free.params[1].targets) == 8
    x = free.start()
    # the base machine: Table 7's 28 Nm/deg, factor 1, foot_point_z = -20 mm
    assert math.exp(x[0]) == pytest.approx(28 * 180 / math.pi)
    assert (x[1], x[2]) == pytest.approx((0.0, -0.020))
    setting = free.setting([math.log(100.0), math.log(0.5), -0.05])
    assert setting["strut_RB.bushing_lower.K_x"] == pytest.approx(100.0)
    assert setting["foot_LB.k1"] == pytest.approx(0.5 * spec.components["foot_LB"].params["k1"])
    assert setting["points.R_RF.z"] == pytest.approx(-0.05)
    moved = free.apply(spec, [math.log(100.0), math.log(0.5), -0.05])
    assert moved.points["R_LF"][2] == pytest.approx(-0.05) and spec.points["R_LF"][2] == pytest.approx(-0.02)


@pytest.mark.parametrize("free, message", [
    ('[[free]]\ntarget = "strut_*.bushing_lower.K_x"\nrange = [40, 60]\nunit = "Nm/deg"\n',
     "free\\[0\\].range: the base machine's value .* is outside it"),
    ('[[free]]\ntarget = ["foot_*.k0", "foot_*.k1"]\nrange = [1, 2]\n',
     "free\\[0\\].target: a range sets all its targets to one value"),
    ('[[free]]\ntarget = "foot_*.k0"\nfactors = [1.5, 2]\n', "free\\[0\\].factors: .* bracket 1"),
    ('[[free]]\ntarget = "foot_*.k0"\nfactors = [0.5, 2]\nunit = "N/mm"\n', "free\\[0\\].unit: factors have no unit"),
    ('[[free]]\ntarget = "scenario.unbalance_mass"\nfactors = [0.5, 2]\n', "at standstill, without a scenario"),
    ('[[free]]\ntarget = "foot_*.k0"\nfactors = [0.5, 2]\n\n[[free]]\ntarget = "foot_LF.k0"\nfactors = [0.5, 2]\n',
     "'foot_LF.k0' is freed by both"),
    ('[[free]]\ntarget = "foot_*.nope"\nfactors = [0.5, 2]\n', "has no parameter 'nope'"),
])
def test_bad_update_files_are_refused_naming_the_key(tmp_path, spec, free, message):
    with pytest.raises(MachineInputError, match=message):
        load_free_set(_file(tmp_path, free), spec)


def _free(n: int, width: float = 2.0) -> FreeSet:
    params = [FreeParameter(f"p{i}", (f"a{i}",), (1.0,), "1", "factor", -width / 2, width / 2) for i in range(n)]
    return FreeSet("t", "", "", None, "", params)


def test_identifiability_of_a_linear_problem():
    rng = np.random.default_rng(3)
    J = rng.normal(size=(20, 3)) * [10.0, 5.0, 20.0]
    out = identifiability(J, _free(3), chi2_reduced=0.5)
    cov = np.linalg.inv(J.T @ J)                           # chi2 below 1: not scaled down
    for i in range(3):
        assert out["parameters"][f"p{i}"]["sigma_x"] == pytest.approx(math.sqrt(cov[i, i]))
        assert out["parameters"][f"p{i}"]["identifiable"]
    assert out["not_identifiable"] == [] and out["unseen_directions"] == []
    scaled = identifiability(J, _free(3), chi2_reduced=4.0)    # a misfit inflates the errors
    assert scaled["parameters"]["p0"]["sigma_x"] == pytest.approx(2 * math.sqrt(cov[0, 0]))


def test_what_the_target_cannot_see_or_tell_apart():
    rng = np.random.default_rng(4)
    a, b = rng.normal(size=20) * 10, rng.normal(size=20) * 10
    # p1 does nothing; p2 and p3 only act through their sum
    J = np.column_stack([a, np.zeros(20), b, b])
    out = identifiability(J, _free(4), chi2_reduced=1.0)
    assert out["parameters"]["p1"]["sigma_x"] is None
    assert set(out["not_identifiable"]) == {"p1", "p2", "p3"}
    assert out["parameters"]["p0"]["identifiable"]
    # the unseen directions span p1 alone and p2 - p3 (any basis of that plane)
    V = np.array([[d["direction"][f"p{i}"] for i in range(4)] for d in out["unseen_directions"]])
    assert V.shape == (2, 4)
    for v in (np.array([0.0, 1.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0, -1.0]) / math.sqrt(2)):
        assert np.linalg.norm(V.T @ (V @ v)) == pytest.approx(1.0, abs=1e-3)
    # nearly alike: correlated, not identical
    J2 = np.column_stack([a, b, b + 0.01 * rng.normal(size=20)])
    near = identifiability(J2, _free(3, width=100.0), chi2_reduced=1.0)
    assert near["cannot_tell_apart"] and near["cannot_tell_apart"][0][:2] == ["p1", "p2"]
    assert near["cannot_tell_apart"][0][2] < -0.95
