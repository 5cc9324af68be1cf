"""A balancer carrier condensed from a machine variant (traceable, not hand-placed).

The full machine's suspension (struts, top springs, bushings, feet on a free housing) is
linearised at its static equilibrium at standstill (`washlab.machine.linear.linearise`, the same
linearisation as `washlab eigen` and Appendix A). In the 12 independent coordinates x =
(tub 6, housing 6) - displacement of the tub's reference point and small rotation vector,
then the same for the housing - the housing is condensed out statically (Guyan):

    K_c = K_tt - K_th K_hh^-1 K_ht,   C_c = G^T C_x G,   G = [I; -K_hh^-1 K_ht]

i.e. the housing follows the tub's loads quasi-statically on its feet. The pistons and
cylinders are no coordinates of their own (the struts' joints make them follow the tub and
the housing), so K_c is the tub's 6 x 6 suspension stiffness, lever arms, preloads'
geometric terms and housing compliance included.

Damping: the struts' dampers are friction dampers (Table 6: F0 of 16-27 N, saturated above
v_sat ~ 13 mm/s, plus a small viscous C); a linearisation at standstill would give their
slope at v = 0 (F0 / v_sat, ~2000 N s/m), which is not what they do at speed. The carrier
uses instead, per strut, the viscous damper that dissipates the same energy per cycle of a
harmonic stroke of speed amplitude v_a (harmonic balance): c = C + 4 F_friction / (pi v_a).
v_a is a named assumption, written into the carrier file (`friction_speed`); the bushings'
and the feet's own dampers come from the same linearisation.

The carrier's bodies: the tub with the four pistons lumped on it (Table 4), the drum as a
turning link, the motor rotor as a turning link at the belt ratio; the Table 4 unbalance is
left out (the balancer scenario brings its own). `condense_machine` also returns the
machine's six standstill suspension frequencies and the carrier's, for comparison.
"""
from __future__ import annotations

import copy
import datetime as _dt
import hashlib
import math
import subprocess
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import scipy.linalg

from washlab.machine.errors import MachineInputError
from washlab.machine.model.spec import ComponentChoice
from washlab.machine.parts.bodies import RigidPart, combine
from washlab.machine.assembly.build import AssemblyOptions, Spin, assemble
from washlab.machine.linear.linearise import linearise, undamped_modes
from washlab.rigs.fileio import washlab_version, write_text_atomic

STRUTS = ("LF", "LB", "RF", "RB")
# the friction part of each damper law that has one (N), and its viscous part (N s/m)
_FRICTION = {"coulomb": lambda p: p["F0"], "bingham": lambda p: p["F0"],
             "haversine": lambda p: p["F0"], "arctan": lambda p: 0.5 * math.pi * p["A"]}


@dataclass
class Condensed:
    point: np.ndarray  # global, m: the machine's tub node (where K_c, C_c act)
    stiffness: np.ndarray  # (6, 6)
    damping: np.ndarray  # (6, 6)
    guyan_mass: np.ndarray  # (6, 6): the machine's mass condensed with the same G
    carrier_mass: np.ndarray  # (6, 6): the carrier's rigid parts (+ Table 4 unbalance) at `point`
    machine_hz: np.ndarray  # the machine's six lowest undamped standstill frequencies
    carrier_hz: np.ndarray  # eig(K_c, carrier_mass)
    guyan_hz: np.ndarray  # eig(K_c, guyan_mass)
    carrier_zeta: np.ndarray  # damping ratios of the carrier's modes with C_c
    strut_damping: dict  # per strut: equivalent viscous damping N s/m
    friction_speed: float
    parts: dict = field(default_factory=dict)  # tub, drum, motor_rotor, unbalance: RigidPart
    axis: np.ndarray = field(default_factory=lambda: np.array([0.0, -1.0, 0.0]))
    belt_ratio: float = 1.0


