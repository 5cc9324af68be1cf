"""The ingest stage: raw rig recordings -> one washlab MCAP archive per recording.

`build_recording` maps one raw file onto the rig's canonical signals with a channel map
(names, units, scale and offset, timing, conditions) and checks every sample;
`stream_recording` does the same for a TDMS file whose samples stay in a memory map,
converted only on their way into the archive (rigs/ingest/stream.py);
`run_ingest` does that for files and folders and writes `<out_dir>/<stem>.mcap`. A file
that fails is reported with its reason and leaves no output; the others are ingested.
"""
from __future__ import annotations

import datetime as dt
import os
import sys
from pathlib import Path
from typing import Any

import numpy as np

from washlab.rigs.archive.previews import TACHO_SIGNAL
from washlab.rigs.archive.write import ZSTD_LEVEL, write_recording
from washlab.rigs.formats.channel_map import ChannelMap, load_channel_map
from washlab.rigs.errors import DiskFullError, NonFiniteSamples, RecordingError
from washlab.rigs.fileio import remove_stale_temporaries, writing
from washlab.rigs.names import safe_name
from washlab.rigs.ingest.stream import SampleStream, conversion_steps
from washlab.rigs.formats.tdms_samples import MappedSamples
from washlab.rigs.timing import phase
from washlab.rigs.formats.csv import sidecar_path
from washlab.rigs.formats.raw import FORMATS, read_raw
from washlab.rigs.formats.raw_file import RawChannel, RawFile
from washlab.rigs.recording import Recording, Signal
from washlab.rigs.canonical import RIGS
from washlab.rigs.formats.units import UNITS, si_unit, to_si

# Sample times of a time channel may carry rounding from text formats; a sample further
# than this fraction of a sample interval from the uniform grid means the channel is not
# uniformly sampled (washlab's signals are), which is refused rather than resampled.
TIME_GRID_TOLERANCE = 0.5


def _companion(path: Path) -> bool:
    """A file that belongs to a raw file rather than being one: a sidecar, a TDMS index."""
    name = path.name.lower()
    return name.endswith(".tdms_index") or any(name.endswith(f"{s}.toml") for s in FORMATS)


def expand_paths(paths: list[str | Path]) -> list[Path]:
    """Files to ingest: a folder stands for its raw files (sorted), a file for itself.

    Sidecars and TDMS index files named explicitly (as a shell glob does) are skipped.
    An entry of a folder named as a raw file (`.tdms`, `.csv`, `.lvm`) is listed even when
    it is no regular file (a FIFO, a socket, a device, a folder), so that the ingest
    refuses it naming it (read_raw) rather than passing over what looks like a recording;
    the folder's other files are ingested all the same.
    """
    out: list[Path] = []
    for p in map(Path, paths):
        if p.is_dir():
            out += sorted(f for f in p.iterdir() if f.suffix.lower() in FORMATS)
        elif not _companion(p):
            out.append(p)
    return out


