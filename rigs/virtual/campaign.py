"""Campaigns: a TOML file in data/campaigns/ -> raw TDMS files + a separate truth manifest.

A campaign names its seed, the start time of its first recording and, per rig, the
specimen, the test profile and the list of experiments; optional `[<rig>.truth]` tables
override truth-model parameters and `[[effects]]` tables switch effects on (see
docs/virtual-lab.md for the format). `generate` runs every experiment on its bench and
writes DIR/<rig>/<name>.tdms plus the truth manifest (JSON, outside the rig folders).
The same campaign file gives byte-identical raw files and manifest: every random draw
comes from a generator seeded by (seed, rig, experiment index), and all time stamps come
from the campaign.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import tempfile
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from washlab.rigs.errors import RecordingError
from washlab.rigs.fileio import read_toml
from washlab.rigs.names import safe_name
from washlab.rigs.virtual import benches
from washlab.rigs.virtual.effects import EFFECTS, effect
from washlab.rigs.virtual.excitation import Periodic, Sweep
from washlab.rigs.virtual.layout import Layout, layout
from washlab.rigs.virtual.sensors import RATES
from washlab.rigs.virtual.truth import DEG, FootTruth, StrutTruth, bushing_truth
from washlab.rigs.virtual.writers import write_csv, write_tdms
from washlab.data import shipped

CAMPAIGN_DIR = shipped("campaigns")
RIG_ORDER = ("strut", "foot", "bushing")
TOP_KEYS = {"name", "seed", "start_time", "gap", "description", "effects", *RIG_ORDER}
RIG_KEYS = {
    "strut": {"specimen", "steady_periods", "ramp_periods", "hold", "experiments", "truth",
              "lab"},
    "foot": {"specimen", "steady_periods", "ramp_periods", "hold", "preload", "preload_time",
             "experiments", "truth"},
    "bushing": {"specimen", "sweep_rate_deg_s", "cycles", "hold", "experiments", "truth"},
}
# truth parameters a campaign cannot override: the bushing slopes come from Table 7 by type
FIXED_TRUTH = {"bushing": {"stiffness", "damping"}}
# what the rigs can do (Section 4.1); a campaign asking for more is refused
LIMITS = {"strut": {"frequency_hz": (0.0, 30.0), "amplitude_mm": (0.0, 25.0)},
          "foot": {"frequency_hz": (5.0, 200.0), "amplitude_mm": (0.0, 0.5)},
          "bushing": {"amplitude_deg": (0.0, 25.0)}}


@dataclass(frozen=True)
class Campaign:
    path: Path
    name: str
    seed: int
    start_time: np.datetime64
    gap: float
    raw: dict[str, Any]
    sha256: str


def resolve(campaign: str | Path) -> Path:
    """A campaign file path, or a name looked up in data/campaigns/."""
    p = Path(campaign)
    if p.suffix == ".toml" or p.exists():
        if not p.is_file():
            raise RecordingError(p, "campaign file not found")
        return p
    candidate = CAMPAIGN_DIR / f"{campaign}.toml"
    if not candidate.is_file():
        known = ", ".join(sorted(f.stem for f in CAMPAIGN_DIR.glob("*.toml")))
        raise RecordingError(candidate, f"no campaign '{campaign}'; known campaigns: {known}")
    return candidate


def load_campaign(campaign: str | Path) -> Campaign:
    path = resolve(campaign)
    data = path.read_bytes()
    raw = read_toml(path, "not a valid TOML campaign", data)
    unknown = sorted(set(raw) - TOP_KEYS)
    if unknown:
        raise RecordingError(path, f"unknown campaign key(s) {', '.join(unknown)}; "
                             f"valid: {', '.join(sorted(TOP_KEYS))}")
    for key in ("name", "seed", "start_time"):
        if key not in raw:
            raise RecordingError(path, f"campaign lacks '{key}'")
    if not isinstance(raw["seed"], int) or raw["seed"] < 0:
        raise RecordingError(path, f"seed must be a non-negative integer, not {raw['seed']!r}")
    try:
        start = np.datetime64(str(raw["start_time"]).replace("Z", ""), "us")
    except ValueError:
        raise RecordingError(path, f"start_time '{raw['start_time']}' is not an ISO time") from None
    if not any(r in raw for r in RIG_ORDER):
        raise RecordingError(path, f"campaign has no rig table ({', '.join(RIG_ORDER)})")
    for rig in RIG_ORDER:
        if rig in raw:
            extra = sorted(set(raw[rig]) - RIG_KEYS[rig])
            if extra:
                raise RecordingError(path, f"[{rig}]: unknown key(s) {', '.join(extra)}; "
                                     f"valid: {', '.join(sorted(RIG_KEYS[rig]))}")
            if not raw[rig].get("experiments"):
                raise RecordingError(path, f"[{rig}] has no experiments")
    return Campaign(path, safe_name(str(raw["name"]), "campaign", path), int(raw["seed"]), start,
                    float(raw.get("gap", 60.0)), raw, hashlib.sha256(data).hexdigest())


def _truth(cmp: Campaign, rig: str, cls):
    overrides = dict(cmp.raw[rig].get("truth", {}))
    fields = {f.name for f in dataclasses.fields(cls)} - FIXED_TRUTH.get(rig, set())
    bad = sorted(set(overrides) - fields)
    if bad:
        raise RecordingError(cmp.path, f"[{rig}.truth]: unknown parameter(s) {', '.join(bad)}; "
                             f"valid: {', '.join(sorted(fields))}")
    return {k: tuple(v) if isinstance(v, list) else v for k, v in overrides.items()}


def _effects(cmp: Campaign) -> list[dict]:
    """The switched-on effects: [{"name", "rigs", "params"}], validated."""
    out = []
    for i, table in enumerate(cmp.raw.get("effects", [])):
        where = f"{cmp.path} [[effects]] #{i + 1}"
        if "name" not in table:
            raise RecordingError(cmp.path, f"[[effects]] #{i + 1} lacks 'name'")
        spec = effect(table["name"], where)
        rigs = tuple(table.get("rigs", spec.rigs))
        wrong = sorted(set(rigs) - set(spec.rigs))
        if wrong:
            raise RecordingError(where, f"effect '{spec.name}' acts on {', '.join(spec.rigs)}, "
                                 f"not on {', '.join(wrong)}")
        given = {k: v for k, v in table.items() if k not in ("name", "rigs")}
        out.append({"name": spec.name, "rigs": list(rigs), "params": spec.resolve(given, where),
                    "doc": spec.doc})
    return out


def _hooks(active: list[dict], rig: str) -> dict:
    hooks: dict[str, Any] = {}
    for item in active:
        if rig not in item["rigs"]:
            continue
        spec = EFFECTS[item["name"]]
        obj = spec.build(item["params"])
        if spec.hook == "friction":
            hooks.setdefault("friction", []).append(obj)
        else:
            hooks[spec.hook] = obj
    return hooks


def lab_layout(cmp: Campaign, rig: str) -> Layout | None:
    """Another lab's layout of the rig (`[strut.lab]`, rigs/virtual/layout.py), or None."""
    table = cmp.raw.get(rig, {}).get("lab")
    if table is None:
        return None
    return layout(table, cmp.path, benches.SENSORS[rig], RATES[rig], benches.GROUP, LIMITS[rig])


