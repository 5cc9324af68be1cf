"""Writing the MCAP archive of a recording: one self-describing file per experiment.

Layout (docs/raw-data.md has the full contract):

- one topic per canonical signal, "/<signal>", of `washlab.SampleBlock` messages holding
  BLOCK_SAMPLES consecutive float64 samples each (log time = the block's first sample);
  the channel metadata give unit, sample rate, t0, sample count, source channel, sensor;
- a preview topic per signal, "/preview/<signal>", of `washlab.Preview` messages (min,
  mean and max over windows of 1/PREVIEW_RATE s) that a viewer such as Foxglove plots;
- "/speed" (`washlab.Speed`, rad/s and rpm, once per drum revolution) when the recording
  has a tachometer pulse train (the previews and the speed: rigs/archive/previews.py);
- metadata records "recording" (rig, source file, size, sha256, washlab version, ingest
  time, ...) and "conditions" (the experiment conditions, SI);
- attachments: the channel map, the rig configuration, optionally the raw file itself;
- zstd-compressed chunks, every CRC written (chunks, data section, summary, attachments).

Writing is atomic and durable: a temporary file in the target folder (`.NAME.PID.tmp`,
rigs/fileio.py), fsync'ed (its writeback started while it is being written), then renamed
over the target. A full disk is a DiskFullError naming the archive, the temporary removed.

Reading (rigs/archive/read.py) always checks every CRC.
"""
from __future__ import annotations

import datetime as dt
import json
import os
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import Any, Callable

import numpy as np

from washlab.rigs.archive import schema
from washlab.rigs.archive.mcap_writer import BlockWriter
from washlab.rigs.archive.message_tables import MessageRows, message_table
from washlab.rigs.archive.previews import PREVIEW_RATE, TACHO_SIGNAL, overview, pulses_per_rev
from washlab.rigs.canonical import CONDITIONS, RIGS
from washlab.rigs.errors import RecordingError
from washlab.rigs.fileio import sha256_file, temporary_path, washlab_version, writing
from washlab.rigs.recording import Recording, Signal
from washlab.rigs.timing import phase

BLOCK_SAMPLES = 1024          # samples per SampleBlock message (contract: about 1024)
CHUNK_SIZE = 1024 * 1024      # bytes of messages per zstd chunk
# zstd level of the chunks (washlab ingest's default; write_recording's compression_level).
# Measured 2026-12-14 (python-zstandard 0.26, zstd 1.6; 8 MiB of each kind of signal in
# 1 MiB chunks, `python benchmarks/ingest_throughput.py --kind-survey`; CPU MB/s at load ~8,
# so the speeds are rough): float64 with a sensor noise floor stays 1.00x at every negative
# level (-1: 4.0 GB/s) and reaches 1.09x at level 1 (0.66 GB/s) or 3 (0.57 GB/s); a held
# controller value shrinks 686x at -1 (6.2 GB/s); a laser signal in 1 um steps 4.2x at -1,
# 4.6x at 1, 5.5x at 3 (0.26-0.29 GB/s at all three). Levels -3 to -10 were at most 10 %
# faster on noise and compress the held and stepped signals less (-5: 339x, 3.7x); -1000
# is 1.6x faster on noise but leaves them nearly as they are (2.5x, 1.05x). On the
# benchmark file (13 noisy channels, 2 held ones) level -1 stores 88.2 MB of 100.1 and
# level 1 83.0 MB, for 36 % more CPU per ingest (0.26 -> 0.35 s; level 3: 82.7 MB, 0.43 s).
# So -1: what repeats is still found, and noise is not entropy-coded for a few per cent.
ZSTD_LEVEL = -1
# bytes after which the archive written so far starts going to disk while the rest is
# prepared, so the fsync before the rename waits for little (measured here: the final
# fsync of 100 MB from 65-78 ms to 10-19 ms, the writing itself no slower)
WRITE_BEHIND = 8 * 1024 * 1024


