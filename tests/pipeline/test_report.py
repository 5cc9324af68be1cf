"""The report: one self-contained, escaped HTML file; sections that say when they did not run."""
import json
import re
import shutil
import subprocess
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from washlab.machine.validation.contour import Contour
from washlab.machine.validation.envelope import (
    ChannelContours, envelope_errors, plot_contours, save_envelope_errors)
from washlab.pipeline.cli import main
from washlab.pipeline.report.build import SECTIONS, build_report, run_report
from washlab.pipeline.report.html import new_figure, png_of
from washlab.pipeline.report.sections import paper_results
from washlab.rigs.archive.write import write_recording
from washlab.rigs.signals.cycles import Cycle, save_cycle
from washlab.rigs.recording import Recording, Signal

PAPER_MACHINE = Path(__file__).resolve().parents[2] / "data" / "machines" / "paper.toml"
EVIL = "<script>alert(1)</script>"
EVIL_NAME = "<img src=x onerror=alert(2)>"      # no "/": it can be a file or cycle name


def _recording(build: Path) -> None:
    folder = build / "recordings" / "foot"
    folder.mkdir(parents=True)
    t = np.arange(0, 2000) / 1000.0
    rec = Recording("foot", {
        "displacement": Signal("displacement", 1e-4 * np.sin(2 * np.pi * 20 * t), 1000.0, "m"),
        "force": Signal("force", 180 + 50 * np.sin(2 * np.pi * 20 * t), 1000.0, "N")},
        conditions={"excitation_frequency": 20.0, "specimen": EVIL},
        metadata={"source_file": f"{EVIL}.tdms", "source_size": 10, "source_sha256": "ab" * 32,
                  "ingest_time": "2026-01-01T00:00:00+00:00"}, name="foot_20hz")
    write_recording(rec, folder / f"{EVIL_NAME}.mcap")


def _cycles(build: Path) -> None:
    folder = build / "cycles" / "foot"
    folder.mkdir(parents=True)
    for k, f in enumerate((20.0, 50.0)):
        phase = np.arange(200) / 200.0
        x = 1e-4 * np.sin(2 * np.pi * phase)
        force = 180 + 400e3 * x + 20 * np.cos(2 * np.pi * phase)
        save_cycle(Cycle(EVIL_NAME if k == 0 else f"foot_{f:g}hz", "foot", f, 1e-4, phase,
                         phase / f, x, force, np.full(200, 1e-6), np.full(200, 2.0), 12,
                         {}, {"source": "recordings/foot/x.mcap"}), folder)
    # the averaging stage's own figure of a cycle, folded away in the report
    fig = new_figure(3, 2)
    fig.subplots().plot([0, 1], [1, 0])
    (folder / f"{EVIL_NAME}.average.png").write_bytes(png_of(fig))


def _param(value, unit, stderr=None, vary=True):
    return {"value": value, "unit": unit, "stderr": stderr, "vary": vary}


def _fits(build: Path) -> None:
    folder = build / "fits"
    folder.mkdir(parents=True)
    errors = lambda em, ee: {"E_M": em, "E_E": ee, "E_j": {"c1": em * 0.9, "c2": em * 1.1},
                             "E_E_j": {}, "loo_E_M": em * 1.2}
    strut = {"component": "strut", "family": "strut_damper", "created": "2026-01-01T00:00:00Z",
             "washlab_version": "0.1.0", "inputs": [{"path": "cycles/strut/c1.cycle.json",
                                                     "sha256": "cd" * 32}],
             "models": {
                 "coulomb": {"model": "coulomb", "family": "strut_damper", "equation": "Eq. (4)",
                             "params": {"F0": _param(25.0, "N", 0.4)},
                             "companions": {"strut_spring": {"model": "strut_spring",
                                                             "params": {"k_s": _param(2900.0, "N/m", 30.0)}}},
                             "rig_params": {"offset": _param(1.0, "N", 0.1)},
                             "errors": errors(0.30, 0.14), "correlations": {"F0|k_s": 0.95},
                             "nfev": 40, "success": True, "message": "ok"},
                 EVIL: {"model": "iwan", "family": "strut_damper", "equation": "Eq. (9-10)",
                        "params": {EVIL: _param(3.2, "N"), "c0": _param(73.8, "N s/m", 2.0)},
                        "errors": errors(0.09, 0.05), "nfev": 300, "success": True,
                        "message": EVIL}}}
    (folder / "strut.fit.json").write_text(json.dumps(strut))
    foot = {"component": "foot", "family": "foot", "inputs": [], "models": {
        "foot_linear": {"model": "foot_linear", "params": {"k_z": _param(987e3, "N/m", 5e3)},
                        "errors": errors(0.15, 0.3)},
        "foot_maxwell": {"model": "foot_maxwell", "params": {"k1": _param(-1.87e9, "N/m^2")},
                         "errors": errors(0.06, 0.12)}}}
    (folder / "foot.fit.json").write_text(json.dumps(foot))


