"""`washlab fit` through click's CliRunner: outputs per contracts.md, summaries, bad input."""
import json

import numpy as np
import pytest
from click.testing import CliRunner

from washlab.components.fitting.forward import CycleData, get_component
from washlab.components.fitting.measures import energy_errors
from washlab.components.fitting.problem import Problem
from washlab.components.published import published
from washlab.components.registry import get_model
from washlab.components.fitting.synthetic import BUSHING_CAMPAIGN, STRUT_CAMPAIGN, synthetic_cycles
from washlab.pipeline.cli import main
from washlab.rigs.signals.cycles import Cycle, load_cycle, save_cycle


def _save(cycles, rig, folder):
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for c in cycles:
        n = c.n
        f = 1.0 / (n * c.dt)
        phase = np.arange(n) / n
        cyc = Cycle(c.name, rig, f, 0.5 * np.ptp(c.z), phase, phase / f, c.z, c.force,
                    np.zeros(n), np.zeros(n), 20, dict(c.conditions), {"source": "test"})
        paths.append(save_cycle(cyc, folder))
    return paths


@pytest.fixture(scope="module")
def strut_cycles(tmp_path_factory):
    truth = dict(published("section_4_2", "haversine").params, k_s=2900.0, force_offset=1.0)
    cycles = synthetic_cycles("strut", "haversine", truth, STRUT_CAMPAIGN[:5], seed=4)
    return _save(cycles, "strut", tmp_path_factory.mktemp("cyc") / "strut")


def test_fit_writes_the_contract_document_and_figures(strut_cycles, tmp_path):
    out = tmp_path / "fits"
    res = CliRunner().invoke(main, ["fit", str(strut_cycles[0].parent), "--component", "strut",
                                    "--models", "coulomb,haversine", "--out", str(out)])
    assert res.exit_code == 0, res.output
    assert "Force prediction, E_M (%)" in res.output and "haversine" in res.output
    doc = json.loads((out / "strut.fit.json").read_text())
    assert doc["component"] == "strut" and doc["family"] == "strut_damper"
    assert len(doc["inputs"]) == 5 and all(len(i["sha256"]) == 64 for i in doc["inputs"])
    assert set(doc["models"]) == {"coulomb", "haversine"}
    m = doc["models"]["haversine"]
    assert m["equation"] == "Eq. (7)"
    assert set(m["params"]) == {"F0", "C", "v_sat"}
    assert m["params"]["v_sat"]["unit"] == "m/s" and m["params"]["F0"]["vary"] is True
    spring = m["companions"]["strut_spring"]
    assert spring["family"] == "strut_spring" and spring["params"]["z0"]["vary"] is False
    assert set(m["rig_params"]) == {"force_offset", "spring_length_mid"}
    names = {p.stem.replace(".cycle", "") for p in strut_cycles}
    assert set(m["errors"]["E_j"]) == names and set(m["errors"]["E_E_j"]) == names
    assert m["errors"]["loo_E_M"] is not None
    assert doc["models"]["coulomb"]["errors"]["E_M"] > m["errors"]["E_M"]
    assert isinstance(m["nfev"], int) and isinstance(m["success"], bool)
    assert all(-1 <= c <= 1 for c in m["correlations"].values())
    # E_E comes from the loop areas of the model with the written parameters
    cycles = [CycleData.from_cycle(load_cycle(p)) for p in strut_cycles]
    values = {k: v["value"] for part in (m["params"], spring["params"], m["rig_params"])
              for k, v in part.items()}
    problem = Problem(get_component("strut"), get_model("strut_damper", "haversine"), cycles, values)
    ee = energy_errors([c.z for c in cycles], problem.cycle_forces(problem.values),
                       [c.force for c in cycles])
    assert np.mean(ee) == pytest.approx(m["errors"]["E_E"], rel=1e-9)
    # every parameter with the bounds the fit used (null: unbounded), none on one
    for part in (m["params"], spring["params"], m["rig_params"]):
        for name, p in part.items():
            lo = -np.inf if p["min"] is None else p["min"]
            hi = np.inf if p["max"] is None else p["max"]
            assert lo < hi and lo <= p["value"] <= hi and p["at_bound"] is None, name
    assert m["params"]["F0"]["max"] == pytest.approx(10 * m["scales"]["force"])  # FRICTION
    assert m["at_bound"] == {} and set(m["scales"]) >= {"force", "v_min", "amp_min"}
    assert doc["specimen"]["spring"] == "strut_spring" and \
        doc["specimen"]["source"].endswith("fit/rigs.toml")
    assert (out / "strut.haversine.loops.png").stat().st_size > 1000
    assert (out / "strut.compare.png").exists()
    assert not [p for p in out.iterdir() if p.name.endswith(".tmp")]


def test_fit_json_summary(strut_cycles, tmp_path):
    res = CliRunner().invoke(main, ["fit", *map(str, strut_cycles[:3]), "--component", "strut",
                                    "--models", "bingham", "--out", str(tmp_path), "--json",
                                    "--no-figures", "--no-loo"])
    assert res.exit_code == 0, res.output
    summary = json.loads(res.stdout.strip().splitlines()[-1])
    assert summary["n_cycles"] == 3 and summary["best_model"] == "bingham"
    row = summary["table"][0]
    assert row["model"] == "bingham" and row["loo_E_M"] is None and 0 < row["E_M"] < 0.5
    assert summary["figures"] == []


