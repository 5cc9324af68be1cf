"""Reading a washlab MCAP archive (the layout: rigs/archive/write.py): the recording,
whole or a time window of it, its drum speed, its previews and its attachments.

Reading always checks every CRC: the mcap reader's own chunk check (validate_crcs=True)
plus the data-section and summary CRCs, which the Python reader leaves unchecked, so a
single corrupted byte anywhere is an error instead of silently missing data.
"""
from __future__ import annotations

import hashlib
import io
import json
import struct
from pathlib import Path
from typing import Any

import numpy as np
from isal.isal_zlib import crc32
from mcap.reader import make_reader

from washlab.rigs.archive import schema
from washlab.rigs.errors import RecordingError
from washlab.rigs.recording import Recording, Signal

_MAGIC = b"\x89MCAP0\r\n"
_FOOTER_SIZE = 1 + 8 + 8 + 8 + 4
_DATA_END_SIZE = 1 + 8 + 4
_OP_FOOTER, _OP_DATA_END = 0x02, 0x0F
_REQUIRED_METADATA = ("rig", "source_file", "source_size", "source_sha256", "washlab_version",
                      "ingest_time")


def read_recording(path: str | Path, *, start: float | None = None, stop: float | None = None,
                   signals: list[str] | tuple[str, ...] | None = None) -> Recording:
    """The recording in a washlab MCAP archive, whole or the samples with start <= t < stop.

    start, stop: seconds on the recording's time base (the signals' t0 scale); signals:
    the canonical signal names to read (default: all). Every CRC is checked; any
    corruption, truncation or inconsistency raises RecordingError naming the file.
    """
    path = Path(path)
    data = _read_verified(path)
    try:
        return _decode(path, data, start, stop, signals)
    except RecordingError:
        raise
    except Exception as exc:  # the mcap library's errors on a damaged file
        raise RecordingError(path, f"damaged archive ({type(exc).__name__}: {exc})") from None


def _read_verified(path: Path) -> bytes:
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise RecordingError(path, f"cannot read the archive: {exc.strerror or exc}") from None
    if len(data) < 2 * len(_MAGIC) + _FOOTER_SIZE or data[:8] != _MAGIC or data[-8:] != _MAGIC:
        raise RecordingError(path, "not an MCAP file, or truncated (magic bytes missing)")
    footer = len(data) - 8 - _FOOTER_SIZE
    if data[footer] != _OP_FOOTER:
        raise RecordingError(path, "damaged archive: no footer record")
    _, summary_start, _, summary_crc = struct.unpack_from("<QQQI", data, footer + 1)
    if not 8 + _DATA_END_SIZE <= summary_start <= footer:
        raise RecordingError(path, "damaged archive: no summary section")
    if summary_crc and crc32(memoryview(data)[summary_start:len(data) - 8 - 4]) != summary_crc:
        raise RecordingError(path, "damaged archive: summary CRC mismatch")
    data_end = summary_start - _DATA_END_SIZE
    if data[data_end] != _OP_DATA_END:
        raise RecordingError(path, "damaged archive: no data-end record")
    (data_crc,) = struct.unpack_from("<I", data, data_end + 9)
    if data_crc and crc32(memoryview(data)[:data_end]) != data_crc:
        raise RecordingError(path, "damaged archive: data section CRC mismatch")
    return data


def _parse_record(record: dict[str, str]) -> dict[str, Any]:
    encoded = set(filter(None, record.get("_json_keys", "").split(",")))
    return {k: (json.loads(v) if k in encoded else v) for k, v in record.items() if k != "_json_keys"}


def _reader(data: bytes):
    return make_reader(io.BytesIO(data), validate_crcs=True)


