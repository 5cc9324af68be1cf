"""Steps of `assemble`: how the struts' and feet's laws reach Exudyn (AssemblyOptions.forces).

- "batch" (`washlab.machine.forces.batch`): each strut and foot a native linear connector
  with its tangent (what Newton's matrix sees), the laws evaluated together in Python as
  one force and one torque on the tub and on the housing, the tangent connectors' forces
  cancelled in them;
- "native" (`washlab.machine.native.forces`): each law compiled into its connector, the
  Maxwell branch of a foot a connector of its own, the foot forces logged by C++ sensors;
  the spinning parts' loads that no body or compiled connector carries stay Python loads.
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from exudyn.itemInterface import (LoadForceVector, LoadTorqueVector, MarkerBodyRigid,
                                  ObjectConnectorCartesianSpringDamper, ObjectConnectorSpringDamper)

from washlab.machine.forces.batch import ForceBatch
from washlab.machine.native import forces as native


@dataclass(frozen=True)
class ForcePath:
    """The steps of one force path."""

    strut: Callable          # (build, s, Strut, marker P, marker Q) -> connector
    foot: Callable           # (build, s, Foot, (K, C) tangent, ground marker, housing marker) -> connector
    evaluation: Callable     # (build) -> None: sets machine.batch and adds its loads
    unsupported: Callable    # spec -> slots whose law the path cannot build


def batch_strut(b, s: str, strut, m_P: int, m_Q: int) -> int:
    return b.mbs.AddObject(ObjectConnectorSpringDamper(
        name=f"strut_{s}_tangent", markerNumbers=[m_P, m_Q],
        stiffness=strut.tangent(), referenceLength=strut.length_ref, damping=0.0))


def batch_foot(b, s: str, foot, tangent, m_ground: int, m_housing: int) -> int:
    K, C = tangent
    return b.mbs.AddObject(ObjectConnectorCartesianSpringDamper(
        name=f"foot_{s}_tangent", markerNumbers=[m_ground, m_housing], stiffness=K, damping=C))


def batch_loads(b, body: str, batch, force: int) -> tuple[int, int]:
    """The batch's force and torque (global) at the node of `body`: entries `force` and
    `force` + 1 of `batch.evaluate(t)`."""
    mbs = b.mbs
    marker = mbs.AddMarker(MarkerBodyRigid(bodyNumber=b.machine.bodies[body], localPosition=[0.0, 0.0, 0.0]))
    f = mbs.AddLoad(LoadForceVector(markerNumber=marker, bodyFixed=False,
                                    loadVectorUserFunction=lambda m, t, v: batch.evaluate(t)[force]))
    T = mbs.AddLoad(LoadTorqueVector(markerNumber=marker, bodyFixed=False,
                                     loadVectorUserFunction=lambda m, t, v: batch.evaluate(t)[force + 1]))
    return f, T


def batch_evaluation(b) -> None:
    """The struts and feet (and the spinning parts) as loads on the tub and the housing."""
    machine = b.machine
    batch = ForceBatch(machine, machine.struts, machine.feet, b.foot_tangents)
    machine.batch = batch
    machine.batch_loads += batch_loads(b, "tub", batch, 0)
    machine.batch_loads += batch_loads(b, "housing", batch, 2)


def native_strut(b, s: str, strut, m_P: int, m_Q: int) -> int:
    return native.add_strut(b.mbs, strut, m_P, m_Q, f"strut_{s}")


def native_foot(b, s: str, foot, tangent, m_ground: int, m_housing: int) -> int:
    connector, b.maxwell[s] = native.add_foot(b.mbs, foot, m_ground, m_housing, f"foot_{s}")
    return connector


def native_evaluation(b) -> None:
    """The once-per-step work of the native items (`NativeForces`), the C++ foot-force
    sensors, and the spinning parts' loads on the tub where no compiled connector carries
    them (a force only with the unbalance among them)."""
    machine = b.machine
    batch = native.NativeForces(machine, machine.struts, machine.feet, b.foot_tangents, b.maxwell,
                                b.drives, b.spin_tub)
    batch.add_force_sensors()
    machine.batch = batch
    if machine.spin_loads is None or b.spin_tub is not None:
        return
    mbs = b.mbs
    marker = mbs.AddMarker(MarkerBodyRigid(bodyNumber=machine.bodies["tub"], localPosition=[0.0, 0.0, 0.0]))
    machine.batch_loads.append(mbs.AddLoad(LoadTorqueVector(
        markerNumber=marker, bodyFixed=False,
        loadVectorUserFunction=lambda m, t, v: batch.spin_load(t)[1])))
    if machine.spin_loads.unbalance is not None:
        machine.batch_loads.insert(0, mbs.AddLoad(LoadForceVector(
            markerNumber=marker, bodyFixed=False,
            loadVectorUserFunction=lambda m, t, v: batch.spin_load(t)[0])))


FORCE_PATHS = {
    "batch": ForcePath(batch_strut, batch_foot, batch_evaluation, lambda spec: []),
    "native": ForcePath(native_strut, native_foot, native_evaluation, native.unsupported),
}
