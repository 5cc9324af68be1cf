"""Joints of Fig. 3 as Exudyn generic joints.

Body frames coincide with the global frame at the reference configuration (see
`washlab.machine.parts.bodies`), so a joint frame given in global axes at the reference serves
as the local rotation of both its markers.

- Hooke joint (piston-tub at Q, cylinder-housing at P): the three translations and the
  twist about the strut axis z' are locked, bending about x' and y' is free.
- Cylindrical joint (piston-cylinder): sliding along and turning about z' are free.
- Driven revolute joint (drum-tub, motor rotor-tub in the full formulation): all six
  relative coordinates locked, the rotation about the spin axis prescribed by the scenario.
"""
from __future__ import annotations

import numpy as np
from exudyn.itemInterface import (MarkerBodyPosition, MarkerBodyRigid, ObjectJointGeneric,
                                  ObjectJointSpherical)

HOOKE = [1, 1, 1, 0, 0, 1]
CYLINDRICAL = [1, 1, 0, 1, 1, 0]
LOCKED = [1, 1, 1, 1, 1, 1]


def strut_frame(P, Q) -> np.ndarray:
    """The strut's local frame x'y'z' at rest (columns, global axes): z' from the housing
    point P to the tub point Q, y' along global y (Section 3.1), x' = y' x z'."""
    z = np.asarray(Q, float) - np.asarray(P, float)
    z /= np.linalg.norm(z)
    y = np.array([0.0, 1.0, 0.0])
    y = y - (y @ z) * z
    y /= np.linalg.norm(y)
    return np.column_stack([np.cross(y, z), y, z])


def axis_frame(axis) -> np.ndarray:
    """A right-handed frame (columns) whose z axis is `axis`."""
    z = np.asarray(axis, float) / np.linalg.norm(axis)
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])


def rigid_marker(mbs, body: int, body_com, point) -> int:
    """A rigid marker on `body` at the global reference `point`."""
    local = (np.asarray(point, float) - np.asarray(body_com, float)).tolist()
    return mbs.AddMarker(MarkerBodyRigid(bodyNumber=body, localPosition=local))


def position_marker(mbs, body: int, body_com, point) -> int:
    local = (np.asarray(point, float) - np.asarray(body_com, float)).tolist()
    return mbs.AddMarker(MarkerBodyPosition(bodyNumber=body, localPosition=local))


def generic_joint(mbs, m0: int, m1: int, frame: np.ndarray, axes, name: str = "",
                  offset=None) -> int:
    """A generic joint between markers m0 and m1 with joint frame `frame` (columns, global
    at reference). `offset(t)` -> angle about the joint's z axis prescribes that rotation."""
    kwargs = {}
    if offset is not None:
        def offset_uf(mbs_, t, item, params):
            return [0.0, 0.0, 0.0, 0.0, 0.0, offset(t)]
        kwargs["offsetUserFunction"] = offset_uf
    R = np.asarray(frame, float).tolist()
    return mbs.AddObject(ObjectJointGeneric(name=name, markerNumbers=[m0, m1], constrainedAxes=list(axes),
                                            rotationMarker0=R, rotationMarker1=R,
                                            **kwargs))


def spherical_joint(mbs, m0: int, m1: int, name: str = "") -> int:
    return mbs.AddObject(ObjectJointSpherical(name=name, markerNumbers=[m0, m1]))
