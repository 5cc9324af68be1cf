"""The streaming ingest: TDMS samples left in a memory map, converted on their way into the
archive's chunks. It must write the archive the copying path writes, exactly."""
from __future__ import annotations

import hashlib
import io
from pathlib import Path

import numpy as np
import pytest
from labview import MAPS, rig_channels, write_rig_tdms
from mcap.reader import make_reader

from washlab.rigs.ingest import stage as ingest
from washlab.rigs.archive.previews import preview_windows
from washlab.rigs.archive.read import read_preview, read_recording, read_speed
from washlab.rigs.formats.channel_map import load_channel_map, parse_channel_map
from washlab.rigs.ingest.stage import run_ingest
from washlab.rigs.ingest.stream import SampleStream, conversion_steps, convert
from washlab.rigs.formats.tdms_samples import MappedSamples
from washlab.rigs.formats.raw import read_raw
from washlab.rigs.recording import Recording, Signal

# a foreign version of the machine map: a scale and an offset on top of the unit factors
SCALED = (MAPS / "machine.toml").read_text().replace(
    '[signals.force_RB]\n', '[signals.force_RB]\nscale = -2.5\noffset = 0.125\n').replace(
    '[signals.disp_x]\n', '[signals.disp_x]\nscale = 1.75\n')


