"""The update stage (pipeline/stages/update.py): a synthetic modal survey of a perturbed
paper machine recovered within the stated standard errors, a parameter the survey cannot
see reported as such; Appendix A's update stored with its per-mode residual."""
import json
import math
from pathlib import Path

import numpy as np
import pytest

from washlab.machine.database.connection import open_db
from washlab.machine.database.records import get_record
from washlab.machine.database.variants import assignments, resolve_variant
from washlab.machine.linear.addresses import apply_setting
from washlab.machine.linear.linearise import linearise, undamped_modes
from washlab.machine.linear.modal_target import Coordinate, coordinate_rows
from washlab.machine.model.machine_file import load_machine_toml
from washlab.pipeline.stages.update import run_update

ROOT = Path(__file__).resolve().parents[2]
PAPER = ROOT / "data" / "machines" / "paper.toml"

# the survey's stated uncertainty, fixed before any run: 0.5 % per frequency, and the
# criterion: every free parameter within one stated standard error of the truth
FREQUENCY_UNCERTAINTY = 0.005
# six parameters perturbed by up to +-30 % (factors of the paper machine's values)
TRUTH = {"K_x' lower": ("strut_*.bushing_lower.K_x", 0.7), "K_x' upper": ("strut_*.bushing_upper.K_x", 1.3),
         "foot K(z)": (("foot_*.k0", "foot_*.k1", "foot_*.k2", "foot_*.k3"), 0.8),
         "foot k_x": ("foot_*.k_x", 1.25), "foot k_y": ("foot_*.k_y", 0.75),
         "top spring": ("top_spring_*.k_t", 1.2)}
# and one the undamped modes cannot see: the feet's lateral damping
UNSEEN = ("foot c_x", "foot_*.c_x")
# the survey's coordinates: the tub's top centre (the hall sensor's point P_TC) in x, y, z,
# two strut tops and a top-spring point on the tub; a foot point in x, y, z, another foot
# and the back top-spring point on the housing
POINTS = [("tub", "P_TC", d) for d in "xyz"] + [("tub", "Q_LF", "z"), ("tub", "Q_RB", "z"), ("tub", "T_F", "y")] \
    + [("housing", "R_LF", d) for d in "xyz"] + [("housing", "R_RB", "z"), ("housing", "S_B", "x"),
                                                  ("housing", "S_B", "y")]


def _free_file(tmp_path: Path, target: Path) -> Path:
    entries = []
    for label, (target_addr, _) in TRUTH.items():
        addr = [target_addr] if isinstance(target_addr, str) else list(target_addr)
        entries.append(f'[[free]]\nlabel = "{label}"\ntarget = {json.dumps(addr)}\nfactors = [0.5, 2.0]\n')
    entries.append(f'[[free]]\nlabel = "{UNSEEN[0]}"\ntarget = "{UNSEEN[1]}"\nfactors = [0.5, 2.0]\n')
    path = tmp_path / "update.toml"
    path.write_text(f'[update]\nname = "survey"\ntarget = "{target.name}"\n\n' + "\n".join(entries))
    return path


def _survey(tmp_path: Path, spec) -> Path:
    """The perturbed machine's twelve frequencies and mode shapes at POINTS, as a target."""
    setting = {}
    for addr, factor in TRUTH.values():
        for a in ([addr] if isinstance(addr, str) else addr):
            setting.update({k: v * factor for k, v in _values(spec, a).items()})
    lin = linearise(apply_setting(spec, None, setting)[0])
    f, Phi = undamped_modes(lin)
    coords = [Coordinate(body, tuple(spec.point(p)), tuple(float(c == d) for c in "xyz")) for body, p, d in POINTS]
    S = coordinate_rows(lin, coords) @ Phi
    text = ['[target]\nname = "survey"\nkind = "modes"\n'
            f"frequency_uncertainty = {FREQUENCY_UNCERTAINTY}\n\n[modes]\n"
            f"frequencies_hz = {json.dumps(f.tolist())}\nshapes = {json.dumps(S.T.tolist())}\n"]
    for c in coords:
        text.append(f'\n[[coordinate]]\nbody = "{c.body}"\npoint = {json.dumps([float(v) for v in c.point])}\n'
                    f"direction = {json.dumps(list(c.direction))}\nunit = \"m\"\n")
    path = tmp_path / "survey.toml"
    path.write_text("".join(text))
    return path


