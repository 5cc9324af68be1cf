"""The assumption sensitivity of `washlab eigen` (machine/linear/linearise.py assumption_sensitivity)
on a variant with a machine-level loop's housing_mode: the perturbed machines keep the
variant's flexible housing corners in series with their feet. The variant is written
through the database API (no loop is run)."""
from __future__ import annotations

import numpy as np
import pytest

import test_loop_machine_variant as tv
from washlab.machine.database import connection as dbm
from washlab.machine.database.variants import import_machine, resolve_variant
from washlab.machine.forces.elements import Foot, preload_compression
from washlab.machine.loop.apply import applied
from washlab.machine.linear.linearise import _scaled, assumption_sensitivity, housing_corners

K_C = 45e3        # N/m, the housing run the loop recovers (docs/notes/loop-machine-virtual-rig.md)
VERTICAL = ("k0", "k1", "k2", "k3", "k_z")
STIFFER = ("vertical foot stiffness x2", "K(z) of the feet", lambda s: _scaled(s, ("foot_",), VERTICAL, 2.0))
SOFTER = ("vertical foot stiffness x0.5", "K(z) of the feet", lambda s: _scaled(s, ("foot_",), VERTICAL, 0.5))
BUSHING = ("bushing stiffness x2", "bushing K", lambda s: _scaled(s, ("strut_",), ("K_x", "K_y"), 2.0))


@pytest.fixture(scope="module")
def specs(tmp_path_factory):
    folder = tmp_path_factory.mktemp("eigen_loop")
    db = folder / "params.db"
    dbm.init_db(db)
    import_machine(db, tv.PAPER, variant="paper")
    rec = folder / "run.mcap"
    rec.write_bytes(b"stand-in recording")
    w = tv._write(db, rec, tv._effect("housing_mode", {"k_c": K_C, "c_c": 150.0}))
    return applied(resolve_variant(db, "paper")), applied(resolve_variant(db, w["variant"]))


def _bounce(row) -> int:
    """The mode that is most the housing's vertical motion (its label leads with it)."""
    shares = [float(s.split("housing z ")[1].split("%")[0]) if s.startswith("housing z") else 0.0
              for s in row["shapes"]]
    assert max(shares) > 40.0, row["shapes"]
    return int(np.argmax(shares))


def _series_bound(plain, change) -> float:
    """sqrt(k_s' / k_s) - 1 of the series spring corner + foot when `change` changes the
    foot, each foot's tangent stiffness at its preload (as the assembly linearises it). The
    bounce mode's stiffness is this spring plus parts the foot does not touch (the lateral
    feet, the struts), so by Rayleigh's principle a stiffer foot raises the mode by at most
    this much."""
    load = sum(b.mass for b in plain.bodies.values()) * 9.80665 / 4

    def k_series(spec):
        c = spec.components["foot_LF"]
        k_f = Foot(c, preload_compression(c, load)).tangent()[0][2]
        return 1.0 / (1.0 / K_C + 1.0 / k_f)

    return float(np.sqrt(k_series(change(plain)) / k_series(plain))) - 1.0


def test_a_stiffer_foot_raises_the_housing_bounce_through_the_corners(specs):
    paper, variant = specs
    assert housing_corners(variant) == (K_C, 150.0) and housing_corners(paper) is None
    rows = assumption_sensitivity(variant, candidates=(STIFFER, SOFTER, BUSHING))
    base, stiffer, softer, bushing = rows
    b = _bounce(base)
    f_b = base["f_hz"][b]
    assert f_b < 20.0                       # on the corners, in the spin range (rigid: ~50 Hz)
    assert stiffer["paired_mac"][b] > 0.9 and softer["paired_mac"][b] > 0.9
    up, down = stiffer["paired_hz"][b] / f_b, softer["paired_hz"][b] / f_b
    assert up > 1.0 > down, (up, down)
    # the foot is in series with the much softer corner: the mode rises at most as the series
    # spring does, far less than on the rigid machine, where the foot alone carries the housing
    rigid = assumption_sensitivity(paper, candidates=(STIFFER,))
    plain_b = _bounce(rigid[0])
    rigid_up = rigid[1]["paired_hz"][plain_b] / rigid[0]["f_hz"][plain_b]
    assert 0.0 < up - 1.0 <= 1.02 * _series_bound(paper, STIFFER[2]), (up, _series_bound(paper, STIFFER[2]))
    assert up - 1.0 < 0.1 * (rigid_up - 1.0), (up, rigid_up)
    # a perturbation elsewhere keeps the corners: the bounce stays where the corners put it
    assert bushing["paired_hz"][b] == pytest.approx(f_b, rel=0.05)
    assert bushing["largest_change"]["shape"].startswith("tub rot z")     # the bushings twist the tub
