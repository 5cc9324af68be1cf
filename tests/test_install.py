"""A normal install: the wheel holds every package and every shipped file, and runs.

pyproject.toml lists the packages by hand (its package-dir mapping puts rigs/ under
washlab.rigs, which setuptools' discovery cannot do), so the first test keeps that list
equal to the folders. The slow tests build the wheel from a copy of the checkout, install
it into a fresh venv that sees the test environment's dependencies but not the checkout,
and run `washlab run --out` there in an empty folder on the shipped data.
"""
from __future__ import annotations

import hashlib
import importlib.metadata
import json
import os
import shutil
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import pytest

from washlab.pipeline import orchestrator

CHECKOUT = Path(__file__).resolve().parents[1]
CODE = ("rigs", "components", "machine", "pipeline")   # the folders mapped to washlab.<name>
IGNORED = shutil.ignore_patterns("__pycache__", "*.pyc")


def _setuptools_config() -> dict:
    return tomllib.loads((CHECKOUT / "pyproject.toml").read_text())["tool"]["setuptools"]


def _folders(top: Path):
    return (d for d in [top, *top.rglob("*")] if d.is_dir() and "__pycache__" not in d.parts)


def test_pyproject_lists_every_package_folder():
    config = _setuptools_config()
    assert config["package-dir"] == {f"washlab.{name}": name for name in (*CODE, "data")}
    found = {"washlab.data"} | {
        "washlab." + ".".join(d.relative_to(CHECKOUT).parts)
        for name in CODE for d in _folders(CHECKOUT / name) if (d / "__init__.py").is_file()}
    listed = set(config["packages"])
    assert sorted(found - listed) == [], "package folders missing from pyproject.toml's packages"
    assert sorted(listed - found) == [], "pyproject.toml lists packages that are not there"
    # a folder of modules without __init__.py would be left out of the wheel silently
    bare = [str(d.relative_to(CHECKOUT)) for name in CODE for d in _folders(CHECKOUT / name)
            if any(d.glob("*.py")) and not (d / "__init__.py").is_file()]
    assert bare == []


def _files(root: Path) -> set[str]:
    return {p.relative_to(root).as_posix() for p in root.rglob("*")
            if p.is_file() and "__pycache__" not in p.parts and p.suffix != ".pyc"}


def _sha256_tree(root: Path) -> dict[str, str]:
    return {name: hashlib.sha256((root / name).read_bytes()).hexdigest()
            for name in sorted(_files(root))}


def _build_wheel(tmp: Path) -> tuple[Path, Path, str]:
    """The wheel of a copy of the checkout (building in the checkout would write build/ and
    egg-info into it), the copy, and the code hash of the copy read as a checkout."""
    major = int(importlib.metadata.version("setuptools").split(".")[0])
    if major < 77:
        pytest.fail(f"setuptools {major} is too old to build the wheel offline; install the "
                    "test extra: python3 -m pip install -e '.[test,cluster]'")
    source = tmp / "source"
    source.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy2(CHECKOUT / name, source / name)
    for name in (*CODE, "data"):
        shutil.copytree(CHECKOUT / name, source / name, ignore=IGNORED)
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(orchestrator, "package_folder", lambda package: source / package)
        checkout_hash = orchestrator.code_hash(CODE)
    # no build isolation: it would fetch setuptools from the index on every run
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation",
                    "--quiet", "-w", str(tmp / "dist"), str(source)], check=True, timeout=600)
    (wheel,) = (tmp / "dist").glob("washlab-*.whl")
    return wheel, source, checkout_hash


def _site_dirs() -> list[str]:
    """The folders this test's dependencies are imported from."""
    return [p for p in sys.path
            if p and Path(p).name in ("site-packages", "dist-packages") and Path(p).is_dir()]


