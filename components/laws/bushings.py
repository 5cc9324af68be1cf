"""Rubber bushing law, Eq. (15): linear rotational springs with damping.

The bending angle of the strut is projected onto the x' and y' axes of the strut's local
frame (x'y'z', z' along the strut); there is no torque about z'. The stiffnesses are the
static values identified on the bushing rig (angle-torque cycles of a slow sweep about one
axis); the damping could not be measured on that rig and is a held parameter.

The machine runs Eq. (15) as Exudyn's built-in linear connectors, with constants taken from
evaluations of this law (`washlab.machine.forces.elements.bushing_constants`); the bushing
rig's fit evaluates it about the cycle's axis (`washlab.components.fitting.forward`).
"""
from __future__ import annotations

from washlab.components.laws.ops import NUMPY


def bushing_torque(theta_x, theta_y, omega_x, omega_y, *, K_x, K_y, C_x, C_y, ops=NUMPY):
    """Eq. (15): T = K theta + C theta_dot, per axis (`bushing_axis_torque` about each).

    theta_x, theta_y: bending angles about x' and y', rad; omega_x, omega_y: their rates,
    rad/s; K_x, K_y: N m/rad; C_x, C_y: N m s/rad. Returns (T_x, T_y), N m, positive
    resisting a positive angle.

    >>> [round(float(t), 4) for t in bushing_torque(0.01, 0.0, 0.0, 0.1,
    ...     K_x=1604.3, K_y=160.4, C_x=2.29, C_y=2.29)]
    [16.043, 0.229]
    """
    return (bushing_axis_torque(theta_x, omega_x, K=K_x, C=C_x, ops=ops),
            bushing_axis_torque(theta_y, omega_y, K=K_y, C=C_y, ops=ops))


def bushing_axis_torque(theta, omega, *, K, C, ops=NUMPY):
    """Eq. (15) about one axis: T = K theta + C omega (rad, rad/s, N m/rad, N m s/rad -> N m).

    >>> float(bushing_axis_torque(0.01, 0.1, K=1604.3, C=2.29))
    16.272
    """
    return K * ops.array(theta) + C * ops.array(omega)
