"""The work no ingest can leave out, alone: a lower bound on the ingest's wall time.

What issue 2 asks of an ingest, reduced to its bulk operations on the file's bytes, with
nothing else: no TDMS parsing beyond the segment index, no unit conversion, no message headers or indexes, no
drum speed, no metadata. Each byte of the file is

- read once (pread, one data chunk of a TDMS segment at a time: all its channels' runs
  of samples) and hashed (sha256, in a thread of its own: one
  sequential stream, so it cannot be split),
- read straight into a chunk buffer (the ingest reads them into a small buffer first and
  copies them into the chunk, one copy more than here),
- reduced into previews (min, sum and max over windows of 1000 samples, each channel's
  run of float64 samples where it lies in the chunk),
- CRC'd (the chunk CRC), compressed (zstd at the archive's level, in a second thread,
  which also takes the data-section CRC and writes),
- and written to a file that is on disk when the function returns (writeback started
  every WRITE_BEHIND bytes, fsync at the end), as the ingest's archive is.

The same threads the ingest uses, each primitive a C call that releases the GIL. The
ingest does all of this and more, so its time cannot be below this one's; where this
one alone takes more than 3 plain copies, no ingest written on these primitives meets
the 3x target. benchmarks/ingest_throughput.py times it beside the copies and the
ingest; run alone it prints its own figures:

    python benchmarks/ingest_floor.py [--mb 100] [--repeats 5]
"""
from __future__ import annotations

import argparse
import hashlib
import json
import os
import shutil
import statistics
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import zstandard
from isal.isal_zlib import crc32

from washlab.rigs.archive.mcap_writer import START_WRITEBACK, SYNC_FILE_RANGE_WRITE
from washlab.rigs.archive.write import WRITE_BEHIND, ZSTD_LEVEL
from washlab.rigs.formats.tdms_samples import segment_runs

WINDOW = 1000          # samples per preview window (0.1 s at 10 kHz)
RING = 8               # blocks in flight


def floor_pipeline(src: Path, dst: Path, level: int) -> str:
    """The bulk work of an ingest of `src` (a plain-case TDMS file), written to `dst`
    (durable); returns the sha256 of `src`."""
    from nptdms import TdmsFile      # as the ingest: npTDMS only where a TDMS file is read

    with TdmsFile.open(src) as tdms:     # the segment index: where the samples lie
        found = segment_runs(tdms)
    if found is None:
        raise ValueError(f"{src}: not a plain-case TDMS file")
    _, _, runs = found
    compressor = zstandard.ZstdCompressor(level=level)
    digest = hashlib.sha256()
    state = {"crc": 0, "pos": 0, "synced": 0}
    fd = os.open(src, os.O_RDONLY)
    try:
        size = os.fstat(fd).st_size
        largest = max(length for _, length, _ in runs)
        ring = [np.empty(largest, np.uint8) for _ in range(RING)]
        with open(dst, "wb") as out, ThreadPoolExecutor(1) as hasher, \
                ThreadPoolExecutor(1) as writer:
            out_fd = out.fileno()

            def emit(chunk: np.ndarray) -> None:
                data = compressor.compress(chunk)
                state["crc"] = crc32(data, state["crc"])
                out.write(data)
                state["pos"] += len(data)
                if START_WRITEBACK is not None and state["pos"] - state["synced"] >= WRITE_BEHIND:
                    out.flush()
                    START_WRITEBACK(out_fd, state["synced"], state["pos"] - state["synced"],
                                    SYNC_FILE_RANGE_WRITE)
                    state["synced"] = state["pos"]

            hashed, written, at = [], [], 0
            for k, (start, length, parts) in enumerate(runs):
                while len(hashed) >= RING - 1:     # a ring buffer is free again once hashed
                    hashed.pop(0).result()
                while len(written) >= RING - 1:
                    written.pop(0).result()
                if start > at:                       # segment headers: hashed only
                    hashed.append(hasher.submit(digest.update, os.pread(fd, start - at, at)))
                chunk = ring[k % RING][:length]      # read straight into the chunk
                os.preadv(fd, [chunk], start)
                at = start + length
                hashed.append(hasher.submit(digest.update, chunk))
                offset = 0
                for _, _, count in parts:            # each channel's run of samples
                    samples = chunk[offset:offset + 8 * count].view("<f8")
                    windows = samples[:count // WINDOW * WINDOW].reshape(-1, WINDOW)
                    windows.min(axis=1), np.add.reduce(windows, axis=1), windows.max(axis=1)
                    offset += 8 * count
                crc32(chunk)
                written.append(writer.submit(emit, chunk))
            if size > at:
                hashed.append(hasher.submit(digest.update, os.pread(fd, size - at, at)))
            for future in hashed + written:
                future.result()
            out.flush()
            os.fsync(out_fd)
    finally:
        os.close(fd)
    return digest.hexdigest()


def main() -> None:
    # the benchmark file of its sibling script, which imports this one (not a washlab module)
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from ingest_throughput import write_machine_tdms

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--mb", type=float, default=100.0)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    load_before = os.getloadavg()[0]
    times: dict[str, list[float]] = {"plain": [], "floor": []}
    cpu: list[float] = []
    with tempfile.TemporaryDirectory(dir=Path(__file__).resolve().parent) as tmp:
        src, dst = Path(tmp) / "machine_bench.tdms", Path(tmp) / "out.bin"
        write_machine_tdms(src, args.mb)
        size_mb = src.stat().st_size / 1e6
        if floor_pipeline(src, dst, ZSTD_LEVEL) != hashlib.sha256(src.read_bytes()).hexdigest():
            sys.exit("the floor pipeline's sha256 differs from hashlib's of the whole file")
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            shutil.copyfile(src, dst)
            times["plain"].append(time.perf_counter() - t0)
            dst.unlink()
            t0, c0 = time.perf_counter(), time.process_time()
            floor_pipeline(src, dst, ZSTD_LEVEL)
            times["floor"].append(time.perf_counter() - t0)
            cpu.append(time.process_time() - c0)
            dst.unlink()
    plain, floor = statistics.median(times["plain"]), statistics.median(times["floor"])
    print(f"file {size_mb:.1f} MB: plain copy {plain:.3f} s, the ingest's bulk work alone "
          f"{floor:.3f} s (CPU {statistics.median(cpu):.3f} s), {floor / plain:.2f} copies; "
          f"load {load_before:.2f} -> {os.getloadavg()[0]:.2f}", file=sys.stderr)
    print(json.dumps({"file_mb": round(size_mb, 2), "repeats": args.repeats,
                      "plain_copy_s": round(plain, 4), "floor_s": round(floor, 4),
                      "floor_s_all": [round(v, 4) for v in times["floor"]],
                      "floor_cpu_s": round(statistics.median(cpu), 4),
                      "floor_ratio_vs_plain_copy": round(floor / plain, 2),
                      "load_average_1min_before": round(load_before, 2),
                      "load_average_1min_after": round(os.getloadavg()[0], 2)}))


if __name__ == "__main__":
    main()
