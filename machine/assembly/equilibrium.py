"""Static equilibrium of the assembled machine, and how close it is to Table 4.

The paper designs the preloads (strut spring length offset, top-spring stretch, foot
compression) so that the equilibrium is close to the positions of Table 4, and starts
every simulation from it (Section 3.2). `solve_equilibrium` finds it with the spin at
standstill and the internal states of the stateful laws relaxed, makes it the initial
state of the system and reports the displacement of each body from its Table 4 position.
"""
from __future__ import annotations

import exudyn as exu
import numpy as np

from washlab.machine.errors import MachineInputError


def static_settings():
    s = exu.SimulationSettings()
    s.staticSolver.numberOfLoadSteps = 4
    s.staticSolver.newton.relativeTolerance = 1e-10
    s.staticSolver.newton.absoluteTolerance = 1e-8
    s.staticSolver.newton.maxIterations = 50
    s.staticSolver.verboseMode = 0
    s.solution.file.write = False   # never a solution/ folder in the user's cwd (was solutionSettings.writeSolutionToFile)
    s.staticSolver.adaptiveStep = True
    s.linearSolver.solverType = exu.LinearSolverType.EigenSparse   # was linearSolverType
    return s


def solve_equilibrium(machine) -> dict:
    """Solve, store as the initial state, and return the report:
    {"bodies": {name: {"dx_mm": [...], "rotation_deg": [...]}}, "max_translation_mm",
     "max_rotation_deg", "foot_forces_N": {...}, "strut_forces_N": {...}}."""
    mbs = machine.mbs
    machine.set_static(True)
    try:
        ok = mbs.SolveStatic(static_settings())
    except Exception as exc:        # Exudyn raises a bare SolverError
        ok = False
        why = str(exc)
    else:
        why = ""
    finally:
        machine.set_static(False)
    if not ok:
        raise MachineInputError(f"machine '{machine.spec.name}': no static equilibrium found ({why}); "
                                "check the preloads (strut spring offset, feet) and masses")
    q = mbs.systemData.GetODE2Coordinates(configuration=exu.ConfigurationType.Current)
    mbs.systemData.SetODE2Coordinates(q, configuration=exu.ConfigurationType.Initial)
    zero = np.zeros(len(q))
    mbs.systemData.SetODE2Coordinates_t(zero, configuration=exu.ConfigurationType.Initial)
    mbs.systemData.SetODE2Coordinates_tt(zero, configuration=exu.ConfigurationType.Initial)
    ae = mbs.systemData.GetAECoordinates(configuration=exu.ConfigurationType.Current)
    mbs.systemData.SetAECoordinates(ae, configuration=exu.ConfigurationType.Initial)
    machine.reset_states(0.0)
    return equilibrium_report(machine)


def equilibrium_report(machine) -> dict:
    mbs = machine.mbs
    out = exu.OutputVariableType
    bodies = {}
    for name, node in machine.nodes.items():
        if name == "unbalance":
            continue
        x = np.asarray(mbs.GetNodeOutput(node, out.Position, configuration=exu.ConfigurationType.Current))
        A = np.asarray(mbs.GetNodeOutput(node, out.RotationMatrix,
                                         configuration=exu.ConfigurationType.Current)).reshape(3, 3)
        if name in ("drum", "motor_rotor"):
            continue
        rot = _rotation_vector(A)
        bodies[name] = {"dx_mm": ((x - machine.com[name]) * 1e3).round(4).tolist(),
                        "rotation_deg": np.degrees(rot).round(5).tolist()}
    batch = machine.batch
    batch.reset(0.0)
    last = batch.last
    feet = {s: float(f) for s, f in zip(machine.feet, last["foot_force"])}
    struts = {s: float(f) for s, f in zip(machine.struts, last["strut_force"])}
    main = [bodies[n] for n in ("tub", "housing")]
    return {"bodies": bodies,
            "max_translation_mm": float(max(np.abs(b["dx_mm"]).max() for b in main)),
            "max_rotation_deg": float(max(np.abs(b["rotation_deg"]).max() for b in main)),
            "foot_forces_N": feet, "strut_forces_N": struts}


def _rotation_vector(A: np.ndarray) -> np.ndarray:
    angle = np.arccos(np.clip((np.trace(A) - 1.0) / 2.0, -1.0, 1.0))
    if angle < 1e-12:
        return 0.5 * np.array([A[2, 1] - A[1, 2], A[0, 2] - A[2, 0], A[1, 0] - A[0, 1]])
    w = np.array([A[2, 1] - A[1, 2], A[0, 2] - A[2, 0], A[1, 0] - A[0, 1]])
    return angle / (2.0 * np.sin(angle)) * w
