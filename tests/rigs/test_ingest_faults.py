"""Ingest under faults of the machine (issue 19, item 6): a full disk, inputs that are no
regular file, and the temporary files of runs that were killed."""
from __future__ import annotations

import builtins
import errno
import os
import socket
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest
from click.testing import CliRunner
from labview import MAPS, rig_channels, write_rig_tdms

from washlab.pipeline.cli import main
from washlab.rigs.archive import write as archive_write
from washlab.rigs.archive.read import read_recording
from washlab.rigs.errors import DiskFullError, RecordingError
from washlab.rigs.fileio import TEMPORARY, write_json_atomic, write_text_atomic
from washlab.rigs.formats.raw import read_raw
from washlab.rigs.ingest.stage import run_ingest

# FIFOs, sockets, EDQUOT and PIDs that kill(pid, 0) can ask about are POSIX's
pytestmark = pytest.mark.skipif(os.name != "posix", reason="POSIX file types and signals")

# a subprocess that hangs (a FIFO opened for reading waits for a writer) fails the test
# after this long instead of hanging the suite
HANG = 120


def _strut(folder: Path, name: str = "s.tdms") -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    return write_rig_tdms(folder / name, "strut", rig_channels("strut", n=1500))


def _ingest(*args: str):
    return CliRunner().invoke(main, ["ingest", *args, "--rig", "strut"])


# -- a full disk ------------------------------------------------------------------------

class _DiskFillsUp:
    """A file that takes `room` bytes, then fails as a full disk does (the part that fitted
    stays written, as on a real disk)."""

    def __init__(self, real, room: int, code: int) -> None:
        self._real, self._room, self._code = real, room, code

    def write(self, data) -> int:
        data = memoryview(data).cast("B")
        if data.nbytes > self._room:
            self._real.write(data[:self._room])
            self._room = 0
            raise OSError(self._code, os.strerror(self._code))
        self._room -= data.nbytes
        return self._real.write(data)

    def __getattr__(self, name):
        return getattr(self._real, name)

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self._real.close()


def _fail(code: int):
    def raising(*args, **kwargs):
        raise OSError(code, os.strerror(code))
    return raising


def _full_disk(monkeypatch, where: str, code: int, opens_that_fit: int = 0) -> None:
    """The disk fills up: in the middle of the archive's bytes, at its fsync or at the
    rename; the first `opens_that_fit` archives still fit."""
    opened = []

    def open_archive(path, mode="r", *args, **kwargs):
        real = builtins.open(path, mode, *args, **kwargs)
        opened.append(path)
        return real if len(opened) <= opens_that_fit else _DiskFillsUp(real, 20_000, code)

    if where == "write":
        monkeypatch.setattr(archive_write, "open", open_archive, raising=False)
    elif where == "fsync":
        monkeypatch.setattr(os, "fsync", _fail(code))
    else:
        monkeypatch.setattr(os, "replace", _fail(code))


@pytest.mark.parametrize("where, code, says", [
    ("write", errno.ENOSPC, "no space left on the device"),
    ("fsync", errno.EDQUOT, "the disk quota is exceeded"),
    ("replace", errno.ENOSPC, "no space left on the device"),
    ("write", errno.EFBIG, "the file would exceed the largest file the file system allows"),
])
def test_a_full_disk_exits_2_naming_the_archive_and_leaves_nothing(tmp_path, monkeypatch,
                                                                   where, code, says):
    src, out = _strut(tmp_path / "raw"), tmp_path / "out"
    _full_disk(monkeypatch, where, code)
    result = _ingest(str(src), "--out", str(out))
    assert result.exit_code == 2, result.output
    assert f"error: {says} while writing {out / 's.mcap'}; nothing was written" in result.stderr
    assert "free space and run again" in result.stderr
    assert "Traceback" not in result.output and "internal error" not in result.output
    assert not out.exists()       # neither the temporary file nor the archive, nor a new folder


