"""Modal targets (machine/linear/modal_target.py): Appendix A as shipped, the checks of a
target file, and the pairing of modes by MAC."""
import re

import numpy as np
import pytest

from washlab.data import shipped
from washlab.machine.errors import MachineInputError
from washlab.machine.linear.linearise import APPENDIX_A_HZ, Linear
from washlab.machine.linear.modal_target import load_target, observe, residuals

APPENDIX = shipped("published", "appendix_a.toml")


def test_appendix_a_as_shipped_gives_the_papers_frequencies():
    # data/paper_results.toml [appendix_a]: the frequencies of the printed matrix with the
    # (3,3) sign restored, to the two decimals they are given in
    t = load_target(APPENDIX)
    assert t.frequencies == pytest.approx(APPENDIX_A_HZ, abs=0.006)
    assert list(t.corrections) == ["entry_3_3_sign"]
    # the two blocks of the coordinate reading: the tub on a clamped housing, the housing
    # on its feet (issue 22: 2.19 ... 6.31 Hz and 19.56 ... 97.72 Hz)
    assert t.blocks["tub"] == pytest.approx([2.19, 2.26, 2.64, 3.77, 4.48, 6.31], abs=0.006)
    assert t.blocks["housing"] == pytest.approx([19.56, 23.99, 55.30, 67.65, 96.63, 97.72], abs=0.006)
    assert "coordinate_blocks" in t.assumptions and "match_uncertainty" in t.assumptions
    assert t.frequency_uncertainty == 0.02


def _edited(tmp_path, pattern: str, replacement: str):
    text = APPENDIX.read_text()
    new = re.sub(pattern, replacement, text, count=1, flags=re.S)
    assert new != text
    path = tmp_path / "target.toml"
    path.write_text(new)
    return path


def test_the_matrix_as_printed_is_refused_as_unstable(tmp_path):
    path = _edited(tmp_path, r"\[corrections\.entry_3_3_sign\].*?\n(?=\n#)", "")
    with pytest.raises(MachineInputError, match=r"target.toml: matrix: not the -M\^-1 K of a stable machine"):
        load_target(path)


def test_a_correction_must_name_what_is_printed(tmp_path):
    path = _edited(tmp_path, r"printed = 744", "printed = 745")
    with pytest.raises(MachineInputError, match=r"corrections.entry_3_3_sign.printed: the matrix holds 744"):
        load_target(path)


def test_a_body_block_needs_its_six_coordinates(tmp_path):
    path = _edited(tmp_path, r"tub = \[1, 2, 3, 9, 10, 11\]\nhousing = \[4, 5, 6, 7, 8, 12\]",
                   "tub = [1, 2, 3, 9, 10, 11, 12]\nhousing = [4, 5, 6, 7, 8]")
    with pytest.raises(MachineInputError, match="coordinates.tub: a body's sub-block is read with its six"):
        load_target(path)


def _toy_linear(k):
    """Twelve uncoupled unit masses: coordinate i is tub (i < 6) or housing motion i."""
    n = len(k)
    return Linear(M=np.eye(n), K=np.diag(k), D=np.zeros((n, n)), G1=np.zeros((n, n)), N=np.eye(n),
                  T=np.eye(n), axis=np.array([0.0, -1.0, 0.0]),
                  nodes={"tub": np.zeros(3), "housing": np.zeros(3)})


def _survey_coordinates():
    """Twelve coordinates seeing the twelve rigid-body motions of the toy: per body three
    translations at the node, and three points off it whose direction also sees a rotation."""
    e = np.eye(3)
    out = []
    for body in ("tub", "housing"):
        out += [(body, np.zeros(3), e[j]) for j in range(3)]
        out += [(body, e[(a + 1) % 3], e[(a + 2) % 3]) for a in range(3)]   # e_(a+1) x e_(a+2) = e_a
    return out


def test_modes_with_shapes_are_paired_by_mac(tmp_path):
    # the survey lists its modes by frequency, each with its shape; in the model two modes
    # have crossed over (the stiffnesses of coordinates 2 and 3 swapped): paired by MAC, the
    # survey's mode 2 is the model's mode 3, seen 1.5 times higher
    coords = _survey_coordinates()
    text = "".join(f'[[coordinate]]\nbody = "{b}"\npoint = {p.tolist()}\ndirection = {d.tolist()}\nunit = "m"\n'
                   for b, p, d in coords)
    # each coordinate's row per toy coordinate: d . u + (p x d) . theta of its body
    C = np.array([np.concatenate([d, np.cross(p, d), np.zeros(6)]) if b == "tub" else
                  np.concatenate([np.zeros(6), d, np.cross(p, d)]) for b, p, d in coords])
    rows = ",\n".join("[" + ", ".join(repr(float(v)) for v in C[:, m]) + "]" for m in range(12))
    path = tmp_path / "survey.toml"
    path.write_text('[target]\nname = "survey"\nkind = "modes"\nfrequency_uncertainty = 0.01\n\n'
                    f"[modes]\nfrequencies_hz = [{', '.join(str(float(f)) for f in range(1, 13))}]\n"
                    f"shapes = [\n{rows}]\n\n" + text)
    t = load_target(path)
    k = (2 * np.pi * np.arange(1.0, 13.0)) ** 2
    r0, table0 = residuals(t, observe(_toy_linear(k), t))
    assert np.allclose(r0, 0.0, atol=1e-9)                 # the survey's own machine
    k[[1, 2]] = k[[2, 1]]
    r, table = residuals(t, observe(_toy_linear(k), t))
    freq = {row["mode"]: row for row in table if row["quantity"] == "frequency"}
    assert (freq[2]["model_mode"], freq[3]["model_mode"]) == (3, 2)
    assert freq[2]["mac"] == pytest.approx(1.0) and freq[2]["ratio"] == pytest.approx(1.5)
    assert [row["mac"] for row in table if row["quantity"] == "1 - MAC"] == pytest.approx([1.0] * 12)
