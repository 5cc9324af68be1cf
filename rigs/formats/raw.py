"""Readers of the raw formats rigs write: LabVIEW TDMS, CSV with a TOML sidecar, LVM.

Each reader returns a `RawFile` (rigs/formats/raw_file.py): the file's channels as they
are (names, values, the unit and timing the file declares) and its properties, plus its
size and sha256. Mapping onto canonical signals is the channel map's job
(washlab.rigs.ingest.stage), so the readers know nothing about rigs. A file that cannot be
read completely (truncated, corrupted, malformed) raises RecordingError naming it; a
reader never returns part of a file.

- TDMS (npTDMS; rigs/formats/tdms.py): every group and channel, their waveform
  properties and units, file and group properties; the samples read straight into
  arrays in the plain case LabVIEW writes (rigs/formats/tdms_samples.py), or left in the
  file for the ingest. The sha256 is taken in a thread meanwhile.
- CSV (rigs/formats/csv.py): one header row of channel names, then one row per sample;
  the sidecar `<file>.toml` (e.g. run3.csv.toml) gives the sample rate or time column,
  the units, the file's properties, and the delimiter and decimal mark.
- LVM (lvm_read; rigs/formats/lvm.py): channel names, Delta_X, X0 and Y_Unit_Label of
  the first header; a sidecar may add conditions as for CSV.
"""
from __future__ import annotations

import hashlib
from pathlib import Path

from washlab.rigs.errors import RecordingError
from washlab.rigs.fileio import check_regular_file
from washlab.rigs.formats.csv import read_csv
from washlab.rigs.formats.lvm import read_lvm
from washlab.rigs.formats.raw_file import RawFile
from washlab.rigs.formats.tdms import read_tdms

FORMATS = {".tdms": "tdms", ".csv": "csv", ".lvm": "lvm"}


def read_raw(path: str | Path, *, wait_for_hash: bool = True,
             map_samples: bool = False) -> RawFile:
    """Read one raw file of any supported format (chosen by its suffix).

    The sha256 of a TDMS file is taken in a thread beside the parse. With
    wait_for_hash=False that thread may still run when the file is returned: `size` and
    `sha256` are then filled in by `RawFile.source_facts()`, so the hash can go on beside
    whatever comes next (the ingest writes the archive meanwhile).

    map_samples: in a plain-case TDMS file (rigs/formats/tdms_samples.py) the channels' values are
    `MappedSamples`, left in the file and read on demand (pread) rather than copied into
    arrays; `np.asarray` of one reads it, the ingest streams it. A file that changes
    while it is read gives a RecordingError (a sample read short, or the hash of another
    size). Other files are read as without it.

    Anything but a regular file (a folder, a FIFO, a socket, a device) is refused before
    it is opened, with a RecordingError saying what it is.
    """
    path = Path(path)
    kind = FORMATS.get(path.suffix.lower())
    if kind is None:
        raise RecordingError(path, f"unknown raw format '{path.suffix}'; washlab reads "
                                   f"{', '.join(FORMATS)}")
    check_regular_file(path)     # before opening: reading a FIFO would wait forever
    if kind == "tdms":
        raw = read_tdms(path, map_samples)
        if wait_for_hash:
            raw.source_facts()
        return raw
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise RecordingError(path, f"cannot read: {exc.strerror or exc}") from None
    raw = {"csv": read_csv, "lvm": read_lvm}[kind](path, data)
    raw.size, raw.sha256 = len(data), hashlib.sha256(data).hexdigest()
    return raw