def _database(build: Path) -> None:
    from washlab.machine.database.connection import init_db
    from washlab.machine.database.variants import import_machine

    init_db(build / "params.db")
    import_machine(build / "params.db", PAPER_MACHINE)


CHANNELS = ("disp_x", "disp_y", "disp_z", "force_LF", "force_LB", "force_RF", "force_RB")


def flat_contours(disp: float, force: float) -> dict[str, ChannelContours]:
    """Every validation channel with flat contours at +-`disp` (m) or +-`force` (N) over a
    20 s run up to 80 rpm and down."""
    t = np.linspace(0.0, 20.0, 400)
    w = np.where(t < 10, 8.0 * t, 8.0 * (20 - t))

    def chan(name, a):
        c = lambda v, low: Contour(t, np.full(t.size, v), np.arange(t.size), w, low, 1, 1, True)
        return ChannelContours(name, c(a, False), c(-a, True))

    return {n: chan(n, disp if n.startswith("disp") else force) for n in CHANNELS}


def _validation(build: Path) -> None:
    folder = build / "validation"
    names = CHANNELS
    meas, sim = flat_contours(2e-3, 100.0), flat_contours(2.5e-3, 110.0)
    e = envelope_errors(sim, meas)
    before = e.to_dict()
    save_envelope_errors(e, folder / "errors.json", {"before": before, "after": before})
    plot_contours({n: (sim[n], meas[n]) for n in names[:3]}, folder / "fig22.png",
                  title=EVIL, scale=1e3, unit="mm")
    ev = dict(before)
    ev["channels"] = {EVIL: before["channels"]["disp_x"]}
    (folder / "evil.json").write_text(json.dumps(ev))


def _machine(build: Path) -> None:
    folder = build / "machine"
    folder.mkdir(parents=True)
    speeds = np.linspace(0, 1000, 11)
    doc = {"frequencies_hz": [2.1, 2.3, 2.7, 3.7, 4.5, 6.3, 19.0, 24.5, 55.0, 68.0, 96.0, 98.0],
           "campbell": {"speed_rpm": speeds.tolist(),
                        "frequencies_hz": [[2.1 + 0.001 * s, 4.5 - 0.001 * s, 6.3] for s in speeds]},
           "equilibrium": {"housing_z_mm": -0.28, "note": EVIL}}
    (folder / "eigen.json").write_text(json.dumps(doc))


def _study(build: Path) -> None:
    folder = build / "studies"
    folder.mkdir(parents=True)
    (folder / "bushing_oat.csv").write_text("parameter,value,F_D\nK_y_u,1.0,12.5\nK_y_u,2.0,"
                                            f"13.1\n{EVIL},3.0,14.0\n")


