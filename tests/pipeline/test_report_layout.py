"""The report's first screen and its layout (issue 20): the summary comes first and says how
good the model is and what it misses; the page, rendered in headless Chromium 1400 px
wide, is no wider than the window and shows no raw JSON; numbers have 4 significant
digits; each validation run's figures sit beside its numbers; no figure is embedded twice,
and every one is compacted."""
import hashlib
import io
import json
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from test_report import (CHANNELS, PAPER_MACHINE, _cycles, _database, _fits, _machine, _manifest,
                         _recording, _study, _validation, flat_contours)

from washlab.machine.validation.envelope import envelope_errors, plot_contours, save_envelope_errors
from washlab.pipeline.report.build import run_report
from washlab.pipeline.report.html import fmt, new_figure, png_of
from washlab.pipeline.report.machine_section import machine as machine_section
from washlab.pipeline.report.validation import validation as validation_section
from washlab.pipeline.stages.eigen import run_eigen


def summary(build: Path):
    from washlab.pipeline.report.verdict import summary as first_section
    return first_section(build)

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
WINDOW = (1400, 900)


def _component_loop(build: Path) -> None:
    """A component loop summary as pipeline/stages/loop_component.py writes it (trimmed):
    nested objects, fractions, full-precision floats."""
    folder = build / "loop"
    folder.mkdir(parents=True, exist_ok=True)
    exps = {f"strut_{i:02d}": 0.03 + 0.001 * i for i in range(1, 13)}
    cand = lambda effect, fitted, accepted, score: {
        "effect": effect, "round": 1, "signature_score": score, "fitted": fitted, "accepted": accepted,
        "reason": "accepted (round 1): removes 78 % of the held-out residual" if accepted
        else "not fitted: signature score below 0.02",
        "estimate": {"c_rate": 42.40354944092796, "q_rate": 0.6},
        "params": {"c_rate": {"value": 59.113014233568826, "stderr": 3.7696193086144296,
                              "unit": "N (s/m)^q", "range": [0.0, 100000.0]}} if fitted else {},
        "E_M": 0.011731582973817144 if fitted else None,
        "held_out_E_M": 0.012361917878148899 if fitted else None,
        "held_out_gain": 0.6240668894857148 if fitted else None,
        "held_out_E_j": dict(exps) if fitted else {},
        "evidence": {"footprint_gain": 0.7817214443455941, "z": dict(exps),
                     "acting": list(exps), "noise_known": True}}
    doc = {"level": "component", "component": "strut", "model": "iwan", "status": "accepted",
           "fit_file": str(build / "fits" / "strut.fit.json"),
           "accepted": ["rate_dependence"],
           "accepted_params": {"rate_dependence": {
               "c_rate": {"value": 59.113014233568826, "stderr": 3.7696193086144296, "unit": "N (s/m)^q"},
               "q_rate": {"value": 0.6449445831933768, "stderr": 0.015255947670145216, "unit": "1"}}},
           "joint_fit": {"effects": ["rate_dependence"], "experiments": 12, "params": {
               "c0": {"value": 0.901454805509533, "stderr": 4.326042557596562,
                      "stderr_within_experiments": 4.326042557596562,
                      "stderr_between_experiments": 2.2629920308475953, "unit": "N s/m", "of": "base"}},
               "correlations": [{"params": ["c0", "c_rate"], "r": -0.998591579325511}],
               "at_bound": ["k_2"], "note": "stderr: the larger of the two"},
           "message": "rate_dependence explain(s) the residual: held-out E_M 3.29 -> 1.24 %",
           "noise_E_M": 0.0017866054030749657,
           "before": {"E_M": 0.030561719918309832, "E_E": 0.014633919769057613,
                      "held_out_E_M": 0.032883291022803254, "E_j": dict(exps), "held_out_E_j": dict(exps)},
           "after": {"E_M": 0.011731582973817144, "E_E": 0.00034784235902596364,
                     "held_out_E_M": 0.012361917878148899, "E_j": dict(exps), "held_out_E_j": dict(exps)},
           "candidates": [cand("rate_dependence", True, True, 0.6729323774031082),
                          cand("stribeck", False, False, 0.014), cand("inertia", False, False, 3.758e-13)],
           "signature": {"before": {"phase_profile": [0.0013464639337974285] * 32,
                                    "correlation": {"rate": 0.12725836600605303}},
                         "features": ["residual concentrated after reversals (2.7x its share of the cycle)"]},
           "machine_level": {"unbalance": "an extra or misplaced unbalance: machine level"}}
    (folder / "component_strut.json").write_text(json.dumps(doc))
    (folder / "component_bushing.json").write_text(json.dumps({
        "level": "component", "component": "bushing", "status": "not run",
        "message": f"{build}/fits/bushing.fit.json: the loop needs at least 3 cycles, got 2"}))


