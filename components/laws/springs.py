"""Spring laws of the stiffness functional components, Eq. (2)-(3).

Both take the spring's current length (m) and return its force (N), positive pushing the
spring's ends apart. They are written over an `ops` namespace (numpy by default; see
`washlab.components.laws.ops`), so that the machine's compiled strut is made from the same
body.
"""
from __future__ import annotations

from washlab.components.laws.ops import NUMPY


def strut_spring(length, *, k_s, z0, ops=NUMPY):
    """Strut spring with lift-off, Eq. (2): F = k_s max(0, z0 - length).

    length: current spring length, m; k_s: stiffness, N/m; z0: unloaded length, m.
    The spring sits loose in its mounting, so it cannot pull: longer than z0 it carries
    nothing. Returns N (positive in compression).

    >>> round(float(strut_spring(0.072, k_s=2900.0, z0=0.110)), 6)
    110.2
    >>> float(strut_spring(0.120, k_s=2900.0, z0=0.110))
    0.0
    """
    return k_s * ops.max(0.0, z0 - ops.array(length))


def top_spring(length, *, k_t, x0, ops=NUMPY):
    """Stabilising top spring, Eq. (3): F = k_t (x0 - length).

    length: current length, m; k_t: stiffness, N/m; x0: unloaded length, m. Positive when
    compressed, negative (pulling) when stretched: the top springs are pre-loaded in
    tension and centre the tub along y. Returns N.

    >>> round(float(top_spring(0.171, k_t=1500.0, x0=0.134)), 6)
    -55.5
    """
    return k_t * (x0 - ops.array(length))