def write_recording(recording: Recording, path: str | Path, *, source: str | Path | None = None,
                    channel_map_text: str | None = None, rig_config: dict | None = None,
                    attach_raw: str | Path | bytes | None = None,
                    source_facts: Callable[[], dict[str, Any]] | None = None,
                    compression_level: int = ZSTD_LEVEL, samples=None) -> Path:
    """Write `recording` as a washlab MCAP archive at `path`, atomically; returns the path.

    Atomic and durable: the archive is written to a temporary file in the same folder,
    fsync'ed, then renamed over `path`, so a crash leaves the old file or the complete
    new one, never half of one.

    source: the raw file the recording came from (its name, size and sha256 go into the
    metadata unless `recording.metadata` already has them); None for a simulated run.
    channel_map_text: the channel map used (attached verbatim). rig_config: attached as
    JSON (default: the rig's canonical signals and conditions from washlab.rigs.canonical).
    attach_raw: a raw file (path or bytes) to store as an attachment as well.
    source_facts: called once the samples are written, returns metadata to add (the
    ingest's source_size and source_sha256, hashed meanwhile in a thread); when given,
    `source` is not hashed here. compression_level: the chunks' zstd level (ZSTD_LEVEL).
    samples: None (the samples are the signals' arrays), or the ingest's
    `washlab.rigs.ingest.stream.SampleStream`, which converts the raw samples on their way into the
    chunks and makes the previews as it goes (the signals' arrays are then placeholders
    of the right length).
    Raises RecordingError naming the file and signal for a recording that cannot be archived,
    and DiskFullError naming it when the disk is full (no temporary file is left either way).
    """
    path = Path(path)
    _check_recording(recording, path)
    ppr = pulses_per_rev(recording, path) if TACHO_SIGNAL in recording.signals else None
    metadata = _recording_metadata(recording, source if source_facts is None else None)
    attachments = _attachments(recording, channel_map_text, rig_config, attach_raw)
    tmp = temporary_path(path)           # .NAME.PID.tmp: a later ingest removes it if we die
    # previews (which also prove the samples finite) and the drum speed are computed in a
    # thread (numpy releases the GIL) while the sample chunks are written; a recording
    # they refuse is refused before the rename, so it leaves nothing behind
    with ThreadPoolExecutor(max_workers=1) as helper:
        computing = (helper.submit(overview, recording, ppr, path) if samples is None
                     else samples.overview(recording, ppr, path, helper))
        try:
            with writing(path):          # a full disk: DiskFullError naming the archive
                with open(tmp, "wb") as stream:
                    _write(stream, recording, computing, ppr, metadata, attachments, path,
                           source_facts, compression_level, samples)
                    # on disk before the rename: a crash after it must not leave a renamed
                    # but half-written archive (the rename can reach the disk before the data)
                    stream.flush()
                    with phase("fsync"):
                        os.fsync(stream.fileno())
                os.replace(tmp, path)
        finally:
            tmp.unlink(missing_ok=True)
    return path


def _check_recording(recording: Recording, path: Path) -> None:
    if recording.rig not in RIGS:
        raise RecordingError(path, f"unknown rig '{recording.rig}'; valid rigs: {', '.join(RIGS)}")
    spec = RIGS[recording.rig]
    if not recording.signals:
        raise RecordingError(path, "the recording has no signals")
    for name, sig in recording.signals.items():
        try:
            expected = spec.signal(name).unit
        except KeyError as exc:
            raise RecordingError(path, str(exc).strip("'\""), channel=name) from None
        if sig.unit != expected:
            raise RecordingError(path, f"unit '{sig.unit}', but {recording.rig} signal '{name}' "
                                       f"is in '{expected}'", channel=name)
        if not (np.isfinite(sig.rate) and sig.rate > 0):
            raise RecordingError(path, f"sample rate {sig.rate} is not positive", channel=name)
        if sig.values.ndim != 1 or sig.values.size == 0:
            raise RecordingError(path, "needs a non-empty 1-D array of samples", channel=name)
    for name in recording.conditions:
        if name not in CONDITIONS:
            raise RecordingError(path, f"unknown condition '{name}'; known: {', '.join(CONDITIONS)}")


