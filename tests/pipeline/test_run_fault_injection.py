"""`washlab run` killed at random points and rerun (issue 19, fault injection).

A run is started as its own process group and SIGKILLed (the whole group) when a chosen
output is being written (its temporary file has appeared) or has just been written, then
run again to completion. After the rerun: every output the manifest records is there with
the hash it records (the orchestrator's own `hash_paths`), no temporary file is left, and
the results equal those of an uninterrupted run. Two kinds of killed run alternate: one
into an empty build folder, and a `--force` rerun over a finished one (a stage that had
rewritten its outputs without recording them yet must be rerun, not skipped).

The kill points come from a seeded RNG over (output file, "writing" or "written") of the
uninterrupted run, one from each of WASHLAB_FAULT_KILLS (default 3) runs of them in name
order, so they do not depend on timing and spread over the stages (WASHLAB_FAULT_SEED,
default 19; as many kills as there are candidates, 62 here, try every one).

Compared by content, not bytes, and why (read from the code):
- archives (*.mcap): their metadata carry the ingest time and their attachments a create
  time (rigs/archive/write.py); the samples, previews, conditions, attachments and the
  other metadata are compared;
- JSON outputs (cycles, fits, db/summary.json, ...): the provenance carries the sha256 of
  the archive or cycle read (which has those times in it), a creation time, and the
  file's checksum over all that; they are compared with every ISO time and sha256 blanked,
  and db/summary.json and db/chain.json without "imported", "added" and "created" (what
  that run of the db stage did: after a db stage killed halfway the rerun finds the
  machine, fits or variant already there, as import_machine, add_fit and fitted_variant
  add nothing twice);
- params.db: its rows are compared (washlab's own connection, open_db) with the same
  blanking; a SQLite file's bytes are not results;
- report.html and manifest.json are not compared: the report tabulates the manifest (stage
  keys made from those hashes, timings); the manifest is checked for consistency instead;
- the --force kind: the fits are new files (new creation time), so the append-only
  database gains records and a new `fitted-<hash>` variant (machine/database/merge.py)
  whose ids and name show in db/ and machine/ (the Campbell figure's title); there the
  variant's name is blanked too, db/ and that figure are left out, the reference's rows
  must be kept exactly and the run's variant must hold the reference variant's values,
  slot by slot.
"""
from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "rigs" / "virtual"))
sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_cmd_run import make_tiny_data  # noqa: E402

from washlab.machine.database.connection import open_db  # noqa: E402
from washlab.machine.database.integrity import CHECKED, read_checked  # noqa: E402
from washlab.machine.database.records import get_record  # noqa: E402
from washlab.machine.database.variants import assignments  # noqa: E402
from washlab.pipeline.orchestrator import hash_paths  # noqa: E402
from washlab.pipeline.run_all import remove_dead_temporaries  # noqa: E402
from washlab.rigs.archive.read import read_attachment, read_preview, read_recording  # noqa: E402
from washlab.rigs.checksums import verify_checksum  # noqa: E402
from washlab.rigs.fileio import TEMPORARY  # noqa: E402


KILLS = int(os.environ.get("WASHLAB_FAULT_KILLS", "3"))
SEED = int(os.environ.get("WASHLAB_FAULT_SEED", "19"))
PHASES = ("writing", "written")
# SQLite's own files beside the database (its write-ahead log and shared memory index): not
# outputs, present or not depending on which connection closed last
SQLITE_SIDE = {"params.db-wal", "params.db-shm", "params.db-journal"}
POLL_S = 0.002
ISO_TIME = re.compile(r"\d{4}-\d\d-\d\dT\d\d:\d\d:\d\d(\.\d+)?(Z|[+-]\d\d:\d\d)?")
SHA256 = re.compile(r"\b[0-9a-f]{64}\b")
VARIANT = re.compile(r"\bfitted-[0-9a-f]{10}\b")     # merge.fitted_variant's names


@pytest.fixture(scope="module")
def data_folder(tmp_path_factory):
    """test_cmd_run's tiny campaign: two strut and two foot recordings, no machine rig."""
    return make_tiny_data(tmp_path_factory.mktemp("fault_data"))


@dataclass
class Reference:
    cwd: Path
    seconds: float
    files: list[str]            # every file of the finished build folder, sorted