def _manifest(build: Path) -> None:
    (build / "manifest.json").write_text(json.dumps({
        "washlab_run": 1, "versions": {"washlab": "0.1.0", "numpy": "2"}, "seeds": {"lab": 7},
        "started": "2026-01-01T00:00:00+00:00", "finished": "2026-01-01T00:05:00+00:00",
        "left_out": [f"validate --identify: off in the pipeline file {EVIL}"],
        "stages": {"simulate": {"params": {"variant": "paper"}, "seconds": 3.0},
                   "ingest": {"key": "k" * 64, "inputs": {f"data/raw/{EVIL}.tdms": "ef" * 32},
                              "params": {"rig": EVIL}, "code_hash": "c" * 64, "seconds": 1.5,
                              "finished": "2026-01-01T00:01:00+00:00", "outputs": {}}}}))


@pytest.fixture(scope="module")
def build(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("build")
    for make in (_recording, _cycles, _fits, _database, _validation, _machine, _study,
                 _manifest):
        make(root)
    return root


@pytest.fixture(scope="module")
def report_text(build) -> str:
    run_report(build)
    return (build / "report.html").read_text(encoding="utf-8")


class _Collect(HTMLParser):
    def __init__(self):
        super().__init__()
        self.tags, self.attrs, self.h2 = [], [], []
        self._in_h2 = False

    def handle_starttag(self, tag, attrs):
        self.tags.append(tag)
        self.attrs += [(tag, k, v or "") for k, v in attrs]
        self._in_h2 = tag == "h2"

    def handle_endtag(self, tag):
        self._in_h2 = False if tag == "h2" else self._in_h2

    def handle_data(self, data):
        if self._in_h2:
            self.h2.append(data)


def _parse(text: str) -> _Collect:
    p = _Collect()
    p.feed(text)
    return p


def test_strings_from_data_are_escaped(report_text):
    p = _parse(report_text)
    # no markup came through from data: the report has no script and only its own images
    assert "script" not in p.tags
    assert not [a for a in p.attrs if a[1].startswith("on")]
    assert all(v.startswith("data:image/png;base64,") for t, k, v in p.attrs if k == "src")
    assert "<script" not in report_text.lower() and "<img src=x" not in report_text
    # ... and the strings themselves are there, escaped
    assert "&lt;script&gt;alert(1)&lt;/script&gt;" in report_text
    assert "&lt;img src=x onerror=alert(2)&gt;" in report_text


def test_report_is_self_contained(report_text):
    assert not re.search(r"""(src|href)\s*=\s*["']?\s*(https?:)?//""", report_text, re.I)
    assert not re.search(r"@import|url\(", report_text, re.I)
    p = _parse(report_text)
    srcs = [v for t, k, v in p.attrs if k == "src"]
    hrefs = [v for t, k, v in p.attrs if k == "href"]
    assert len(srcs) == 4                      # loops, averaging figure, Fig. 22, Campbell
    assert all(h.startswith("#sec-") for h in hrefs)
    assert "<style>" in report_text


def test_sections_and_paper_tables(build, report_text):
    p = _parse(report_text)
    assert len(p.h2) == len(SECTIONS)
    # the cells' classes (numbers right-aligned, long words broken) are not under test here
    report_text = re.sub(r'<td class="[a-z]+">', "<td>", report_text)
    # Table 2 in the paper's form, beside the paper's values (%)
    assert "Table 2: strut damper model errors" in report_text
    t2 = paper_results()["table_2"]
    assert dict(zip(t2["models"], zip(t2["E_M"], t2["E_E"]))) == {
        "coulomb": (35.8, 15.3), "bingham": (23.8, 10.8), "arctan": (18.8, 5.3),
        "haversine": (19.4, 5.2), "bouc_wen": (16.8, 6.8), "iwan": (8.5, 5.0)}
    t3 = paper_results()["table_3"]
    assert list(zip(t3["E_M"], t3["E_E"])) == [(14.6, 29.0), (5.6, 13.0)]
    row = re.search(r"<tr><td>Iwan \(10\)</td><td>([^<]*)</td><td>([^<]*)</td>", report_text)
    assert row and row.groups() == ("9", "8.5")           # washlab E_M 0.09 -> 9 %
    # parameters in the paper's units: c0 = 73.8 N s/m -> 0.0738 Ns/mm
    assert "<td>0.0738</td><td>Ns/mm</td>" in report_text
    # validation beside the paper: E_D = 3 x 0.5 x 2 = 3 mm, paper 2.7 mm
    assert re.search(r"E_D, displacements \(Eq. 24\) \[mm\]</td><td>3</td><td>3</td><td>2.7</td>",
                     report_text)
    assert "Appendix A [Hz]" in report_text and "<td>97.71</td>" in report_text
    # Table 3 from the foot fit; K(z)'s k1 in the paper's N/mm^2
    assert "Table 3: foot model errors" in report_text
    assert re.search(r"<tr><td>nonlinear Maxwell \(12-14\)</td><td>6</td><td>5.6</td>", report_text)
    assert "<td>k1</td><td>-1870</td><td>N/mm^2</td>" in report_text
    # the averaging figures sit in a closed <details> block
    assert re.search(r"<details><summary>Averaging figures, rig foot \(1\)</summary>\s*<figure>",
                     report_text)
    # a study's table
    assert "<tr><td>K_y_u</td><td>2</td><td>13.1</td></tr>" in report_text
    # the database variant the run used (manifest: simulate ran variant "paper"), slot by
    # slot in the paper's units, the slots sharing a record on one row: Table 5's strut
    # spring k_s = 2.9 N/mm
    assert "Variant paper (used by the run)" in report_text
    assert re.search(r"<td>strut_LF.spring, strut_LB.spring, strut_RF.spring, strut_RB.spring</td>"
                     r"<td>\d+</td><td>strut_spring</td><td>–</td><td>paper, Table 5</td>"
                     r"<td>k_s = 2.9 N/mm; z0 = 110 mm</td>", report_text)


def test_missing_sections_say_not_run(tmp_path):
    (tmp_path / "fits").mkdir()
    summary = run_report(tmp_path)
    text = Path(summary["report"]).read_text()
    assert summary["sections_run"] == 0
    for key, status in summary["sections"].items():
        assert status.startswith("not run: "), key
    assert text.count('class="notrun"') == len(SECTIONS)
    assert "not run: no fit results in" in text


def test_a_damaged_input_is_named(tmp_path):
    (tmp_path / "fits").mkdir()
    bad = tmp_path / "fits" / "foot.fit.json"
    bad.write_text("{ not json")
    res = CliRunner().invoke(main, ["report", str(tmp_path)])
    assert res.exit_code == 2 and str(bad) in res.output
    assert not (tmp_path / "report.html").exists()


def test_same_build_same_report(build, report_text, tmp_path):
    again, _ = build_report(build)
    assert again == report_text


def test_cli_report_json_and_text(build, tmp_path):
    out = tmp_path / "r.html"
    res = CliRunner().invoke(main, ["report", str(build), "--out", str(out), "--json"])
    assert res.exit_code == 0, res.output
    summary = json.loads(res.output)
    assert summary["report"] == str(out) and out.is_file()
    assert summary["sections"]["fits"] == "ok"
    assert summary["sections"]["loop"].startswith("not run: ")
    res = CliRunner().invoke(main, ["report", str(build), "--out", str(out)])
    assert res.exit_code == 0 and "sections with results" in res.output
    res = CliRunner().invoke(main, ["report", str(tmp_path / "absent")])
    assert res.exit_code == 2 and "no such build folder" in res.output


# ----------------------------------------------------------------------------- Chromium

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
PROBE = """<script>window.addEventListener("load", function () {
  var imgs = document.images, broken = 0;
  for (var i = 0; i < imgs.length; i++) if (!imgs[i].complete || !imgs[i].naturalWidth) broken++;
  document.body.setAttribute("data-images", imgs.length);
  document.body.setAttribute("data-broken", broken);
});</script>"""


def _render(html_path: Path, tmp: Path) -> tuple[str, list[str]]:
    """Chromium's DOM after load (with the image probe) and the page's console messages."""
    probe = tmp / f"probe-{html_path.stem}.html"
    probe.write_text(html_path.read_text(encoding="utf-8").replace("</body>", PROBE + "</body>"),
                     encoding="utf-8")
    res = subprocess.run(
        [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--enable-logging=stderr",
         "--v=0", f"--user-data-dir={tmp / 'chromium-profile'}", "--dump-dom", probe.as_uri()],
        capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr[-2000:]
    console = [line for line in res.stderr.splitlines() if ":CONSOLE" in line]
    return res.stdout, console


@pytest.mark.skipif(CHROMIUM is None, reason="no chromium binary on PATH (Debian: apt-get install chromium)")
def test_renders_in_headless_chromium(build, report_text, tmp_path):
    # the harness first: it must see a JS exception, a console error and a broken image
    bad = tmp_path / "bad.html"
    bad.write_text('<!DOCTYPE html><html><body><h2>x</h2><img src="data:image/png;base64,AAAA">'
                   '<script>console.error("e1"); throw new Error("e2");</script></body></html>')
    dom, console = _render(bad, tmp_path)
    assert any("e1" in c for c in console) and any("Uncaught Error: e2" in c for c in console)
    assert 'data-broken="1"' in dom
    # the report: no console output at all, every image decoded, every section heading
    dom, console = _render(build / "report.html", tmp_path)
    assert console == []
    n_img = _parse(report_text).tags.count("img")
    assert f'data-images="{n_img}"' in dom and 'data-broken="0"' in dom
    headings = [h.strip() for h in _parse(dom).h2]
    assert headings == [fn(build).title for fn in SECTIONS.values()]


def test_paper_tables_agree_with_the_machine_file():
    # the same Table 2 and 3 values live in data/machines/paper.toml (as fractions, with
    # the database records): the two files must not drift apart
    import tomllib

    records = tomllib.loads(PAPER_MACHINE.read_text())["record"]
    printed = {r["model"]: (100 * r["errors"]["E_M"], 100 * r["errors"]["E_E"])
               for r in records if "Table" in r.get("errors", {}).get("source", "")}
    for key in ("table_2", "table_3"):
        t = paper_results()[key]
        for model, em, ee in zip(t["models"], t["E_M"], t["E_E"]):
            assert printed[model] == pytest.approx((em, ee)), model


def test_provenance_says_what_the_run_left_out(report_text):
    assert "Left out" in report_text
    assert "validate --identify: off in the pipeline file &lt;script&gt;" in report_text


def test_nested_summaries_are_tables_not_python_dicts(tmp_path):
    # db/summary.json's variants (variant -> slot -> record) and a validation summary's
    # k_d: drawn as a table per variant and with their unit, not as raw dicts (a new
    # user's walkthrough); a bushing's cycle columns are a torque's
    from washlab.pipeline.report.summaries import database
    from washlab.pipeline.report.validation import validation
    (tmp_path / "db").mkdir()
    (tmp_path / "db" / "summary.json").write_text(json.dumps({"variant": "paper", "variants": {
        "paper": {"strut_LF.spring": {"record": 14, "model": "strut_spring/strut_spring"},
                  "strut_LF.damper": {"record": 16, "model": "strut_damper/haversine"}},
        "draft": {"strut_LF.spring": None,                    # an empty slot
                  "strut_LF.damper": {"record": 17, "model": "strut_damper/bingham"}}}}))
    html = "".join(database(tmp_path).blocks)
    assert "{&#x27;" not in html and "{'" not in html
    # the file's name is the heading, not repeated in every caption
    assert "strut_damper/haversine" in html and html.count("db/summary.json") == 1
    assert "variants / paper" in html and "variants / draft" in html and "record = " not in html
    (tmp_path / "validation").mkdir()
    (tmp_path / "validation" / "errors.json").write_text(json.dumps(
        {"E_D": 0.01, "E_F": 5.0, "E_M": 0.0105, "k_d": 1e-4, "units": {"k_d": "m/N"}}))
    assert "k_d [m/N]" in "".join(validation(tmp_path).blocks)
    assert database(tmp_path / "nothing").not_run == ("no db/ folder and no params.db in the "
                                                      "build folder")