def _file_facts(source: Path) -> dict[str, Any]:
    sha256 = sha256_file(source, chunk=1 << 22)
    return {"source_file": source.name, "source_size": source.stat().st_size,
            "source_sha256": sha256}


def _recording_metadata(recording: Recording, source: str | Path | None) -> dict[str, Any]:
    meta: dict[str, Any] = {"source_file": "", "source_size": 0, "source_sha256": ""}
    if source is not None and not recording.metadata.get("source_sha256"):
        meta.update(_file_facts(Path(source)))
    meta.update(recording.metadata)
    meta["rig"] = recording.rig
    meta["name"] = recording.name or meta.get("name", "")
    meta.setdefault("washlab_version", washlab_version())
    meta.setdefault("ingest_time", dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds"))
    meta.setdefault("time_origin_ns", 0)
    # what a reader adds about the archive itself is not part of what is written
    meta.pop("archive_path", None)
    meta.pop("archive_sha256", None)
    return meta


def _attachments(recording: Recording, channel_map_text: str | None, rig_config: dict | None,
                 attach_raw: str | Path | bytes | None) -> list[tuple[str, str, bytes]]:
    if rig_config is None:
        spec = RIGS[recording.rig]
        rig_config = {"rig": spec.name, "description": spec.description,
                      "signals": [vars(s) for s in spec.signals],
                      "conditions": {c: CONDITIONS[c] for c in spec.conditions}}
    out = [("rig.json", "application/json", json.dumps(rig_config, indent=1, default=str).encode())]
    if channel_map_text is not None:
        out.append(("channel_map.toml", "application/toml", channel_map_text.encode()))
    if attach_raw is not None:
        if isinstance(attach_raw, bytes):
            name, data = recording.metadata.get("source_file") or "raw", attach_raw
        else:
            name, data = Path(attach_raw).name, Path(attach_raw).read_bytes()
        out.append((f"raw/{name}", "application/octet-stream", data))
    return out


def _string_record(values: dict[str, Any]) -> dict[str, str]:
    """An MCAP metadata record (str -> str): strings as they are, the rest as JSON."""
    out, encoded = {}, []
    for key, value in values.items():
        if isinstance(value, str):
            out[key] = value
        else:
            out[key] = json.dumps(value, default=_json_default)
            encoded.append(key)
    out["_json_keys"] = ",".join(encoded)
    return out


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, (dt.datetime, dt.date)):
        return obj.isoformat()
    return str(obj)


def _write(stream, recording: Recording, computing: Future, ppr: int | None, metadata: dict,
           attachments: list, path: Path, source_facts: Callable[[], dict[str, Any]] | None,
           compression_level: int, samples=None) -> None:
    writer = BlockWriter(stream, chunk_size=CHUNK_SIZE, zstd_level=compression_level,
                         library=f"washlab {metadata['washlab_version']}", write_behind=WRITE_BEHIND)
    descriptor = schema.file_descriptor_set()
    block_schema = writer.add_schema(schema.SAMPLE_BLOCK, "protobuf", descriptor)
    preview_schema = writer.add_schema(schema.PREVIEW, "protobuf", descriptor)
    try:
        origin = int(metadata["time_origin_ns"])
        spec = RIGS[recording.rig]
        tables: list[tuple[int, MessageRows]] = []     # sample blocks
        preview_ids: dict[str, int] = {}
        for name, sig in recording.signals.items():
            sspec = spec.signal(name)
            block_id = writer.add_channel(f"/{name}", "protobuf", block_schema, {
                "signal": name, "unit": sig.unit, "sample_rate": repr(float(sig.rate)),
                "t0": repr(float(sig.t0)), "samples": str(sig.values.size),
                "block_samples": str(BLOCK_SAMPLES), "source_channel": sig.source_channel,
                "sensor": sig.sensor, "quantity": sspec.quantity, "convention": sspec.convention})
            tables += [(block_id, t) for t in _block_tables(sig, origin, path, samples)]
            preview_ids[name] = writer.add_channel(f"/preview/{name}", "protobuf", preview_schema, {
                "signal": name, "unit": sig.unit, "preview_rate": repr(PREVIEW_RATE)})
        speed_id = None
        if ppr is not None:
            speed_schema = writer.add_schema(schema.SPEED, "protobuf", descriptor)
            speed_id = writer.add_channel("/speed", "protobuf", speed_schema, {
                "source": f"/{TACHO_SIGNAL}", "pulses_per_rev": str(ppr),
                "method": "full-revolution pulse interval, once per revolution"})
        writer.write_tables(tables)
        # previews and speed in chunks of their own: a reader of the samples skips them
        with phase("wait.previews"):
            previews, speed = computing.result()
        tables = [(preview_ids[name], _preview_table(previews[name], origin)) for name in preview_ids]
        if speed is not None:
            tables.append((speed_id, _speed_table(*speed, origin, path)))
        writer.write_tables(tables)
        if source_facts is not None:
            metadata.update(source_facts())
        writer.add_metadata("recording", _string_record(metadata))
        writer.add_metadata("conditions", _string_record(recording.conditions))
        created = int(dt.datetime.now(dt.timezone.utc).timestamp() * 1e9)
        for name, media_type, data in attachments:
            writer.add_attachment(name, media_type, data, log_time=origin, create_time=created)
        writer.finish()
    finally:
        writer.close()


