"""workflow.run end to end on a tiny config: every output, schema, consistency, atomicity.

References: the pole lists in results.json against the eigenvalues of the A
matrices in linear_models.npz/.mat; p_L = p_A - alpha p_B with alpha from the
bore and rod diameters (pi/4 (D^2 - d^2) / (pi/4 D^2)); gains.csv against
results.json; a position loop (plant integrator) whose linear closed-loop step
must settle at 1; root-locus branches that start at the open-loop poles.
"""
from __future__ import annotations

import csv
import json
import math
import os

import numpy as np
import pytest

from servo_design import workflow as wf
from servo_design.outputs import write
from servo_design import points
from servo_design import results as res

TINY = """
name: tiny-axis
description: 'tiny <script>alert(1)</script> axis'
supply: {pressure: 210 bar, tank_pressure: 1 bar}
valve: {rated_flow: 40 l/min, rated_pressure_drop: 35 bar, natural_frequency: 80 Hz, damping: 0.7}
cylinder: {type: differential, bore: 63 mm, rod: 36 mm, stroke: 500 mm, dead_volume_a: 0.2 l, dead_volume_b: 0.2 l}
load: {mass: 500 kg}
operating_grid:
  positions: {start: 100 mm, stop: 400 mm, num: 2}
  load_pressures: [0 bar, 50 bar]
design:
  sample_time: 1 ms
  controllers: [pid]
  specs: {phase_margin: 60 deg, gain_margin: 6 dB, overshoot: 5 %}
verification:
  scenarios: [{type: step, size: 5 mm}, {type: load_step, force: 2 kN}]
report: {formats: [html, pdf], detail_points: [[0, 0], [1, 1]]}
"""

OUTPUTS = ("report.html", "report.pdf", "results.json", "linear_models.npz", "linear_models.mat", "gains.csv")


@pytest.fixture(scope="module")
def config():
    from servo_design.config import load_config_text
    return load_config_text(TINY, source="tiny.yaml")


@pytest.fixture(scope="module")
def done(config, tmp_path_factory):
    out = tmp_path_factory.mktemp("run") / "tiny-axis"
    config.warnings.append("pipeline rule: line a <test> longer than c/(10 f)")  # as the config layer reports it
    res = wf.run(config, out_dir=out, formats=("html", "pdf"), progress=False)
    return res, out


def test_every_output_is_written(done):
    res, out = done
    for name in OUTPUTS:
        assert (out / name).stat().st_size > 0, name
    figs = sorted(p.name for p in (out / "figures").iterdir())
    assert "summary_pass_fail.png" in figs and "valve_curves.png" in figs
    for d in res.details:
        for kind in ("bode", "sensitivity", "loci", "step"):
            assert f"point{d.index}_{kind}.png" in figs
    for kind in ("bode", "locus", "steps"):
        assert f"family_pid_{kind}.png" in figs
    # the families draw every grid point: each has its loop and its nonlinear step run
    assert sorted(res.loops) == [p.index for p in res.points]
    assert all("pid" in res.family_steps[p.index] for p in res.points)
    html = (out / "report.html").read_text(encoding="utf-8")
    assert html.count("<img ") == len(figs)
    assert "<script" not in html and "&lt;script&gt;" in html
    # config warnings reach the report's warning list (escaped)
    assert "config: pipeline rule: line a &lt;test&gt; longer" in html
    # nothing left beside the output folder
    assert sorted(os.listdir(out.parent)) == ["tiny-axis"]
    # the PDF: one page at least per section and per detail point, in report order
    from pypdf import PdfReader
    pages = [p.extract_text() for p in PdfReader(str(out / "report.pdf")).pages]
    heads = ["1 Summary", "2 System description", "4 Maps", "5 Gain schedules", "6.1 Operating point",
             "6.2 Operating point", "7 All grid points", "8 Linearization checked", "9 Warnings"]
    first = [next(i for i, t in enumerate(pages) if h in t) for h in heads]
    # sections 1 to 7 open pages of their own; the linearization check and the warnings follow section 7
    assert first == sorted(first) and len(set(first[:7])) == 7