def equivalent_dampers(spec, friction_speed: float):
    """`spec` with each strut damper replaced by its harmonic-balance viscous equivalent at
    stroke speed amplitude `friction_speed` (m/s); returns (spec, {strut: c N s/m})."""

    if not friction_speed > 0:
        raise MachineInputError(f"friction_speed must be positive, got {friction_speed}")
    out, c_eq = copy.deepcopy(spec), {}
    for s in STRUTS:
        slot = f"strut_{s}.damper"
        choice = spec.components[slot]
        if choice.model not in _FRICTION:
            raise MachineInputError(f"machine '{spec.name}' {slot}: no viscous equivalent for the "
                                    f"'{choice.model}' damper (only {', '.join(_FRICTION)})")
        friction = float(_FRICTION[choice.model](choice.params))
        c = float(choice.params.get("C", 0.0)) + 4.0 * friction / (math.pi * friction_speed)
        out.components[slot] = ComponentChoice("strut_damper", "bingham", {"F0": 0.0, "C": c},
                                               f"viscous equivalent of {choice.model} at {friction_speed} m/s")
        c_eq[s] = c
    return out, c_eq


def rigid_mass(part, point) -> np.ndarray:
    """6 x 6 mass matrix of a rigid part in (displacement of `point`, small rotation)."""
    d = np.asarray(part.com, float) - np.asarray(point, float)
    dx = np.array([[0, -d[2], d[1]], [d[2], 0, -d[0]], [-d[1], d[0], 0]])
    m = part.mass
    return np.block([[m * np.eye(3), -m * dx], [m * dx, part.inertia - m * dx @ dx]])


def _physical(lin, name: str) -> np.ndarray:
    """Matrix `name` of the linearisation in x = (tub 6, housing 6), symmetrised."""
    Ti = np.linalg.inv(lin.T)
    A = Ti.T @ getattr(lin, name) @ Ti
    return 0.5 * (A + A.T)


def carrier_parts(spec) -> dict:
    """The carrier's rigid parts from Table 4: tub with the pistons, drum, motor rotor
    (and the Table 4 unbalance, for the comparison with the machine's frequencies only)."""

    part = {n: RigidPart.from_body(spec.bodies[n]) for n in ("tub", "drum", "motor_rotor", "unbalance")}
    pistons = [RigidPart.from_body(spec.bodies[f"piston_{s}"]) for s in STRUTS]
    part["tub"] = combine("tub", [part["tub"]] + pistons)
    return part


def condense_machine(spec, *, friction_speed: float, direction=(0.0, -1.0, 0.0)) -> Condensed:
    """Condense machine `spec` (a MachineSpec) onto its tub: see the module docstring.
    direction: the drum's spin axis (anticlockwise seen from the front: -y, Section 5.2)."""
    axis = np.asarray(direction, float) / np.linalg.norm(direction)
    lin = linearise(spec, damping=False, direction=tuple(axis))
    machine_hz = undamped_modes(lin)[0][:6]
    damped_spec, c_eq = equivalent_dampers(spec, friction_speed)
    lin_d = linearise(damped_spec, damping=True, direction=tuple(axis))
    point = np.asarray(assemble(spec, Spin(None, tuple(axis)),
                                AssemblyOptions(formulation="fast", unbalance="rigid")).com["tub"], float)
    K, M, C = _physical(lin, "K"), _physical(lin, "M"), _physical(lin_d, "D")
    t, h = slice(0, 6), slice(6, 12)
    G = np.vstack([np.eye(6), -np.linalg.solve(K[h, h], K[h, t])])
    Kc = K[t, t] - K[t, h] @ np.linalg.solve(K[h, h], K[h, t])
    Kc = 0.5 * (Kc + Kc.T)
    Cc = G.T @ C @ G
    Mg = G.T @ M @ G
    parts = carrier_parts(spec)
    Mc = sum(rigid_mass(parts[n], point) for n in ("tub", "drum", "motor_rotor", "unbalance"))

    def freqs(Mx):
        return np.sqrt(np.abs(scipy.linalg.eigh(Kc, 0.5 * (Mx + Mx.T), eigvals_only=True))) / (2 * math.pi)

    n = 6
    A = np.block([[np.zeros((n, n)), np.eye(n)], [-np.linalg.solve(Mc, Kc), -np.linalg.solve(Mc, Cc)]])
    lam = np.linalg.eigvals(A)
    lam = lam[lam.imag > 1e-9]
    lam = lam[np.argsort(np.abs(lam))]
    return Condensed(point=point, stiffness=Kc, damping=0.5 * (Cc + Cc.T), guyan_mass=Mg, carrier_mass=Mc,
                     machine_hz=np.asarray(machine_hz), carrier_hz=freqs(Mc), guyan_hz=freqs(Mg),
                     carrier_zeta=-lam.real / np.abs(lam), strut_damping=c_eq,
                     friction_speed=float(friction_speed), parts=parts, axis=axis,
                     belt_ratio=float(spec.assumption("belt_ratio")))


