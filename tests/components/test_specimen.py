"""Specimens as declared (issue 24): the strut rig's forward model takes the spring (or
none) and its geometry from the cycles' conditions, falling back to the project's own rig
(data/fit/rigs.toml) only where nothing is declared, and saying so."""
import numpy as np
import pytest

from washlab.components.errors import ModelInputError
from washlab.components.fitting.fit import FitOptions, fit_model
from washlab.components.fitting.forward import CycleData
from washlab.components.fitting.specimen import project_specimen
from washlab.components.fitting.synthetic import FOOT_CAMPAIGN, STRUT_CAMPAIGN, synthetic_cycles
from washlab.components.published import published
from washlab.rigs.average import run_average
from washlab.rigs.archive.read import read_recording
from washlab.rigs.ingest.stage import run_ingest
from washlab.rigs.signals.cycles import load_cycle

FAST = FitOptions(loo=False)
NONE = {"spring": "none"}


def _none(campaign=STRUT_CAMPAIGN):
    return [dict(NONE) for _ in campaign]


def test_a_specimen_declared_without_a_spring_fits_the_damper_and_the_offset_alone():
    """A 10 kN friction damper (Bingham truth, no spring): before, the strut spring was
    imposed and a Coulomb fit propped itself up on it (issue 24)."""
    truth = {"F0": 1e4, "C": 2e5, "force_offset": -300.0}
    cycles = synthetic_cycles("strut", "bingham", truth, STRUT_CAMPAIGN, seed=5,
                              conditions=_none(), n_phase=250)   # no sample on a reversal
    fit = fit_model("strut", "bingham", cycles, options=FAST)
    assert set(fit.values) == {"F0", "C", "force_offset"}
    assert [o for o, _, _ in fit.param_rows] == ["model", "model", "rig"]
    for name, value in truth.items():
        assert fit.values[name] == pytest.approx(value, rel=0.01, abs=30.0), name
    assert fit.specimen["spring"] == "none" and "exp01" in fit.specimen["source"]
    assert not fit.notes and not fit.at_bound
    coulomb = fit_model("strut", "coulomb", cycles, options=FAST)
    assert set(coulomb.values) == {"F0", "force_offset"}


def test_the_declared_geometry_is_the_one_the_forward_model_holds():
    """A short spring that lifts off inside the stroke (unloaded 60 mm, 52 mm at mid: off
    beyond 8 mm of extension) is recovered with its declared geometry; the same cycles
    fitted as if they were the project's rig (no declaration) miss the lift-off."""
    geometry = {"spring": "strut_spring", "spring_unloaded_length": 0.060,
                "spring_length_mid": 0.052}
    truth = dict(published("section_4_2", "haversine").params, k_s=2900.0, force_offset=1.0)
    cycles = synthetic_cycles("strut", "haversine", truth, STRUT_CAMPAIGN, seed=6,
                              conditions=[dict(geometry) for _ in STRUT_CAMPAIGN])
    fit = fit_model("strut", "haversine", cycles, options=FAST)
    assert fit.values["z0"] == 0.060 and fit.values["spring_length_mid"] == 0.052
    assert fit.values["k_s"] == pytest.approx(2900.0, rel=0.02)
    assert fit.E_M < 0.015                         # the noise is 1 % of the spread
    undeclared = [CycleData(c.name, c.z, c.force, c.dt) for c in cycles]
    assumed = fit_model("strut", "haversine", undeclared, options=FAST)
    assert assumed.values["z0"] == 0.110 and assumed.values["spring_length_mid"] == 0.072
    assert assumed.E_M > 2 * fit.E_M
    assert assumed.specimen["source"].endswith("fit/rigs.toml")


def test_cycles_that_declare_nothing_are_the_projects_rig_and_the_fit_says_so():
    truth = dict(published("section_4_2", "bingham").params, k_s=2900.0, force_offset=0.5)
    cycles = synthetic_cycles("strut", "bingham", truth, STRUT_CAMPAIGN[:4], seed=2)
    fit = fit_model("strut", "bingham", cycles, options=FAST)
    decl = project_specimen("strut")
    assert fit.values["z0"] == decl["spring_unloaded_length"] == 0.110
    assert fit.values["spring_length_mid"] == decl["spring_length_mid"] == 0.072
    assert any(n.startswith("specimen: the cycles declare none") and "rigs.toml" in n
               for n in fit.notes), fit.notes