def _check(cmp: Campaign, rig: str, i: int, exp: dict, keys: tuple[str, ...]) -> None:
    for key in keys:
        if key not in exp:
            raise RecordingError(cmp.path, f"[{rig}] experiment #{i + 1} lacks '{key}'")
    lab = lab_layout(cmp, rig)
    for key, (lo, hi) in (lab.limits if lab is not None else LIMITS[rig]).items():
        value = float(exp[key]) if key in exp else None
        if value is not None and not (value > 0 and lo <= value <= hi):
            raise RecordingError(cmp.path, f"[{rig}] experiment #{i + 1}: {key} = {exp[key]} "
                                 f"outside what the rig can do (0 < value, [{lo}, {hi}])")


def _truth_model(cmp: Campaign, rig: str, i: int, exp: dict):
    """The experiment's truth model; checks the experiment's keys and ranges first."""
    if rig == "bushing":
        _check(cmp, rig, i, exp, ("type", "axis", "amplitude_deg"))
        try:
            return bushing_truth(str(exp["type"]), str(exp["axis"]),
                                 **_truth(cmp, rig, benches.BushingTruth))
        except KeyError as exc:
            raise RecordingError(cmp.path, f"[bushing] experiment #{i + 1}: {exc.args[0]}") from None
    _check(cmp, rig, i, exp, ("amplitude_mm", "frequency_hz"))
    cls = StrutTruth if rig == "strut" else FootTruth
    try:
        return cls(**_truth(cmp, rig, cls))
    except (TypeError, ValueError) as exc:
        raise RecordingError(cmp.path, f"[{rig}.truth]: {exc}") from None


