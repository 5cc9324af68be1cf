"""The installed versions of washlab's dependency closure, as one JSON object {name: version}.

    python .ci/closure.py [EXTRAS]      # EXTRAS: comma-separated, default "test,cluster"

Run it with the Python whose installation it should describe (.ci/lock runs it in its
fresh venv; tests/test_constraints.py in the test environment). It starts from the
requirements that pyproject.toml (next to this folder) declares, `dependencies` and the
EXTRAS' lists (the source, not an installed washlab's metadata, which may be older), then
walks the installed metadata of every distribution they name, evaluating each
requirement's environment markers (extras included) for this interpreter, and prints every
distribution reached: what `pip install -c constraints.txt -e '.[EXTRAS]'` installs
besides washlab. A requirement that is not installed is listed under "missing".
"""
from __future__ import annotations

import json
import re
import sys
import tomllib
from importlib import metadata
from pathlib import Path

try:
    from packaging.requirements import Requirement
except ImportError:        # packaging is in the closure (pytest needs it); pip vendors it too
    from pip._vendor.packaging.requirements import Requirement


def canonical(name: str) -> str:
    """PEP 503 name: the form pip and constraints files compare names in."""
    return re.sub(r"[-_.]+", "-", name).lower()


PYPROJECT = Path(__file__).resolve().parents[1] / "pyproject.toml"


def declared(extras: tuple[str, ...], pyproject: Path = PYPROJECT) -> list[str]:
    """The requirement strings pyproject.toml declares for washlab with `extras`."""
    project = tomllib.loads(pyproject.read_text())["project"]
    optional = project.get("optional-dependencies", {})
    unknown = sorted(set(extras) - set(optional))
    if unknown:
        raise SystemExit(f"{pyproject}: no extra {', '.join(unknown)} (it has {', '.join(optional)})")
    return list(project["dependencies"]) + [r for e in extras for r in optional[e]]


def applies(req: Requirement, extras: tuple[str, ...]) -> bool:
    """A requirement applies if it has no marker, or its marker holds for this interpreter
    with no extra or with one of `extras`."""
    return req.marker is None or any(req.marker.evaluate({"extra": e}) for e in ("",) + extras)


def closure(extras: tuple[str, ...] = ("test", "cluster"), pyproject: Path = PYPROJECT) -> dict:
    """{"versions": {name: version}, "missing": [names]}: washlab's closure with `extras`."""
    versions: dict[str, str] = {}
    missing: set[str] = set()
    todo = [r for r in map(Requirement, declared(extras, pyproject)) if applies(r, ())]
    seen: set[tuple[str, tuple[str, ...]]] = set()
    while todo:
        req = todo.pop()
        wanted = tuple(sorted(req.extras))
        if (canonical(req.name), wanted) in seen:
            continue
        seen.add((canonical(req.name), wanted))
        try:
            dist = metadata.distribution(req.name)
        except metadata.PackageNotFoundError:
            missing.add(canonical(req.name))
            continue
        versions[canonical(dist.metadata["Name"])] = dist.version
        todo += [r for r in map(Requirement, dist.requires or []) if applies(r, wanted)]
    return {"versions": dict(sorted(versions.items())), "missing": sorted(missing)}


if __name__ == "__main__":
    wanted = tuple(e for e in (sys.argv[1] if len(sys.argv) > 1 else "test,cluster").split(",") if e)
    print(json.dumps(closure(extras=wanted), indent=1))