def run_ingest(paths: list[str | Path], rig: str, map_path: str | Path, out_dir: str | Path,
               attach_raw: bool = False, progress: bool = False,
               compression_level: int = ZSTD_LEVEL) -> dict[str, Any]:
    """Ingest raw files (and folders of them) of one rig into `out_dir`.

    compression_level: the zstd level of the archive's chunks (see archive.write.ZSTD_LEVEL).

    Returns the summary: {"rig", "map", "out_dir", "ingested": [{"source", "output",
    "signals", "samples", "duration", "conditions"}], "failed": [{"source", "error"}]}.
    A bad channel map or an empty input list raises RecordingError (nothing is ingested);
    a bad raw file lands in "failed" and the others go on. A full disk stops the ingest
    with a DiskFullError naming the archive (the archives written before it stay).
    Temporary files that ingests killed earlier left in `out_dir` are removed first
    (fileio.remove_stale_temporaries; those of runs still writing stay), and listed as
    "removed" in the summary.
    """
    if rig not in RIGS:
        raise RecordingError(None, f"unknown rig '{rig}'; valid rigs: {', '.join(RIGS)}")
    cmap = load_channel_map(map_path, rig=rig)
    files = expand_paths(paths)
    if not files:
        raise RecordingError(None, "no raw files (.tdms, .csv, .lvm) in "
                                   f"{', '.join(map(str, paths)) or 'the given paths'}")
    out = Path(out_dir)
    with writing(out):
        out.mkdir(parents=True, exist_ok=True)
    summary: dict[str, Any] = {"rig": rig, "map": str(map_path), "out_dir": str(out),
                               "ingested": [], "failed": [],
                               "removed": [str(p) for p in remove_stale_temporaries(out)]}
    claimed: dict[Path, Path] = {}
    iterator = files
    if progress and len(files) > 1:
        from tqdm import tqdm      # tqdm takes 60 ms to import: only for a progress bar
        iterator = tqdm(files, desc="ingest", unit="file", file=sys.stderr)
    for source in iterator:
        raw = None
        try:
            if not os.path.lexists(source):
                raise RecordingError(source, "cannot read: no such file or folder")
            target = out / f"{safe_name(source.stem, 'recording', source)}.mcap"   # its name: the stem
            if target in claimed:
                raise RecordingError(source, f"its output {target.name} is already taken by "
                                             f"{claimed[target]}; rename one of them")
            claimed[target] = source
            # the source's sha256 goes on in a thread while the archive is written; the
            # archive's metadata record, written last, takes it from source_facts
            with phase("read"):
                raw = read_raw(source, wait_for_hash=False, map_samples=True)
            # samples left in a memory map of the file are converted on their way into the
            # archive; other raw arrays are ours, converted where they lie. The archive
            # writer proves the samples finite from its previews, so they are not checked twice
            with phase("convert"):
                if raw.mapped:
                    recording, samples = stream_recording(raw, cmap)
                else:
                    recording = build_recording(raw, cmap, in_place=True, check_finite=False)
                    samples = None
            try:
                with phase("archive"):
                    write_recording(recording, target, source=source, channel_map_text=cmap.text,
                                    attach_raw=source if attach_raw else None,
                                    source_facts=raw.source_facts,
                                    compression_level=compression_level, samples=samples)
            except NonFiniteSamples as exc:
                raise RecordingError(source, f"{exc.count} NaN or infinite samples (in SI units); "
                                             f"the first is {exc.kind}, at sample {exc.first}",
                                     channel=recording[exc.signal].source_channel) from None
        except DiskFullError:
            raise                   # no file of the rest would fit either
        except RecordingError as exc:
            message = str(exc) if str(source) in str(exc) else f"{source}: {exc}"
            summary["failed"].append({"source": str(source), "error": message})
            continue
        finally:
            if raw is not None:
                raw.close()
        summary["ingested"].append({
            "source": str(source), "output": str(target), "signals": list(recording.signals),
            "samples": int(sum(s.values.size for s in recording.signals.values())),
            "duration": max(s.duration for s in recording.signals.values()),
            "conditions": recording.conditions})
    return summary


def build_recording(raw: RawFile, cmap: ChannelMap, *, in_place: bool = False,
                    check_finite: bool = True) -> Recording:
    """The canonical recording in one raw file, per the channel map; RecordingError if bad.

    in_place: the caller hands `raw` over; its float64 arrays are converted to SI where
    they lie (and become the signals' arrays) instead of into new arrays. check_finite:
    refuse NaN and infinite samples here (False: the caller leaves it to write_recording,
    which refuses them too).
    """
    def to_si(name: str, chan: RawChannel, values: np.ndarray) -> np.ndarray:
        # a raw channel chosen for two signals (a group given for one only) is not converted
        # in place: the second conversion would start from the first one's result
        alone = sum(c is chan for c in chosen.values()) == 1
        si, _ = cmap.signals[name].to_si(values, chan.unit, path=raw.path,
                                         expected_unit=RIGS[cmap.rig].signal(name).unit,
                                         in_place=in_place and alone)
        return si

    chosen = _choose(raw, cmap)
    return _build(raw, cmap, chosen, to_si, check_finite)


def stream_recording(raw: RawFile, cmap: ChannelMap) -> tuple[Recording, SampleStream]:
    """The recording in a raw file read with `read_raw(map_samples=True)` whose samples
    lie in a memory map, and the stream that converts them on their way into the
    archive (`write_recording(samples=...)`); RecordingError if bad, as build_recording.

    The recording's arrays are placeholders of the right length (NaN, read-only): its
    samples exist only in the stream, and `write_recording` without the stream refuses it.
    """
    sources = {}

    def deferred(name: str, chan: RawChannel, values) -> np.ndarray:
        if not isinstance(values, MappedSamples):
            raise TypeError(f"{chan.name}: stream_recording needs samples in a memory map")
        unit = cmap.signals[name].resolve_unit(chan.unit, path=raw.path,
                                               expected_unit=RIGS[cmap.rig].signal(name).unit)
        sources[name] = (values, conversion_steps(cmap.signals[name], unit))
        return np.broadcast_to(np.float64(np.nan), (values.size,))

    recording = _build(raw, cmap, _choose(raw, cmap), deferred, check_finite=False)
    return recording, SampleStream(recording, sources)


