"""The report's fit table names a parameter that ended on a bound (issue 24)."""
import json

from washlab.pipeline.report.sections import fits


def _param(value, unit, at_bound=None, lo=0.0, hi=100.0):
    return {"value": value, "unit": unit, "stderr": None, "vary": True, "min": lo, "max": hi,
            "at_bound": at_bound}


def test_the_fit_table_marks_parameters_on_a_bound(tmp_path):
    (tmp_path / "fits").mkdir()
    doc = {"component": "strut", "family": "strut_damper", "inputs": [], "models": {
        "iwan": {"model": "iwan", "equation": "Eq. (9-10)",
                 "params": {"F_f1": _param(100.0, "N", "upper"), "c0": _param(3.0, "N s/m")},
                 "companions": {}, "rig_params": {"force_offset": _param(1.0, "N", None, -5, 5)},
                 "at_bound": {"F_f1": "upper", "slip_5": "upper"},
                 "errors": {"E_M": 0.1, "E_E": 0.1, "E_j": {}, "E_E_j": {}, "loo_E_M": None},
                 "nfev": 3, "success": True, "message": "ok", "notes": []}}}
    (tmp_path / "fits" / "strut.fit.json").write_text(json.dumps(doc))
    html = "".join(fits(tmp_path).blocks)
    assert "<th>on a bound</th>" in html
    row = html[html.index("<td>F_f1</td>"):]
    assert row[:row.index("</tr>")].endswith("<td>upper</td>")
    row = html[html.index("<td>c0</td>"):]
    assert row[:row.index("</tr>")].endswith("<td></td>")
    # an internal coordinate of the fit has no row: the table's caption names it
    assert "on a bound: slip_5 (upper)" in html
