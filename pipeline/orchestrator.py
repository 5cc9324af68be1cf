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

`jobs` above 1 runs stages at once, each in a worker process (washlab.pipeline.parallel),
a stage starting once every earlier stage that reads what it writes, writes what it reads
or writes what it writes has finished (washlab.pipeline.stage_graph): each stage sees the
files, and is skipped or run, exactly as in the run one after the other.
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
from washlab.pipeline.parallel import run_concurrently
from washlab.rigs.fileio import sha256_file, write_json_atomic

PACKAGES = ("numpy", "scipy", "pandas", "lmfit", "exudyn", "mcap", "nptdms", "click")


@dataclass
class StageSpec:
    """One stage of a run."""

    name: str
    run: Callable[[], dict[str, Any]]            # does the work, returns the stage summary
    inputs: list[Path] = field(default_factory=list)
    params: dict[str, Any] = field(default_factory=dict)
    # files or folders the stage writes, or a function naming them once it has run: best a
    # stage_graph.Matching (a folder's entries matching a glob), which says before the run
    # what the stage may write, so that other stages can run beside it (--jobs)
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


class _Run:
    """The bookkeeping of one run: which stages to skip, the manifest, each output's hash as
    the stages so far left it. Stages are prepared and recorded in an order that keeps the
    waits of washlab.pipeline.stage_graph (in order, or concurrently by pipeline/parallel.py)."""

    def __init__(self, stages: list[StageSpec], manifest_path: Path, force: bool,
                 seeds: dict[str, int] | None, extra: dict[str, Any] | None):
        self.path, self.force = manifest_path, force
        self.previous = previous_stages(manifest_path)
        self.expected = _last_writers(stages, self.previous)   # each output as its last writer left it
        self.produced: dict[str, str] = {}                     # ... and as the stages so far left it
        self.rewritten: set[str] = set()                       # outputs the stages run so far wrote
        self.order = list(self.previous) + [s.name for s in stages if s.name not in self.previous]
        self.manifest: dict[str, Any] = {
            "washlab_run": 1,
            "versions": versions(),
            "seeds": dict(seeds or {}),
            **dict(extra or {}),
            "started": datetime.now(timezone.utc).isoformat(timespec="seconds"),
            "stages": dict(self.previous),
        }

    def prepare(self, spec: StageSpec) -> tuple[dict[str, str], str, str] | StageResult:
        """The skipped stage's result, or what running it is recorded with (inputs, code, key)."""
        inputs = {p: self.produced.get(p, h) for p, h in hash_paths(spec.inputs).items()}
        code = code_hash(spec.code)
        key = stage_key(inputs, spec.params, code)
        old = self.previous.get(spec.name, {})
        if not self.force and old.get("key") == key and _outputs_intact(old, self.expected, self.rewritten):
            self.produced.update(old["outputs"])
            return StageResult(spec.name, True, 0.0, old.get("summary", {}))
        return inputs, code, key

    def record(self, spec: StageSpec, prepared: tuple[dict[str, str], str, str], seconds: float,
               summary: dict[str, Any]) -> StageResult:
        """The stage that ran, in the manifest (written at once) with its outputs' hashes."""
        inputs, code, key = prepared
        self.manifest["stages"][spec.name] = {
            "key": key,
            "inputs": inputs,
            "params": spec.params,
            "code_hash": code,
            "seconds": round(seconds, 3),
            "finished": datetime.now(timezone.utc).isoformat(timespec="seconds"),
            "outputs": hash_paths(spec.outputs() if callable(spec.outputs) else spec.outputs),
            "summary": summary,
        }
        self.produced.update(self.manifest["stages"][spec.name]["outputs"])
        self.rewritten.update(self.manifest["stages"][spec.name]["outputs"])
        self.write()
        return StageResult(spec.name, False, seconds, summary)

    def write(self) -> None:
        # stages in the order of the previous manifest, then of the run, however they finished
        stages = self.manifest["stages"]
        self.manifest["stages"] = {n: stages[n] for n in self.order if n in stages}
        write_json_atomic(self.path, self.manifest)

    def finish(self) -> None:
        self.manifest["finished"] = datetime.now(timezone.utc).isoformat(timespec="seconds")
        self.write()


def run_stages(stages: list[StageSpec], manifest_path: Path, *, force: bool = False,
               seeds: dict[str, int] | None = None, extra: dict[str, Any] | None = None,
               on_stage: Callable[[str, str], None] | None = None,
               jobs: int = 1) -> list[StageResult]:
    """Run `stages`, skipping unchanged ones, and write the manifest.

    With `jobs` 1 the stages run in this process, in order; with more, up to `jobs` of them
    at once, each in a process of its own, a stage starting once every earlier stage that
    touches one of its files has finished (washlab.pipeline.parallel). The manifest is
    rewritten after every stage, so an interrupted run keeps what finished.
    `on_stage(name, state)` is told "skip", "run" or "done" for progress output; `extra`
    goes into the manifest as it is (the pipeline settings, what the run left out).
    """
    run = _Run(stages, manifest_path, force, seeds, extra)
    if jobs > 1:
        results = run_concurrently(run, stages, jobs, on_stage)
        run.finish()
        return results
    results: list[StageResult] = []
    for spec in stages:
        prepared = run.prepare(spec)
        if isinstance(prepared, StageResult):
            if on_stage:
                on_stage(spec.name, "skip")
            results.append(prepared)
            continue
        if on_stage:
            on_stage(spec.name, "run")
        start = time.perf_counter()
        summary = spec.run()
        results.append(run.record(spec, prepared, time.perf_counter() - start, summary))
        if on_stage:
            on_stage(spec.name, "done")
    run.finish()
    return results
