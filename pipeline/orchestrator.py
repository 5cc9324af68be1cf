"""The run orchestrator: stages with hashed inputs, parameters and code, a run manifest.

A stage declares its inputs (files or folders), its parameters and the washlab packages
whose code it runs. Its key is the sha256 of all three. A stage whose key matches the
previous manifest, and whose recorded outputs are still there unchanged, is skipped;
`force` reruns it. A file several stages write (params.db: the db stage writes it, validate
and the machine-level loop add to it) is checked against the hash its last writer
recorded, and a stage reading it hashes it as the stages before that one left it: a later
writer's additions rerun nothing, while a missing or changed file reruns its first writer
and so everything that reads it. A manifest of the wrong shape is no cache (with a
warning). The manifest records, per stage, the inputs' sha256, the parameters,
the code hash, timings, outputs and the stage's own summary, plus the versions of Python
and the core packages (after DVC's dvc.lock).
"""
from __future__ import annotations

import hashlib
import importlib.metadata
import importlib.util
import json
import platform
import time
import warnings
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any
from washlab.rigs.fileio import sha256_file, write_json_atomic

PACKAGES = ("numpy", "scipy", "pandas", "lmfit", "exudyn", "mcap", "nptdms", "click")


@dataclass
class StageSpec:
    """One stage of a run."""

    name: str
    run: Callable[[], dict[str, Any]]            # does the work, returns the stage summary
    inputs: list[Path] = field(default_factory=list)
    params: dict[str, Any] = field(default_factory=dict)
    # files or folders the stage writes, or a function naming them once it has run
    outputs: list[Path] | Callable[[], list[Path]] = field(default_factory=list)
    code: tuple[str, ...] = ("pipeline", "rigs", "components", "machine")


@dataclass
class StageResult:
    name: str
    skipped: bool
    seconds: float
    summary: dict[str, Any]



def hash_paths(paths: Iterable[Path]) -> dict[str, str]:
    """sha256 of every file under `paths` (folders recursively), keyed by path."""
    hashes: dict[str, str] = {}
    for path in paths:
        path = Path(path)
        if path.is_dir():
            for file in sorted(p for p in path.rglob("*") if p.is_file()):
                hashes[str(file)] = sha256_file(file)
        elif path.is_file():
            hashes[str(path)] = sha256_file(path)
        else:
            hashes[str(path)] = "missing"
    return hashes


def package_folder(package: str) -> Path:
    """The folder Python imports `washlab.<package>` from, without importing it.

    That is the checkout for an editable install and site-packages for a wheel.
    """
    spec = importlib.util.find_spec(f"washlab.{package}")
    if spec is None or not spec.submodule_search_locations:
        raise ValueError(f"washlab.{package} is not an installed washlab package")
    return Path(next(iter(spec.submodule_search_locations)))


def code_hash(packages: Iterable[str]) -> str:
    """sha256 over the Python source of the named washlab packages (e.g. "machine").

    Files are named relative to their package ("machine/solve/simulate.py"), so the same
    source hashes the same from a checkout and from an installed wheel.
    """
    digest = hashlib.sha256()
    for package in sorted(packages):
        folder = package_folder(package)
        for file in sorted(folder.rglob("*.py")):
            digest.update(f"{package}/{file.relative_to(folder).as_posix()}".encode())
            digest.update(file.read_bytes())
    return digest.hexdigest()


