"""Linearisation of the machine at its static equilibrium (Section 5.1, Appendix A).

M q'' + (D + G(omega)) q' + K q = 0 in the 12 independent coordinates of the constraint
nullspace. M, K and D come from Exudyn's numerical linearisation of the fast formulation
(system-wide differentiation, so that the struts' and feet's loads and their lever arms
are included), with the unbalance fixed to the tub at its Table 4 position.

G is the gyroscopic matrix of the spinning parts, derived here (Exudyn's own did not come
out right at speed): the drum, the motor rotor (belt ratio) and the unbalance carry the
angular momentum H e = (I_p,drum + 11 I_p,rotor + m_u r_u^2) omega e about the spin axis e,
which the tub turns with angular velocity W; the torque on the tub is -H W x e, i.e.
G = -B^T H [e]x B with B the map from the tub's rotation-coordinate rates to W.

Undamped modes (Fig. 24, 25): damping=False removes every damping term (dashpots,
friction dampers, the feet's Maxwell branch). Damped modes: eigenvalues of the
first-order system, with either the model's own linearised damping or the modal or
Rayleigh damping constructions of Section 5.1. With damping=True the feet's internal
states (the Maxwell branch's u) are states of that first-order system
(washlab.machine.linear.internal), so the branch carries c1's loss and relaxes at low
frequency instead of acting as a plain spring k4.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from washlab.machine.assembly.build import AssemblyOptions, Spin, assemble
from washlab.machine.assembly.equilibrium import solve_equilibrium
from washlab.machine.parts.spinning import gyroscopic_matrix
from washlab.machine.parts.bodies import RigidPart
from washlab.machine.parts.spinning import Rotor, SpinLoads, Unbalance
from washlab.machine.model.spec import ComponentChoice
from washlab.machine.errors import MachineInputError
from washlab.machine.forces.corner import FEET, CornerFoot, with_housing_corners
from washlab.machine.linear.internal import InternalStates, foot_states
from washlab.data import shipped
from washlab.rigs.fileio import read_toml

RPM = 2.0 * np.pi / 60.0
# Appendix A fingerprint: undamped natural frequencies of the paper's model, Hz, as
# data/paper_results.toml [appendix_a] holds them (the (3,3) reading: docs/paper-readings.md)
APPENDIX_A_HZ = tuple(float(f) for f in read_toml(shipped("paper_results.toml"), "the paper's results")["appendix_a"]["frequencies_hz"])
DOF_LABELS = ("tub x", "tub y", "tub z", "tub rot x", "tub rot y", "tub rot z",
              "housing x", "housing y", "housing z", "housing rot x", "housing rot y", "housing rot z")


@dataclass
class Linear:
    M: np.ndarray               # 12 x 12, in the nullspace coordinates
    K: np.ndarray
    D: np.ndarray
    G1: np.ndarray              # gyroscopic matrix per unit drum speed (N m s per rad/s)
    N: np.ndarray               # nullspace basis: full coordinates q = N^T eta
    T: np.ndarray               # 12 x n_eta: tub and housing displacements/rotations per eta
    axis: np.ndarray
    # damping=True: the feet's internal states as a first-order block; K and D are then
    # Exudyn's with those states held (the block adds what holding them leaves out)
    internal: InternalStates | None = None
    # the tub's and the housing's node positions at the equilibrium (m, global): the points
    # T's displacements refer to
    nodes: dict | None = None

    def G(self, omega: float) -> np.ndarray:
        return omega * self.G1


def linearise(spec, *, damping: bool = False, direction=(0.0, -1.0, 0.0)) -> Linear:
    """Linearise machine `spec` at its static equilibrium."""
    import exudyn as exu

    machine = assemble(spec, Spin(None, direction),
                       AssemblyOptions(formulation="fast", damping=damping, unbalance="rigid"))
    solve_equilibrium(machine)
    machine.batch.update_tangents(0.0, threshold=0.0)
    s = exu.SimulationSettings()
    s.staticSolver.newton.numericalDifferentiation.doSystemWideDifferentiation = True
    s.timeIntegration.newton.numericalDifferentiation.doSystemWideDifferentiation = True
    M, K, D, C, N = machine.mbs.ComputeLinearizedSystem(
        s, projectIntoConstraintNullspace=True, returnConstraintJacobian=True,
        returnConstraintNullspace=True)
    N = np.asarray(N)
    n_full = N.shape[1]
    mbs = machine.mbs
    i_tub = mbs.GetNodeODE2Index(machine.nodes["tub"])
    i_hou = mbs.GetNodeODE2Index(machine.nodes["housing"])
    B = _angular_velocity_map(machine, "tub")
    # gyroscopic matrix per rad/s of drum speed, in the full coordinates, then projected
    H1 = angular_momentum_per_speed(spec, direction)
    # the spin axis is fixed in the tub: at the equilibrium it is turned with the tub
    A_tub = np.asarray(mbs.GetNodeOutput(machine.nodes["tub"], exu.OutputVariableType.RotationMatrix)).reshape(3, 3)
    e = A_tub @ (np.asarray(direction, float) / np.linalg.norm(direction))
    Gfull = np.zeros((n_full, n_full))
    rot = slice(i_tub + 3, i_tub + 6)
    Gfull[rot, rot] = gyroscopic_matrix(H1, e, B)
    G1 = N @ Gfull @ N.T
    # tub and housing motion (displacement of the node, rotation vector) per eta
    T = np.zeros((12, N.shape[0]))
    for k, (i0, name) in enumerate(((i_tub, "tub"), (i_hou, "housing"))):
        Bk = B if name == "tub" else _angular_velocity_map(machine, "housing")
        T[6 * k:6 * k + 3] = N[:, i0:i0 + 3].T
        T[6 * k + 3:6 * k + 6] = Bk @ N[:, i0 + 3:i0 + 6].T
    internal = foot_states(machine, T) if damping else None
    nodes = {name: np.asarray(mbs.GetNodeOutput(machine.nodes[name], exu.OutputVariableType.Position), float)
             for name in ("tub", "housing")}
    return Linear(np.asarray(M), np.asarray(K), np.asarray(D), G1, N, T, e, internal, nodes)


def _angular_velocity_map(machine, body: str) -> np.ndarray:
    """B with W = B theta' for the body's rotation coordinates, at the current state (read
    from Exudyn by setting unit rates: robust to the node's rotation parametrisation)."""
    import exudyn as exu

    mbs, cfg = machine.mbs, exu.ConfigurationType.Current
    node = machine.nodes[body]
    i0 = mbs.GetNodeODE2Index(node)
    qt = mbs.systemData.GetODE2Coordinates_t(configuration=cfg)
    B = np.zeros((3, 3))
    for j in range(3):
        v = np.zeros_like(qt)
        v[i0 + 3 + j] = 1.0
        mbs.systemData.SetODE2Coordinates_t(v, configuration=cfg)
        B[:, j] = mbs.GetNodeOutput(node, exu.OutputVariableType.AngularVelocity, configuration=cfg)
    mbs.systemData.SetODE2Coordinates_t(qt, configuration=cfg)
    return B


def angular_momentum_per_speed(spec, axis=(0.0, -1.0, 0.0)) -> float:
    """H / omega of the spinning parts (N m s per rad/s): drum and motor rotor polar
    moments (the rotor at the belt ratio) and the unbalance as a ring at its radius."""

    e = np.asarray(axis, float) / np.linalg.norm(axis)
    belt = float(spec.assumption("belt_ratio"))
    drum = RigidPart.from_body(spec.bodies["drum"])
    rotor = RigidPart.from_body(spec.bodies["motor_rotor"])
    ub = spec.bodies["unbalance"]
    loads = SpinLoads([Rotor(drum, e, 1.0), Rotor(rotor, e, belt)],
                      Unbalance(float(ub.mass), np.asarray(ub.com, float), drum.com, e),
                      drum.com, [0.0, 0.0, 0.0], lambda t: (0.0, 0.0, 0.0))
    return loads.angular_momentum_rate(1.0)


def state_matrix(lin: Linear, rpm: float = 0.0, damping: np.ndarray | None = None) -> np.ndarray:
    """The first-order system matrix of M q'' + (C + G) q' + K q = 0 at drum speed `rpm`
    (C defaults to zero), states (q, q'), followed by the feet's internal states where the
    linearisation carries them (`Linear.internal`)."""
    n = lin.M.shape[0]
    C = np.zeros((n, n)) if damping is None else np.asarray(damping)
    Minv = np.linalg.inv(lin.M)
    A = np.block([[np.zeros((n, n)), np.eye(n)],
                  [-Minv @ lin.K, -Minv @ (C + lin.G(rpm * RPM))]])
    if lin.internal is None or lin.internal.size == 0:
        return A
    cols, Rq, Rv, As = lin.internal.first_order_rows(Minv)
    m = As.shape[0]
    return np.block([[A, np.vstack([np.zeros((n, m)), cols])], [np.hstack([Rq, Rv]), As]])


def natural_frequencies(lin: Linear, rpm: float = 0.0, damping: np.ndarray | None = None):
    """(natural frequencies |lambda| / 2 pi in Hz ascending, damping ratios, mode shapes in
    eta) of the first-order system of `state_matrix` at drum speed `rpm`; C defaults to
    zero (undamped: the frequencies are then the imaginary parts). Overdamped modes and
    the internal states' relaxations (real eigenvalues) are left out. The damped frequency
    is f sqrt(1 - zeta^2)."""
    n = lin.M.shape[0]
    A = state_matrix(lin, rpm, damping)
    lam, vec = np.linalg.eig(A)
    keep = lam.imag > 1e-9
    lam, vec = lam[keep], vec[:n, keep]
    order = np.argsort(np.abs(lam))
    lam, vec = lam[order], vec[:, order]
    freq = np.abs(lam) / (2.0 * np.pi)
    zeta = -lam.real / np.abs(lam)
    return freq, zeta, vec


def undamped_modes(lin: Linear):
    """Frequencies (Hz) and real mass-normalised modes Phi (Phi^T M Phi = I) at standstill:
    (K - w^2 M) phi = 0 with K symmetrised (the loads' lever-arm terms leave it slightly
    unsymmetric)."""
    import scipy.linalg

    K = 0.5 * (lin.K + lin.K.T)
    w2, Phi = scipy.linalg.eigh(K, lin.M)
    return np.sqrt(np.abs(w2)) / (2.0 * np.pi), Phi


def mode_label(lin: Linear, shape: np.ndarray) -> str:
    """The two dominant motions of a mode: tub and housing translations and rotations
    (rotations weighted by 0.3 m, about the tub's radius, to compare with translations)."""
    T = np.abs(lin.T @ shape)
    weights = T * np.array([1.0] * 3 + [0.3] * 3 + [1.0] * 3 + [0.3] * 3)
    total = weights.sum() or 1.0
    top = np.argsort(weights)[::-1][:2]
    return ", ".join(f"{DOF_LABELS[i]} {weights[i] / total:.0%}" for i in top)


def modal_damping(lin: Linear, zeta) -> np.ndarray:
    """Section 5.1: C = Phi^-T C_m Phi^-1 with C_m = diag(2 zeta_i w_i), Phi mass-normalised."""
    f, Phi = undamped_modes(lin)
    w = 2.0 * np.pi * f
    Cm = np.diag(2.0 * np.broadcast_to(np.asarray(zeta, float), w.shape) * w)
    Pinv = np.linalg.inv(Phi)
    return Pinv.T @ Cm @ Pinv


def rayleigh_damping(lin: Linear, zeta: float, f1: float, f2: float) -> tuple[np.ndarray, float, float]:
    """C = a M + b K with damping ratio `zeta` at the frequencies f1 and f2 (Hz):
    zeta(w) = a / (2 w) + b w / 2. Returns (C, a, b)."""
    w1, w2 = 2.0 * np.pi * f1, 2.0 * np.pi * f2
    b = 2.0 * zeta / (w1 + w2)
    a = b * w1 * w2
    return a * lin.M + b * 0.5 * (lin.K + lin.K.T), a, b


def eigen_summary(spec, rpms=(0.0, 250.0, 500.0, 750.0, 1000.0), *, zeta: float | None = None) -> dict:
    """The `washlab eigen` summary: undamped standstill modes against Appendix A, the
    undamped frequencies against spin speed (gyroscopic terms), damped modes of the model's
    own linearised damping (the feet's internal states as states: `linearise`), and the
    modal and Rayleigh constructions of Section 5.1.

    The modal construction uses the model's own damping ratios per mode (or `zeta` for all
    modes); the Rayleigh one matches the mean of those ratios at the first and the sixth
    (last suspension) mode."""
    lin = linearise(spec, damping=False)
    f0, Phi = undamped_modes(lin)
    standstill = [{"mode": i + 1, "f_hz": float(f0[i]),
                   "appendix_a_hz": APPENDIX_A_HZ[i] if i < len(APPENDIX_A_HZ) else None,
                   "ratio": float(f0[i] / APPENDIX_A_HZ[i]) if i < len(APPENDIX_A_HZ) else None,
                   "shape": mode_label(lin, Phi[:, i])} for i in range(len(f0))]
    speeds = [{"rpm": float(r), "f_hz": natural_frequencies(lin, float(r))[0].tolist()} for r in rpms]
    lin_d = linearise(spec, damping=True)
    fd, zd, _ = natural_frequencies(lin_d, 0.0, damping=lin_d.D)
    own = [{"f_hz": float(f), "zeta": float(z)} for f, z in zip(fd, zd)]
    n = len(f0)
    if zeta is not None:
        target = np.full(n, float(zeta))
    else:
        # the model's own ratios, matched to the undamped modes by frequency
        target = np.array([zd[np.argmin(np.abs(fd - f))] if len(fd) else 0.05 for f in f0])
    C_modal = modal_damping(lin, target)
    fm, zm, _ = natural_frequencies(lin, 0.0, damping=C_modal)
    z_r = 0.5 * (target[0] + target[min(5, n - 1)])
    C_r, a, b = rayleigh_damping(lin, z_r, f0[0], f0[min(5, n - 1)])
    fr, zr, _ = natural_frequencies(lin, 0.0, damping=C_r)
    return {"machine": spec.name, "standstill": standstill, "speeds": speeds,
            "damped_model": own,
            # whose internal states are states of the damped model (held: a law without a rate)
            "damped_states": {"feet": lin_d.internal.feet, "held": lin_d.internal.held},
            "modal": {"zeta_target": target.tolist(), "f_hz": fm.tolist(), "zeta": zm.tolist()},
            "rayleigh": {"zeta_target": z_r, "f1_hz": float(f0[0]), "f2_hz": float(f0[min(5, n - 1)]),
                         "alpha": a, "beta": b, "f_hz": fr.tolist(), "zeta": zr.tolist()},
            "gyroscopic_H_per_rad_s": angular_momentum_per_speed(spec)}


def _scaled(spec, slots_prefix: tuple[str, ...], params: tuple[str, ...], factor: float):
    import copy


    out = copy.deepcopy(spec)
    for slot, c in spec.components.items():
        if slot.startswith(slots_prefix):
            p = {k: (v * factor if k in params else v) for k, v in c.params.items()}
            out.components[slot] = ComponentChoice(c.family, c.model, p, c.source)
    return out


def _moved_feet(spec, dz: float):
    import copy

    out = copy.deepcopy(spec)
    for name, p in spec.points.items():
        if name.startswith("R_"):
            out.points[name] = (p[0], p[1], p[2] + dz)
    return out


# candidate explanations of a mismatch with Appendix A: (name, what it changes, spec -> spec)
CANDIDATES = (
    ("bushing stiffness x0.5", "Table 7 bushing K (Nm/deg reading, footnotes)",
     lambda s: _scaled(s, ("strut_",), ("K_x", "K_y"), 0.5)),
    ("bushing stiffness x2", "Table 7 bushing K",
     lambda s: _scaled(s, ("strut_",), ("K_x", "K_y"), 2.0)),
    ("foot point 40 mm lower", "assumption foot_point_z (Table 8's missing z row)",
     lambda s: _moved_feet(s, -0.04)),
    ("foot point 40 mm higher", "assumption foot_point_z", lambda s: _moved_feet(s, 0.04)),
    ("lateral foot stiffness x0.5", "Table 7 k_x, k_y of the feet",
     lambda s: _scaled(s, ("foot_",), ("k_x", "k_y"), 0.5)),
    ("vertical foot stiffness x0.5", "Table 7 K(z) of the feet",
     lambda s: _scaled(s, ("foot_",), ("k0", "k1", "k2", "k3", "k_z"), 0.5)),
)


def mismatch(f) -> np.ndarray:
    """log(f / f_AppendixA) per mode."""
    ref = np.asarray(APPENDIX_A_HZ)
    return np.log(np.asarray(f)[:ref.size] / ref)


def housing_corners(spec) -> tuple[float, float] | None:
    """(k_c, c_c) of the flexible housing corners the feet carry the housing through (a
    machine-level loop's housing_mode, washlab.machine.forces.corner), or None."""

    laws = [getattr(spec.components.get(f"foot_{s}"), "law", None) for s in FEET]
    corners = {(float(law.k_c), float(law.c_c)) for law in laws if isinstance(law, CornerFoot)}
    if not corners:
        return None
    if len(corners) > 1 or not all(isinstance(law, CornerFoot) for law in laws):
        raise MachineInputError(f"machine '{spec.name}': its feet carry different housing corners; the "
                                "sensitivity rebuilds one corner (k_c, c_c) under all four")
    return corners.pop()


def _without_corners(spec):
    """`spec` with each corner foot back to its own law (the registry's model and parameters)."""
    import dataclasses


    comps = dict(spec.components)
    for s in FEET:
        c = comps[f"foot_{s}"]
        comps[f"foot_{s}"] = ComponentChoice(c.family, c.model.removesuffix("+housing_corner"),
                                             {k: v for k, v in c.params.items() if k not in ("k_c", "c_c")},
                                             c.source)
    return dataclasses.replace(spec, components=comps)


# tub and housing motion per mode, rotations weighted by 0.3 m (as mode_label weighs them)
_MOTION_WEIGHTS = np.array([1.0] * 3 + [0.3] * 3 + [1.0] * 3 + [0.3] * 3)


def _row(lin, name: str, what: str) -> tuple[dict, np.ndarray]:
    f, Phi = undamped_modes(lin)
    m = mismatch(f)
    row = {"candidate": name, "changes": what, "f_hz": f.tolist(),
           "shapes": [mode_label(lin, Phi[:, i]) for i in range(len(f))],
           "rms_suspension": float(np.sqrt(np.mean(m[:6] ** 2))),
           "rms_housing": float(np.sqrt(np.mean(m[6:] ** 2)))}
    return row, _MOTION_WEIGHTS[:, None] * (lin.T @ Phi)


def _paired(u0: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For each mode of shapes u0 (columns: tub and housing motion), the mode of u it is
    (the assignment of largest total MAC), and that MAC: modes that swap order when a
    parameter changes are followed, not paired by rank."""
    from scipy.optimize import linear_sum_assignment

    mac = (u0.T @ u) ** 2 / np.outer(np.sum(u0 ** 2, axis=0), np.sum(u ** 2, axis=0))
    rows, cols = linear_sum_assignment(-mac)
    j = cols[np.argsort(rows)]
    return j, mac[np.arange(len(j)), j]


def assumption_sensitivity(spec, candidates=CANDIDATES) -> list[dict]:
    """How each candidate change moves the standstill frequencies relative to Appendix A:
    per candidate the frequencies (ascending) and mode shapes, the RMS log-mismatch of
    modes 1-6 (the suspension) and 7-12 (the housing); against the machine as assumed,
    `paired_hz` (the frequency of each of its modes, followed by mode shape, with the MAC
    in `paired_mac`) and the mode moved most (`largest_change`).

    A machine whose feet carry the housing through flexible corners (a machine-level
    loop's housing_mode) is changed under its corners: the perturbed feet get the same
    corners in series again (`with_housing_corners`, as resolving the variant applies the
    effect), so a perturbation acts on the variant, not on the paper's rigid housing. Its
    mismatch to Appendix A (the paper's model, rigid corners) then measures the corners
    as much as the assumptions (washlab eigen says so)."""

    corners = housing_corners(spec)
    plain = spec if corners is None else _without_corners(spec)

    def rebuilt(changed):
        return changed if corners is None else with_housing_corners(changed, *corners, name=spec.name)

    first, u0 = _row(linearise(spec), "as assumed", "")
    rows = [first]
    f0 = np.asarray(first["f_hz"])
    for name, what, change in candidates:
        row, u = _row(linearise(rebuilt(change(plain))), name, what)
        j, mac = _paired(u0, u)
        f = np.asarray(row["f_hz"])[j]
        i = int(np.argmax(np.abs(np.log(f / f0))))
        row.update(paired_hz=f.tolist(), paired_mac=mac.tolist(),
                   largest_change={"mode": i + 1, "from_hz": float(f0[i]), "to_hz": float(f[i]),
                                   "shape": first["shapes"][i], "mac": float(mac[i])})
        rows.append(row)
    return rows