def _log_times(times: np.ndarray, origin: int, path: Path, name: str) -> np.ndarray:
    ns = origin + np.round(np.asarray(times) * 1e9).astype(np.int64)
    if ns.size and ns.min() < 0:
        raise RecordingError(path, "starts before the recording's time origin", channel=name)
    return ns


def _block_tables(sig: Signal, origin: int, path: Path, samples=None) -> list[MessageRows]:
    """The SampleBlock messages of one signal: the full blocks, and the rest (if any).

    Each is a small table of the block headers plus a view of the samples (or the
    `samples` stream's source of them), which the writer copies straight into the chunks.
    """
    unit = sig.unit.encode()
    values = np.ascontiguousarray(sig.values, dtype="<f8") if samples is None else sig.values
    n_full, rest = divmod(values.size, BLOCK_SAMPLES)
    out = []
    for first, count, size in ((0, n_full, BLOCK_SAMPLES), (n_full * BLOCK_SAMPLES, int(rest > 0), rest)):
        if count == 0:
            continue
        head = message_table(schema.block_head_fields(unit, size), count)
        schema.fill_block_tags(head, unit, size)
        start = sig.t0 + (first + size * np.arange(count)) / sig.rate
        head["start_time"] = start
        head["sample_rate"] = sig.rate
        head["_log"] = _log_times(start, origin, path, sig.name)
        out.append(MessageRows(head, values[first:first + count * size].reshape(count, size)
                               if samples is None else samples.rows(sig.name, first, count, size)))
    return out


PREVIEW_FIELDS = ["start_time", "duration", "min", "mean", "max"]
SPEED_FIELDS = ["time", "rad_per_s", "rpm"]


def _fixed_table(columns: dict[str, np.ndarray], names: list[str], log: np.ndarray) -> np.ndarray:
    table = message_table(schema.fixed_fields(names), log.size)
    schema.fill_fixed_tags(table, names)
    for name in names:
        table[name] = columns[name]
    table["_log"] = log
    return table


def _preview_table(win: dict[str, np.ndarray], origin: int) -> np.ndarray:
    log = origin + np.round(win["start_time"] * 1e9).astype(np.int64)
    return _fixed_table(win, PREVIEW_FIELDS, log)


def _speed_table(t: np.ndarray, omega: np.ndarray, origin: int, path: Path) -> np.ndarray:
    columns = {"time": t, "rad_per_s": omega, "rpm": omega * 60.0 / (2.0 * np.pi)}
    log = _log_times(t, origin, path, TACHO_SIGNAL)
    return _fixed_table(columns, SPEED_FIELDS, log)
