"""The feet's internal states as states of the linearised machine (a first-order block).

Exudyn's linearisation differentiates the forces with each stateful law's internal state
held where it was committed: a Maxwell foot (Eq. 12-14) then acts as z K(z) plus a plain
spring k4, and c1's loss is lost. Here each stateful foot's state s gets its own rows in
the first-order model, linearised from the law's own step interface (its `force` and
`state_derivative`, by central differences at the static equilibrium, so no law is
written twice):

    s' = A_s s + b_z dz + b_v dz'          (Maxwell: u' = (k4 / c1) (z - u))
    dF = (the frozen-state terms Exudyn already has) + f_s s

with dz = -c^T q the foot's compression at its point R (c: the vertical displacement of R
per coordinate). The generalised force of the foot on the machine is +c dF, so the block
adds the columns M^-1 c f_s to the acceleration rows and the rows -b_z c^T, -b_v c^T,
A_s to the new state rows.

A foot law without `state_derivative` (a law advanced only by an exact or play-operator
update, such as a flexible housing corner's) keeps its state held: it is listed in
`InternalStates.held` and its branch acts as the frozen-state spring.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import exudyn as exu
import numpy as np

H_Z, H_V, H_S = 1e-8, 1e-5, 1e-8     # m, m/s, state units: central-difference steps (laws
                                     # are linear in these to 1e-9 over such steps)


@dataclass
class StateBlock:
    """One law's internal states linearised at (s0, z0, v0): s' = A s + b_z dz + b_v dv,
    dF = f_z dz + f_v dv + f_s s (f_z, f_v: the frozen-state slopes)."""

    A: np.ndarray          # m x m, 1/s
    b_z: np.ndarray        # m, state units per m and s
    b_v: np.ndarray        # m, state units per m
    f_s: np.ndarray        # m, N per state unit
    f_z: float             # N/m, the force's slope with the state held
    f_v: float             # N s/m

    def dynamic_stiffness(self, omega) -> np.ndarray:
        """Complex stiffness F / z (N/m) of the law at angular frequencies `omega` (rad/s)
        for a harmonic compression about the linearisation point: storage (real) and loss
        (imaginary) parts."""
        out = []
        for w in np.atleast_1d(np.asarray(omega, float)):
            s = np.linalg.solve(1j * w * np.eye(len(self.b_z)) - self.A, self.b_z + 1j * w * self.b_v)
            out.append(self.f_z + 1j * w * self.f_v + self.f_s @ s)
        return np.asarray(out)


def state_block(law, state, z: float, v: float, params) -> StateBlock:
    """The linearisation of a stateful law (the step interface of the registry's stateful
    laws) at state `state`, compression z (m) and rate v (m/s), from its own `force` and
    `state_derivative` by central differences."""
    s0 = np.asarray(state, float)
    m = s0.size

    def g(s, z_, v_):
        return np.asarray(law.state_derivative(s, z_, v_, params), float)

    def f(s, z_, v_):
        return float(law.force(s, z_, v_, params))

    A = np.zeros((m, m))
    f_s = np.zeros(m)
    for j in range(m):
        e = np.zeros(m)
        e[j] = H_S
        A[:, j] = (g(s0 + e, z, v) - g(s0 - e, z, v)) / (2 * H_S)
        f_s[j] = (f(s0 + e, z, v) - f(s0 - e, z, v)) / (2 * H_S)
    b_z = (g(s0, z + H_Z, v) - g(s0, z - H_Z, v)) / (2 * H_Z)
    b_v = (g(s0, z, v + H_V) - g(s0, z, v - H_V)) / (2 * H_V)
    f_z = (f(s0, z + H_Z, v) - f(s0, z - H_Z, v)) / (2 * H_Z)
    f_v = (f(s0, z, v + H_V) - f(s0, z, v - H_V)) / (2 * H_V)
    return StateBlock(A, b_z, b_v, f_s, f_z, f_v)


@dataclass
class InternalStates:
    """The stateful feet's states in the linearised machine: per foot its block and its
    coupling row c (vertical displacement of its point R per coordinate eta)."""

    feet: list[str] = field(default_factory=list)
    blocks: list[StateBlock] = field(default_factory=list)
    coupling: list[np.ndarray] = field(default_factory=list)
    held: list[str] = field(default_factory=list)     # stateful feet whose state stays held

    @property
    def size(self) -> int:
        return sum(len(b.b_z) for b in self.blocks)

    def first_order_rows(self, Minv: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(acceleration columns n x m, state rows on q m x n, on q' m x n, A_s m x m)."""
        n = Minv.shape[0]
        m = self.size
        cols, Rq, Rv, As = np.zeros((n, m)), np.zeros((m, n)), np.zeros((m, n)), np.zeros((m, m))
        k = 0
        for b, c in zip(self.blocks, self.coupling):
            j = slice(k, k + len(b.b_z))
            cols[:, j] = Minv @ np.outer(c, b.f_s)
            Rq[j] = -np.outer(b.b_z, c)
            Rv[j] = -np.outer(b.b_v, c)
            As[j, j] = b.A
            k += len(b.b_z)
        return cols, Rq, Rv, As

    def static_correction(self) -> np.ndarray:
        """The stiffness the states take back when they relax (omega -> 0): with s following
        dz (A s = -b_z dz), dF changes by -f_s A^-1 b_z dz. The frozen-state K plus this is
        the relaxed machine's K (n x n)."""
        n = self.coupling[0].size if self.coupling else 0
        K = np.zeros((n, n))
        for b, c in zip(self.blocks, self.coupling):
            k_relax = -float(b.f_s @ np.linalg.solve(b.A, b.b_z))
            K += k_relax * np.outer(c, c)
        return K


def foot_states(machine, T: np.ndarray) -> InternalStates:
    """The internal states of the machine's stateful feet at its (solved) equilibrium.

    T: the 12 x n map from eta to the tub's and the housing's displacement and rotation
    (washlab.machine.linear.linearise.Linear.T). The coupling of foot i is
    e_z . (dx_h + dtheta_h x r_i), r_i from the housing's node to R_i at the equilibrium."""
    out = InternalStates()
    mbs = machine.mbs
    node = machine.nodes["housing"]
    A_h = np.asarray(mbs.GetNodeOutput(node, exu.OutputVariableType.RotationMatrix)).reshape(3, 3)
    c_h = np.asarray(machine.com["housing"], float)
    batch = machine.batch
    batch.reset(0.0)
    for i, (name, foot) in enumerate(machine.feet.items()):
        elem = foot.vertical
        if not (elem.stateful and elem.stateful_branch):
            continue
        if not hasattr(elem.law, "state_derivative"):
            out.held.append(name)
            continue
        r = A_h @ (machine.spec.point(f"R_{name}") - c_h)
        row = T[8] + np.cross(r, [0.0, 0.0, 1.0]) @ T[9:12]
        z = float(batch.last["foot_z"][i])
        out.feet.append(name)
        out.blocks.append(state_block(elem.law, elem.history.state, z, 0.0, elem.params))
        out.coupling.append(row)
    return out