def _plan(cmp: Campaign, rig: str, i: int, exp: dict) -> tuple[str, Any, dict]:
    """(file name, bench function, its arguments) of one experiment, all checked: the
    truth model and the excitation are built here, so a bad value fails before any write."""
    truth = _truth_model(cmp, rig, i, exp)
    cfg = cmp.raw[rig]
    specimen = str(cfg.get("specimen", f"{rig}-1"))
    where = f"[{rig}] experiment #{i + 1}"
    try:
        if rig == "bushing":
            args = dict(truth=truth, bushing_type=str(exp["type"]), axis=str(exp["axis"]),
                        amplitude=float(exp["amplitude_deg"]) * DEG,
                        sweep_rate=float(cfg.get("sweep_rate_deg_s", 2.0)) * DEG,
                        cycles=int(cfg.get("cycles", 3)), hold=float(cfg.get("hold", 1.0)),
                        specimen=f"{specimen}-{exp['type']}")
            Sweep(args["amplitude"], args["sweep_rate"], args["cycles"], args["hold"])
            name = f"bushing_{i + 1:02d}_{exp['type']}_{str(exp['axis']).rstrip(chr(39))}"
            return safe_name(name, "recording", cmp.path), benches.run_bushing, args
        f, a = float(exp["frequency_hz"]), float(exp["amplitude_mm"]) * 1e-3
        args = dict(truth=truth, frequency=f, amplitude=a, specimen=specimen,
                    steady_periods=int(exp.get("steady_periods", cfg.get("steady_periods", 30))),
                    ramp_periods=int(cfg.get("ramp_periods", 3)),
                    hold=float(cfg.get("hold", 0.25 if rig == "strut" else 0.2)))
        if rig == "foot":
            args.update(preload=float(exp.get("preload", cfg.get("preload", 180.0))),
                        preload_time=float(cfg.get("preload_time", 0.5)))
            if not args["preload"] > 0 or args["preload_time"] < 0:
                raise ValueError("the preload must be positive and preload_time >= 0")
        if args["ramp_periods"] < 0 or args["hold"] < 0:
            raise ValueError("ramp_periods and hold must not be negative")
        Periodic(f, a, args["steady_periods"], args["ramp_periods"], args["ramp_periods"])
    except (TypeError, ValueError) as exc:
        raise RecordingError(cmp.path, f"{where}: {exc}") from None
    bench = benches.run_strut if rig == "strut" else benches.run_foot
    if rig == "strut" and lab_layout(cmp, rig) is not None:
        args["layout"] = lab_layout(cmp, rig)
    return f"{rig}_{i + 1:02d}_{a * 1e3:g}mm_{f:g}Hz", bench, args