def _decode(path: Path, data: bytes, start, stop, wanted) -> Recording:
    reader = _reader(data)
    summary = reader.get_summary()
    if summary is None:
        raise RecordingError(path, "damaged archive: no summary section")
    records = {m.name: _parse_record(m.metadata) for m in reader.iter_metadata()}
    if "recording" not in records:
        raise RecordingError(path, "not a washlab archive: no 'recording' metadata record")
    metadata = records["recording"]
    missing = [k for k in _REQUIRED_METADATA if k not in metadata]
    if missing:
        raise RecordingError(path, f"metadata record lacks {', '.join(missing)}")
    conditions = records.get("conditions", {})
    channels = {c.metadata["signal"]: c for c in summary.channels.values()
                if "signal" in c.metadata and c.topic == f"/{c.metadata['signal']}"}
    names = list(channels) if wanted is None else list(wanted)
    for name in names:
        if name not in channels:
            raise RecordingError(path, f"no such signal; the archive has: {', '.join(channels)}",
                                 channel=name)
    origin = int(metadata.get("time_origin_ns", 0))
    rates = {n: float(channels[n].metadata["sample_rate"]) for n in names}
    lead = max((int(channels[n].metadata["block_samples"]) / rates[n] for n in names), default=0.0)
    bounds = {}
    if start is not None:   # a block starting before `start` may still hold samples after it
        bounds["starting_at"] = max(0, origin + int(np.floor((start - lead) * 1e9)) - 1)
    if stop is not None:
        bounds["ending_before"] = max(0, origin + int(np.ceil(stop * 1e9)) + 1)
    if "starting_at" in bounds and "ending_before" in bounds:
        bounds["ending_before"] = max(bounds["ending_before"], bounds["starting_at"])
    blocks: dict[str, list[tuple[int, np.ndarray]]] = {n: [] for n in names}
    by_id = {channels[n].id: n for n in names}
    for _, channel, message in reader.iter_messages(topics=[f"/{n}" for n in names],
                                                    log_time_order=False, **bounds):
        name = by_id[channel.id]
        b_start, b_rate, b_unit, values = schema.decode_block(message.data)
        meta = channel.metadata
        if b_unit != meta["unit"] or b_rate != rates[name]:
            raise RecordingError(path, "a block's unit or rate differs from the channel's",
                                 channel=name)
        index = int(round((b_start - float(meta["t0"])) * rates[name]))
        blocks[name].append((index, values))
    signals = {}
    for name in names:
        meta = channels[name].metadata
        signals[name] = _assemble(path, name, meta, blocks[name], whole=not bounds).window(start, stop)
    metadata["archive_path"] = str(path)
    metadata["archive_sha256"] = hashlib.sha256(data).hexdigest()
    return Recording(metadata["rig"], signals, conditions, metadata, metadata.get("name", path.stem))


def _assemble(path: Path, name: str, meta: dict, blocks: list, whole: bool) -> Signal:
    rate, t0 = float(meta["sample_rate"]), float(meta["t0"])
    blocks.sort(key=lambda b: b[0])
    expected = blocks[0][0] if blocks else 0
    for index, values in blocks:
        if index != expected:
            raise RecordingError(path, f"samples {expected}..{index - 1} are missing", channel=name)
        expected = index + values.size
    if whole and expected != int(meta["samples"]):
        raise RecordingError(path, f"{expected} samples found, the channel declares "
                                   f"{meta['samples']}", channel=name)
    values = np.concatenate([b[1] for b in blocks]) if blocks else np.empty(0)
    first = blocks[0][0] if blocks else 0
    return Signal(name, values, rate, meta["unit"], t0 + first / rate, meta.get("source_channel", ""),
                  meta.get("sensor", ""))


def read_speed(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """The archive's drum speed from the tachometer: (time s, rad/s); empty if none."""
    rows = _fixed_topic(Path(path), "/speed", 3)
    return rows[:, 0], rows[:, 1]


def read_preview(path: str | Path, signal: str) -> dict[str, np.ndarray]:
    """The preview of one signal: start_time, duration, min, mean, max per window."""
    rows = _fixed_topic(Path(path), f"/preview/{signal}", 5)
    return dict(zip(("start_time", "duration", "min", "mean", "max"), rows.T))


def read_attachment(path: str | Path, name: str) -> bytes:
    """One attachment ("channel_map.toml", "rig.json", "raw/<file>") of the archive."""
    path = Path(path)
    reader = _reader(_read_verified(path))
    found = {a.name: a.data for a in reader.iter_attachments()}
    if name not in found:
        raise RecordingError(path, f"no attachment '{name}'; it has: {', '.join(found) or 'none'}")
    return found[name]


def _fixed_topic(path: Path, topic: str, n_fields: int) -> np.ndarray:
    reader = _reader(_read_verified(path))
    try:
        summary = reader.get_summary()
        topics = {c.topic for c in summary.channels.values()} if summary else set()
    except Exception as exc:
        raise RecordingError(path, f"damaged archive ({type(exc).__name__}: {exc})") from None
    if topic not in topics and topic != "/speed":
        raise RecordingError(path, f"no topic {topic}; the archive has: {', '.join(sorted(topics))}")
    try:
        payloads = [m.data for _, _, m in reader.iter_messages(topics=[topic])]
        return schema.decode_fixed_records(payloads, n_fields)
    except Exception as exc:
        raise RecordingError(path, f"damaged archive ({type(exc).__name__}: {exc})") from None
