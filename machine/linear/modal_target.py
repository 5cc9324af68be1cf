"""Modal targets: what a machine's undamped standstill modes are to match.

A target is a TOML file (data/published/appendix_a.toml is one; the format is in
docs/machine.md, "washlab update") of one of two kinds:

- `modes`: measured natural frequencies (a hammer-test survey), optionally with their
  mode shapes at named coordinates (a body, a point, a direction), compared by MAC;
- `system_matrix`: a published -M^-1 K (the lower-left block of A, Section 5.1) as printed,
  with named corrections of printed entries and a coordinate reading. Its eigenvalues give
  the frequencies; where the reading gives each position's body (six per body), the
  principal sub-block of each body gives that body's frequencies with the other body held,
  which do not depend on which markers the positions are; where it gives each position's
  point and direction, the eigenvectors are mode shapes at those coordinates.

`load_target(path)` reads and checks a target (bad input: MachineInputError naming the file
and key); `observe(lin, target)` gives the same quantities of a linearised machine;
`residuals(target, observed)` the residual vector, each entry in units of its stated
standard uncertainty, and the per-mode table.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.optimize import linear_sum_assignment

from washlab.machine.errors import MachineInputError
from washlab.machine.model.toml_input import read_input_toml
from washlab.machine.linear.linearise import Linear, undamped_modes
from washlab.machine.model import quantities
from washlab.rigs.fileio import sha256_file

BODIES = {"tub": 0, "housing": 6}      # their rows in Linear.T
KINDS = ("modes", "system_matrix")


@dataclass(frozen=True)
class Coordinate:
    """A measured coordinate: the displacement of `point` (m, global) of `body` along the
    unit `direction`; point and direction may be unknown (None) where only the body is."""

    body: str
    point: tuple[float, float, float] | None = None
    direction: tuple[float, float, float] | None = None
    label: str = ""


@dataclass
class ModalTarget:
    name: str
    kind: str
    source: str
    note: str
    path: str
    sha256: str
    frequencies: np.ndarray                  # Hz, ascending
    frequency_uncertainty: float             # relative standard uncertainty of a frequency
    blocks: dict[str, np.ndarray] = field(default_factory=dict)   # body -> Hz, ascending
    shapes: np.ndarray | None = None         # coordinates x modes, at `coordinates`
    coordinates: list[Coordinate] = field(default_factory=list)
    mac_uncertainty: float = 0.05
    corrections: dict = field(default_factory=dict)
    assumptions: dict = field(default_factory=dict)

    def provenance(self) -> dict:
        """What a record made from this target says about it."""
        return {"name": self.name, "kind": self.kind, "source": self.source, "path": self.path,
                "sha256": self.sha256, "frequencies_hz": self.frequencies.tolist(),
                "blocks_hz": {b: f.tolist() for b, f in self.blocks.items()},
                "frequency_uncertainty": self.frequency_uncertainty,
                "shapes": self.shapes is not None, "corrections": self.corrections,
                "assumptions": self.assumptions}


class _Reader:
    def __init__(self, path: Path):
        self.path = path
        self.doc = read_input_toml(path, "modal target file")
        self.assumptions = {name: self.assumption(name, a) for name, a in self.table("assumptions").items()}

    def fail(self, key: str, msg: str):
        raise MachineInputError(f"{self.path}: {key}: {msg}")

    def table(self, key: str, parent: dict | None = None, required: bool = False) -> dict:
        value = (self.doc if parent is None else parent).get(key)
        if value is None:
            if required:
                self.fail(key, "missing")
            return {}
        if not isinstance(value, dict):
            self.fail(key, "must be a table")
        return value

    def assumption(self, name: str, a) -> dict:
        if not isinstance(a, dict) or any(k not in a for k in ("value", "unit", "note")) \
                or not str(a["note"]).strip():
            self.fail(f"assumptions.{name}", "needs value, unit and a note saying why")
        return {"value": a["value"], "unit": str(a["unit"]), "note": str(a["note"]),
                "source": str(a.get("source", "assumption"))}

    def number(self, value, key: str, positive: bool = False) -> float:
        if isinstance(value, dict) and "assumption" in value:
            a = self.assumptions.get(value["assumption"])
            if a is None:
                self.fail(key, f"names the assumption '{value['assumption']}', which [assumptions] does not define")
            value = a["value"]
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            self.fail(key, f"expected a finite number, got {value!r}")
        if positive and value <= 0:
            self.fail(key, f"must be > 0, got {value}")
        return float(value)

    def numbers(self, value, key: str, length: int | None = None) -> list[float]:
        if not isinstance(value, list) or (length is not None and len(value) != length):
            self.fail(key, f"expected a list of {length or 'some'} numbers, got {value!r}")
        return [self.number(v, key) for v in value]

    def read(self) -> ModalTarget:
        t = self.table("target", required=True)
        kind = t.get("kind")
        if kind not in KINDS:
            self.fail("target.kind", f"'{kind}' unknown; valid: {', '.join(KINDS)}")
        if "frequency_uncertainty" not in t:
            self.fail("target.frequency_uncertainty", "missing: the relative standard uncertainty of a frequency")
        target = ModalTarget(
            name=str(t.get("name") or self.path.stem), kind=kind, source=str(t.get("source", "")),
            note=str(t.get("note", "")), path=str(self.path), sha256=sha256_file(self.path),
            frequencies=np.zeros(0),
            frequency_uncertainty=self.number(t["frequency_uncertainty"], "target.frequency_uncertainty", True),
            mac_uncertainty=self.number(t.get("mac_uncertainty", 0.05), "target.mac_uncertainty", True),
            assumptions=self.assumptions)
        target.coordinates = self.coordinates()
        if kind == "modes":
            self.modes(target)
        else:
            self.matrix(target)
        return target

    def coordinates(self) -> list[Coordinate]:
        raw = self.doc.get("coordinate", [])
        if not isinstance(raw, list) or not all(isinstance(c, dict) for c in raw):
            self.fail("coordinate", "must be an array of tables ([[coordinate]])")
        out = []
        for i, c in enumerate(raw):
            key = f"coordinate[{i}]"
            if c.get("body") not in BODIES:
                self.fail(f"{key}.body", f"'{c.get('body')}'; valid: {', '.join(BODIES)}")
            try:
                si, factor = quantities.lookup(str(c.get("unit", "m")))
            except KeyError as exc:
                self.fail(f"{key}.unit", str(exc.args[0]))
            if si != "m":
                self.fail(f"{key}.unit", "must be a length unit")
            point = tuple(v * factor for v in self.numbers(c.get("point"), f"{key}.point", 3))
            d = np.asarray(self.numbers(c.get("direction"), f"{key}.direction", 3))
            if np.linalg.norm(d) == 0:
                self.fail(f"{key}.direction", "must not be zero")
            out.append(Coordinate(c["body"], point, tuple(d / np.linalg.norm(d)), str(c.get("label", ""))))
        return out

    def modes(self, target: ModalTarget) -> None:
        m = self.table("modes", required=True)
        f = np.asarray(self.numbers(m.get("frequencies_hz"), "modes.frequencies_hz"))
        if f.size == 0 or np.any(f <= 0):
            self.fail("modes.frequencies_hz", "needs positive frequencies")
        order = np.argsort(f)
        target.frequencies = f[order]
        if "shapes" in m:
            if not target.coordinates:
                self.fail("modes.shapes", "mode shapes need their [[coordinate]] entries")
            rows = m["shapes"]
            if not isinstance(rows, list) or len(rows) != f.size:
                self.fail("modes.shapes", f"expected one shape per frequency ({f.size})")
            S = np.array([self.numbers(r, f"modes.shapes[{i}]", len(target.coordinates))
                          for i, r in enumerate(rows)]).T
            target.shapes = S[:, order]

    def matrix(self, target: ModalTarget) -> None:
        m = self.table("matrix", required=True)
        rows = m.get("rows")
        if not isinstance(rows, list) or not rows:
            self.fail("matrix.rows", "expected the matrix as a list of rows")
        n = len(rows)
        A = np.array([self.numbers(r, f"matrix.rows[{i}]", n) for i, r in enumerate(rows)])
        for name, c in self.table("corrections").items():
            key = f"corrections.{name}"
            if not isinstance(c, dict) or any(k not in c for k in ("entry", "printed", "value", "note")):
                self.fail(key, "needs entry = [row, column], printed, value and a note")
            i, j = (int(v) for v in self.numbers(c["entry"], f"{key}.entry", 2))
            if not (1 <= i <= n and 1 <= j <= n):
                self.fail(f"{key}.entry", f"[{i}, {j}] is outside the {n} x {n} matrix")
            if A[i - 1, j - 1] != self.number(c["printed"], f"{key}.printed"):
                self.fail(f"{key}.printed", f"the matrix holds {A[i - 1, j - 1]:g} at [{i}, {j}], "
                          f"not the printed {c['printed']}")
            A[i - 1, j - 1] = self.number(c["value"], f"{key}.value")
            target.corrections[name] = {"entry": [i, j], "printed": c["printed"], "value": c["value"],
                                        "note": str(c["note"])}
        target.frequencies = self.stable_frequencies(A, "matrix")
        blocks = {b: v for b, v in self.table("coordinates").items() if b in BODIES}
        if blocks:
            used = sorted(int(i) for v in blocks.values() for i in self.numbers(v, "coordinates"))
            if used != list(range(1, n + 1)):
                self.fail("coordinates", f"the bodies' positions must name each of 1..{n} once")
            for body, positions in blocks.items():
                idx = [int(i) - 1 for i in positions]
                if len(idx) != 6:
                    self.fail(f"coordinates.{body}", "a body's sub-block is read with its six coordinates "
                              f"(got {len(idx)}): with fewer its eigenvalues depend on the markers")
                target.blocks[body] = self.stable_frequencies(A[np.ix_(idx, idx)], f"coordinates.{body}")
        if target.coordinates:
            if len(target.coordinates) != n:
                self.fail("coordinate", f"a matrix of {n} positions needs {n} [[coordinate]] entries")
            lam, vec = np.linalg.eig(A)
            order = np.argsort(-lam.real)
            target.shapes = np.real(vec[:, order])

    def stable_frequencies(self, A: np.ndarray, key: str) -> np.ndarray:
        lam = np.linalg.eigvals(A)
        if np.any(lam.real >= 0) or np.any(np.abs(lam.imag) > 1e-6 * np.abs(lam.real)):
            worst = lam[np.argmax(lam.real)]
            self.fail(key, f"not the -M^-1 K of a stable machine: eigenvalue {worst:.4g} "
                      "(all must be real and negative; a sign lost in print is a [corrections] entry)")
        return np.sort(np.sqrt(-lam.real) / (2.0 * math.pi))


def load_target(path) -> ModalTarget:
    """Read and check a modal target file."""
    return _Reader(Path(path)).read()


def coordinate_rows(lin: Linear, coordinates: list[Coordinate]) -> np.ndarray:
    """(coordinates x eta): each coordinate's displacement per eta, d . (u_b + theta_b x r)
    with r from the body's node to the point."""
    rows = []
    for c in coordinates:
        k = BODIES[c.body]
        d = np.asarray(c.direction, float)
        r = np.asarray(c.point, float) - lin.nodes[c.body]
        rows.append(d @ lin.T[k:k + 3] + np.cross(r, d) @ lin.T[k + 3:k + 6])
    return np.array(rows)