def test_declarations_that_disagree_or_lack_a_part_are_refused_by_name():
    truth = {"F0": 20.0, "C": 100.0}
    cycles = synthetic_cycles("strut", "bingham", truth, STRUT_CAMPAIGN[:3], seed=1,
                              conditions=_none(STRUT_CAMPAIGN[:3]))
    mixed = cycles[:2] + [CycleData("exp03", cycles[2].z, cycles[2].force, cycles[2].dt)]
    with pytest.raises(ModelInputError, match="'exp01' and 'exp03' declare different"):
        fit_model("strut", "bingham", mixed, options=FAST)

    def declaring(cond):
        return [CycleData(c.name, c.z, c.force, c.dt, dict(cond)) for c in cycles]
    with pytest.raises(ModelInputError, match="not declared: spring_length_mid"):
        fit_model("strut", "bingham", declaring({"spring": "strut_spring",
                                                 "spring_unloaded_length": 0.1}))
    with pytest.raises(ModelInputError, match="without a spring.*spring_length_mid"):
        fit_model("strut", "bingham", declaring({"spring": "none", "spring_length_mid": 0.07}))
    with pytest.raises(ModelInputError, match="spring = 'coil'.*valid models: strut_spring"):
        fit_model("strut", "bingham", declaring({"spring": "coil"}))
    with pytest.raises(ModelInputError, match="spring_unloaded_length = -0.1"):
        fit_model("strut", "bingham", declaring({"spring": "strut_spring",
                                                 "spring_unloaded_length": -0.1,
                                                 "spring_length_mid": 0.07}))
    foot = synthetic_cycles("foot", "foot_linear", published("section_4_2", "foot_linear").params,
                            FOOT_CAMPAIGN[:2])
    foot = [CycleData(c.name, c.z, c.force, c.dt, dict(NONE)) for c in foot]
    with pytest.raises(ModelInputError, match="foot rig's forward model has no spring"):
        fit_model("foot", "foot_linear", foot, options=FAST)


MAP = '''rig = "strut"
[signals.displacement]
channel = "Stroke"
unit = "mm"
[signals.force]
channel = "Load"
unit = "kN"
[conditions]
excitation_frequency = { property = "Freq", unit = "Hz" }
spring = { property = "Spring", default = "strut_spring" }
spring_unloaded_length = { property = "Spring free length", unit = "mm" }
spring_length_mid = { property = "Spring length at mid", unit = "mm" }
'''


def _csv(path, sidecar_conditions, freq=2.0, rate=1000.0, periods=12.3):
    t = np.arange(int(periods * rate / freq)) / rate
    phase = 2 * np.pi * freq * t + 0.4                                # starts mid-cycle
    z = 10.0 * np.sin(phase)                                          # mm
    v = 2 * np.pi * freq * 10e-3 * np.cos(phase)                      # m/s
    noise = np.random.default_rng(len(sidecar_conditions)).standard_normal((2, t.size))
    force = 5.0 * np.tanh(v / 0.01) + 20.0 * v + 1.0 + 0.02 * noise[0]   # kN
    z = z + 0.005 * noise[1]
    np.savetxt(path, np.column_stack([z, force]), delimiter=",", header="Stroke,Load",
               comments="", fmt="%.9g")
    path.with_name(path.name + ".toml").write_text(
        f"sample_rate = {rate}\n[conditions]\nFreq = {freq}\n" + sidecar_conditions)
    return path


def test_the_declaration_of_raw_data_md_reaches_the_cycles(tmp_path):
    """docs/raw-data.md, "Declaring the specimen": a channel map's default and a sidecar's
    properties become the cycle's conditions through ingest and averaging, in SI."""
    raw = tmp_path / "raw"
    raw.mkdir()
    _csv(raw / "with_spring.csv", '"Spring free length" = 110.0\n"Spring length at mid" = 72.0\n')
    _csv(raw / "damper_only.csv", 'Spring = "none"\n')
    (tmp_path / "map.toml").write_text(MAP)
    ing = run_ingest([raw], "strut", tmp_path / "map.toml", tmp_path / "rec")
    assert not ing["failed"], ing["failed"]
    rec = read_recording(tmp_path / "rec" / "with_spring.mcap")
    assert rec.conditions["spring"] == "strut_spring"
    assert rec.conditions["spring_unloaded_length"] == pytest.approx(0.110)
    assert rec.conditions["spring_length_mid"] == pytest.approx(0.072)
    assert read_recording(tmp_path / "rec" / "damper_only.mcap").conditions["spring"] == "none"
    avg = run_average([tmp_path / "rec"], tmp_path / "cyc")
    assert not avg["failed"], avg["failed"]
    cycle = CycleData.from_cycle(load_cycle(tmp_path / "cyc" / "damper_only.cycle.json"))
    assert cycle.conditions["spring"] == "none"
    fit = fit_model("strut", "bingham", [cycle], options=FAST)
    assert set(fit.values) == {"F0", "C", "force_offset"}