def test_bushing_cycles_give_one_entry_per_bushing_type(tmp_path):
    cycles = []
    for t, entry in (("lower", "bushing_lower"), ("upper", "bushing_upper")):
        truth = published("table_7", entry).params
        cond = [{"bushing_type": t, "bushing_axis": a} for a in ("x'", "y'")]
        cycles += synthetic_cycles("bushing", "bushing", truth, BUSHING_CAMPAIGN, seed=3,
                                   conditions=cond, prefix=f"{t}_")
    paths = _save(cycles, "bushing", tmp_path / "cyc")
    res = CliRunner().invoke(main, ["fit", *map(str, paths), "--component", "bushing",
                                    "--out", str(tmp_path / "fits"), "--no-figures"])
    assert res.exit_code == 0, res.output
    doc = json.loads((tmp_path / "fits" / "bushing.fit.json").read_text())
    assert set(doc["models"]) == {"bushing_lower", "bushing_upper"}
    k = doc["models"]["bushing_lower"]["params"]["K_x"]["value"]
    assert k == pytest.approx(published("table_7", "bushing_lower").params["K_x"], rel=0.02)


def test_bad_input_exits_2_naming_the_problem(strut_cycles, tmp_path):
    run = lambda *args: CliRunner().invoke(main, ["fit", *args, "--out", str(tmp_path / "f")])
    res = run(str(tmp_path / "missing.cycle.json"), "--component", "strut")
    assert res.exit_code == 2 and "missing.cycle.json" in res.output
    res = run(str(strut_cycles[0]), "--component", "foot")
    assert res.exit_code == 2 and strut_cycles[0].name in res.output
    res = run(str(strut_cycles[0]), "--component", "strut", "--models", "dahl")
    assert res.exit_code == 2 and "valid models: coulomb" in res.output
    broken = tmp_path / "broken.cycle.json"
    broken.write_text('{"format": "washlab.cycle", "name": ')
    res = run(str(broken), "--component", "strut")
    assert res.exit_code == 2 and "broken.cycle.json" in res.output
    assert not (tmp_path / "f" / "strut.fit.json").exists()


def test_a_spring_less_specimen_and_a_term_switched_off_are_shown(tmp_path):
    """A specimen declared without a spring: no companion in fit.json, the specimen line
    in the text. Its force is a pure spring: the Iwan model's dashpot ends at 0, which the
    text, the notes and fit.json name as switched off (not as on a bound)."""
    none = [{"spring": "none"} for _ in STRUT_CAMPAIGN]
    cycles = synthetic_cycles("strut", "bouc_wen", {"c": 0.0, "alpha": 1e4, "beta": 0.0,
                                                    "gamma": 0.0, "force_offset": 5.0},
                              STRUT_CAMPAIGN, seed=3, conditions=none, n_phase=250)
    paths = _save(cycles, "strut", tmp_path / "cyc")
    res = CliRunner().invoke(main, ["fit", *map(str, paths), "--component", "strut",
                                    "--models", "bingham,iwan", "--out", str(tmp_path / "f"),
                                    "--no-figures", "--no-loo"])
    assert res.exit_code == 0, res.output
    assert "specimen: spring none, declared by the cycles' conditions" in res.output
    doc = json.loads((tmp_path / "f" / "strut.fit.json").read_text())
    assert doc["specimen"]["spring"] == "none"
    iwan = doc["models"]["iwan"]
    assert iwan["companions"] == {} and set(iwan["rig_params"]) == {"force_offset"}
    assert "c0" in iwan["switched_off"] and "c0" not in iwan["at_bound"]
    assert iwan["params"]["c0"]["at_bound"] is None
    line = next(x for x in res.output.splitlines() if x.startswith("switched off (iwan)"))
    assert all(n in line for n in iwan["switched_off"])
    assert any(x.startswith("note (iwan): c0 = ") and "switched this term off" in x
               for x in res.output.splitlines())


def test_the_text_names_each_parameter_on_a_bound():
    from washlab.pipeline.commands.fit import _text
    from washlab.pipeline.stages.fit import best_models
    table = [{"model": "iwan", "law": "iwan", "kind": "damper", "equation": "Eq. (9-10)",
              "E_M": 0.2, "E_E": 0.1, "loo_E_M": None, "n_varied": 11, "success": True}]
    s = {"table": table, "family": "strut_damper", "n_cycles": 3, "component": "strut",
         "fit_file": "f/strut.fit.json", "best_model": "iwan", "best": best_models(table),
         "at_bound": {"iwan": {"slip_5": "upper", "B": "lower"}},
         "switched_off": {"iwan": ["F_f3"]}, "notes": {}}
    lines = _text(s).splitlines()
    assert "on a bound (iwan): slip_5 (upper), B (lower) -- not estimates; see the notes" in lines
    assert any(x.startswith("switched off (iwan): F_f3") for x in lines)