def _wide_study(build: Path) -> None:
    """A study table of 22 columns, as a stiffness-eigen study writes it."""
    folder = build / "studies" / "stiffness"
    folder.mkdir(parents=True)
    head = ["varied", "K_y lower", "K_y lower / base"] + [f"f{i}_hz" for i in range(1, 13)] + ["seconds", "key"]
    rows = [[f"point {j}", 178.8387689377832 * (1 + j), 1.0 + j]
            + [1.9900373468356667 * i * (1 + 0.01 * j) for i in range(1, 13)]
            + [0.48854052900003353, "12a989aec02f9152"] for j in range(5)]
    (folder / "stiffness.csv").write_text("\n".join(",".join(map(str, r)) for r in [head] + rows) + "\n")


def _second_run(build: Path) -> None:
    """A second validation run in its own folder, with its own figure."""
    folder = build / "validation" / "machine_02"
    names = CHANNELS
    meas, sim = flat_contours(2e-3, 100.0), flat_contours(3e-3, 250.0)
    e = envelope_errors(sim, meas)
    save_envelope_errors(e, folder / "errors.json", {"recording": "/x/machine_02_validation_short.mcap"})
    plot_contours({n: (sim[n], meas[n]) for n in names[3:]}, folder / "forces.png",
                  title="run 2", scale=1.0, unit="N")