def _choose(raw: RawFile, cmap: ChannelMap) -> dict[str, RawChannel]:
    """The raw channel of every mapped signal; RecordingError if missing or duplicated."""
    path, spec = raw.path, RIGS[cmap.rig]
    chosen: dict[str, RawChannel] = {}
    for name, m in cmap.signals.items():
        group = (m.group or cmap.group) if raw.format == "tdms" else None
        found = raw.find(m.channel, group)
        if not found:
            if not spec.signal(name).required:
                continue
            raise RecordingError(path, f"missing (needed for {cmap.rig} signal '{name}'"
                                       f"{f' in group {group!r}' if group else ''}); the file has: "
                                       f"{_listing(raw, group)}", channel=m.channel)
        if len(found) > 1:
            where = ", ".join(repr(c.group) for c in found if c.group) or "the header"
            raise RecordingError(path, f"duplicated channel ({len(found)} found, in {where}); "
                                       "name the group in the channel map", channel=m.channel)
        chosen[name] = found[0]
    return chosen


def _build(raw: RawFile, cmap: ChannelMap, chosen: dict[str, RawChannel], to_si,
           check_finite: bool) -> Recording:
    """The recording of the chosen channels, their samples in SI from to_si(name, channel,
    values); timing, conditions and metadata from the file and the map."""
    path, spec = raw.path, RIGS[cmap.rig]
    timing = _timing(raw, cmap, chosen)
    origin = min((c.start_time for c in chosen.values() if c.start_time is not None), default=None)
    signals = {}
    for name, chan in chosen.items():
        m = cmap.signals[name]
        si = to_si(name, chan, _samples(path, chan, check_finite))
        rate, t0 = timing[name]
        if chan.start_time is not None and origin is not None:
            t0 += (chan.start_time - origin) / np.timedelta64(1, "s")
        signals[name] = Signal(name, si, rate, spec.signal(name).unit, t0, chan.name, m.sensor)
    properties = dict(raw.properties)
    group = cmap.group or (next(iter(chosen.values())).group if chosen else None)
    properties.update(raw.group_properties.get(group, {}))
    conditions = cmap.condition_values(properties, path=path)
    if TACHO_SIGNAL in signals and "tacho_pulses_per_rev" not in conditions:
        raise RecordingError(path, "no tachometer pulses per revolution: map the condition "
                                   "tacho_pulses_per_rev to a file property (or give a default)",
                             channel=chosen[TACHO_SIGNAL].name)
    metadata = {
        "source_file": path.name, "source_path": str(path.resolve()), "source_size": raw.size,
        "source_sha256": raw.sha256, "format": raw.format,
        "channel_map": str(cmap.path) if cmap.path else "",
        "start_time": "" if origin is None else str(origin.astype("datetime64[us]")) + "Z",
        "time_origin_ns": 0 if origin is None else int(origin.astype("datetime64[ns]").astype(np.int64)),
        "ingest_time": dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds"),
        "source_properties": properties,
    }
    if raw.format in ("csv", "lvm") and sidecar_path(path).exists():
        metadata["sidecar"] = sidecar_path(path).name
    return Recording(cmap.rig, signals, conditions, metadata, path.stem)


def _listing(raw: RawFile, group: str | None) -> str:
    if not raw.channels:
        return "no channel at all"
    group = group if raw.format == "tdms" else None
    names = [c.name for c in raw.channels if group is None or c.group == group]
    if not names and group is not None:
        groups = sorted({c.group for c in raw.channels if c.group})
        return f"no group {group!r} (groups: {', '.join(groups) or 'none'})"
    return ", ".join(names) or "no channels"


# what a raw channel of another numpy kind than numbers holds (a TDMS string channel
# is read as an object array of str)
_NOT_NUMBERS = {"O": "text (strings)", "U": "text (strings)", "S": "text (bytes)",
                "M": "timestamps", "m": "time spans"}


