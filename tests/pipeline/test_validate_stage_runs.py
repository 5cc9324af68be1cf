"""`washlab run`'s validate stage on two machine-rig recordings (the shipped validation run
and its second run with the test mass turned): each recording's errors and figures are
kept (the first in validation/, the others in validation/<recording>/), and the report
shows both. The first 3 s of each run only, to keep it short."""
import json
import shutil
from pathlib import Path

from click.testing import CliRunner

from washlab.pipeline.chain import _validate_stage
from washlab.pipeline.cli import main
from washlab.rigs.ingest.stage import run_ingest

ROOT = Path(__file__).resolve().parents[2]
RAW = ROOT / "data" / "raw" / "machine"


def test_every_recording_keeps_its_validation(tmp_path):
    out = tmp_path / "build"
    raws = sorted(RAW.glob("machine_0[12]_validation_short.tdms"))
    assert len(raws) == 2
    s = run_ingest(raws, "machine", ROOT / "data" / "maps" / "machine.toml", out / "recordings" / "machine")
    assert not s["failed"], s["failed"]
    (out / "db").mkdir(parents=True)
    shutil.copy(ROOT / "data" / "machines" / "paper.toml", out / "db" / "machine.toml")
    (out / "db" / "chain.json").write_text(json.dumps({"variant": "paper"}))
    r = CliRunner().invoke(main, ["db", "import", str(ROOT / "data" / "machines" / "paper.toml"),
                                  "--db", str(out / "params.db")])
    assert r.exit_code == 0, r.output
    summary = _validate_stage(out, {"end": 3.0}, progress=False).run()
    got = {Path(v["recording"]).stem: v["before"]["E_M"] for v in summary["validated"]}
    assert set(got) == {"machine_01_validation_short", "machine_02_validation_short"}
    first = json.loads((out / "validation" / "errors.json").read_text())
    second = json.loads((out / "validation" / "machine_02_validation_short" / "errors.json").read_text())
    assert first["recording"].endswith("machine_01_validation_short.mcap")
    assert second["recording"].endswith("machine_02_validation_short.mcap")
    assert first["E_M"] == got["machine_01_validation_short"] != second["E_M"]
    assert (out / "validation" / "machine_02_validation_short" / "forces.png").stat().st_size > 10_000
    r = CliRunner().invoke(main, ["report", str(out)])
    assert r.exit_code == 0, r.output
    html = (out / "report.html").read_text()
    sec = html[html.index('id="sec-validation"'):]
    assert "machine_02_validation_short/errors.json" in sec and "validation/errors.json" in sec