def test_a_full_disk_stops_the_ingest_and_keeps_the_archives_finished_before(tmp_path,
                                                                             monkeypatch):
    raw, out = tmp_path / "raw", tmp_path / "out"
    for name in ("a.tdms", "b.tdms", "c.tdms"):
        _strut(raw, name)
    _full_disk(monkeypatch, "write", errno.ENOSPC, opens_that_fit=1)
    with pytest.raises(DiskFullError, match=f"while writing {out / 'b.mcap'}"):
        run_ingest([raw], "strut", MAPS / "strut.toml", out)
    assert [p.name for p in out.iterdir()] == ["a.mcap"]       # c was not tried
    assert read_recording(out / "a.mcap")["force"].values.size == 1500


@pytest.mark.parametrize("where", ["write", "fsync", "replace"])
def test_the_atomic_writer_turns_a_full_disk_into_an_error_naming_the_output(tmp_path,
                                                                              monkeypatch, where):
    target = write_text_atomic(tmp_path / "summary.json", '{"old": true}\n')
    if where == "write":                        # the disk fills up after 3 bytes
        monkeypatch.setattr(os, "fdopen", lambda fd, mode: _DiskFillsUp(
            builtins.open(fd, mode), 3, errno.ENOSPC))
    else:
        monkeypatch.setattr(os, where, _fail(errno.ENOSPC))
    with pytest.raises(DiskFullError, match=f"no space left on the device while writing {target}"):
        write_json_atomic(target, {"new": list(range(1000))})
    monkeypatch.undo()
    assert [p.name for p in tmp_path.iterdir()] == ["summary.json"]
    assert target.read_text() == '{"old": true}\n'          # the last good output stays
    assert isinstance(DiskFullError(target, "x"), RecordingError)   # exit status 2


# -- inputs that are no regular file ------------------------------------------------------

def _washlab(*args: str) -> subprocess.CompletedProcess:
    """`washlab ARGS` in a subprocess that may not hang (a missing check would block on
    the FIFO: the timeout then fails the test)."""
    return subprocess.run([sys.executable, "-c", "from washlab.pipeline.cli import main; main()",
                           *args], capture_output=True, text=True, timeout=HANG)


def test_a_fifo_given_as_a_raw_file_is_refused_not_waited_on(tmp_path):
    fifo = tmp_path / "s.tdms"
    os.mkfifo(fifo)
    result = _washlab("ingest", str(fifo), "--rig", "strut", "--out", str(tmp_path / "out"))
    assert result.returncode == 2, result.stderr
    assert f"{fifo}: a FIFO (named pipe), not a regular file" in result.stderr
    assert "Traceback" not in result.stderr
    assert not (tmp_path / "out").exists()         # nothing written, no new folder left behind


def test_a_fifo_inside_a_folder_is_named_and_the_other_files_ingested(tmp_path):
    raw, out = tmp_path / "raw", tmp_path / "out"
    _strut(raw, "good.tdms")
    os.mkfifo(raw / "pipe.tdms")
    os.mkfifo(raw / "notes.txt")              # not named as a raw file: not ingest's business
    result = _washlab("ingest", str(raw), "--rig", "strut", "--out", str(out))
    assert result.returncode == 2, result.stderr
    assert f"{raw / 'pipe.tdms'}: a FIFO (named pipe), not a regular file" in result.stderr
    assert "notes.txt" not in result.stderr
    assert [p.name for p in out.iterdir()] == ["good.mcap"]


@pytest.mark.parametrize("which", ["map", "sidecar"])
def test_a_fifo_as_channel_map_or_sidecar_is_refused(tmp_path, which):
    raw, out = tmp_path / "raw", tmp_path / "out"
    raw.mkdir()
    args = ["ingest", "--rig", "strut", "--out", str(out)]
    if which == "map":
        fifo = tmp_path / "map.toml"
        args += [str(_strut(raw)), "--map", str(fifo)]
    else:
        src = raw / "s.csv"
        src.write_text("LVDT,Load_Cell\n" + "".join(f"{i * 1e-3},{i}\n" for i in range(200)))
        fifo = raw / "s.csv.toml"
        args += [str(src)]
    os.mkfifo(fifo)
    result = _washlab(*args)
    assert result.returncode == 2, result.stderr
    assert f"{fifo}: a FIFO (named pipe), not a regular file" in result.stderr


