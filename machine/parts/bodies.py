"""Inertial functional components (Table 4) as Exudyn rigid bodies.

Every body's frame is the global frame at the reference configuration (Table 4 gives the
positions at static equilibrium), with its origin at the body's centre of mass. The
inertia axes of Table 4 are rotated by the z-x'-z'' angles, so each body carries its full
inertia tensor in those global axes.

The fast formulation merges the parts that turn about tub-fixed axes with constant mass
distribution (drum and motor rotor, axisymmetrised about their spin axes) into the tub,
and applies the remainder exactly as loads (see `washlab.machine.parts.spinning`).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from exudyn.itemInterface import (LoadMassProportional, MarkerBodyMass, NodePoint, NodeRigidBodyEP,
                                  NodeRigidBodyRxyz, ObjectMassPoint, ObjectRigidBody)


@dataclass
class RigidPart:
    """Mass, centre of mass (global, m) and inertia tensor about it (global axes, kg m^2)."""

    name: str
    mass: float
    com: np.ndarray
    inertia: np.ndarray

    @classmethod
    def from_body(cls, body) -> "RigidPart":
        """From a `washlab.machine.model.spec.Body` (Table 4 values in SI)."""
        J = np.asarray(body.inertia_tensor(), float)
        return cls(body.name, float(body.mass), np.array(body.com, float), 0.5 * (J + J.T))

    def inertia_about(self, point) -> np.ndarray:
        d = self.com - np.asarray(point, float)
        return self.inertia + self.mass * (d @ d * np.eye(3) - np.outer(d, d))


def combine(name: str, parts: list[RigidPart]) -> RigidPart:
    """One rigid part with the total mass, common centre of mass and inertia of `parts`."""
    mass = sum(p.mass for p in parts)
    com = sum(p.mass * p.com for p in parts) / mass
    inertia = sum(p.inertia_about(com) for p in parts)
    return RigidPart(name, mass, com, inertia)


def axisymmetrised(part: RigidPart, axis) -> RigidPart:
    """The part made rotationally symmetric about `axis` through its centre of mass:
    same polar moment, transverse moment the mean of the two transverse ones. This is the
    spin-averaged inertia a rotor shows to a frame it turns in."""
    e = np.asarray(axis, float) / np.linalg.norm(axis)
    polar = e @ part.inertia @ e
    transverse = 0.5 * (np.trace(part.inertia) - polar)
    J = transverse * (np.eye(3) - np.outer(e, e)) + polar * np.outer(e, e)
    return RigidPart(part.name, part.mass, part.com.copy(), J)


def inertia6(J: np.ndarray) -> list[float]:
    """Exudyn's 6-vector of an inertia tensor: [Jxx, Jyy, Jzz, Jyz, Jxz, Jxy]."""
    return [J[0, 0], J[1, 1], J[2, 2], J[1, 2], J[0, 2], J[0, 1]]


def add_rigid_body(mbs, part: RigidPart, gravity, *, spinning: bool = False):
    """Add `part` to `mbs`: node at its centre of mass, frame = global at reference.

    Small-rotation bodies use Tait-Bryan (Rxyz) coordinates (six, no extra constraint);
    spinning bodies use Euler parameters, which stay regular through any number of turns.
    Returns (node, body).
    """
    x = [float(v) for v in part.com]
    if spinning:
        node = mbs.AddNode(NodeRigidBodyEP(referenceCoordinates=x + [1.0, 0.0, 0.0, 0.0]))
    else:
        node = mbs.AddNode(NodeRigidBodyRxyz(referenceCoordinates=x + [0.0, 0.0, 0.0]))
    body = mbs.AddObject(ObjectRigidBody(name=part.name, physicsMass=part.mass,
                                         physicsInertia=inertia6(part.inertia),
                                         physicsCenterOfMass=[0.0, 0.0, 0.0], nodeNumber=node))
    marker = mbs.AddMarker(MarkerBodyMass(bodyNumber=body))
    mbs.AddLoad(LoadMassProportional(markerNumber=marker, loadVector=list(gravity)))
    return node, body


def add_point_mass(mbs, part: RigidPart, gravity):
    """A point mass (the unbalance: Table 4 gives it no inertia). Returns (node, body)."""
    node = mbs.AddNode(NodePoint(referenceCoordinates=[float(v) for v in part.com]))
    body = mbs.AddObject(ObjectMassPoint(name=part.name, physicsMass=part.mass, nodeNumber=node))
    marker = mbs.AddMarker(MarkerBodyMass(bodyNumber=body))
    mbs.AddLoad(LoadMassProportional(markerNumber=marker, loadVector=list(gravity)))
    return node, body
