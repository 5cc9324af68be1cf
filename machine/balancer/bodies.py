"""A carrier with the balls as rigid bodies on revolute joints (formulation "bodies").

The tub a rigid body on the carrier's suspension (at its centre of mass, preloaded so that
the reference pose is static), the drum + unbalance a second rigid body on a generic joint
to the tub whose rotation about the drum axis is the prescribed drum angle, and the balls
of `washlab.machine.balancer.balls.attach_balancer`, which works the same on any carrier
body, the full machine included. The same mechanics as the tree formulation
(`washlab.machine.balancer.tree`; tests/machine/test_balancer_tree.py compares them), in
redundant coordinates: the reference the tree is checked against.
"""
from __future__ import annotations

import exudyn as exu
import exudyn.itemInterface as ei
import numpy as np
from exudyn.rigidBodyUtilities import RotationMatrix2EulerParameters

from washlab.machine.balancer.balls import attach_balancer, ball_moments_and_angles
from washlab.machine.balancer.carrier import CarrierSpec, held_masses, rotating_drum, suspension_laws
from washlab.machine.balancer.case import (BalancerScenario, Case, carrier_run, solve_carrier,
                                           solver_settings)
from washlab.machine.balancer.spec import BalancerSpec
from washlab.machine.errors import MachineInputError
from washlab.machine.parts.bodies import inertia6


def check_carrier(carrier: CarrierSpec) -> None:
    if carrier.rotors or carrier.suspension_point is not None:
        raise MachineInputError(f"{carrier.source or 'carrier'}: the 'bodies' formulation takes only the "
                                "uncoupled carrier (no rotors, suspension at the tub's CoM); use 'tree'")


def add_tub_and_drum(mbs, carrier: CarrierSpec, scenario: BalancerScenario, drum) -> tuple[int, int]:
    """The tub and the drum + unbalance (reference point the drum centre, axes of its
    frame) on a generic joint turning it by the drum angle. Returns (tub, drum) bodies."""
    tub_node = mbs.AddNode(ei.NodeRigidBodyEP(referenceCoordinates=list(carrier.tub_com) + [1, 0, 0, 0]))
    tub = mbs.AddObject(ei.ObjectRigidBody(physicsMass=carrier.tub_mass,
                                           physicsInertia=inertia6(carrier.tub_inertia),
                                           nodeNumber=tub_node))
    inertia = drum.inertia
    drum_node = mbs.AddNode(ei.NodeRigidBodyEP(
        referenceCoordinates=list(carrier.drum_centre) + list(RotationMatrix2EulerParameters(drum.frame))))
    body = mbs.AddObject(ei.ObjectRigidBody(
        physicsMass=drum.mass, physicsCenterOfMass=drum.com.tolist(), nodeNumber=drum_node,
        physicsInertia=[inertia[0, 0], inertia[1, 1], inertia[2, 2], inertia[1, 2], inertia[0, 2], inertia[0, 1]]))
    m_tub_drum = mbs.AddMarker(ei.MarkerBodyRigid(bodyNumber=tub, localPosition=list(carrier.drum_centre - carrier.tub_com)))
    m_drum = mbs.AddMarker(ei.MarkerBodyRigid(bodyNumber=body, localPosition=[0.0, 0.0, 0.0]))

    def drum_offset(mbs, t, itemNumber, p):
        return [0.0, 0.0, 0.0, 0.0, 0.0, scenario.angle(t)]

    def drum_offset_t(mbs, t, itemNumber, p):
        return [0.0, 0.0, 0.0, 0.0, 0.0, scenario.speed(t)]

    mbs.AddObject(ei.ObjectJointGeneric(markerNumbers=[m_tub_drum, m_drum], constrainedAxes=[1] * 6,
                                        rotationMarker0=drum.frame.tolist(), rotationMarker1=np.eye(3).tolist(),
                                        offsetUserFunction=drum_offset, offsetUserFunction_t=drum_offset_t))
    return tub, body