@pytest.fixture(scope="module")
def reference(data_folder, tmp_path_factory):
    """One uninterrupted run. Runs are started with `--out out` from their own folder (as
    `washlab run` is used), so that the manifest's paths hold for a copy of the folder."""
    cwd = tmp_path_factory.mktemp("fault_reference")
    start = time.perf_counter()
    done = subprocess.run(run_command(data_folder), cwd=cwd, capture_output=True, text=True,
                          timeout=600)
    seconds = time.perf_counter() - start
    assert done.returncode == 0, done.stderr
    return Reference(cwd, seconds, sorted(files_in(cwd / "out")))


def run_command(data: Path, *flags: str) -> list[str]:
    return [sys.executable, "-m", "washlab.pipeline.cli", "run", "--data", str(data), "--out", "out",
            "--json", "--quiet", *flags]


def files_in(out: Path) -> dict[str, tuple[int, int]]:
    """Every file under `out` (relative, '/'-separated) -> (inode, mtime): a file renamed
    over another or written in place has another."""
    found = {}
    for folder, _, names in os.walk(out):
        for name in names:
            path = Path(folder, name)
            try:
                st = path.stat()
            except FileNotFoundError:        # renamed or removed meanwhile
                continue
            found[path.relative_to(out).as_posix()] = (st.st_ino, st.st_mtime_ns)
    return found


