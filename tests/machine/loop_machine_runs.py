"""Shared effect runs of the machine-level loop tests (tests/machine/test_loop_machine_effects.py,
tests/pipeline/test_loop_machine_stage.py): each virtual machine-rig campaign
data/campaigns/machine_effect_<name>.toml is generated and ingested once per test session,
and the loop run on it once. The loop sees only the ingested archive; the tests read the
truth manifest to check what the loop found."""
from __future__ import annotations

import json
import os
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
_RUNS: dict = {}
_LOOPS: dict = {}


def effect_run(name: str, folder: Path) -> dict:
    """{"archive": ingested .mcap, "raw": raw .tdms, "truth": manifest dict} of one campaign."""
    if name not in _RUNS:
        from washlab.rigs.ingest.stage import run_ingest
        from washlab.rigs.virtual.machine.rig import generate

        out = Path(folder) / name
        s = generate(f"machine_effect_{name}", out, truth_path=out / "truth.json")
        r = run_ingest([Path(s["file"])], "machine", ROOT / "data" / "maps" / "machine.toml", out / "rec")
        assert not r["failed"], r["failed"]
        _RUNS[name] = {"archive": Path(r["ingested"][0]["output"]), "raw": Path(s["file"]),
                       "truth": json.loads((out / "truth.json").read_text())}
    return _RUNS[name]


def paper_spec():
    from washlab.machine.model.machine_file import load_machine_toml
    return load_machine_toml(ROOT / "data" / "machines" / "paper.toml")


def loop_result(name: str, folder: Path, checks: tuple = ()) -> dict:
    """The machine-level loop (default options) on campaign `name`, with the paper machine;
    `checks`: campaigns whose runs are the loop's check runs."""
    key = (name, *checks)
    if key not in _LOOPS:
        from washlab.machine.loop.search import run
        from washlab.machine.validation.compare import scenario_of
        from washlab.rigs.archive.read import read_recording

        def loaded(campaign):
            arch = effect_run(campaign, folder)["archive"]
            return arch, scenario_of(read_recording(arch, signals=["force_LF"]), arch)

        arch, scenario = loaded(name)
        _LOOPS[key] = run(arch, paper_spec(), scenario, checks=[loaded(c) for c in checks])
        dump = os.environ.get("WASHLAB_LOOP_DUMP")       # to read the numbers a run gave
        if dump:
            doc = {k: v for k, v in _LOOPS[key].items() if k not in ("_arrays", "model")}
            Path(dump).mkdir(parents=True, exist_ok=True)
            (Path(dump) / f"{'+'.join(key)}.json").write_text(json.dumps(doc, indent=1, default=str))
    return _LOOPS[key]
