"""constraints.txt, the lock of every dependency version the suite passed with (.ci/lock):
well formed, covering and satisfying what pyproject.toml declares, made by a passing suite,
and used by the README's install commands and by .ci/run. The drift check (the latest
versions in a throwaway venv) is tests/test_drift.py, outside the default run."""
from __future__ import annotations

import re
import subprocess
import sys
import tomllib
from pathlib import Path

from packaging.requirements import Requirement
from packaging.version import Version

CHECKOUT = Path(__file__).resolve().parents[1]
CONSTRAINTS = CHECKOUT / "constraints.txt"
PIN = re.compile(r"([a-z0-9][a-z0-9-]*)==([^\s;#]+)")


def canonical(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def pins(text: str) -> dict[str, str]:
    """{name: version} of a constraints file; every line a comment or name==version."""
    out = {}
    for line in text.splitlines():
        if not line.strip() or line.startswith("#"):
            continue
        m = PIN.fullmatch(line.strip())
        assert m, f"constraints.txt: not name==version: {line!r}"
        assert m[1] == canonical(m[1]) and m[1] not in out, line
        out[m[1]] = m[2]
    return out


def declared() -> list[Requirement]:
    project = tomllib.loads((CHECKOUT / "pyproject.toml").read_text())["project"]
    extras = project["optional-dependencies"]
    return [Requirement(r) for r in project["dependencies"] + extras["test"] + extras["cluster"]]


def test_every_declared_dependency_is_pinned_within_its_range():
    locked = pins(CONSTRAINTS.read_text())
    assert list(locked) == sorted(locked)
    for req in declared():
        name = canonical(req.name)
        assert name in locked, f"{req} is not in constraints.txt: refresh it with .ci/lock"
        assert Version(locked[name]) in req.specifier, (
            f"constraints.txt pins {name}=={locked[name]}, outside pyproject.toml's {req}: "
            "refresh it with .ci/lock")
    assert "distributed" in locked            # dask[distributed]: the extra's own closure too


def test_the_lock_was_made_by_a_passing_suite():
    """Its header records the suite's result: passed (or, inside .ci/lock's own copy, the
    suite now running); not `--no-test`, not a failure."""
    header = [line for line in CONSTRAINTS.read_text().splitlines() if line.startswith("#")]
    (suite,) = [line for line in header if line.startswith("# suite:")]
    if suite == "# suite: being run by .ci/lock":
        return
    # counts as pytest prints them: "3 failed", "1 error"; an "xfailed" (an expected failure)
    # is not a failure of the suite
    assert re.search(r"\d+ passed", suite) and not re.search(r"\b\d+ (failed|errors?)\b|NOT RUN", suite), suite


def test_closure_script_lists_what_pyproject_declares():
    """.ci/closure.py (what .ci/lock writes) on this environment: every declared
    distribution, and only distributions that are installed."""
    import json

    r = subprocess.run([sys.executable, str(CHECKOUT / ".ci" / "closure.py")], capture_output=True,
                       text=True, check=True)
    found = json.loads(r.stdout)
    assert found["missing"] == [], "this environment lacks dependencies: install the test extra"
    assert {canonical(req.name) for req in declared()} <= set(found["versions"])
    assert "washlab" not in found["versions"]
    from importlib.metadata import version
    assert all(version(name) == v for name, v in list(found["versions"].items())[:10])


def test_install_commands_use_the_lock():
    readme = (CHECKOUT / "README.md").read_text()
    ci = (CHECKOUT / ".ci" / "run").read_text()
    for line in ("python3 -m pip install -c constraints.txt -e '.[cluster]' && washlab run",
                 "python3 -m pip install -c constraints.txt -e '.[test,cluster]' && python3 -m pytest -q"):
        assert line in readme, line
    assert "pip install -c constraints.txt -e '.[test,cluster]'" in ci