def test_frequency_check_is_in_results_json_for_each_detail_point(done):
    _, out = done
    doc = json.loads((out / "results.json").read_text(encoding="utf-8"))
    assert doc["detail_points"]
    flagged = []
    for p in doc["operating_points"]:
        fc = p["frequency_check"]
        if p["index"] not in doc["detail_points"]:
            assert fc is None
            continue
        assert fc["amplitude"] > 0 and fc["signal"] == "x_p"
        # every frequency at most 0.5 f_h, the largest deviations among the listed ones
        assert max(fc["frequencies_hz"]) <= 0.5 * p["natural_frequency_hz"]
        k = int(np.argmax(np.abs(fc["deviation_db"])))
        assert (fc["max_db"], fc["f_db_hz"]) == (fc["deviation_db"][k], fc["frequencies_hz"][k])
        k = int(np.argmax(np.abs(fc["deviation_deg"])))
        assert (fc["max_deg"], fc["f_deg_hz"]) == (fc["deviation_deg"][k], fc["frequencies_hz"][k])
        # flagged exactly beyond 0.5 dB or 3 deg, and then the warning names the point
        assert fc["flagged"] == (abs(fc["max_db"]) > 0.5 or abs(fc["max_deg"]) > 3.0)
        if fc["flagged"]:
            flagged.append(p["index"])
    said = [w for w in doc["warnings"] if w.startswith("Linearization check")]
    if len(flagged) > 1:
        assert len(said) == 1 and f"at {len(flagged)} of {len(doc['detail_points'])} detail points (" \
            f"{', '.join(map(str, flagged))})" in said[0]
    else:
        assert len(said) == len(flagged) and all(w.startswith(f"Linearization check at point {i} ")
                                                 for w, i in zip(said, flagged))
    html = (out / "report.html").read_text(encoding="utf-8")
    assert 'id="frequency-check"' in html and "frequency_check" in html


def test_results_json_validates_against_the_schema(done):
    _, out = done
    text = (out / "results.json").read_text(encoding="utf-8")
    doc = json.loads(text, parse_constant=lambda c: pytest.fail(f"non-finite {c} in results.json"))
    assert res.validate_json(doc, res.results_schema()) == []
    assert doc["provenance"]["versions"]["control"] == __import__("control").__version__
    assert len(doc["provenance"]["config_sha256"]) == 64
    assert len(doc["operating_points"]) == 4
    # the validator itself can fail
    bad = json.loads(text)
    bad["operating_points"][0]["x_p"] = "0.1"
    del bad["provenance"]["versions"]["scipy"]
    errs = res.validate_json(bad, res.results_schema())
    assert any("operating_points[0].x_p" in e for e in errs)
    assert any("scipy" in e for e in errs)


def test_operating_points_are_consistent_with_the_models(done, config):
    _, out = done
    doc = json.loads((out / "results.json").read_text())
    d, D = 0.036, 0.063
    alpha = (D * D - d * d) / (D * D)
    with np.load(out / "linear_models.npz") as z:
        A = z["A"]
    from scipy.io import loadmat
    mat = loadmat(out / "linear_models.mat")
    np.testing.assert_array_equal(mat["A"], A)
    pos = np.asarray(config.grid_positions)
    for p in doc["operating_points"]:
        i, j = p["grid_index"]
        assert p["index"] == i * 2 + j
        assert p["x_p"] == pytest.approx(pos[i], abs=1e-9)
        assert p["p_L"] == pytest.approx(p["p_A"] - alpha * p["p_B"], rel=1e-9, abs=1.0)
        assert p["p_L"] == pytest.approx(doc["grid"]["load_pressures"][j], abs=1.0)
        # stored poles are eigenvalues of the stored A (SI A has entries ~1e13: compare relative to |pole|)
        eig = np.linalg.eigvals(A[i, j])
        for re_, im_ in p["poles"]:
            z = complex(re_, im_)
            assert np.min(np.abs(eig - z)) <= 1e-6 * max(abs(z), 1.0)
        assert p["natural_frequency_hz"] > 1.0