@pytest.fixture(scope="module")
def build(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("layout")
    for make in (_recording, _cycles, _fits, _database, _validation, _machine, _study, _manifest,
                 _component_loop, _wide_study, _second_run):
        make(root)
    return root


@pytest.fixture(scope="module")
def report(build) -> Path:
    run_report(build)
    return build / "report.html"


# ----------------------------------------------------------------------------- Chromium

PROBE = """<script>window.addEventListener("load", function () {
  var vw = window.innerWidth, out = {width: document.documentElement.scrollWidth, window: vw,
      first: (document.querySelector("section") || {}).id || "", wide: [], raw: [],
      summary_bottom: document.getElementById("sec-summary") ?
          document.getElementById("sec-summary").getBoundingClientRect().bottom : null};
  var tables = document.querySelectorAll("table");
  for (var i = 0; i < tables.length; i++) {
    var b = tables[i].getBoundingClientRect(), box = tables[i].parentElement.getBoundingClientRect();
    // a table may be wider than the page only inside its own scrolling container
    var right = tables[i].parentElement.className == "tw" ? box.right : b.right;
    if (right > vw + 0.5 || b.left < -0.5) out.wide.push(Math.round(right) + ": " +
        (tables[i].innerText || "").slice(0, 60));
  }
  var walk = document.createTreeWalker(document.body, NodeFilter.SHOW_TEXT), n;
  var pyrepr = /\\{\\s*'[^']*'\\s*:|\\[\\s*\\{\\s*'|'\\s*:\\s*\\{/;
  while ((n = walk.nextNode())) {
    var t = n.nodeValue.trim();
    if (!t || n.parentElement.closest("script, style")) continue;
    var json = false;
    if (/^[\\[{]/.test(t)) { try { var v = JSON.parse(t); json = v !== null && typeof v == "object"; }
                            catch (e) {} }
    if (json || pyrepr.test(t)) out.raw.push(t.slice(0, 80));
  }
  var pre = document.createElement("pre");
  pre.id = "layout-probe";
  pre.textContent = JSON.stringify(out);
  document.body.appendChild(pre);
});</script>"""


def rendered_layout(html_path: Path, tmp: Path) -> dict:
    """What Chromium sees of the page at a WINDOW-sized window: the document's width and
    the window's, the first section's id, the tables reaching past the window, and the text
    nodes that read as a JSON object or array or a Python dict, and where the summary ends."""
    probe = tmp / f"layout-{html_path.stem}.html"
    probe.write_text(html_path.read_text(encoding="utf-8").replace("</body>", PROBE + "</body>"),
                     encoding="utf-8")
    res = subprocess.run(
        [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", f"--window-size={WINDOW[0]},{WINDOW[1]}",
         f"--user-data-dir={tmp / 'chromium-profile'}", "--dump-dom", probe.as_uri()],
        capture_output=True, text=True, timeout=180)
    assert res.returncode == 0, res.stderr[-2000:]
    m = re.search(r'<pre id="layout-probe">(.*?)</pre>', res.stdout, re.S)
    assert m, "the probe did not run"
    import html
    return json.loads(html.unescape(m.group(1)))


@pytest.mark.skipif(CHROMIUM is None, reason="no chromium binary on PATH (Debian: apt-get install chromium)")
def test_the_rendered_page_fits_the_window_and_shows_no_raw_json(report, tmp_path):
    # the probe first: a page with a wide table and a JSON text must be caught
    bad = tmp_path / "bad.html"
    bad.write_text('<!DOCTYPE html><html><body><section id="sec-x"><table><tr><td>' + "x" * 400
                   + '</td></tr></table><p>{"a": 1}</p><p>{\'b\': 2}</p></section></body></html>')
    seen = rendered_layout(bad, tmp_path)
    assert seen["width"] > seen["window"] and len(seen["wide"]) == 1 and len(seen["raw"]) == 2
    # the report
    seen = rendered_layout(report, tmp_path)
    assert seen["window"] == WINDOW[0]
    assert seen["first"] == "sec-summary"
    assert seen["summary_bottom"] <= WINDOW[1]             # the summary is the first screen
    assert seen["width"] <= seen["window"], seen["wide"]
    assert seen["wide"] == []
    assert seen["raw"] == []


# ----------------------------------------------------------------------------- the summary

def _text(html: str) -> str:
    import html as h
    return h.unescape(re.sub(r"<[^>]+>", " ", re.sub(r'src="data:[^"]*"', "", html)))


def test_the_summary_says_how_good_the_model_is_and_what_it_misses(build):
    sec = summary(build)
    text = re.sub(r"\s+", " ", _text("".join(sec.blocks)))
    # the machine: E_M = E_D + k_d E_F; run 1 (validation/errors.json) 3 mm + 0.1 x 30 N,
    # run 2 4.5 mm + 0.1 x 450 N: 7.5x and 49.5/6.6 = 7.5x the paper's 6.6 mm
    e1 = json.loads((build / "validation" / "errors.json").read_text())["before"]
    e2 = json.loads((build / "validation" / "machine_02" / "errors.json").read_text())
    worst = max(e1["E_M"], e2["E_M"]) * 1e3
    assert f"Biggest open gap: E_M of the machine is {fmt(worst / 6.6, 2)}x the paper's" in text
    assert "run machine_02_validation_short" in text
    # per component the best model beside the paper's value for it: strut Iwan 9 % (8.5),
    # foot Maxwell 6 % (5.6); in the component order of the paper
    assert re.search(r"strut iwan \(<script>alert\(1\)</script>\) 9 8\.5 iwan 8\.5 %", text)
    assert re.search(r"foot foot_maxwell 6 5\.6 foot_maxwell 5\.6 %", text)
    assert text.index("strut iwan") < text.index("foot foot_maxwell")
    # and the machine's runs beside the paper's
    assert re.search(r"paper \(Section 4\.3\) 2\.7 39 6\.6 1x", text)
    # the natural frequencies' worst mismatch to Appendix A (the fixture: mode 10, 68 Hz
    # against 67.65 Hz is not it; mode 6: 6.3 against 6.35; mode 1 2.1 against 2.16 ...)
    ref = [2.16, 2.25, 2.65, 3.75, 4.46, 6.35, 19.57, 24.00, 55.30, 67.65, 96.64, 97.71]
    ours = [2.1, 2.3, 2.7, 3.7, 4.5, 6.3, 19.0, 24.5, 55.0, 68.0, 96.0, 98.0]
    i = int(np.argmax([abs(a / b - 1) for a, b in zip(ours, ref)]))
    assert f"worst mismatch to Appendix A mode {i + 1}" in text
    # what each loop accepted, with units, or why nothing (the file's path left out)
    assert "rate_dependence (c_rate = 59.11 N (s/m)^q, q_rate = 0.6449)" in text
    assert "3.29 -> 1.24 %" in text
    assert "bushing not run the loop needs at least 3 cycles, got 2" in text
    assert str(build) not in text
    # a large gap gets a comment: run 2's foot forces span 150 % more than measured
    assert "Large gaps:" in text and "force_" in text and "150 % more than the measured one" in text
    # links down to the details
    for key in ("fits", "validation", "loop"):
        assert f'href="#sec-{key}"' in "".join(sec.blocks)


def test_the_summary_of_an_empty_or_a_damaged_build(tmp_path):
    from washlab.pipeline.errors import PipelineInputError
    sec = summary(tmp_path)
    assert sec.not_run and "no fits, validation, eigen or loop results" in sec.not_run
    # a damaged errors file is named, not a traceback
    bad = tmp_path / "validation" / "errors.json"
    bad.parent.mkdir()
    bad.write_text(json.dumps({"E_D": "3 mm", "E_F": 39.0, "E_M": 0.0066}))
    with pytest.raises(PipelineInputError, match=re.escape(str(bad))):
        summary(tmp_path)


# ----------------------------------------------------------------------------- tables

def test_numbers_have_four_digits_and_fractions_are_percent(report):
    text = _text(report.read_text(encoding="utf-8"))
    # no full-precision float, no round-off shown as a number (the inertia candidate's
    # signature score 3.758e-13 is 0)
    digits = lambda n: len(n.replace("-", "").replace(".", "").lstrip("0"))
    assert [n for n in re.findall(r"-?\d+\.\d+", text) if digits(n) > 4] == []
    assert "e-13" not in text
    loop = _text(report.read_text(encoding="utf-8").split('id="sec-loop"')[1].split('id="sec-studies"')[0])
    # the component loop's E_M in %: 0.030561719918309832 -> 3.056, its noise floor 0.1787
    assert re.search(r"E_M \(Eq\. 18\)\s+3\.056\s+1\.173", loop)
    assert re.search(r"noise floor E_M \(the sensor noise alone\)\s+0\.1787", loop)
    assert "0.03056" not in loop
    # the weak candidates in one line, the joint fit folded away with its correlations
    assert "Not fitted, their signature score below the threshold: round 1: stribeck 0.014, inertia 0" in loop
    assert re.search(r"c0 and c_rate\s+-0\.9986", loop)


def test_a_wide_table_is_transposed_and_long_ones_folded(report):
    html = report.read_text(encoding="utf-8")
    studies = html.split('id="sec-studies"')[1].split('id="sec-provenance"')[0]
    # 22 columns, 5 rows: a column per row of the file, in a folded block
    assert "transposed: a column per row of the file" in studies
    assert re.search(r"<details><summary>Table studies/stiffness/stiffness\.csv \(5 rows, 17 columns\)",
                     studies)
    head = re.search(r"transposed.*?<thead><tr>(.*?)</tr>", studies, re.S).group(1)
    assert head.count("<th>") == 6


# ----------------------------------------------------------------------------- figures

def test_each_run_s_figures_follow_its_own_numbers(build):
    html = "".join(validation_section(build).blocks)
    run1, run2 = html.index("Run validation"), html.index("Run machine_02_validation_short")
    first_figure = html.index("<figure>")
    assert run1 < first_figure < run2                      # run 1's Fig. 22 before run 2's table
    assert html.index("<figure>", run2) > html.index("Validation errors of run machine_02", run2)
    assert html.count("<figure>") == 2                     # each figure once


def test_no_figure_is_embedded_twice_and_each_is_compacted(build, report):
    html = report.read_text(encoding="utf-8")
    images = re.findall(r'src="data:image/png;base64,([^"]+)"', html)
    assert len(images) == len({hashlib.sha256(i.encode()).hexdigest() for i in images})
    # a 1200 px wide figure: 640 px in a folded block, fewer bytes, a palette image
    from PIL import Image
    from washlab.pipeline.report.html import compact
    fig = new_figure(12.0, 4.0)
    fig.subplots().plot(np.linspace(0, 1, 500), np.sin(np.linspace(0, 30, 500)))
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)       # as matplotlib writes it (RGBA), not png_of
    png = buf.getvalue()
    small = compact(png, 640)
    with Image.open(io.BytesIO(small)) as im:
        assert im.width == 640 and im.mode == "P"
    assert len(small) < len(png) / 2


