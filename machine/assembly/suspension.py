"""Steps of `assemble`: the suspension between the housing and the tub, and the feet.

Per strut (Fig. 3) a piston (Hooke joint to the tub at Q) and a cylinder (Hooke joint to
the housing at P) on a cylindrical joint, the two bushings (Eq. 15) as native linear
connectors at the Hooke joints, and the strut's spring and damper between P and Q as the
force path's connector (`washlab.machine.assembly.force_paths`). The feet stand on a ground
plane at the preload compression under the mean foot load; the top springs (Eq. 3) join
the housing (S) and the tub (T).

The items of one strut are added together, strut after strut, in the order Exudyn numbers
them: the order fixes the coordinates and the Newton matrix's layout.
"""
from __future__ import annotations

import numpy as np
from exudyn.itemInterface import (MarkerBodyRigid, ObjectConnectorRigidBodySpringDamper,
                                  ObjectConnectorSpringDamper)

from washlab.machine.forces import elements as fe
from washlab.machine.parts.joints import CYLINDRICAL, HOOKE, generic_joint, strut_frame

STRUTS = ("LF", "LB", "RF", "RB")
TOP_SPRINGS = (("F", "top_spring_front"), ("B", "top_spring_back"))


def add_struts(b) -> None:
    """Every strut: its bodies, joints, bushings and force element."""
    offset = float(b.spec.assumption("strut_spring_length_offset"))
    for s in STRUTS:
        add_strut(b, s, offset)


def add_strut(b, s: str, spring_offset: float) -> None:
    """Strut `s`: piston and cylinder with their joints, the bushings, the spring-damper."""
    P, Q = b.spec.point(f"P_{s}"), b.spec.point(f"Q_{s}")
    frame = strut_frame(P, Q)
    hooke_upper, hooke_lower = add_strut_bodies(b, s, P, Q, frame)
    add_bushing(b, f"strut_{s}.bushing_upper", *hooke_upper, frame)
    add_bushing(b, f"strut_{s}.bushing_lower", *hooke_lower, frame)
    length_ref = float(np.linalg.norm(Q - P))
    strut = fe.Strut(b.spec.components[f"strut_{s}.spring"], b.spec.components[f"strut_{s}.damper"],
                     length_ref, spring_offset, b.options.damping)
    b.machine.struts[s] = strut
    m_P, m_Q = b.position_marker("housing", P), b.position_marker("tub", Q)
    b.machine.strut_connectors[s] = b.force_path.strut(b, s, strut, m_P, m_Q)


def add_strut_bodies(b, s: str, P, Q, frame) -> tuple[tuple[int, int], tuple[int, int]]:
    """Piston (Hooke joint to the tub at Q) and cylinder (Hooke joint to the housing at P)
    on a cylindrical joint. Returns the marker pairs of the upper and the lower Hooke joint."""
    pis, cyl = f"piston_{s}", f"cylinder_{s}"
    b.add_body(pis, b.parts[pis])
    b.add_body(cyl, b.parts[cyl])
    mQ_tub, mQ_pis = b.rigid_marker("tub", Q), b.rigid_marker(pis, Q)
    mP_hou, mP_cyl = b.rigid_marker("housing", P), b.rigid_marker(cyl, P)
    generic_joint(b.mbs, mQ_tub, mQ_pis, frame, HOOKE, name=f"hooke_upper_{s}")
    generic_joint(b.mbs, mP_hou, mP_cyl, frame, HOOKE, name=f"hooke_lower_{s}")
    mid = b.machine.com[pis]
    generic_joint(b.mbs, b.rigid_marker(cyl, mid), b.rigid_marker(pis, mid), frame, CYLINDRICAL,
                  name=f"cylindrical_{s}")
    return (mQ_tub, mQ_pis), (mP_hou, mP_cyl)


def add_bushing(b, slot: str, m0: int, m1: int, frame) -> int:
    """The bushing of `slot` at a Hooke joint: its bending stiffness and damping about the
    strut's x' and y' (Eq. 15) as a native linear connector."""
    K, C = fe.bushing_constants(b.spec.components[slot])
    if not b.options.damping:
        C = [0.0, 0.0]
    stiff = np.diag([0.0, 0.0, 0.0, K[0], K[1], 0.0]).tolist()
    damp = np.diag([0.0, 0.0, 0.0, C[0], C[1], 0.0]).tolist()
    R = frame.tolist()
    return b.mbs.AddObject(ObjectConnectorRigidBodySpringDamper(
        name=slot, markerNumbers=[m0, m1], stiffness=stiff, damping=damp,
        rotationMarker0=R, rotationMarker1=R))


def total_mass(b) -> float:
    """The machine's mass, the unbalance's only where the machine carries one."""
    if b.unbalance != "none":
        return sum(p.mass for p in b.parts.values())
    return sum(p.mass for n, p in b.parts.items() if n != "unbalance")


def add_feet(b) -> None:
    """Every foot, its ground plane at the preload compression under the mean foot load."""
    foot_load = total_mass(b) * float(np.linalg.norm(b.gravity)) / 4.0
    for s in STRUTS:
        add_foot(b, s, foot_load)


def add_foot(b, s: str, foot_load: float) -> None:
    """Foot `s` between the ground and the housing at R, as the force path's connector."""
    R = b.spec.point(f"R_{s}")
    choice = b.spec.components[f"foot_{s}"]
    foot = fe.Foot(choice, fe.preload_compression(choice, foot_load), b.options.damping)
    tangent = foot.tangent()
    b.foot_tangents.append(tangent)
    m_g = b.mbs.AddMarker(MarkerBodyRigid(bodyNumber=b.ground, localPosition=R.tolist()))
    m_h = b.position_marker("housing", R)
    b.machine.feet[s] = foot
    b.machine.foot_connectors[s] = b.force_path.foot(b, s, foot, tangent, m_g, m_h)


def add_top_springs(b) -> None:
    """The top springs (Eq. 3) between the housing (S) and the tub (T)."""
    for s, slot in TOP_SPRINGS:
        S, T = b.spec.point(f"S_{s}"), b.spec.point(f"T_{s}")
        k, x0 = fe.top_spring_constants(b.spec.components[slot], float(np.linalg.norm(T - S)))
        b.mbs.AddObject(ObjectConnectorSpringDamper(
            name=slot, markerNumbers=[b.position_marker("housing", S), b.position_marker("tub", T)],
            stiffness=k, referenceLength=x0, damping=0.0))