def _values(spec, pattern: str) -> dict:
    from washlab.machine.linear.addresses import expand_target
    return {a: b for a, b, _ in expand_target(pattern, spec)}


@pytest.mark.slow
def test_a_perturbed_machine_is_recovered_within_the_stated_errors(tmp_path):
    spec = load_machine_toml(PAPER)
    free = _free_file(tmp_path, _survey(tmp_path, spec))
    s = run_update(free, out_dir=tmp_path / "out", machine_file=PAPER, workers=0, progress=False)
    assert s["converged"]
    ident = s["identifiability"]["parameters"]
    for label, (_, factor) in TRUTH.items():
        x, sigma = math.log(s["values"][label]), ident[label]["sigma_x"]
        assert ident[label]["identifiable"], label
        assert sigma < 0.1, label                     # the survey determines it (to 10 %)
        assert abs(x - math.log(factor)) <= sigma, (label, s["values"][label], factor, sigma)
    assert UNSEEN[0] in s["identifiability"]["not_identifiable"]
    assert ident[UNSEEN[0]]["sigma_x"] is None and s["stderr"][UNSEEN[0]] is None
    assert s["max_frequency_error"] < 1e-3
    # paired by the survey's shapes: each mode's MAC with its model mode
    assert min(r["mac"] for r in s["modes"] if r["quantity"] == "frequency") > 0.99
    assert json.loads((tmp_path / "out" / "update.json").read_text())["values"] == s["values"]


@pytest.mark.slow
def test_appendix_a_update_is_stored_with_its_per_mode_residual(tmp_path):
    # three of the Appendix A update's parameters freed again around data/machines/appendix_a.toml
    # (the whole update from the paper machine: docs/notes/appendix-a-update.md)
    update = tmp_path / "update.toml"
    update.write_text(f'[update]\nname = "appendix-a-again"\ntarget = "{ROOT / "data" / "published" / "appendix_a.toml"}"\n\n'
                      '[[free]]\nlabel = "K_x\' lower"\ntarget = "strut_*.bushing_lower.K_x"\nrange = [0.2, 60]\n'
                      'unit = "Nm/deg"\n\n[[free]]\nlabel = "foot k_y"\ntarget = "foot_*.k_y"\nrange = [100, 5000]\n'
                      'unit = "N/mm"\n\n[[free]]\nlabel = "foot contact z"\ntarget = "points.R_*.z"\n'
                      'range = [-150, 0]\nunit = "mm"\n')
    machine = ROOT / "data" / "machines" / "appendix_a.toml"
    db = tmp_path / "params.db"
    s = run_update(update, out_dir=tmp_path / "out", machine_file=machine, db_path=db, store=True,
                   workers=0, progress=False)
    assert s["converged"] and s["max_frequency_error"] < 0.05
    name = s["stored"]["variant"]
    assert name == "appendix-a+update:appendix-a-again"
    with open_db(db) as conn:
        slots = assignments(conn, name)
        rec = get_record(conn, slots["foot_LF"])
        run = conn.execute("SELECT kind, inputs FROM runs WHERE id = ?", (rec.run_id,)).fetchone()
    per_mode = rec.errors["modal_residual"]["modes"]
    assert [r["mode"] for r in per_mode if r["quantity"] == "frequency"] == list(range(1, 13))
    assert [r["ratio"] for r in per_mode] == pytest.approx([r["ratio"] for r in s["modes"]])
    assert {r["quantity"] for r in per_mode} == {"frequency", "tub block", "housing block"}
    assert rec.extra["model_update"]["identifiability"]["parameters"]["foot k_y"]["identifiable"]
    assert rec.params["k_y"].vary and not rec.params["k_x"].vary and rec.params["k_y"].stderr > 0
    assert run["kind"] == "update" and "appendix_a.toml" in run["inputs"]
    variant = resolve_variant(db, name)
    assert variant.points["R_LF"][2] == pytest.approx(s["setting"]["points.R_LF.z"])
    assert variant.components["foot_RB"].params["k_y"] == pytest.approx(s["setting"]["foot_RB.k_y"])
    # the same update again changes nothing
    again = run_update(update, out_dir=tmp_path / "out", machine_file=machine, db_path=db, store=True,
                       workers=0, progress=False)
    assert again["stored"]["unchanged"] and again["stored"]["variant"] == name
    assert np.isclose(again["values"]["foot k_y"], s["values"]["foot k_y"])
