"""An effect fitted on a variant whose base parameter is off (issue 18): the joint refit
with the base parameters the effect interacts with recovers both; without it the effect
is biased.

The truth (data/campaigns/machine_effect_unbalance.toml, machine_effect_unbalance_b.toml as
the check run): the paper machine (its own component models) with an extra 0.15 kg at
120 degrees from the declared unbalance. The loop's variant: the paper machine with the
four strut springs' k_s planted 15 % stiff (the truth has the paper's 2900 N/m). Forward
selection fits the extra mass with the springs held where the variant has them; the refit
(`joint_one_effect`) screens every free base parameter of the variant against the extra
mass's columns (washlab.machine.loop.base_params) and refits the ones chosen with it.

Asserted, from the method: the springs' k_s is chosen (first: freeing it removes the most
residual) and the bushings' K_x, which interact almost as much, are not freed beside it;
the joint mass, angle and k_s each lie within 2 of their joint standard errors of the
truth; the forward-selection mass lies further from the truth than 2 of them and than the
joint mass (the bias the refit removes). One run's figures: docs/notes/loop-machine-coverage.md.
"""
import dataclasses
import math

import pytest

from loop_machine_runs import effect_run, paper_spec

PLANTED = 1.15                # the strut springs' k_s in the variant, times the truth's


def _planted(spec, factor: float):
    from washlab.machine.model.spec import ComponentChoice
    comps = dict(spec.components)
    for s in ("LF", "LB", "RF", "RB"):
        c = comps[f"strut_{s}.spring"]
        comps[f"strut_{s}.spring"] = ComponentChoice(c.family, c.model, {**c.params, "k_s": c.params["k_s"] * factor},
                                                     c.source)
    return dataclasses.replace(spec, components=comps)


@pytest.fixture(scope="session")
def lab(tmp_path_factory):
    return tmp_path_factory.mktemp("machine_base_refit")


# an acceptance run of issue 18 (60 s of CPU, 90-140 s on the shared machine: the extra
# mass's fit, 28 screening columns, the refit and its calibration, the check run):
# python3 -m pytest -m acceptance
@pytest.mark.slow
@pytest.mark.acceptance
def test_joint_refit_with_an_off_base_parameter_recovers_both(lab):
    from washlab.machine.loop.context import LoopMachineOptions
    from washlab.machine.loop.search import run
    from washlab.machine.validation.compare import scenario_of
    from washlab.rigs.archive.read import read_recording

    def loaded(name):
        arch = effect_run(name, lab)["archive"]
        return arch, scenario_of(read_recording(arch, signals=["force_LF"]), arch)

    arch, scenario = loaded("unbalance")
    truth = effect_run("unbalance", lab)["truth"]["effects"]["extra_unbalance"]
    k_s = paper_spec().components["strut_LF.spring"].params["k_s"]
    r = run(arch, _planted(paper_spec(), PLANTED), scenario, LoopMachineOptions(joint_one_effect=True),
            checks=[loaded("unbalance_b")])
    assert r["status"] == "accepted" and [e["label"] for e in r["accepted"]] == ["extra_unbalance"], r["message"]
    e, j = r["accepted"][0], r["joint_refit"]
    screening = {c["name"]: c for c in j["base_screening"]["candidates"]}
    assert j["base_screening"]["chosen"][0] == "base:strut_*.spring.k_s", j["base_screening"]["chosen"]
    for stand_in in ("base:strut_*.bushing_upper.K_x", "base:strut_*.bushing_lower.K_x"):
        assert not screening[stand_in]["chosen"], screening[stand_in]
    spring = {q["name"]: q for q in j["base"]}["base:strut_*.spring.k_s"]
    assert spring["nominal"] == pytest.approx(PLANTED * k_s)
    assert abs(spring["value"] - k_s) < 2.0 * spring["stderr"], spring
    want = {"mass": truth["mass"], "angle": math.radians(truth["angle_deg"])}
    for p, value in want.items():
        got = e["params"][p]
        assert abs(got["value"] - value) < 2.0 * got["stderr"], (p, got, value)
    # forward selection, the springs held at the planted value: the extra mass is biased
    seq = e["sequential"]["mass"]["value"]
    joint_se = e["params"]["mass"]["stderr"]
    assert abs(seq - truth["mass"]) > 2.0 * joint_se, (seq, e["params"]["mass"])
    assert abs(seq - truth["mass"]) > abs(e["params"]["mass"]["value"] - truth["mass"])
    # the record: the base parameter among the names of the joint correlations
    assert "base:strut_*.spring.k_s" in j["names"] and len(j["correlation"]) == len(j["names"])
    assert e["joint_refit"]["base"][0]["name"] == "base:strut_*.spring.k_s"