def _venv(tmp: Path, wheel: Path) -> Path:
    """A venv holding only the wheel; the dependencies come from this test's site folders.

    A plain path in a .pth file puts those folders on sys.path without running the .pth
    files inside them, so the editable install's finder (a .pth hook in the system
    site-packages, which `--system-site-packages` would run) never puts the checkout back.
    """
    venv = tmp / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True,
                   timeout=300)
    python = venv / "bin" / "python"
    # installed before the .pth exists, so pip sees no other washlab in this venv
    subprocess.run([sys.executable, "-m", "pip", "--python", str(python), "install",
                    "--no-deps", "--no-index", "--quiet", str(wheel)], check=True, timeout=300)
    (site,) = (venv / "lib").glob("python3*/site-packages")
    (site / "_test_dependencies.pth").write_text("\n".join(_site_dirs()) + "\n")
    return venv


def _environment() -> dict[str, str]:
    return {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME")}


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("install")
    wheel, source, checkout_hash = _build_wheel(tmp)
    return {"wheel": wheel, "source": source, "checkout_hash": checkout_hash,
            "venv": _venv(tmp, wheel), "tmp": tmp}


@pytest.mark.slow
def test_wheel_holds_every_module_and_every_shipped_file(installed):
    names = set(zipfile.ZipFile(installed["wheel"]).namelist())
    source = installed["source"]
    expected = {f"washlab/{name}/{f}" for name in (*CODE, "data") for f in _files(source / name)}
    assert sorted(expected - names) == []
    raw = [n for n in names if n.startswith("washlab/data/raw/") and n.endswith(".tdms")]
    assert {n.split("/")[3] for n in raw} == {"foot", "strut", "bushing", "machine"}


_WHERE = """
import json, sys
import washlab, washlab.data, washlab.pipeline.cli
from washlab.data import shipped
from washlab.pipeline.orchestrator import code_hash
print(json.dumps({"namespace": list(washlab.__path__), "data": washlab.data.__file__,
                  "cli": washlab.pipeline.cli.__file__, "machine": str(shipped("machines", "paper.toml")),
                  "code_hash": code_hash(sys.argv[1:])}))
"""


@pytest.mark.slow
def test_venv_imports_washlab_only_from_the_wheel(installed, tmp_path):
    venv = installed["venv"].resolve()
    r = subprocess.run([str(venv / "bin" / "python"), "-c", _WHERE, *CODE], cwd=tmp_path,
                       env=_environment(), capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    where = json.loads(r.stdout)
    outside = [p for p in [*where["namespace"], where["data"], where["cli"], where["machine"]]
               if not Path(p).resolve().is_relative_to(venv)]
    assert outside == []
    assert Path(where["machine"]).is_file()
    # the stages' code hash reads the installed source, and names it as from a checkout
    assert where["code_hash"] == installed["checkout_hash"]


@pytest.mark.slow
def test_installed_washlab_runs_the_shipped_data_writing_only_its_out_folder(installed):
    venv = installed["venv"].resolve()
    work = installed["tmp"] / "work"
    work.mkdir()
    (data,) = (venv / "lib").glob("python3*/site-packages/washlab/data")
    shipped_before = _sha256_tree(data)
    r = subprocess.run([str(venv / "bin" / "washlab"), "run", "--out", "OUT", "--quiet"],
                       cwd=work, env=_environment(), capture_output=True, text=True,
                       timeout=1800, stdin=subprocess.DEVNULL)
    assert r.returncode == 0, r.stderr[-4000:]
    assert (work / "OUT" / "report.html").is_file()
    assert sorted(os.listdir(work)) == ["OUT"]
    assert _sha256_tree(data) == shipped_before   # raw recordings are never modified
    # every input the run read came from the installed package or from its own outputs
    stages = json.loads((work / "OUT" / "manifest.json").read_text())["stages"]
    inputs = {p for entry in stages.values() for p in entry.get("inputs", {})}
    assert inputs
    elsewhere = sorted(p for p in inputs if not Path(p).resolve().is_relative_to(data)
                       and not Path(work, p).resolve().is_relative_to(work / "OUT"))
    assert elsewhere == []
