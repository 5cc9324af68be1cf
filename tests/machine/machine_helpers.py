"""Shared helpers of the machine-model tests (not a test module)."""
from __future__ import annotations

import copy
import warnings

import numpy as np

from washlab.machine.model.spec import ComponentChoice, PAPER_MACHINE
from washlab.machine.model.machine_file import load_machine_toml, read_machine_file
from washlab.machine.solve.scenarios import RPM, Scenario


def paper_spec():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return load_machine_toml(PAPER_MACHINE)


def library_record(family: str, model: str) -> dict:
    """Section 4.2's identified parameters of a model (data/machines/paper.toml records)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for r in read_machine_file(PAPER_MACHINE).library:
            if r.family == family and r.model == model:
                return dict(r.params)
    raise KeyError(f"{family}/{model}")


def with_dampers(spec, model: str):
    out = copy.deepcopy(spec)
    params = library_record("strut_damper", model)
    for s in ("LF", "LB", "RF", "RB"):
        out.components[f"strut_{s}.damper"] = ComponentChoice("strut_damper", model, params, "test")
    return out


def spin_scenario(times, rpm, unbalance=0.5, rate=1000.0) -> Scenario:
    return Scenario("test", np.asarray(times, float), np.asarray(rpm, float) * RPM, unbalance,
                    np.array([0.0, -0.167, 0.215]), rate=rate, tacho_rate=5000.0, tacho_pulses_per_rev=4)


def free_run(machine, end: float, step: float, v0=None):
    """Integrate `machine` (equilibrium already solved) from initial velocities v0 (full
    ODE2 vector) for `end` s; returns (t, tub coordinates, tub velocities, housing coords,
    housing velocities) at every step."""
    import exudyn as exu
    from exudyn.itemInterface import SensorNode

    from washlab.machine.solve.simulate import SolverOptions, dynamic_settings

    mbs = machine.mbs
    sens = {}
    for name in ("tub", "housing"):
        for kind in ("Coordinates", "Coordinates_t"):
            sens[name, kind] = mbs.AddSensor(SensorNode(
                nodeNumber=machine.nodes[name], storeInternal=True,
                outputVariableType=getattr(exu.OutputVariableType, kind)))
    mbs.Assemble()
    from washlab.machine.assembly.equilibrium import solve_equilibrium
    solve_equilibrium(machine)
    if v0 is not None:
        mbs.systemData.SetODE2Coordinates_t(np.asarray(v0, float), configuration=exu.ConfigurationType.Initial)
    machine.batch.step = step
    mbs.SolveDynamic(dynamic_settings(end, SolverOptions(step=step), step))
    out = [mbs.GetSensorStoredData(sens["tub", "Coordinates"])[:, 0]]
    for name in ("tub", "housing"):
        for kind in ("Coordinates", "Coordinates_t"):
            out.append(mbs.GetSensorStoredData(sens[name, kind])[:, 1:])
    return out