def observe(lin: Linear, target: ModalTarget) -> dict:
    """The quantities of `target` on the linearised (undamped) machine `lin`: its
    frequencies (Hz, ascending), each body's sub-block frequencies, and the mode shapes at
    the target's coordinates (coordinates x modes) where it has shapes."""
    f, Phi = undamped_modes(lin)
    out = {"frequencies": f}
    if target.blocks:
        K = 0.5 * (lin.K + lin.K.T)
        A = -lin.T @ np.linalg.solve(lin.M, K) @ np.linalg.inv(lin.T)
        out["blocks"] = {}
        for body in target.blocks:
            k = BODIES[body]
            lam = np.linalg.eigvals(A[k:k + 6, k:k + 6])
            out["blocks"][body] = np.sort(np.sqrt(np.abs(lam.real)) / (2.0 * math.pi))
    if target.shapes is not None:
        out["shapes"] = coordinate_rows(lin, target.coordinates) @ Phi
    return out


def mac(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Modal assurance criterion between the columns of a and of b (real shapes)."""
    num = (a.T @ b) ** 2
    return num / np.outer(np.sum(a * a, axis=0), np.sum(b * b, axis=0))


def residuals(target: ModalTarget, observed: dict) -> tuple[np.ndarray, list[dict]]:
    """The residual vector (each entry: the log frequency ratio over the stated relative
    uncertainty, or 1 - MAC over its stated uncertainty) and the per-mode table. Modes are
    paired by order, or, where the target has shapes, by the assignment of largest MAC."""
    f = np.asarray(observed["frequencies"])
    n = target.frequencies.size
    if f.size < n:
        raise MachineInputError(f"target {target.name}: {n} modes, the machine has {f.size}")
    pair, macs = np.arange(n), None
    if target.shapes is not None:
        M = mac(target.shapes, np.asarray(observed["shapes"]))
        rows, cols = linear_sum_assignment(-M)
        pair = cols[np.argsort(rows)]
        macs = M[np.arange(n), pair]
    u = target.frequency_uncertainty
    r, table = [], []
    for k in range(n):
        ratio = f[pair[k]] / target.frequencies[k]
        r.append(math.log(ratio) / u)
        row = {"quantity": "frequency", "mode": k + 1, "target_hz": float(target.frequencies[k]),
               "model_hz": float(f[pair[k]]), "model_mode": int(pair[k]) + 1, "ratio": float(ratio),
               "residual": r[-1]}
        if macs is not None:
            row["mac"] = float(macs[k])
        table.append(row)
    for body, ft in target.blocks.items():
        fb = np.asarray(observed["blocks"][body])
        for k in range(ft.size):
            ratio = fb[k] / ft[k]
            r.append(math.log(ratio) / u)
            table.append({"quantity": f"{body} block", "mode": k + 1, "target_hz": float(ft[k]),
                          "model_hz": float(fb[k]), "ratio": float(ratio), "residual": r[-1]})
    if macs is not None:
        for k in range(n):
            r.append((1.0 - macs[k]) / target.mac_uncertainty)
            table.append({"quantity": "1 - MAC", "mode": k + 1, "mac": float(macs[k]), "residual": r[-1]})
    return np.asarray(r), table