def _machine_file(tmp_path, n=23_457, segments=5):
    """A multi-segment machine file: segments of n/5 samples (not a multiple of the 1024
    samples of a block, so blocks straddle segments), other sample types beside float64."""
    assert (n // segments) % 1024 != 0
    raw = rig_channels("machine", n=n, seed=4)
    raw["Fz_LF"] = raw["Fz_LF"].astype(np.float32)           # cast on the way
    raw["Unbalance_Est"] = np.round(raw["Unbalance_Est"] * 100).astype(np.int16)
    return raw, write_rig_tdms(tmp_path / "m.tdms", "machine", raw, segments=segments)


def _metadata_offset(data: bytes) -> int:
    summary = make_reader(io.BytesIO(data), validate_crcs=True).get_summary()
    return min(m.offset for m in summary.metadata_indexes)


def test_streamed_archive_is_the_copied_one_byte_for_byte(tmp_path, monkeypatch):
    _, src = _machine_file(tmp_path)
    cmap = tmp_path / "scaled.toml"
    cmap.write_text(SCALED)
    assert read_raw(src, map_samples=True).mapped               # the streaming path applies
    streamed = run_ingest([src], "machine", cmap, tmp_path / "stream")
    real = ingest.read_raw
    monkeypatch.setattr(ingest, "read_raw", lambda p, **kw: real(p, **{**kw, "map_samples": False}))
    copied = run_ingest([src], "machine", cmap, tmp_path / "copy")
    assert streamed["failed"] == copied["failed"] == []
    a = (tmp_path / "stream" / "m.mcap").read_bytes()
    b = (tmp_path / "copy" / "m.mcap").read_bytes()
    # every chunk (samples, previews, speed) and index up to the metadata records is the
    # same; the records differ only in the ingest time (and the attachments' create time)
    at = _metadata_offset(a)
    assert at == _metadata_offset(b) > len(a) // 2 and a[:at] == b[:at]
    meta_a, meta_b = read_recording(tmp_path / "stream" / "m.mcap").metadata, \
        read_recording(tmp_path / "copy" / "m.mcap").metadata
    for meta in (meta_a, meta_b):
        for key in ("ingest_time", "archive_path", "archive_sha256"):
            meta.pop(key)
    assert meta_a == meta_b
    assert streamed["ingested"][0]["samples"] == copied["ingested"][0]["samples"]


def test_streamed_values_are_the_declared_conversion_exactly(tmp_path):
    raw, src = _machine_file(tmp_path)
    cmap_text = SCALED
    summary = run_ingest([src], "machine", _write(tmp_path / "scaled.toml", cmap_text), tmp_path)
    assert summary["failed"] == []
    rec = read_recording(tmp_path / "m.mcap")
    cmap = parse_channel_map(cmap_text)
    for name, m in cmap.signals.items():
        want, _ = m.to_si(raw[m.channel], m.unit)                # the copying path's conversion
        assert rec[name].values.dtype == np.float64 and np.array_equal(rec[name].values, want), name
        assert np.array_equal(read_preview(tmp_path / "m.mcap", name)["mean"],
                              preview_windows(Signal(name, want, 1000.0, rec[name].unit))["mean"])
    assert np.array_equal(rec["force_RB"].values, (raw["Fz_RB"] * -2.5 + 0.125))
    t, omega = read_speed(tmp_path / "m.mcap")
    assert t.size > 10 and np.allclose(omega, 2 * np.pi * 10.0, rtol=2e-3)
    # the mcap library reads every message back with its CRC checks on
    data = (tmp_path / "m.mcap").read_bytes()
    count = sum(1 for _ in make_reader(io.BytesIO(data), validate_crcs=True).iter_messages())
    assert count > len(cmap.signals) * (23_457 // 1024)


def _write(path, text):
    path.write_text(text)
    return path


@pytest.mark.parametrize("dtype", ["<f8", "<f4", "<i2", "<i4"])
@pytest.mark.parametrize("unit, scale, offset", [("mm", 1.0, 0.0), ("N", -2.5, 0.125),
                                                 ("kip", 1.0, 0.3), ("in", 3.0, 0.0), ("N", 1.0, 0.0)])
def test_conversion_steps_are_to_si_exactly(unit, scale, offset, dtype):
    """Over runs at unaligned offsets of a memory-map-like buffer, as a TDMS file lays them."""
    signal, other = ("displacement", "force") if unit in ("mm", "in") else ("force", "displacement")
    m = parse_channel_map(f'rig = "strut"\n[signals.{signal}]\nchannel = "A"\nunit = "{unit}"\n'
                          f'scale = {scale}\noffset = {offset}\n'
                          f'[signals.{other}]\nchannel = "B"\nunit = "{"N" if other == "force" else "m"}"\n'
                          ).signals[signal]
    values = (np.random.default_rng(7).normal(size=5000) * 1000).astype(dtype)
    data, firsts, offsets = bytearray(3), [], []               # runs 3 bytes in, 5 bytes apart
    for lo in range(0, values.size, 1300):
        firsts.append(lo)
        offsets.append(len(data))
        data += values[lo:lo + 1300].tobytes() + bytes(5)
    mapped = MappedSamples(np.frombuffer(bytes(data), np.uint8), np.dtype(dtype), firsts, offsets,
                           values.size)
    assert np.array_equal(np.asarray(mapped), values)
    want, _ = m.to_si(values, None)
    out = np.empty(values.size)
    convert(mapped, 0, values.size, conversion_steps(m, m.unit), out)
    assert np.array_equal(out, want)
    part = np.empty(2000)
    convert(mapped, 1200, 3200, conversion_steps(m, m.unit), part)   # across two runs
    assert np.array_equal(part, want[1200:3200])


def _stream_of(values: np.ndarray, rate: float) -> tuple[SampleStream, Recording]:
    mapped = MappedSamples(np.frombuffer(values.tobytes(), np.uint8), np.dtype("<f8"),
                           [0], [0], values.size)
    rec = Recording("strut", {"force": Signal("force", np.broadcast_to(np.nan, values.size),
                                              rate, "N", 0.25)})
    return SampleStream(rec, {"force": (mapped, [])}), rec


@pytest.mark.parametrize("n, rate", [(25_000, 1000.0), (25_000, 1234.5), (20_000, 1000.0),
                                     (70, 1000.0), (3000, 5.0), (200_000, 10_000.0)])
def test_stream_previews_are_preview_windows_bit_for_bit(n, rate):
    """Whatever runs of blocks the writer asks for, the previews are those of the signal."""
    values = np.random.default_rng(n).normal(size=n) * 3 + 1
    stream, rec = _stream_of(values, rate)
    size = 1024
    n_full, rest = divmod(n, size)
    out = np.empty((max(n_full, 1), size * 8), np.uint8)
    rows = stream.rows("force", 0, n_full, size)
    rng, a = np.random.default_rng(1), 0
    while a < n_full:                                  # runs of 1 to 40 blocks
        b = min(n_full, a + int(rng.integers(1, 41)))
        rows.fill(a, b, out[a:b])
        a = b
    if rest:
        last = np.empty((1, rest * 8), np.uint8)
        stream.rows("force", n_full * size, 1, rest).fill(0, 1, last)
        assert np.array_equal(last.view("<f8")[0], values[n_full * size:])
    assert np.array_equal(out[:n_full].view("<f8").ravel(), values[:n_full * size])
    previews, speed = stream.overview(rec, None, None, None).result()
    want = preview_windows(Signal("force", values, rate, "N", 0.25))
    assert speed is None and set(previews["force"]) == set(want)
    for key, column in want.items():
        assert np.array_equal(previews["force"][key], column), key


def test_stream_refuses_runs_out_of_order_or_missing():
    stream, rec = _stream_of(np.ones(5000), 1000.0)
    rows = stream.rows("force", 0, 4, 1024)
    out = np.empty((4, 8192), np.uint8)
    with pytest.raises(RuntimeError, match="asked for before"):
        rows.fill(1, 2, out[:1])
    rows.fill(0, 4, out)
    with pytest.raises(RuntimeError, match="never written"):       # the last 904 samples
        stream.overview(rec, None, None, None).result()


def test_overflow_in_the_conversion_is_refused_and_leaves_nothing(tmp_path):
    """Finite raw samples that the declared unit makes infinite are refused by name."""
    raw = rig_channels("strut", n=4000)
    raw["Load_Cell"][3100] = 1e306                    # finite; x 4448 kip -> N overflows
    src = write_rig_tdms(tmp_path / "s.tdms", "strut", raw, segments=3, units={"Load_Cell": "kip"})
    cmap = _write(tmp_path / "kip.toml", (MAPS / "strut.toml").read_text().replace(
        'channel = "Load_Cell"\nunit = "N"', 'channel = "Load_Cell"\nunit = "kip"'))
    summary = run_ingest([src], "strut", cmap, tmp_path / "out")
    message = summary["failed"][0]["error"]
    assert str(src) in message and "channel 'Load_Cell'" in message and "sample 3100" in message
    assert "infinite" in message and list((tmp_path / "out").iterdir()) == []


def test_mapped_read_hashes_the_file(tmp_path):
    raw, src = _machine_file(tmp_path, n=9_000, segments=3)
    got = read_raw(src, map_samples=True, wait_for_hash=False)
    assert got.mapped and got.source_facts() == {
        "source_size": src.stat().st_size, "source_sha256": hashlib.sha256(src.read_bytes()).hexdigest()}
    for name, values in raw.items():
        chan = got.find(name, None)[0]
        assert isinstance(chan.values, MappedSamples) and chan.values.dtype == values.dtype
        assert np.array_equal(np.asarray(chan.values), values)
    assert not read_raw(src).mapped                             # the copying reader: arrays
    # a file that cannot be mapped (empty) is refused by name, not a crash
    empty = tmp_path / "e.tdms"
    empty.write_bytes(b"")
    failed = run_ingest([empty], "strut", MAPS / "strut.toml", tmp_path / "o")["failed"]
    assert len(failed) == 1 and str(empty) in failed[0]["error"]


def test_a_file_cut_short_during_its_ingest_is_reported_and_leaves_nothing(tmp_path, monkeypatch):
    """The file truncated after its index was read and before its samples are streamed
    (another program overwriting it): a RecordingError naming the file, the next file of
    the folder ingested, no archive or temporary file left behind."""
    import os

    _, src = _machine_file(tmp_path, n=9_000, segments=3)
    other = tmp_path / "b" / "m2.tdms"
    other.parent.mkdir()
    other.write_bytes(src.read_bytes())
    real = ingest.read_raw

    def then_cut(path, **kw):
        got = real(path, **kw)
        if path == src:
            got.source_facts()                  # (the hash is not the part under test)
            os.truncate(src, src.stat().st_size // 3)
        return got
    monkeypatch.setattr(ingest, "read_raw", then_cut)
    summary = run_ingest([src, other], "machine", MAPS / "machine.toml", tmp_path / "out")
    (failed,) = summary["failed"]
    assert str(src) in failed["error"] and "changed while it was read" in failed["error"]
    assert [Path(i["output"]).name for i in summary["ingested"]] == ["m2.mcap"]
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["m2.mcap"]


def test_build_recording_of_a_mapped_file_copies_the_samples(tmp_path):
    raw, src = _machine_file(tmp_path, n=5_000, segments=2)
    cmap = load_channel_map(MAPS / "machine.toml")
    rec = ingest.build_recording(read_raw(src, map_samples=True), cmap, in_place=True)
    for name, m in cmap.signals.items():
        want, _ = m.to_si(raw[m.channel], m.unit)
        assert np.array_equal(rec[name].values, want) and rec[name].values.flags.writeable