def test_gains_csv_matches_results_json(done):
    _, out = done
    doc = json.loads((out / "results.json").read_text())
    with open(out / "gains.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert rows
    for r in rows:
        p = doc["operating_points"][int(r["index"])]
        assert float(r["value"]) == pytest.approx(p["designs"][r["controller"]]["gains"][r["name"]], rel=1e-12)
    # units of a position PID acting on the error in m, u_v dimensionless; knobs apart from gains
    want = {"Kp": ("gain", "1/m"), "Ki": ("gain", "1/(m s)"), "Kd": ("gain", "s/m"), "Tf": ("gain", "s"),
            "b": ("tuning", "-"), "c": ("tuning", "-")}
    seen = {r["name"]: (r["kind"], r["unit"]) for r in rows}
    for name, ku in want.items():
        assert seen[name] == ku, name
    assert all(r["unit"] not in ("", "SI") for r in rows), {r["name"]: r["unit"] for r in rows}
    kinds = [r["kind"] for r in rows if r["index"] == "0"]
    assert kinds == sorted(kinds)           # the gains of the law first, then the tuning knobs


def test_loop_data_is_consistent(done):
    res, _ = done
    assert res.details and all("pid" in d.loops for d in res.details)
    for d in res.details:
        L = d.loops["pid"]
        ts = res.points[d.index].designs["pid"].step["settling_time_s"]
        # position loop: integrator in the plant -> unit DC gain of r -> x_p (once settled, 2 % band)
        if ts is not None and L.step_t[-1] >= ts:
            assert L.step_y[-1] == pytest.approx(1.0, abs=0.025)
        # root locus at k = 0 starts at the open-loop poles and at k = 1 equals the closed-loop poles
        for z in L.ol_poles:
            assert np.min(np.abs(L.rl_roots[0] - z)) <= 1e-6 * max(abs(z), 1.0)
        k1 = int(np.argmin(np.abs(L.rl_gains - 1.0)))
        if abs(L.rl_gains[k1] - 1.0) < 1e-9:
            for z in L.cl_poles:
                assert np.min(np.abs(L.rl_roots[k1] - z)) <= 1e-6 * max(abs(z), 1.0)
        # |T_ry| is 3 dB below its low-frequency value at the design's bandwidth (the -3 dB definition)
        # (every detail point's PID has both: a missing one fails here instead of skipping the check)
        bw = res.points[d.index].designs["pid"].bandwidth_hz
        assert bw is not None and L.cl_mag_db is not None, (d.index, bw, L.cl_mag_db is None)
        assert np.interp(np.log(bw), np.log(L.freq_hz), L.cl_mag_db) == pytest.approx(
            L.cl_mag_db[0] - 20 * np.log10(np.sqrt(2)), abs=0.1)
        # the Bode data cross 0 dB where the analysis says the crossover is (a PID loop on an
        # integrating plant has one: a missing one fails here instead of skipping the check)
        assert L.crossover_hz is not None, d.index
        assert np.interp(np.log(L.crossover_hz), np.log(L.freq_hz), L.mag_db) == pytest.approx(0.0, abs=0.3)


def test_nonlinear_verification_ran_for_each_scenario(done):
    res, _ = done
    D, d = 0.063, 0.036
    a_a, a_b = np.pi / 4 * D * D, np.pi / 4 * (D * D - d * d)
    for dp in res.details:
        p = res.points[dp.index]
        labels = sorted(t.label for t in dp.traces)
        assert labels == ["load step +2.0 kN", "step +5.0 mm"]
        step = next(t for t in dp.traces if t.scenario == "step")
        # starts at the operating point, reference steps by the configured 5 mm
        assert step.x_p[0] == pytest.approx(p.x_p, abs=1e-6)
        assert step.reference[-1] - p.x_p == pytest.approx(0.005, abs=1e-9)
        assert step.x_p_linear is not None and np.all(np.isfinite(step.x_p))
        # load step: at rest before and after, the hydraulic force takes up the extra 2 kN, up to the
        # break-away friction (coulomb + static = 300 + 200 N with the component defaults)
        ld = next(t for t in dp.traces if t.scenario == "load_step")
        assert ld.x_p_linear is not None and ld.x_p_linear[0] == pytest.approx(ld.x_p[0], abs=1e-12)
        f_h = a_a * ld.p_A - a_b * ld.p_B
        assert f_h[-1] - f_h[0] == pytest.approx(2000.0, abs=500.0 + 50.0)


@pytest.fixture()
def no_figures(monkeypatch):
    """Skip drawing in the file-handling tests (figures are tested above and in test_report.py)."""
    import servo_design.report.plots as plots
    monkeypatch.setattr(plots, "make_figures", lambda result, figdir, workers=None: [])


def test_failed_run_keeps_the_earlier_report_and_leaves_nothing(done, monkeypatch, no_figures):
    res, out = done
    before = {n: (out / n).read_bytes() for n in OUTPUTS}
    import servo_design.report as rp

    def boom(*a, **k):
        raise RuntimeError("renderer exploded")
    monkeypatch.setattr(rp, "render_report", boom)
    with pytest.raises(RuntimeError, match="exploded"):
        write.write_outputs(res, out)
    assert {n: (out / n).read_bytes() for n in OUTPUTS} == before
    assert sorted(os.listdir(out.parent)) == ["tiny-axis"]


def test_failed_first_run_leaves_no_folder(done, tmp_path, monkeypatch, no_figures):
    res, _ = done
    import servo_design.report as rp
    monkeypatch.setattr(rp, "render_report", lambda *a, **k: (_ for _ in ()).throw(OSError("disk full")))
    with pytest.raises(OSError):
        write.write_outputs(res, tmp_path / "new")
    assert os.listdir(tmp_path) == []


def test_rerun_replaces_the_report(done, tmp_path, no_figures):
    res, out = done
    target = tmp_path / "again"
    write.write_outputs(res, target, formats=("html", "pdf"))
    write.write_outputs(res, target, formats=("html",))      # an earlier output, unchanged: replaced whole
    assert not (target / "report.pdf").exists() and (target / "report.html").exists()
    assert sorted(os.listdir(tmp_path)) == ["again"]


def test_rerun_refuses_a_folder_with_a_foreign_file(done, tmp_path, no_figures):
    from servo_design.outputs import OutputFolderError
    res, _ = done
    target = tmp_path / "again"
    write.write_outputs(res, target, formats=("html",))
    (target / "stale.txt").write_text("a note of mine")
    with pytest.raises(OutputFolderError, match="entries servo-design did not write: stale.txt"):
        write.write_outputs(res, target, formats=("html",))
    assert (target / "stale.txt").read_text() == "a note of mine"
    assert sorted(os.listdir(tmp_path)) == ["again"]


def test_sanitize_replaces_non_finite_values():
    w = []
    out = res.sanitize({"a": [1.0, float("nan")], "b": {"c": np.float64(np.inf)}, "d": np.int64(3)}, w)
    assert out == {"a": [1.0, None], "b": {"c": None}, "d": 3}
    assert len(w) == 2 and "a[1]" in w[0]
    assert json.dumps(out, allow_nan=False)


def test_detail_point_rule():
    pos, loads = np.arange(9.0), np.arange(5.0)
    idx, rule = points.select_detail_points("all", pos, loads)
    assert idx == list(range(45)) and "all 45" in rule          # all means all, whatever the cap
    idx, rule = points.select_detail_points("corners", pos, loads)   # no verdict given: the corners
    assert idx == [0, 4, 40, 44] and "corners" in rule
    assert points.select_detail_points([(0, 1), (8, 4)], pos, loads)[0] == [1, 44]
    assert points.select_detail_points([(0.2, 3.9)], pos, loads)[0] == [4]
    assert points.select_detail_points(None, pos, loads, mode="none")[0] == []
    with pytest.raises(ValueError, match="within the 9 x 5 grid"):
        points.select_detail_points([(9, 0)], pos, loads)


def test_output_paths_stay_in_the_folder(tmp_path):
    with pytest.raises(ValueError, match="inside"):
        write.confined(tmp_path, "../escape.txt")
    assert write.confined(tmp_path, "results.json") == (tmp_path / "results.json").resolve()


def test_failed_spec_texts_map_to_keys():
    keys = res.failed_keys(["phase margin 50.0 deg < 60 deg", "sampled at 0.001 s: gain margin 3 dB < 6 dB",
                           "closed loop unstable (largest pole real part 3)", "something new"])
    assert keys == ["phase_margin", "gain_margin", "stability", "other"]
    assert not math.isnan(res.SCHEMA_VERSION.count("."))


def test_benchmark_script_smoke(capsys):
    """benchmarks/run_example.py in its CI size: runs and prints every stage time (no timing assert)."""
    import importlib.util
    from pathlib import Path
    path = Path(__file__).resolve().parents[1] / "benchmarks" / "run_example.py"
    spec = importlib.util.spec_from_file_location("run_example", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    assert mod.main(["--tiny", "--formats", "html"]) == 0
    out = capsys.readouterr().out
    for stage in ("trim + linearize", "design", "nonlinear verification", "figures", "report html", "total run"):
        assert stage in out


def test_detail_points_all_overrides_the_cap_and_warns_above_twenty():
    from types import SimpleNamespace
    from servo_design.results import DesignEntry, PointEntry
    pos, loads = np.linspace(0.05, 0.45, 7), np.linspace(-5e6, 5e6, 3)
    pts = [PointEntry(k, divmod(k, 3), float(pos[k // 3]), float(loads[k % 3]), 0.0, 0.0, 0.0, 0.0, 40.0, 0.2,
                      np.zeros(0), {}, {"pid": DesignEntry("pid", {}, 10.0, 60.0, 5.0, 5.0, {}, True, [])})
           for k in range(21)]
    warnings = []
    cfg = SimpleNamespace(detail_points="all", detail_points_mode="all", detail_cap=2)
    details, rule = wf._detail_points(cfg, pos, loads, "p_L", pts, ["pid"], {}, {}, None, warnings)
    assert [d.index for d in details] == list(range(21)) and "all 21" in rule
    assert len(warnings) == 1 and "21 detail points (more than 20)" in warnings[0]
    # the default choice keeps to the cap; nothing fails here, so the worst point is the smallest |PM| (ties: #0)
    cfg = SimpleNamespace(detail_points="corners", detail_points_mode="corners", detail_cap=2)
    details, _ = wf._detail_points(cfg, pos, loads, "p_L", pts, ["pid"], {}, {}, None, warnings)
    assert [d.index for d in details] == [0, 2] and details[0].reason == "grid corner, worst point of PID"


def _layout_overflow(html: str) -> list[tuple]:
    """(page, what, excess [CSS px]) of every table past the page's content box and every text or image in a
    table cell past that cell's right border, in WeasyPrint's layout of ``html`` (the PDF's layout)."""
    import weasyprint

    def walk(b):
        yield b
        for c in getattr(b, "children", None) or []:
            yield from walk(c)
    out = []
    for n, page in enumerate(weasyprint.HTML(string=html).render().pages, 1):
        pb = page._page_box
        right = pb.margin_width() - pb.margin_right
        for b in walk(pb):
            kind = type(b).__name__
            if kind == "TableBox" and b.position_x + b.border_width() > right:
                out.append((n, "table", b.position_x + b.border_width() - right))
            elif kind == "TableCellBox":
                edge = b.position_x + b.border_width()
                out += [(n, getattr(t, "text", kind), t.position_x + t.margin_width() - edge) for t in walk(b)
                        if type(t).__name__ in ("TextBox", "InlineReplacedBox", "BlockReplacedBox")
                        and t.position_x + t.margin_width() > edge]
    return out


# about 4 s: WeasyPrint lays out the tiny report once more
def test_no_table_is_wider_than_the_page(done):
    _, out = done
    assert _layout_overflow((out / "report.html").read_text(encoding="utf-8")) == []


def test_the_layout_measure_finds_a_wide_table_and_an_overflowing_cell():
    wide = ("<table><tr><td>" + "x" * 300 + "</td></tr></table><table style='width: 100%; table-layout: fixed'>"
            "<col style='width: 10%'><col><tr><td>an_unbreakable_word_in_a_narrow_column</td><td>b</td></tr></table>")
    found = _layout_overflow(f"<html><head><style>@page {{ size: A4; margin: 12mm }}</style></head><body>{wide}"
                             "</body></html>")
    # the first table grows with its cell (past the page); the fixed one keeps its column and the word spills
    assert [w for _, w, _ in found] == ["table", "an_unbreakable_word_in_a_narrow_column"]


def test_the_report_lists_the_values_the_config_did_not_state(done):
    """results.json 'unstated' against the TINY text itself: no stated key listed, unstated ones the models read
    listed with their defaults (oil mass, friction, bulk-modulus model), keys the models ignore left out."""
    import yaml

    from servo_design.components import Friction, Options
    from servo_design.config.stated import stated_paths
    _, out = done
    doc = json.loads((out / "results.json").read_text())
    listed = {u["path"]: u for u in doc["unstated"]}
    stated = stated_paths(yaml.safe_load(TINY))
    assert not [p for p in listed if any(p == s or p.startswith(s + ".") or s.startswith(p + ".") for s in stated)]
    assert listed["options.include_oil_mass"]["value"] is Options().include_oil_mass is True
    assert listed["friction.coulomb"]["value"] == Friction().coulomb
    assert listed["fluid.bulk_modulus.model"]["source"] == "default"
    assert "lines.a.length" in listed and "lines.p.length" in listed       # default lines: none
    assert "lines.p.diameter" not in listed            # no line: its diameter is read by nothing
    assert "power_unit.pump_flow" not in listed        # an ideal supply has no pump
    html = (out / "report.html").read_text(encoding="utf-8")
    assert "Values the config did not state" in html and "options.include_oil_mass" in html
    assert "Plant key figures" in html


def test_page_one_plant_figures_match_hand_values(done):
    """Areas and alpha from the bore and rod by hand, f_h over the grid from the point list, and the oil mass
    (eq. 4.3.22: rho (V_A + V_B), least with the piston retracted, as A_B < A_A) from the chamber volumes."""
    import html as _html
    _, out = done
    doc = json.loads((out / "results.json").read_text())
    text = _html.unescape((out / "report.html").read_text(encoding="utf-8"))
    a_a, a_b = math.pi / 4 * 0.063 ** 2, math.pi / 4 * (0.063 ** 2 - 0.036 ** 2)
    assert f"A_A = {a_a * 1e4:.4g} cm², A_B = {a_b * 1e4:.4g} cm², α = A_B/A_A = {a_b / a_a:.4g}" in text
    f = [p["natural_frequency_hz"] for p in doc["operating_points"]]
    assert f"f_h = {min(f):.3g} … {max(f):.3g} Hz" in text
    rho, v0 = doc["parameters"]["fluid"]["density"], sum(doc["derived"]["base_volumes_m3"])
    lo, hi = rho * (v0 + a_b * 0.5), rho * (v0 + a_a * 0.5)
    assert f"oil in chambers and lines {lo:.3g} … {hi:.3g} kg over the stroke" in text
    assert "Q_N = 40 l/min per land at Δp_N = 35 bar, f_v = 80 Hz" in text


def test_summary_gives_the_worst_robustness_corner(done):
    """results.json summary[].robust_worst is, over the points' own robustness entries, the smallest
    |PM| (signed), the smallest |GM| and the largest Ms, with the point and corner it came from;
    page 1 prints it in the robustness row."""
    _, out = done
    doc = json.loads((out / "results.json").read_text())
    for row in doc["summary"]:
        c = row["controller"]
        rob = [(p["index"], p["designs"][c]["robustness"]) for p in doc["operating_points"]
               if c in p["designs"] and p["designs"][c].get("robustness")]
        w = row["robust_worst"]
        if not rob:
            assert w is None
            continue
        for key, corner, pick, mag in (("phase_margin_deg", "phase_margin_corner", min, abs),
                                       ("gain_margin_db", "gain_margin_corner", min, abs),
                                       ("sensitivity_peak", "sensitivity_peak_corner", max, float)):
            i, r = pick(((i, r) for i, r in rob if r.get(key) is not None), key=lambda ir: mag(ir[1][key]))
            assert (w[key]["value"], w[key]["index"], w[key]["corner"]) == (r[key], i, r[corner])
    html = (out / "report.html").read_text(encoding="utf-8")
    shown = any(r["robust_worst"] and r["categories"]["robustness"]["count"] == 0 for r in doc["summary"])
    assert ("worst corner: PM" in html) == shown


def test_summary_gives_the_largest_sensitivity_peak(done):
    """Page 1's spec table has an Ms row: summary[].specs 'sensitivity_peak' is the largest Ms over
    the points, of the continuous loop and of the sampled one, with its point; a point above the
    spec makes the row fail."""
    _, out = done
    doc = json.loads((out / "results.json").read_text())
    for row in doc["summary"]:
        c = row["controller"]
        spec = next(s for s in row["specs"] if s["key"] == "sensitivity_peak")
        vals = []
        for p in doc["operating_points"]:
            d = p["designs"].get(c)
            if d is None:
                continue
            vals += [(v, p["index"]) for v in (d.get("sensitivity_peak"), (d.get("sampled") or {}).get("sensitivity_peak"))
                     if v is not None]
        v, i = max(vals)
        assert (spec["worst"], spec["worst_index"]) == (v, i)
        limit = doc["parameters"]["design"]["specs"]["sensitivity_peak"]
        if v > limit:
            assert spec["met"] is False
    assert "Sensitivity peak Ms" in (out / "report.html").read_text(encoding="utf-8")


def test_summary_gives_the_worst_nonlinear_run_per_spec(done):
    """summary[].nonlinear: per scenario and spec'd metric the worst value over the grid points'
    verification runs (percent, seconds, percent of the step; inf where a run did not settle), and
    'met' false exactly where some run's failure names that item; page 1 prints the table."""
    _, out = done
    doc = json.loads((out / "results.json").read_text())
    specs = doc["parameters"]["design"]["specs"]
    for row in doc["summary"]:
        runs = [v for v in doc["verification"] if v["controller"] == row["controller"]]
        assert row["nonlinear"], row["controller"]
        for nr in row["nonlinear"]:
            own = [v for v in runs if v["label"] == nr["scenario"]]
            m = [v["metrics"] for v in own]
            if nr["key"] == "overshoot_pct":
                vals, target = [x["overshoot_pct"] for x in m], 100 * specs["overshoot"]
                words = ("overshoot",)
            elif nr["key"] == "settling_time_s":
                vals = [math.inf if x["settling_time_s"] is None else x["settling_time_s"] for x in m]
                target, words = specs["settling_time"], ("settling time", "did not settle")
            elif nr["key"] == "steady_error":
                vals = [100 * abs(x["steady_state_error"]) / x["step_size"] for x in m if x.get("step_size")]
                target, words = 100 * specs["steady_state_error"], ("steady error",)
            elif nr["key"] == "load_recovery_time_s":
                vals = [math.inf if x["load_recovery_time_s"] is None else x["load_recovery_time_s"] for x in m]
                target, words = specs["load_step_recovery"] or specs["settling_time"], ("recovery time", "did not recover")
            else:
                continue
            worst = max(vals)
            got = math.inf if nr["worst"] is None else nr["worst"]     # JSON writes inf as null
            assert got == pytest.approx(worst, rel=1e-12), nr
            if target is None:                       # no spec (e.g. no settling time asked)
                assert nr["target"] is None, nr
            else:
                assert nr["target"] == pytest.approx(target, rel=1e-12)
            failed = any(any(w in f for w in words) for v in own for f in v["failures"])
            assert nr["met"] == (not failed), nr
    assert "Specification (nonlinear runs, scheduled controller)" in (out / "report.html").read_text(encoding="utf-8")
