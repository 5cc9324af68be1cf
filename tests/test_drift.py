"""Drift: does washlab still pass with the latest release of every dependency? Outside the
default run (marker `drift`; it needs the network and takes minutes):

    python3 -m pytest -m drift -rA        # .ci/run runs it after the suite, not blocking

It runs .ci/lock into a temporary file, with the tests of SELECTION instead of the whole
suite: a copy of the checkout, a fresh venv, `pip install -e '.[test,cluster]'` without
constraints (so the latest versions), those tests there. It fails when they fail with the
latest versions; either way it prints which versions have moved since constraints.txt,
so a coming break shows before a refresh of the lock (.ci/lock) meets it.
"""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from test_constraints import pins

CHECKOUT = Path(__file__).resolve().parents[1]
# the tests most exposed to a new numpy, scipy, lmfit, Exudyn, pandas, Dask, MCAP or click:
# the shipped derived data (condensed carrier, the virtual lab's raw files byte for byte),
# fits, the archive, the cluster and the command line; a few minutes, not the suite's 13
SELECTION = " ".join([
    "-q", "-m", "'not slow'",
    "tests/machine/test_balancer_condense.py", "tests/machine/test_suspended_tub_carrier.py",
    "tests/rigs/virtual/test_virtual_campaign.py", "tests/components", "tests/rigs/test_archive.py",
    "tests/pipeline/test_cluster.py", "tests/pipeline/test_cli.py", "tests/test_constraints.py",
])


def moved(old: dict[str, str], new: dict[str, str]) -> list[str]:
    return ([f"{n}: {old[n]} -> {new[n]}" for n in sorted(old.keys() & new.keys()) if old[n] != new[n]]
            + [f"{n}: new, {new[n]}" for n in sorted(new.keys() - old.keys())]
            + [f"{n}: no longer needed ({old[n]})" for n in sorted(old.keys() - new.keys())])


@pytest.mark.drift
def test_latest_dependencies_pass_the_selection(tmp_path):
    latest = tmp_path / "latest.txt"
    r = subprocess.run([sys.executable, str(CHECKOUT / ".ci" / "lock"), "--out", str(latest),
                        "--pytest", SELECTION], capture_output=True, text=True)
    locked = pins((CHECKOUT / "constraints.txt").read_text())
    # the lock is written only when the selection passed; the venv's versions are in the log
    changes = moved(locked, pins(latest.read_text())) if latest.exists() else ["(no lock: see below)"]
    print("versions moved since constraints.txt:", *(changes or ["none"]), sep="\n  ")
    assert r.returncode == 0, (f"the selection failed with the latest dependencies "
                               f"(moved: {', '.join(changes) or 'none'}):\n"
                               f"{r.stdout[-6000:]}\n{r.stderr[-3000:]}")
