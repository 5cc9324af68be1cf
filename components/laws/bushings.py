"""Rubber bushing law, Eq. (15): linear rotational springs with damping.

The bending angle of the strut is projected onto the x' and y' axes of the strut's local
frame (x'y'z', z' along the strut); there is no torque about z'. The stiffnesses are the
static values identified on the bushing rig (angle-torque cycles of a slow sweep about one
axis); the damping could not be measured on that rig and is a held parameter.
"""
from __future__ import annotations

import numpy as np


def bushing_torque(theta_x, theta_y, omega_x, omega_y, *, K_x, K_y, C_x, C_y):
    """Eq. (15): T = K theta + C theta_dot, per axis.

    theta_x, theta_y: bending angles about x' and y', rad; omega_x, omega_y: their rates,
    rad/s; K_x, K_y: N m/rad; C_x, C_y: N m s/rad. Returns (T_x, T_y), N m, positive
    resisting a positive angle.

    >>> [round(float(t), 4) for t in bushing_torque(0.01, 0.0, 0.0, 0.1,
    ...     K_x=1604.3, K_y=160.4, C_x=2.29, C_y=2.29)]
    [16.043, 0.229]
    """
    t_x = K_x * np.asarray(theta_x, dtype=float) + C_x * np.asarray(omega_x, dtype=float)
    t_y = K_y * np.asarray(theta_y, dtype=float) + C_y * np.asarray(omega_y, dtype=float)
    return t_x, t_y


def bushing_axis_torque(theta, omega, *, K, C):
    """Eq. (15) about one axis: T = K theta + C omega (rad, rad/s, N m/rad, N m s/rad -> N m)."""
    return K * np.asarray(theta, dtype=float) + C * np.asarray(omega, dtype=float)