def _samples(path: Path, chan: RawChannel, check_finite: bool = True) -> np.ndarray:
    values = chan.values
    if values.dtype.kind not in "biuf":
        what = _NOT_NUMBERS.get(values.dtype.kind, f"{values.dtype} data")
        raise RecordingError(path, f"holds {what}, not numbers",
                             channel=chan.name)
    if values.ndim != 1 or values.size == 0:
        raise RecordingError(path, "holds no samples", channel=chan.name)
    if not check_finite:
        return values
    # a finite sum means every sample is finite (NaN and infinity propagate); only a
    # non-finite sum (or an overflow of huge finite samples) needs the sample-wise check
    with np.errstate(over="ignore", invalid="ignore"):
        total = np.add.reduce(values) if values.dtype.kind == "f" else 0.0
    if not np.isfinite(total):
        finite = np.isfinite(values)
        if not finite.all():
            bad = np.flatnonzero(~finite)
            kind = "NaN" if np.isnan(values[bad[0]]) else "infinite"
            raise RecordingError(path, f"{bad.size} NaN or infinite samples; the first is "
                                       f"{kind}, at sample {bad[0]}", channel=chan.name)
    return values


def _timing(raw: RawFile, cmap: ChannelMap, chosen: dict[str, RawChannel]
            ) -> dict[str, tuple[float, float]]:
    """(rate Hz, t0 s) of every chosen channel, from a time channel or declared intervals."""
    path = raw.path
    time_name = cmap.time or raw.time_channel
    if time_name is not None:
        group = cmap.group
        found = raw.find(time_name, group)
        if not found:
            raise RecordingError(path, f"time channel missing; the file has: {_listing(raw, group)}",
                                 channel=time_name)
        if len(found) > 1:
            raise RecordingError(path, "duplicated time channel", channel=time_name)
        rate, t0 = _rate_from_time(path, found[0])
        for name, chan in chosen.items():
            if chan.values.size != found[0].values.size:
                raise RecordingError(path, f"{chan.values.size} samples, but the time channel "
                                           f"'{time_name}' has {found[0].values.size}",
                                     channel=chan.name)
        return {name: (rate, t0) for name in chosen}
    out = {}
    for name, chan in chosen.items():
        if chan.increment is not None:
            inc, what = chan.increment, "wf_increment" if raw.format == "tdms" else "Delta_X"
        elif raw.increment is not None:
            inc, what = raw.increment, "the sidecar's sample_rate"
        elif cmap.sample_rate is not None:
            inc, what = 1.0 / cmap.sample_rate, "the channel map's sample_rate"
        else:
            raise RecordingError(path, "no sample rate: the file declares none; give "
                                       f"sample_rate in {sidecar_path(path).name}, a time channel, or "
                                       "sample_rate in the channel map", channel=chan.name)
        if not (np.isfinite(inc) and inc > 0):
            raise RecordingError(path, f"zero or negative sample rate ({what} = {inc})",
                                 channel=chan.name)
        out[name] = (1.0 / inc, chan.start_offset)
    return out


def _rate_from_time(path: Path, chan: RawChannel) -> tuple[float, float]:
    t = chan.values
    if t.dtype.kind == "M":
        t = (t - t[0]) / np.timedelta64(1, "s")
    t = np.asarray(t, dtype=np.float64)
    if chan.unit:
        if chan.unit.strip() not in UNITS or si_unit(chan.unit) != "s":
            raise RecordingError(path, f"unit '{chan.unit}' is not a unit of time", channel=chan.name)
        t = to_si(t, chan.unit)
    if t.size < 2:
        raise RecordingError(path, "a time channel needs at least two samples", channel=chan.name)
    if not np.isfinite(t).all():
        raise RecordingError(path, f"non-finite time at sample {int(np.flatnonzero(~np.isfinite(t))[0])}",
                             channel=chan.name)
    steps = np.diff(t)
    if not (steps > 0).all():
        i = int(np.flatnonzero(steps <= 0)[0])
        raise RecordingError(path, f"time does not increase: sample {i + 1} (t = {t[i + 1]:.9g}) "
                                   f"follows t = {t[i]:.9g}", channel=chan.name)
    interval = (t[-1] - t[0]) / (t.size - 1)
    off_grid = np.abs(t - (t[0] + interval * np.arange(t.size))).max()
    if off_grid > TIME_GRID_TOLERANCE * interval:
        raise RecordingError(path, f"not uniformly sampled (a sample lies {off_grid / interval:.2f} "
                                   "intervals off the uniform grid)", channel=chan.name)
    return 1.0 / interval, float(t[0])