def add_suspension(mbs, ground: int, tub: int, carrier: CarrierSpec, masses, g) -> None:
    """The suspension at the carrier's CoM, preloaded so that the reference pose is static,
    and the weights of the tub and the drum."""
    k, c, preload = suspension_laws(carrier, masses, g)
    m_ground = mbs.AddMarker(ei.MarkerBodyRigid(bodyNumber=ground, localPosition=list(carrier.tub_com)))
    m_tub = mbs.AddMarker(ei.MarkerBodyRigid(bodyNumber=tub, localPosition=[0.0, 0.0, 0.0]))
    mbs.AddObject(ei.ObjectConnectorRigidBodySpringDamper(
        markerNumbers=[m_ground, m_tub], stiffness=k.tolist(), damping=c.tolist(), offset=preload.tolist()))


def run_bodies_case(carrier: CarrierSpec, scenario: BalancerScenario, balancer: BalancerSpec | None,
                    case: Case, gravity):
    """The case in the "bodies" formulation; returns a BalancerRun."""
    check_carrier(carrier)
    g = np.asarray(gravity, dtype=float)
    sc = exu.SystemContainer()
    mbs = sc.AddSystem()
    ground = mbs.AddObject(ei.ObjectGround())
    drum = rotating_drum(carrier, unbalance_radius=scenario.unbalance_radius,
                         unbalance_offset=case.unbalance_offset, unbalance_mass=case.unbalance_mass, gravity=g)
    tub, drum_body = add_tub_and_drum(mbs, carrier, scenario, drum)
    attached, planes = None, []
    if balancer is not None:
        attached = attach_balancer(mbs, balancer, carrier_body=tub, carrier_position=carrier.tub_com,
                                   carrier_rotation=np.eye(3), drum_centre=carrier.drum_centre - carrier.tub_com,
                                   drum_axis=carrier.drum_axis, drum_speed=scenario.speed,
                                   step_size=scenario.step_size, gravity=g)
        planes = zip(attached.centres, attached.frames, attached.initial_angles)
    add_suspension(mbs, ground, tub, carrier, held_masses(carrier, drum, planes, balancer), g)
    for body in (tub, drum_body):
        mbs.AddLoad(ei.LoadMassProportional(markerNumber=mbs.AddMarker(ei.MarkerBodyMass(bodyNumber=body)),
                                            loadVector=g.tolist()))

    stored = exu.OutputVariableType
    s_drum = mbs.AddSensor(ei.SensorBody(bodyNumber=drum_body, localPosition=drum.com.tolist(),
                                         outputVariableType=stored.Position, storeInternal=True))
    s_tub_pos = mbs.AddSensor(ei.SensorBody(bodyNumber=tub, outputVariableType=stored.Position, storeInternal=True))
    s_tub_rot = mbs.AddSensor(ei.SensorBody(bodyNumber=tub, outputVariableType=stored.RotationMatrix,
                                            storeInternal=True))
    s_balls = attached.ball_positions_sensors(mbs) if attached is not None else []

    mbs.Assemble()
    wall = solve_carrier(mbs, solver_settings(scenario, case.end_time, exu.LinearSolverType.EigenSparse))

    drum_xyz = mbs.GetSensorStoredData(s_drum)
    time = drum_xyz[:, 0]
    com = drum.mass * drum_xyz[:, 1:4]
    ball_angles = None
    m_rot_total = drum.mass
    if attached is not None:
        tub_xyz = mbs.GetSensorStoredData(s_tub_pos)[:, 1:4]
        tub_rot = mbs.GetSensorStoredData(s_tub_rot)[:, 1:10].reshape(-1, 3, 3)
        moments, ball_angles = ball_moments_and_angles(mbs, s_balls, attached, balancer.ball_mass,
                                                       tub_rot, tub_xyz)
        com = com + moments
        m_rot_total = drum.mass + balancer.total_mass
    com /= m_rot_total
    return carrier_run(time, com, scenario, balancer, wall, ball_angles)