def generate(campaign: str | Path, out_dir: str | Path, *, truth_path: str | Path | None = None,
             progress: bool = True) -> dict:
    """Run a campaign: raw files in out_dir/<rig>/, the manifest at truth_path.

    truth_path defaults to out_dir/<campaign name>.truth.json. Returns the summary."""
    cmp = load_campaign(campaign)
    out_dir = Path(out_dir)
    truth_path = Path(truth_path) if truth_path else out_dir / f"{cmp.name}.truth.json"
    active = _effects(cmp)
    todo = [(rig, i, exp) for rig in RIG_ORDER if rig in cmp.raw
            for i, exp in enumerate(cmp.raw[rig]["experiments"])]
    plans = [_plan(cmp, rig, i, exp) for rig, i, exp in todo]   # all checked before any write
    recordings, clock = [], {rig: cmp.start_time for rig in RIG_ORDER}
    truth_models: dict[str, Any] = {}
    total_bytes = 0
    hooks_of: dict[str, dict] = {}     # one set per rig: a warm damper stays warm
    for (rig, i, exp), (name, bench, args) in tqdm(list(zip(todo, plans)), desc=f"lab {cmp.name}",
                                                   unit="rec", disable=not progress, file=None):
        rng = np.random.default_rng([cmp.seed, RIG_ORDER.index(rig), i])
        hooks = hooks_of.setdefault(rig, _hooks(active, rig))
        run = bench(**args, hooks=hooks, rng=rng)
        for mod in hooks.get("friction", ()):
            if hasattr(mod, "rest"):
                mod.rest(cmp.gap)
        lab = args.get("layout")
        target = out_dir / rig / f"{name}.{lab.format if lab is not None else 'tdms'}"
        try:
            if lab is not None and lab.format == "csv":
                path = write_csv(target, channels=run.channels,
                                 file_properties={"name": name, **run.properties})
            else:
                path = write_tdms(target, group=lab.group if lab is not None else benches.GROUP,
                                  channels=run.channels, start_time=clock[rig],
                                  file_properties={"name": name, **run.properties})
        except OSError as exc:
            raise RecordingError(target, f"cannot write the raw file: {exc.strerror or exc}") from None
        digest = hashlib.sha256(path.read_bytes()).hexdigest()
        total_bytes += path.stat().st_size
        recordings.append({
            "file": path.relative_to(out_dir).as_posix(), "sha256": digest, "rig": rig,
            "wf_start_time": str(clock[rig]), "conditions": run.conditions,
            "schedule": run.schedule, "realised": run.realised,
            "effects": [e["name"] for e in active if rig in e["rigs"]]})
        duration = run.channels[0].values.size / run.channels[0].rate
        clock[rig] = clock[rig] + np.timedelta64(int(round((duration + cmp.gap) * 1e6)), "us")
        truth_models.setdefault(rig, {})[name if rig == "bushing" else "specimen"] = args["truth"].manifest()
    manifest = {
        "campaign": cmp.name, "campaign_sha256": cmp.sha256, "seed": cmp.seed,
        "washlab_version": _version(), "truth_models": truth_models, "effects": active,
        "sensors": {rig: {sig: s.manifest() for sig, s in benches.SENSORS[rig].items()}
                    for rig in RIG_ORDER if rig in cmp.raw},
        "rates": {rig: RATES[rig] for rig in RIG_ORDER if rig in cmp.raw},
        "recordings": recordings,
    }
    for rig in RIG_ORDER:              # another lab's rig: its own sensors and rate
        lab = lab_layout(cmp, rig) if rig in cmp.raw else None
        if lab is not None:
            manifest["sensors"][rig] = {sig: s.manifest() for sig, s in lab.sensors.items()}
            manifest["rates"][rig] = lab.rate
            manifest["layouts"] = {**manifest.get("layouts", {}), rig: lab.manifest()}
    try:
        _write_json(truth_path, manifest)
    except OSError as exc:
        raise RecordingError(truth_path, f"cannot write the truth manifest: {exc.strerror or exc}") from None
    counts = {rig: sum(r["rig"] == rig for r in recordings) for rig in RIG_ORDER}
    return {"campaign": cmp.name, "seed": cmp.seed, "out": str(out_dir),
            "truth": str(truth_path), "recordings": counts, "files": len(recordings),
            "bytes": total_bytes, "effects": [e["name"] for e in active]}


def _version() -> str:
    try:
        return metadata.version("washlab")
    except metadata.PackageNotFoundError:
        return "unknown"


def _write_json(path: Path, obj: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as fh:
            json.dump(obj, fh, indent=1, sort_keys=True, default=_json_default)
            fh.write("\n")
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _json_default(obj):
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")