# the packages whose code a condensation runs (linearisation, assembly, laws, files): the
# carrier's provenance names their version
CODE = ("components", "machine", "rigs")
_ROOT = Path(__file__).resolve().parents[2]     # the checkout, or site-packages/washlab


def code_sha256(root: Path = _ROOT) -> str:
    """sha256 of the Python source of CODE under `root`, each file named relative to its
    package as washlab.pipeline.orchestrator.code_hash names it (a checkout and a wheel of
    the same source give the same hash, and a stage manifest's hash of these packages is
    this one)."""
    digest = hashlib.sha256()
    for package in sorted(CODE):
        folder = root / package
        for file in sorted(folder.rglob("*.py")):
            digest.update(f"{package}/{file.relative_to(folder).as_posix()}".encode())
            digest.update(file.read_bytes())
    return digest.hexdigest()


def git_commit(root: Path = _ROOT) -> str | None:
    """The commit of the git checkout `root` is (None outside one, or without git), with
    " + uncommitted changes" when CODE's files differ from it."""
    def git(*args: str) -> str:
        return subprocess.run(["git", "-C", str(root), *args], capture_output=True, text=True,
                              check=True, timeout=60).stdout.strip()
    try:
        if Path(git("rev-parse", "--show-toplevel")).resolve() != root:
            return None          # installed inside some other repository's tree
        commit = git("rev-parse", "HEAD")
        changed = git("status", "--porcelain", "--", *CODE)
    except (OSError, subprocess.SubprocessError):
        return None
    return commit + (" + uncommitted changes" if changed else "")


def _num(x: float) -> str:
    return repr(float(x))


def _vec(v) -> str:
    return "[" + ", ".join(_num(x) for x in np.ravel(v)) + "]"


def _mat(a, indent: str = "  ") -> str:
    return "[\n" + "".join(f"{indent}{_vec(row)},\n" for row in np.asarray(a)) + "]"