def test_the_eigen_stage_writes_what_moves_the_mismatch_and_the_report_shows_it(tmp_path):
    out = tmp_path / "machine"
    run_eigen(PAPER_MACHINE, out, [0.0, 500.0])
    doc = json.loads((out / "eigen.json").read_text())
    d = doc["diagnosis"]
    # the paper machine as printed: its suspension modes are off Appendix A, a softer
    # bushing brings them closer (washlab eigen: "what moves it")
    assert d["rms_suspension"] > 0.1 and d["housing_corners"] is None
    sus = [m for m in d["what_moves_it"] if m["modes"] == "suspension modes 1-6"]
    assert len(sus) == 2 and sus[0]["rms_after"] <= sus[1]["rms_after"] < d["rms_suspension"]
    html = "".join(machine_section(tmp_path).blocks)
    assert "What moves it (likely causes first)" in html and sus[0]["candidate"] in html
    # the stage's eigen_vs_speed.png is panel (b) of the Campbell diagram: drawn once
    assert html.count("<figure>") == 1 and "Campbell diagram" in html


def test_the_averaged_loops_of_many_cycles_have_a_legend_beside_the_axes(tmp_path, monkeypatch):
    """14 foot cycles (the shipped foot rig's count): every curve has a legend entry, and the
    legend is outside the axes, where it hides no loop (it had none above 12 cycles)."""
    from washlab.pipeline.report import sections
    from washlab.rigs.signals.cycles import Cycle, save_cycle

    folder = tmp_path / "cycles" / "foot"
    folder.mkdir(parents=True)
    phase = np.arange(100) / 100.0
    for k in range(14):
        x = (1 + k) * 1e-5 * np.sin(2 * np.pi * phase)
        save_cycle(Cycle(f"foot_{k:02d}", "foot", 20.0 + k, (1 + k) * 1e-5, phase, phase / (20.0 + k), x,
                         180 + 4e5 * x, np.full(100, 1.0), np.full(100, 2.0), 12, {}, {}), folder)
    drawn = []
    monkeypatch.setattr(sections, "png_of", lambda fig: drawn.append(fig) or png_of(fig))
    sections.cycles(tmp_path)
    (fig,) = drawn
    (legend,) = fig.legends
    assert len(legend.get_texts()) == 14
    fig.canvas.draw()
    box, axes = legend.get_window_extent(), fig.axes[0].get_window_extent()
    assert box.x0 >= axes.x1 or box.y1 <= axes.y0 or box.x1 <= axes.x0