def test_a_folder_socket_or_device_where_a_raw_file_is_expected(tmp_path):
    (tmp_path / "d.tdms").mkdir()
    with pytest.raises(RecordingError, match="d.tdms: a folder, not a regular file"):
        read_raw(tmp_path / "d.tdms")
    (tmp_path / "null.lvm").symlink_to(os.devnull)
    with pytest.raises(RecordingError, match="null.lvm: a character device, not a regular file"):
        read_raw(tmp_path / "null.lvm")
    short = Path(tempfile.mkdtemp(dir="/tmp"))      # a socket path must stay short
    try:
        with socket.socket(socket.AF_UNIX) as sock:
            sock.bind(str(short / "s.csv"))
            with pytest.raises(RecordingError, match="s.csv: a socket, not a regular file"):
                read_raw(short / "s.csv")
    finally:
        (short / "s.csv").unlink(missing_ok=True)
        short.rmdir()
    # a link to a regular file is read as the file
    src = _strut(tmp_path / "raw")
    (tmp_path / "link.tdms").symlink_to(src)
    assert read_raw(tmp_path / "link.tdms").sha256 == read_raw(src).sha256


# -- temporaries of killed runs -----------------------------------------------------------

def _dead_pid() -> int:
    child = subprocess.Popen([sys.executable, "-c", "pass"])
    child.wait()                 # reaped: its PID is no process any more
    return child.pid


def test_temporaries_of_dead_runs_are_removed_and_no_other_file(tmp_path):
    src, out = _strut(tmp_path / "raw"), tmp_path / "out"
    out.mkdir()
    dead = _dead_pid()
    alive = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(600)"])
    try:
        stale = [f".s.mcap.{dead}.tmp", f".old.mcap.{dead}.tmp", f".x.json.k3_9zq0a.{dead}.tmp"]
        # (this process's own: not the name its archive s.mcap is written to)
        kept = [f".v.mcap.{os.getpid()}.tmp", f".t.mcap.{alive.pid}.tmp", ".u.mcap.tmp",
                f"s.mcap.{dead}.tmp", f".s.mcap.{dead}.tmp.bak", f".s.mcap.{dead}x.tmp",
                "notes.txt"]
        for name in stale + kept:
            (out / name).write_text(f"contents of {name}")
        (out / "sub").mkdir()
        (out / "sub" / f".s.mcap.{dead}.tmp").write_text("in a subfolder")
        (out / f".d.{dead}.tmp").mkdir()                  # a folder, not a temporary file
        result = _ingest(str(src), "--out", str(out))
        assert result.exit_code == 0, result.output
        assert "removed 3 temporary file(s) that killed runs left" in result.stdout
        assert sorted(p.name for p in out.iterdir()) == sorted(
            kept + ["s.mcap", "sub", f".d.{dead}.tmp"])
        for name in kept:
            assert (out / name).read_text() == f"contents of {name}"
        assert (out / "sub" / f".s.mcap.{dead}.tmp").read_text() == "in a subfolder"
    finally:
        alive.kill()
        alive.wait()


def test_every_temporary_washlab_writes_carries_its_pid(tmp_path, monkeypatch):
    """The cleaner can only tell a dead run's temporary by the PID in its name."""
    seen = []
    real_replace = os.replace

    def replace(src, dst):
        seen.append(Path(src).name)
        real_replace(src, dst)

    monkeypatch.setattr(os, "replace", replace)
    write_json_atomic(tmp_path / "summary.json", {"a": 1})
    run_ingest([_strut(tmp_path / "raw")], "strut", MAPS / "strut.toml", tmp_path / "out")
    monkeypatch.undo()
    assert len(seen) == 2
    for name, target in zip(seen, ["summary.json", "s.mcap"]):
        match = TEMPORARY.fullmatch(name)
        assert match and match["pid"] == str(os.getpid()) and name.startswith(f".{target}.")