def kill_points(reference: Reference) -> list[tuple[str, str, str]]:
    """(output file, phase, kind of run) of every kill, reproducible from SEED."""
    candidates = [(f, phase) for f in reference.files for phase in PHASES]
    # one point in each of KILLS runs of the (sorted) candidates, so that a few points still
    # land in different stages' outputs; as many kills as candidates try every one
    rng = np.random.default_rng(SEED)
    chosen = [int(rng.choice(part)) for part in np.array_split(np.arange(len(candidates)), KILLS)
              if part.size]
    # the kinds in the order fresh, forced, forced, fresh, ...: both phases of a file get both
    return [(*candidates[i], ("fresh", "forced")[(n + n // 2) % 2]) for n, i in enumerate(chosen)]


def reached(target: str, phase: str, now: dict, before: dict) -> bool:
    """The output `target` is new (not as it was `before`), or, for "writing", a temporary
    file of it (`.NAME.*` beside it) has appeared."""
    if target in now and now[target] != before.get(target):
        return True
    if phase == "writing":
        folder, _, name = target.rpartition("/")
        prefix = f"{folder}/.{name}." if folder else f".{name}."
        return any(f.startswith(prefix) and f not in before for f in now)
    return False


def kill_when(proc: subprocess.Popen, out: Path, target: str, phase: str, limit_s: float) -> str:
    """SIGKILL the run's process group once `target` is reached; what happened."""
    before, start = files_in(out), time.perf_counter()
    while proc.poll() is None:
        if reached(target, phase, files_in(out), before):
            try:
                os.killpg(proc.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            proc.wait()
            return f"killed {time.perf_counter() - start:.2f} s in (exit {proc.returncode})"
        if time.perf_counter() - start > limit_s:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
            pytest.fail(f"{phase} {target} not reached in {limit_s:.0f} s")
        time.sleep(POLL_S)
    return f"ended by itself (exit {proc.returncode})"


def plain(text: str, forced: bool = False) -> str:
    """`text` with every ISO time and sha256 blanked, and for a forced run the fitted
    variant's name (see the module docstring)."""
    text = SHA256.sub("<sha256>", ISO_TIME.sub("<time>", text))
    return VARIANT.sub("fitted-<hash>", text) if forced else text


def manifest_problems(cwd: Path) -> list[str]:
    """What in the manifest does not hold: an output missing or not with the hash of the
    last stage (in run order) that recorded it."""
    manifest = json.loads((cwd / "out" / "manifest.json").read_text())
    expected: dict[str, str] = {}
    for entry in manifest["stages"].values():
        expected.update(entry["outputs"])
    problems = [] if "finished" in manifest else ["manifest: the run is not recorded as finished"]
    for path, recorded in expected.items():
        found = hash_paths([cwd / path])[str(cwd / path)]
        if found != recorded:
            problems.append(f"{path}: manifest {recorded[:12]}, on disk {found[:12]}")
    return problems


def leftovers(out: Path) -> list[str]:
    """Temporary files (fileio.TEMPORARY, `.NAME.PID.tmp`) and any other hidden file left."""
    return sorted(f for f in files_in(out) if TEMPORARY.fullmatch(Path(f).name)
                  or Path(f).name.startswith("."))


def archive_contents(path: Path) -> dict:
    rec = read_recording(path)
    meta = {k: v for k, v in rec.metadata.items()
            if k not in ("ingest_time", "archive_path", "archive_sha256")}
    signals = {n: (s.values.tobytes(), s.rate, s.unit, s.t0, s.source_channel, s.sensor)
               for n, s in rec.signals.items()}
    previews = {n: {k: v.tobytes() for k, v in read_preview(path, n).items()} for n in rec.signals}
    attached = {n: read_attachment(path, n) for n in ("channel_map.toml", "rig.json")}
    return {"rig": rec.rig, "name": rec.name, "conditions": rec.conditions, "metadata": meta,
            "signals": signals, "previews": previews, "attachments": attached}


def db_stage_file(path: Path, forced: bool) -> dict:
    """db/summary.json or db/chain.json without what this run of the db stage did (imported
    the machine, added a fit, created the variant), which a run after a killed db stage
    did not do again."""
    doc = json.loads(plain(path.read_text(), forced))
    doc.pop("imported", None)
    doc.pop("created", None)
    for fit in doc.get("fits", []):
        fit.pop("added")
    return doc


def same_content(a: Path, b: Path, forced: bool) -> bool:
    if a.suffix == ".mcap":
        return archive_contents(a) == archive_contents(b)
    if a.name in ("summary.json", "chain.json") and a.parent.name == "db":
        return db_stage_file(a, forced) == db_stage_file(b, forced)
    if a.suffix in (".json", ".toml"):
        return plain(a.read_text(), forced) == plain(b.read_text(), forced)
    return a.read_bytes() == b.read_bytes()


def db_rows(db_path: Path, *, blank: bool = True) -> dict[str, list[tuple]]:
    """Every table's rows in insertion order, read through washlab's connection, after
    reading each checked row (runs, records, geometry, variants) against its checksum."""
    with open_db(db_path) as conn:
        for table in CHECKED:
            for (row_id,) in conn.execute(f"SELECT id FROM {table}").fetchall():
                read_checked(conn, table, row_id)
        tables = [r[0] for r in conn.execute("SELECT name FROM sqlite_master WHERE type = 'table'")]
        return {t: [tuple(plain(v) if blank and isinstance(v, str) else v for v in row)
                    for row in conn.execute(f"SELECT * FROM {t} ORDER BY rowid")] for t in tables}


def variant_values(out: Path) -> dict[str, tuple]:
    """Slot -> (family, model, parameters, errors) of the run's variant (db/chain.json)."""
    variant = json.loads((out / "db" / "chain.json").read_text())["variant"]
    with open_db(out / "params.db") as conn:
        found = {}
        for slot, rid in assignments(conn, variant).items():
            r = None if rid is None else get_record(conn, rid)
            found[slot] = None if r is None else (
                r.family, r.model, {n: (p.value, p.unit, p.stderr, p.vary) for n, p in r.params.items()},
                r.errors)
        return found


def check_against_reference(out: Path, ref: Path, forced: bool) -> list[str]:
    """What differs from the uninterrupted run (see the module docstring)."""
    now = set(files_in(out)) - SQLITE_SIDE
    expected = set(files_in(ref)) - SQLITE_SIDE
    problems = [f"missing: {f}" for f in sorted(expected - now)]
    extra = sorted(now - expected)
    if forced:        # a forced rerun may have made a new fitted variant (exported in db/)
        extra = [f for f in extra if not re.fullmatch(r"db/fitted-[0-9a-f]+\.toml", f)]
    problems += [f"not in the uninterrupted run: {f}" for f in extra]
    not_compared = {"manifest.json", "report.html", "params.db"}
    if forced:        # record ids; the Campbell figure's title names the variant
        not_compared |= {f for f in expected if f.startswith("db/") or f.startswith("machine/")
                         and f.endswith(".png")}
    for f in sorted((now & expected) - not_compared):
        if not same_content(out / f, ref / f, forced):
            problems.append(f"differs from the uninterrupted run: {f}")
    for f in sorted(now):
        if f.endswith((".cycle.json", ".fit.json")) and not verify_checksum(
                json.loads((out / f).read_text()), out / f, "washlab"):
            problems.append(f"no checksum: {f}")
    if not forced:
        rows, ref_rows = db_rows(out / "params.db"), db_rows(ref / "params.db")
        problems += [f"params.db: table {t} differs" for t in sorted(ref_rows) if rows.get(t) != ref_rows[t]]
        return problems
    rows, ref_rows = db_rows(out / "params.db", blank=False), db_rows(ref / "params.db", blank=False)
    problems += [f"params.db: the reference rows of {t} are not kept" for t in sorted(ref_rows)
                 if rows[t][:len(ref_rows[t])] != ref_rows[t]]
    if variant_values(out) != variant_values(ref):
        problems.append("params.db: the run's variant holds other values than the reference's")
    return problems


@pytest.mark.slow
@pytest.mark.parametrize("index", range(KILLS))
def test_a_killed_run_reruns_to_the_uninterrupted_outputs(data_folder, reference, tmp_path, index):
    points = kill_points(reference)
    if index >= len(points):
        pytest.skip(f"{len(points)} kill points: every candidate is tried already")
    target, phase, kind = points[index]
    point = f"kill point {index} (seed {SEED}): {kind} run, {phase} {target}"
    out = tmp_path / "out"
    if kind == "forced":
        shutil.copytree(reference.cwd / "out", out)
    flags = ("--force",) if kind == "forced" else ()
    proc = subprocess.Popen(run_command(data_folder, *flags), cwd=tmp_path, start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    what = kill_when(proc, out, target, phase, limit_s=10 * reference.seconds + 60)
    assert proc.returncode == -signal.SIGKILL, f"{point}: {what}"
    manifest = out / "manifest.json"
    finished = set(json.loads(manifest.read_text())["stages"]) if manifest.is_file() else set()

    rerun = subprocess.run(run_command(data_folder), cwd=tmp_path, capture_output=True, text=True,
                           timeout=10 * reference.seconds + 60)
    assert rerun.returncode == 0, f"{point}, {what}: the rerun failed:\n{rerun.stderr}"
    summary = json.loads(rerun.stdout)
    skipped = {s["stage"] for s in summary["stages"] if s["skipped"]}
    # run with `--out out` from its folder: the report's address holds from anywhere
    assert summary["report"] == str(tmp_path / "out" / "report.html")
    print(f"{point}: {what}; recorded before the kill: {sorted(finished)}; skipped by the "
          f"rerun: {sorted(skipped)}")
    if kind == "fresh":   # what finished before the kill is kept (orchestrator.run_stages)
        assert finished <= skipped, f"{point}: rerun again: {sorted(finished - skipped)}"
    problems = manifest_problems(tmp_path) + [f"left: {f}" for f in leftovers(out)]
    problems += check_against_reference(out, reference.cwd / "out", kind == "forced")
    assert not problems, f"{point}, {what}: {problems}"


def test_the_temporaries_of_dead_runs_are_removed_anywhere_in_the_build_folder(tmp_path):
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True,
                          text=True, check=True)
    pid, alive = int(dead.stdout), os.getppid()       # a finished process, and pytest's parent
    out = tmp_path / "out"
    (out / "fits").mkdir(parents=True)
    left = [out / f".manifest.json.k6a4vm5k.{pid}.tmp", out / "fits" / f".strut.compare.png.5si8t9pl.{pid}.tmp",
            out / "fits" / f".strut.fit.json.{pid}.tmp"]
    kept = [out / f".report.html.e8b8acwe.{alive}.tmp", out / "fits" / "strut.fit.json",
            out / "fits" / ".notes.tmp"]
    for path in left + kept:
        path.write_text("x")
    assert sorted(remove_dead_temporaries(out)) == sorted(map(str, left))
    assert all(p.exists() for p in kept) and not any(p.exists() for p in left)
    assert remove_dead_temporaries(tmp_path / "none") == []