def stage_key(inputs: dict[str, str], params: dict[str, Any], code: str) -> str:
    blob = json.dumps({"inputs": inputs, "params": params, "code": code},
                      sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()


def versions() -> dict[str, str]:
    found = {"python": platform.python_version()}
    for name in ("washlab",) + PACKAGES:
        try:
            found[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            found[name] = "not installed"
    return found


def load_manifest(path: Path) -> dict[str, Any]:
    try:
        return json.loads(Path(path).read_text())
    except (FileNotFoundError, json.JSONDecodeError):
        return {}



def previous_stages(path: Path) -> dict[str, dict[str, Any]]:
    """The stages of the manifest at `path` by name, or {} (with a warning) when it is not
    a manifest's shape: an object whose "stages" is an object of objects, each stage's
    "outputs" and "inputs" objects of hashes."""
    doc = load_manifest(path)
    stages = doc.get("stages", {}) if isinstance(doc, dict) else None
    if isinstance(stages, dict) and all(
            isinstance(e, dict) and all(isinstance(e.get(k, {}), dict) and
                                        all(isinstance(h, str) for h in e.get(k, {}).values())
                                        for k in ("inputs", "outputs"))
            for e in stages.values()):
        return stages
    warnings.warn(f"{path}: not a run manifest of the expected shape (ignored: every stage runs)",
                  stacklevel=3)
    return {}


def _last_writers(stages: list[StageSpec], previous: dict[str, dict[str, Any]]) -> dict[str, str]:
    """Each recorded output file's hash as the last stage of the run (in order) that wrote
    it left it."""
    expected: dict[str, str] = {}
    for spec in stages:
        expected.update(previous.get(spec.name, {}).get("outputs", {}))
    return expected


def _outputs_intact(entry: dict[str, Any], expected: dict[str, str], rewritten: set[str]) -> bool:
    """Every output the stage recorded is there as its last writer left it, and no stage
    before it in this run wrote it again (which undid what this stage added)."""
    recorded = entry.get("outputs", {})
    if not recorded or not rewritten.isdisjoint(recorded):
        return False
    return all(Path(p).is_file() and sha256_file(Path(p)) == expected.get(p, h)
               for p, h in recorded.items())


def run_stages(stages: list[StageSpec], manifest_path: Path, *, force: bool = False,
               seeds: dict[str, int] | None = None, extra: dict[str, Any] | None = None,
               on_stage: Callable[[str, str], None] | None = None) -> list[StageResult]:
    """Run `stages` in order, skipping unchanged ones, and write the manifest.

    The manifest is rewritten after every stage, so an interrupted run keeps what finished.
    `on_stage(name, state)` is told "skip", "run" or "done" for progress output; `extra`
    goes into the manifest as it is (the pipeline settings, what the run left out).
    """
    previous = previous_stages(manifest_path)
    expected = _last_writers(stages, previous)    # each output as its last writer left it
    produced: dict[str, str] = {}                 # ... and as the stages so far left it
    rewritten: set[str] = set()                   # outputs the stages run so far wrote
    manifest: dict[str, Any] = {
        "washlab_run": 1,
        "versions": versions(),
        "seeds": dict(seeds or {}),
        **dict(extra or {}),
        "started": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "stages": dict(previous),
    }
    results: list[StageResult] = []
    for spec in stages:
        inputs = {p: produced.get(p, h) for p, h in hash_paths(spec.inputs).items()}
        code = code_hash(spec.code)
        key = stage_key(inputs, spec.params, code)
        old = previous.get(spec.name, {})
        if not force and old.get("key") == key and _outputs_intact(old, expected, rewritten):
            produced.update(old["outputs"])
            if on_stage:
                on_stage(spec.name, "skip")
            results.append(StageResult(spec.name, True, 0.0, old.get("summary", {})))
            continue
        if on_stage:
            on_stage(spec.name, "run")
        start = time.perf_counter()
        summary = spec.run()
        seconds = time.perf_counter() - start
        manifest["stages"][spec.name] = {
            "key": key,
            "inputs": inputs,
            "params": spec.params,
            "code_hash": code,
            "seconds": round(seconds, 3),
            "finished": datetime.now(timezone.utc).isoformat(timespec="seconds"),
            "outputs": hash_paths(spec.outputs() if callable(spec.outputs) else spec.outputs),
            "summary": summary,
        }
        produced.update(manifest["stages"][spec.name]["outputs"])
        rewritten.update(manifest["stages"][spec.name]["outputs"])
        write_json_atomic(manifest_path, manifest)
        if on_stage:
            on_stage(spec.name, "done")
        results.append(StageResult(spec.name, False, seconds, summary))
    manifest["finished"] = datetime.now(timezone.utc).isoformat(timespec="seconds")
    write_json_atomic(manifest_path, manifest)
    return results