def carrier_text(cond: Condensed, *, variant: str, source: str, created: str | None = None) -> str:
    """The carrier file (load_carrier_toml format) of `cond`, its provenance in comments:
    the variant and its file, when, and the code that made it (washlab's version, the
    sha256 of CODE's source and, from a git checkout, the commit)."""

    created = created or _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")
    p = cond.parts
    lines = [
        "# Balancer carrier CONDENSED FROM A MACHINE VARIANT (machine/balancer/condense.py).",
        "# Written by washlab.machine.balancer.condense.write_condensed_carrier; do not edit by",
        "# hand, regenerate it: .ci/regenerate-carrier (docs/balancer/README.md).",
        f"#   variant:  {variant}",
        f"#   source:   {source}",
        f"#   created:  {created}",
        f"#   washlab:  {washlab_version()}",
        f"#   code:     sha256 {code_sha256()} (Python source of washlab.{', .'.join(CODE)})",
        f"#   commit:   {git_commit() or 'none (not run from a git checkout)'}",
        "# The tub's 6 x 6 suspension stiffness is the machine's standstill linearisation at its",
        "# static equilibrium with the housing condensed out statically (Guyan); the damping is",
        "# the same condensation of the linearised bushing and foot dampers plus the struts'",
        "# friction dampers as viscous equivalents ([assumptions.friction_speed]).",
        "# Coordinates of both matrices: displacement of [suspension] point (m) and small rotation",
        "# vector (rad), global axes; units N/m, N/rad (= N m/m), N m/rad; damping likewise per s.",
        "# Standstill suspension frequencies, Hz (machine: 12-DOF model, 6 lowest; carrier: K_c with",
        "# the carrier's rigid parts + the Table 4 unbalance; Guyan: K_c with the condensed mass):",
        f"#   machine  {'  '.join(f'{f:6.3f}' for f in cond.machine_hz)}",
        f"#   carrier  {'  '.join(f'{f:6.3f}' for f in cond.carrier_hz)}",
        f"#   Guyan    {'  '.join(f'{f:6.3f}' for f in cond.guyan_hz)}",
        f"# Carrier modal damping ratios with this damping: {'  '.join(f'{z:.3f}' for z in cond.carrier_zeta)}",
        "",
        "[tub]",
        "# Table 4 tub with the four pistons lumped on it (they ride on the tub's strut ends);",
        "# inertia tensor about the CoM in global axes (Table 4's inertia axes rotated)",
        f"mass = {_num(p['tub'].mass)}",
        f"centre_of_mass = {_vec(p['tub'].com)}",
        f"inertia = {_mat(p['tub'].inertia)}",
        "",
        "[drum]",
        "# Table 4 drum, turned at the prescribed speed about the drum axis (-y: anticlockwise",
        "# seen from the front)",
        f"mass = {_num(p['drum'].mass)}",
        f"centre = {_vec(p['drum'].com)}",
        f"inertia = {_mat(p['drum'].inertia)}",
        f"axis = {_vec(cond.axis)}",
        "",
        "[[rotor]]",
        "# Table 4 motor rotor, turning at the belt ratio x the drum speed (its own link)",
        'name = "motor_rotor"',
        f"mass = {_num(p['motor_rotor'].mass)}",
        f"centre = {_vec(p['motor_rotor'].com)}",
        f"inertia = {_mat(p['motor_rotor'].inertia)}",
        f"ratio = {_num(cond.belt_ratio)}",
        "",
        "[suspension]",
        "# the machine's tub node (CoM of tub + drum + motor rotor + Table 4 unbalance, global, m)",
        f"point = {_vec(cond.point)}",
        f"stiffness = {_mat(cond.stiffness)}",
        f"damping = {_mat(cond.damping)}",
        "",
        "[assumptions.friction_speed]",
        f"value = {_num(cond.friction_speed)}   # m/s",
        'note = """The struts\' dampers are friction dampers (Table 6), not viscous. Each is replaced',
        "by the viscous damper that dissipates the same energy per cycle of a harmonic stroke of",
        "this speed amplitude: c = C + 4 F0 / (pi v_a). The friction's equivalent falls as 1 / v_a, so",
        "no single value is right for the whole run: smaller strokes are damped more, larger ones",
        'less. Per strut, N s/m: ' + ", ".join(f"{s} {c:.1f}" for s, c in cond.strut_damping.items()) + '."""',
        "",
        "[assumptions.condensation]",
        'value = "static (Guyan)"',
        'note = """The housing (12-DOF model: 6 of its coordinates) follows the tub\'s loads',
        "quasi-statically: its own modes (19.6 Hz and up in Appendix A) are left out. The pistons",
        "are lumped on the tub, the cylinders (pivoting on the housing) left out; the Table 4",
        'unbalance is not part of the carrier."""',
        "",
    ]
    return "\n".join(lines)


def write_condensed_carrier(spec, path, *, variant: str, source: str, friction_speed: float,
                            direction=(0.0, -1.0, 0.0)) -> Condensed:
    """Condense `spec` and write the carrier file `path` atomically; returns the condensation."""

    cond = condense_machine(spec, friction_speed=friction_speed, direction=direction)
    write_text_atomic(Path(path), carrier_text(cond, variant=variant, source=source))
    return cond
