"""Two effects at once (issue 18): a flexible housing and a delayed load cell, found in turn
by forward selection and then refitted together (washlab.machine.loop.joint).

The truth (data/campaigns/machine_effect_housing_delay.toml): the virtual lab's plate with
massless corners, equal at the four feet (the candidate's physics, integrated at half the
loop's step), 38 kN/m and 220 N s/m, and a 3 ms delay on force_RF. Forward selection fits
the housing first, with the delay still in the residual, then the delay with the housing
held where that left it: issue 18 saw 37.75 kN/m, 202.7 N s/m and 2.43 ms.

Tolerances, from the method: the joint refit's calibrated standard errors cover such a
truth (docs/loop.md, coverage), so each joint value lies within 3 of them; forward
selection's delay lies further from the truth than the joint one (the joint refit removes
what the housing had taken of it).
"""
import pytest

from loop_machine_runs import effect_run, paper_spec


@pytest.fixture(scope="session")
def lab(tmp_path_factory):
    return tmp_path_factory.mktemp("machine_joint")


# an acceptance run of issue 18 (3.5-7 min: two rounds, the joint refit and its calibration),
# outside the default suite to keep it near 15 min: python3 -m pytest -m acceptance
@pytest.mark.slow
@pytest.mark.acceptance
def test_housing_and_delay_refitted_jointly(lab):
    from washlab.machine.loop.context import LoopMachineOptions
    from washlab.machine.loop.search import run
    from washlab.machine.validation.compare import scenario_of
    from washlab.rigs.archive.read import read_recording

    case = effect_run("housing_delay", lab)
    arch, truth = case["archive"], case["truth"]["effects"]
    r = run(arch, paper_spec(), scenario_of(read_recording(arch, signals=["force_LF"]), arch),
            LoopMachineOptions(max_effects=2))
    assert r["status"] == "accepted", r["message"]
    labels = {e["label"]: e for e in r["accepted"]}
    assert set(labels) == {"housing_mode", "sensor_delay[force_RF]"}, r["message"]
    plate, delay = truth["flexible_plate"], truth["sensor_delay"]
    want = {("housing_mode", "k_c"): plate["k_front"], ("housing_mode", "c_c"): plate["c_plate"],
            ("sensor_delay[force_RF]", "delay"): delay["delay_s"]}
    for (label, p), value in want.items():
        got = labels[label]["params"][p]
        assert abs(got["value"] - value) < 3.0 * got["stderr"], (label, p, got, value)
    seq = labels["sensor_delay[force_RF]"]["sequential"]["delay"]["value"]
    joint = labels["sensor_delay[force_RF]"]["params"]["delay"]["value"]
    assert abs(seq - delay["delay_s"]) > abs(joint - delay["delay_s"])
    # the record: every parameter's joint correlations, the values before and after
    j = r["joint_refit"]
    assert j["names"] == ["housing_mode:k_c", "housing_mode:c_c", "sensor_delay[force_RF]:delay"]
    corr = j["correlation"]
    assert len(corr) == 3 and all(abs(corr[i][i] - 1.0) < 1e-9 for i in range(3))
    assert j["training_sse_after"] < j["training_sse_before"]
    assert labels["housing_mode"]["joint_refit"]["with"] == ["sensor_delay[force_RF]"]
    # the terms each standard error is made of are the joint refit's too (before they were
    # forward selection's: a statistical term of c_c 2.2 N s/m beside a whole 0.99 N s/m);
    # the terms add as variances, so none exceeds the whole
    for label, e in labels.items():
        u = e["uncertainty"]
        assert u["from"] == "joint refit" and e["sequential_uncertainty"] is not None
        for term, by_param in u["parts_external"].items():
            for p, v in by_param.items():
                assert v <= e["params"][p]["stderr"] * (1 + 1e-9), (label, term, p, v)
