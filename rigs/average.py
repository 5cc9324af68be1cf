"""The average stage: MCAP recordings -> one averaged cycle file each (and a figure).

Each recording is read from its archive (rigs/archive/read.py) and averaged in memory
(rigs/signals/averaging.py: steady window, period folding, drift and outliers); the cycle
is written as `<name>.cycle.json` (rigs/signals/cycles.py). A bad recording is listed with
its reason and does not stop the others.
"""
from __future__ import annotations

from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

from washlab.rigs.archive.read import read_recording
from washlab.rigs.errors import RecordingError
from washlab.rigs.fileio import sha256_file
from washlab.rigs.names import safe_name
from washlab.rigs.signals.averaging import Averaged, average_recording
from washlab.rigs.signals.cycles import cycle_path, save_cycle
from washlab.rigs.signals.settings import AverageSettings


def run_average(recording_paths: Iterable[str | Path], out_dir: str | Path, *,
                settings: AverageSettings | None = None,
                figure: Callable[[Averaged, Path], Path] | None = None,
                progress: bool = False, **options: Any) -> dict[str, Any]:
    """The averaging stage: each recording (MCAP; folders expand to their *.mcap) -> a
    `<name>.cycle.json` in `out_dir`, and, if `figure` is given, `figure(averaged, png)`.

    `settings` (or keywords, its field names: min_periods, n_phase, amplitude_tol, ...) are
    the averaging's tolerances (rigs/signals/settings.py). A bad recording does not stop
    the others: it is listed under "failed" with its message. Returns the summary dict.
    """
    settings = AverageSettings(**{**(settings or AverageSettings()).as_dict(), **options})
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths, failed = _expand(recording_paths)
    cycles: list[dict[str, Any]] = []
    names: dict[str, str] = {}
    iterator = paths
    if progress and paths:
        from tqdm import tqdm      # tqdm takes 60 ms to import: only for a progress bar
        iterator = tqdm(paths, desc="average", unit="recording", leave=False)
    for path in iterator:
        try:
            recording = read_recording(path)
            sha256 = recording.metadata.get("archive_sha256") or sha256_file(path)
            averaged = average_recording(recording, source=path, sha256=sha256,
                                         settings=settings)
            cycle = averaged.cycle
            safe_name(cycle.name, "recording", path)     # it names <recording>.cycle.json
            if cycle.name in names:
                raise RecordingError(path, f"cycle name '{cycle.name}' is also that of "
                                           f"{names[cycle.name]}; rename one recording")
            names[cycle.name] = str(path)
            written = save_cycle(cycle, cycle_path(out_dir, cycle.name))
            png = figure(averaged, out_dir / f"{cycle.name}.average.png") if figure else None
        except RecordingError as exc:
            failed.append({"path": str(path), "error": str(exc)})
            continue
        cycles.append({
            "name": cycle.name, "rig": cycle.rig, "source": str(path),
            "cycle": str(written), "figure": None if png is None else str(png),
            "frequency": cycle.frequency,
            "declared_frequency": cycle.provenance["declared_frequency"],
            "amplitude": cycle.amplitude, "n_periods": cycle.n_periods,
            "window": [cycle.provenance["window_start"], cycle.provenance["window_stop"]],
            "force_std_max": float(cycle.force_std.max()),
            "displacement_drift": cycle.provenance["drift"]["displacement"]["removed_peak_to_peak"],
            "steady_periods": cycle.provenance["steady_periods"],
            "periods_left_out": cycle.provenance["glitches"]["periods_left_out"],
            "spikes": sum(cycle.provenance["glitches"][k]["spikes"] for k in ("displacement", "force")),
            "samples_changed": {signal: cycle.provenance["glitches"][k]["samples_changed"]
                                for k, signal in zip(("displacement", "force"),
                                                     cycle.provenance["signals"])},
        })
    return {"stage": "average", "out_dir": str(out_dir), "min_periods": settings.min_periods,
            "n_phase": settings.n_phase, "settings": settings.as_dict(), "n_ok": len(cycles),
            "n_failed": len(failed), "cycles": cycles, "failed": failed}


def _expand(paths: Iterable[str | Path]) -> tuple[list[Path], list[dict[str, str]]]:
    found, failed = [], []
    for raw in paths:
        path = Path(raw)
        if path.is_dir():
            inside = sorted(path.glob("*.mcap"))
            if not inside:
                failed.append({"path": str(path), "error": f"{path}: no *.mcap recordings "
                                                           f"in this folder"})
            found.extend(inside)
        elif path.is_file():
            found.append(path)
        else:
            failed.append({"path": str(path), "error": f"{path}: no such file or folder"})
    return found, failed
