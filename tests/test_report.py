"""Report layer: figures and the one template -> HTML and PDF, from a hand-built RunResult.

The result here is synthetic (closed-form loop data, no design or simulation
layer involved), so these tests check the report alone: every section is
present, every figure is embedded once, user strings are escaped, the PDF has
one page break per section and per detail point, and the figures carry the
numbers the result holds.
"""
from __future__ import annotations

import base64
import re

import numpy as np
import pytest

from servo_design.analysis import plant_figures
from servo_design import points as pts
from servo_design import results as res
from servo_design.plant import HydraulicServoPlant
from servo_design.report.plots import figure_jobs, make_figures
from servo_design.report.render import fmt_num, metric_cells, render_html, render_report

EVIL = 'axis <script>alert("x")</script> & <b>bold</b>'


def _loop(K=20.0, wh=2 * np.pi * 40, zh=0.2):
    """L(s) = K / (s (s^2/wh^2 + 2 zh s/wh + 1)): closed-form Bode data and margins."""
    f = np.logspace(-1, 3, 400)
    s = 2j * np.pi * f
    L = K / (s * (s * s / wh ** 2 + 2 * zh * s / wh + 1))
    mag, ph = 20 * np.log10(np.abs(L)), np.unwrap(np.angle(L)) * 180 / np.pi
    # phase crossover at wh (phase -180 exactly), |L(j wh)| = K / (2 zh wh)
    gm = -20 * np.log10(K / (2 * zh * wh))
    k = np.argmin(np.abs(mag))
    gains = np.concatenate([[0.0], np.logspace(-2, 1, 30)])
    roots = np.array([np.roots([1 / wh ** 2, 2 * zh / wh, 1, g * K]) for g in gains])
    cl = roots[np.argmin(np.abs(gains - 1))]
    t = np.linspace(0, 0.5, 200)
    y = 1 - np.exp(-K * t)
    return res.LoopData("pid", f, mag, ph, gm, 180 + ph[k], f[k], wh / 2 / np.pi, gains, roots,
                       np.array([0, *np.roots([1 / wh ** 2, 2 * zh / wh, 1])]), np.zeros(0), cl, t, y)


def _result(n_x=3, n_l=2, description=EVIL, fail_at=(1,)):
    plant = HydraulicServoPlant()
    pos = np.linspace(0.05, 0.45, n_x)
    loads = np.linspace(-2e6, 6e6, n_l)
    points = []
    for i in range(n_x):
        for j in range(n_l):
            k = i * n_l + j
            failed = ["phase margin 50.0 deg < 60 deg"] if k in fail_at else []
            de = res.DesignEntry("pid", {"Kp": 10.0 + i, "Ki": 1.0 + j, "Kd": 0.0, "Tf": 0.0}, 8.0 + k,
                                50.0 if failed else 61.0 + k, 2.0 + 0.1 * k, 3.0 + 0.1 * k,
                                {"rise_time_s": 0.05, "overshoot_pct": 1.0, "settling_time_s": 0.1},
                                not failed, failed)
            points.append(res.PointEntry(k, (i, j), pos[i], loads[j], 1e7, 5e6, 0.0, 0.0, 40.0 + i, 0.1,
                                        np.array([-1 + 250j, -1 - 250j, 0]), {"K_Qx_A": 1e-3},
                                        {"pid": de}))
    # every point its own loop (a gain growing with the index: the family curves tell the points apart)
    loops = {k: {"pid": _loop(K=20.0 + 2.0 * k)} for k in range(n_x * n_l)}
    t = np.linspace(0, 0.3, 100)

    def trace(k):
        x0 = points[k].x_p
        a = 20.0 + k
        return res.ScenarioTrace("pid", "step", "step +5.0 mm", t, x0 + 0.005 * (1 - np.exp(-a * t)),
                                 np.full_like(t, x0 + 0.005), x0 + 0.005 * (1 - np.exp(-(a + 1) * t)),
                                 t * 0 + 1e7, t * 0 + 5e6, 0.1 * np.exp(-a * t),
                                 {"rise_time_s": 0.11, "overshoot_pct": 0.0, "cavitation": False,
                                  "saturation_time_s": 0.0, "p_A_min": 9e6, "p_A_max": 1.1e7, "horizon_s": 0.3},
                                 y=x0 + 0.005 * (1 - np.exp(-a * t)))
    details = []
    for k in (0, n_x * n_l - 1):
        d = res.DetailPoint(k, points[k].grid_index, pts.point_label(points[k], "p_L"), reason="grid corner")
        d.loops["pid"] = loops[k]["pid"]
        d.traces.append(trace(k))
        details.append(d)
    sched = {"Kp": np.array([[10.0 + i] * n_l for i in range(n_x)]),
             "Ki": np.array([[1.0 + j for j in range(n_l)]] * n_x)}
    specs = [{"key": "phase_margin", "label": "Phase margin", "target": 60.0, "unit": "deg", "kind": "min"},
             {"key": "gain_margin", "label": "Gain margin", "target": 6.0, "unit": "dB", "kind": "min"}]
    return res.RunResult(
        name="synthetic", description=description, config_sha256="0" * 64, created="2026-01-01T00:00:00+00:00",
        versions={"servo-design": "0", "control": "0", "numpy": "0", "scipy": "0"}, parameters={},
        parameter_table=plant_figures.parameter_table(plant), derived=plant_figures.derived_figures(plant),
        grid={"positions": pos, "loads": loads}, load_axis="p_L", specs=specs, controllers=["pid"],
        points=points, schedules={"pid": sched}, between_points={}, details=details,
        curves=plant_figures.physics_curves(plant), warnings=["pipeline rule: <line> too long"], timings={"design": 1.0},
        scenarios=[{"type": "step", "size": 0.005}], detail_rule="test", loops=loops,
        family_steps={k: {"pid": trace(k)} for k in range(n_x * n_l)})


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    folder = tmp_path_factory.mktemp("report")
    (folder / "figures").mkdir()
    res = _result()
    figs = make_figures(res, folder / "figures", workers=1)
    paths = render_report(res, figs, folder, formats=("html", "pdf"))
    return res, figs, folder, paths


def test_every_figure_is_written_and_embedded_once(rendered):
    res, figs, folder, _ = rendered
    html = (folder / "report.html").read_text(encoding="utf-8")
    # 1 summary + 2 system + 2 maps + 1 schedule + 3 families per controller + 4 per detail point
    assert len(figs) == 6 + 3 * len(res.controllers) + 4 * len(res.details)
    imgs = re.findall(r'<img src="data:image/png;base64,([A-Za-z0-9+/=]+)"', html)
    assert len(imgs) == len(figs)
    for f, b64 in zip(figs, imgs):
        data = (folder / f.file).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n"
        assert base64.b64decode(b64) == data, f.id


def test_html_sections_and_self_contained(rendered):
    res, _, folder, _ = rendered
    html = (folder / "report.html").read_text(encoding="utf-8")
    for sec in ("summary", "system", "characteristics", "maps", "schedule", "points", "warnings"):
        assert f'<section id="{sec}"' in html
    for d in res.details:
        assert f'<section id="point-{d.index}"' in html
    # no network: no external URLs in src/href
    assert not re.search(r'(src|href)="(https?:)?//', html)
    assert html.index('id="summary"') < html.index('id="system"') < html.index('id="warnings"')


def test_user_strings_are_escaped(rendered):
    _, _, folder, _ = rendered
    html = (folder / "report.html").read_text(encoding="utf-8")
    assert "<script" not in html
    assert "&lt;script&gt;alert(&#34;x&#34;)&lt;/script&gt;" in html
    assert "&lt;b&gt;bold&lt;/b&gt;" in html
    assert "pipeline rule: &lt;line&gt; too long" in html


def test_pdf_pages_follow_the_sections(rendered):
    from pypdf import PdfReader
    res, _, folder, _ = rendered
    pages = [p.extract_text() for p in PdfReader(str(folder / "report.pdf")).pages]
    # summary+characteristics share no break rule: summary, system(+characteristics), maps, schedule,
    # one section per detail point, warnings -> at least 5 + n_detail pages, each starting a section
    heads = ["1 Summary", "2 System description", "4 Maps over the operating grid", "5 Gain schedules"]
    heads += [f"6.{k + 1} Operating point" for k in range(len(res.details))] + ["7 All grid points"]
    starts = []
    for h in heads + ["8 Warnings"]:
        hit = [i for i, txt in enumerate(pages) if h in txt]
        assert hit, f"{h!r} not found in the PDF"
        starts.append(hit[0])
    # the warnings (a few sentences) follow the last chapter, on its page or the next
    assert starts == sorted(starts) and len(set(starts[:-1])) == len(heads), starts
    assert len(pages) >= len(heads)
    assert "page 1 of" in pages[0]


def test_summary_reports_worst_case_and_pass_counts(rendered):
    res, _, folder, _ = rendered
    (row,) = res.summary()
    assert row["n_pass"] == len(res.points) - 1
    pm = next(s for s in row["specs"] if s["key"] == "phase_margin")
    assert pm["worst"] == 50.0 and pm["worst_index"] == 1 and not pm["met"]
    gm = next(s for s in row["specs"] if s["key"] == "gain_margin")
    assert gm["worst"] == 8.0 and gm["met"]
    assert row["worst_index"] == 1
    html = (folder / "report.html").read_text(encoding="utf-8")
    assert "5 / 6" in html and "50 deg" in html


def test_bode_marks_margins_at_the_closed_form_values():
    """Closed form: phase crossover at omega_h with |L| = K / (2 zeta_h omega_h); the markers sit there."""
    import matplotlib.pyplot as plt
    from servo_design.report.detail import fig_bode
    res = _result()
    d = res.details[0]
    K, wh, zh = 20.0, 2 * np.pi * 40, 0.2
    fig = fig_bode(res, d)
    am, ap = fig.axes
    sq = [ln for ln in am.get_lines() if ln.get_marker() == "s"]
    assert len(sq) == 1
    assert sq[0].get_xdata()[0] == pytest.approx(40.0)
    assert sq[0].get_ydata()[0] == pytest.approx(20 * np.log10(K / (2 * zh * wh)), abs=0.05)
    circ = [ln for ln in ap.get_lines() if ln.get_marker() == "o"]
    L = d.loops["pid"]
    assert circ[0].get_ydata()[0] == pytest.approx(L.phase_margin_deg - 180.0, abs=0.5)
    # crossover of K/s-like loop below omega_h: close to K rad/s
    assert circ[0].get_xdata()[0] == pytest.approx(K / (2 * np.pi), rel=0.05)
    plt.close(fig)


def test_figure_jobs_follow_the_result():
    res = _result(n_x=2, n_l=1)
    ids = [j[0] for j in figure_jobs(res)]
    assert "maps_design" in ids and "schedule_pid" in ids
    assert [i for i in ids if i.startswith("point")] == [f"point{k}_{kind}" for k in (0, 1) for kind in
                                                          ("bode", "sensitivity", "loci", "step")]
    assert [i for i in ids if i.startswith("family")] == ["family_pid_bode", "family_pid_locus", "family_pid_steps"]


def test_one_dimensional_grid_draws(tmp_path):
    """A single load level gives line plots instead of colour maps; it must still draw and render."""
    res = _result(n_x=3, n_l=1, description="plain")
    (tmp_path / "figures").mkdir()
    figs = make_figures(res, tmp_path / "figures", workers=1)
    html = render_html(res, figs, tmp_path)
    assert html.count("<img ") == len(figs)


def test_number_formatting():
    assert fmt_num(None) == "n/a" and fmt_num(float("nan")) == "n/a"
    assert fmt_num(float("inf")) == "∞"
    assert fmt_num(0.012345, 3) == "0.0123"
    assert fmt_num(1104.2) == "1100" and fmt_num(-12345.0) == "-12300" and fmt_num(999.4) == "999"
    assert fmt_num(2.5e6) == "2.5e+06"
    cells = metric_cells({"rise_time_s": 0.0123, "steady_state_error": 2e-6, "cavitation": True,
                          "saturation_time_s": 0.004})
    assert cells["rise_ms"] == "12.3" and cells["error_um"] == "2"
    assert cells["flags"] == "cavitation, saturated 4 ms"


def test_pdf_css_has_no_multicolumn_layout(rendered):
    """WeasyPrint lays out tables in a CSS multi-column box ~10x slower: the stylesheet (as inlined in
    the report) and the markup use none; the parameter tables sit in a two-cell table instead."""
    from servo_design.report.render import TEMPLATES
    _, _, folder, _ = rendered
    html = (folder / "report.html").read_text(encoding="utf-8")
    css = (TEMPLATES / "report.css").read_text(encoding="utf-8")
    for text in (css, html):
        text = re.sub(r"/\*.*?\*/", "", text, flags=re.S)        # comments aside
        assert not re.search(r"column-(count|width|span|fill)\s*:|(?<![\w-])columns\s*:", text)
    assert 'class="params"' in html and 'class="param-columns"' in html
    assert html.count('<table class="params">') == len({r["section"] for r in _result().parameter_table})


def test_parameter_columns_are_balanced_and_keep_the_order():
    from servo_design.report.render import split_columns
    groups = [(f"g{k}", [None] * n) for k, n in enumerate((17, 2, 12, 14, 2, 5, 2, 5, 5))]
    left, right = split_columns(groups)
    assert left + right == groups
    h = [sum(len(r) + 2 for _, r in col) for col in (left, right)]
    assert abs(h[0] - h[1]) <= 12
    assert split_columns(groups[:1]) == [groups[:1], []]


def test_figures_are_sized_for_print(rendered):
    """Every PNG is RGB (no alpha channel for WeasyPrint to split), as wide as the A4 text width at
    plots.DPI (150-200 dpi) and no taller than the printed figure may be, and the stylesheet shows it
    at that resolution (100 %, no rescaling)."""
    from PIL import Image
    from servo_design.report import plots
    from servo_design.report.render import TEMPLATES
    _, figs, folder, _ = rendered
    assert 150 <= plots.DPI <= 200
    assert abs(plots.WIDTH * 25.4 - (210 - 2 * 12)) < 0.5          # the @page text width [mm]
    css = (TEMPLATES / "report.css").read_text(encoding="utf-8")
    assert f"body.design figure img {{ image-resolution: {plots.DPI}dpi; }}" in css
    assert "size: A4; margin: 14mm 12mm" in css
    assert '<body class="design">' in (folder / "report.html").read_text(encoding="utf-8")
    for f in figs:
        with Image.open(folder / f.file) as im:
            assert im.mode == "RGB", f.file
            assert im.size[0] == round(plots.WIDTH * plots.DPI), (f.file, im.size)
            assert im.size[1] <= 235 / 25.4 * plots.DPI, (f.file, im.size)   # the print max-height
            assert im.info["dpi"][0] == pytest.approx(plots.DPI, abs=0.1)


def test_reused_figures_draw_as_fresh_ones(tmp_path):
    """A detail figure drawn on a reused figure (its axes and ticks kept) is pixel-identical to one
    drawn fresh, and no figure has a layout engine."""
    from PIL import Image
    from servo_design.report import plots
    res = _result()

    def png(fig, name):
        assert fig.get_layout_engine() is None
        plots._save_png(fig, tmp_path / name)
        with Image.open(tmp_path / name) as im:
            return np.asarray(im).copy()
    from servo_design.report import detail, families
    for fn in (detail.fig_bode, detail.fig_sensitivity, detail.fig_loci, detail.fig_steps):
        plots._REUSE.clear()
        png(fn(res, res.details[0]), "first.png")
        reused = png(fn(res, res.details[1]), "reused.png")
        plots._REUSE.clear()
        fresh = png(fn(res, res.details[1]), "fresh.png")
        assert reused.shape == fresh.shape and np.array_equal(reused, fresh), fn.__name__
    other = _result(n_x=2, n_l=2, fail_at=(0, 3))   # another grid and other failing points on the reused figure
    for fn in (families.fig_family_bode, families.fig_family_locus, families.fig_family_steps):
        plots._REUSE.clear()
        png(fn(res, "pid"), "first.png")
        reused = png(fn(other, "pid"), "reused.png")
        plots._REUSE.clear()
        fresh = png(fn(other, "pid"), "fresh.png")
        assert reused.shape == fresh.shape and np.array_equal(reused, fresh), fn.__name__
    for fn, args in ((plots.fig_pass_fail, ()), (plots.fig_design_maps, ()), (plots.fig_schedule, ("pid",))):
        assert fn(res, *args).get_layout_engine() is None


# ---------------------------------------------------------------------------
# families and detail points
# ---------------------------------------------------------------------------
def _segments(ax):
    """(segments, is the red outline) of every LineCollection of ``ax``."""
    from matplotlib.collections import LineCollection
    from matplotlib.colors import to_rgba
    from servo_design.report.families import FAIL
    out = []
    for col in ax.collections:
        if isinstance(col, LineCollection):
            red = len(col.get_colors()) and all(np.allclose(c[:3], to_rgba(FAIL)[:3]) for c in col.get_colors())
            out += [(np.asarray(seg), bool(red)) for seg in col.get_segments()]
    return out


def _holds(segs, curve, red=None) -> bool:
    return any(seg.shape == curve.shape and np.allclose(seg, curve) and (red is None or r == red)
               for seg, r in segs)


def test_every_grid_point_is_in_the_family_figures():
    """Each grid point's own curve (its loop's Bode, its design's closed-loop poles, its linear step and
    its nonlinear step as a fraction of the step, 1 - exp(-a t) in closed form) is drawn, and exactly the
    failing points are drawn again over the red outline."""
    from servo_design.report import families
    fail_at = (1, 4)
    res = _result(n_x=3, n_l=2, fail_at=fail_at)
    fig = families.fig_family_bode(res, "pid")
    am, ap = fig.axes[:2]
    mags, phs = _segments(am), _segments(ap)
    for p in res.points:
        L = res.loops[p.index]["pid"]
        assert _holds(mags, np.column_stack([L.freq_hz, L.mag_db]), red=False), p.index
        assert _holds(phs, np.column_stack([L.freq_hz, L.phase_deg]), red=False), p.index
        assert _holds(mags, np.column_stack([L.freq_hz, L.mag_db]), red=True) == (p.index in fail_at), p.index
    assert sum(r for _, r in mags) == len(fail_at)
    fig = families.fig_family_locus(res, "pid")
    for ax in fig.axes[:2]:
        marks = [ln for ln in ax.get_lines() if ln.get_marker() not in ("None", "", None)]
        for p in res.points:
            cl = res.loops[p.index]["pid"].cl_poles / (2 * np.pi)
            hit = [ln for ln in marks if ln.get_xdata().size == cl.size
                   and np.allclose(np.sort_complex(ln.get_xdata() + 1j * ln.get_ydata()), np.sort_complex(cl))]
            assert len(hit) == 1, p.index
            assert (hit[0].get_markeredgecolor() == families.FAIL) == (p.index in fail_at)
    fig = families.fig_family_steps(res, "pid")
    al, an = fig.axes[:2]
    lin, nonlin = _segments(al), _segments(an)
    t = np.linspace(0, 0.3, 100)
    for p in res.points:
        L = res.loops[p.index]["pid"]
        assert _holds(lin, np.column_stack([L.step_t * 1e3, L.step_y]), red=False)
        a = 20.0 + p.index                                   # the fixture's nonlinear step: 1 - exp(-a t)
        assert _holds(nonlin, np.column_stack([t * 1e3, 1 - np.exp(-a * t)]), red=False), p.index


def _verdict_points(nx, nl, fails):
    """Grid points whose designs fail as ``fails`` says: {controller: {index: [(category, severity), ...]}}."""
    out = []
    for k in range(nx * nl):
        designs = {}
        for c, table in fails.items():
            fl = [{"category": cat, "text": f"{cat} item {n}", "severity": sev}
                  for n, (cat, sev) in enumerate(table.get(k, []))]
            designs[c] = res.DesignEntry(c, {}, 10.0, 70.0 - k, 5.0, 5.0, {}, not fl, [f["text"] for f in fl],
                                        failures=fl)
        out.append(res.PointEntry(k, divmod(k, nl), 0.1 * k, 0.0, 0.0, 0.0, 0.0, 0.0, 40.0, 0.2, np.zeros(0),
                                  {}, designs))
    return out


def test_detail_points_hold_each_controllers_worst_point_and_its_failing_points():
    """Worst by construction: PID fails 3 categories at #7 (severity 1.1) and one at #9 with a far larger
    severity (the count of categories comes first); LQI fails one category each at #5, #12, #13, #13 the
    most severe. The corners of the 5 x 3 grid are 0, 2, 12, 14."""
    fails = {"pid": {2: [("linear", 1.5)], 7: [("linear", 1.1), ("nonlinear", 1.1), ("schedule", 1.1)],
                     9: [("nonlinear", 50.0)]},
             "lqi": {5: [("sampled", 1.2)], 12: [("linear", 1.3)], 13: [("linear", 4.0)]}}
    points = _verdict_points(5, 3, fails)
    pos, loads = np.arange(5.0), np.arange(3.0)
    assert res.worst_point([(p, p.designs["pid"]) for p in points]) == 7
    assert res.worst_point([(p, p.designs["lqi"]) for p in points]) == 13
    idx, rule = pts.select_detail_points("corners", pos, loads, points, cap=8, controllers=["pid", "lqi"])
    assert idx == [0, 2, 5, 7, 9, 12, 13, 14] and "not shown" not in rule
    # a tighter cap keeps the worst points and the corners first; the rule names the failing points left out
    idx, rule = pts.select_detail_points("corners", pos, loads, points, cap=6, controllers=["pid", "lqi"])
    assert idx == [0, 2, 7, 12, 13, 14]
    assert "2 failing points beyond the cap not shown: #9, #5" in rule
    # all: every point, the cap notwithstanding
    assert pts.select_detail_points("all", pos, loads, points, cap=6)[0] == list(range(15))
    why = pts.detail_reasons([0, 7, 13], points, ["pid", "lqi"], 5, 3, {"pid": "PID", "lqi": "LQI"})
    assert why[0] == "grid corner"
    assert why[7] == "worst point of PID, fails: PID (linear, nonlinear, schedule)"
    assert why[13] == "worst point of LQI, fails: LQI (linear)"


def test_every_figure_named_in_the_report_exists_and_is_embedded(rendered):
    """The figures the HTML names (figure ids), the files in figures/ and the figure references are the
    same set; each detail section embeds its point's four figures and the families section three per
    controller."""
    res, figs, folder, _ = rendered
    html = (folder / "report.html").read_text(encoding="utf-8")
    named = re.findall(r'<figure id="fig-([\w-]+)"><img src="data:image/png;base64,([A-Za-z0-9+/=]+)"', html)
    files = {p.stem for p in (folder / "figures").iterdir()}
    assert {n for n, _ in named} == files == {f.id for f in figs}
    for n, b64 in named:
        assert base64.b64decode(b64) == (folder / "figures" / f"{n}.png").read_bytes(), n
    fam = html[html.index('<section id="families"'):html.index('<section id="point-')]
    for c in res.controllers:
        for kind in ("bode", "locus", "steps"):
            assert f'id="fig-family_{c}_{kind}"' in fam
    for k, d in enumerate(res.details):
        start = html.index(f'<section id="point-{d.index}"')
        sec = html[start:html.index("</section>", start)]
        for kind in ("bode", "sensitivity", "loci", "step"):
            assert f'id="fig-point{d.index}_{kind}"' in sec, (d.index, kind)
        assert f"6.{k + 1}</td><td>{d.label}</td><td>{d.reason}" in fam


def test_step_figure_holds_the_linear_prediction_and_lets_a_diverging_one_run_off():
    """The step's y-limits hold the linear prediction when it overshoots past the nonlinear run (it was
    clipped before), and leave out one that diverges (a note names the scenario), so that the run
    stays readable."""
    from servo_design.report import detail
    res = _result()
    d = res.details[0]
    tr = d.traces[0]
    t, x0 = tr.t, tr.x_p[0]
    tr.x_p_linear = x0 + 0.005 * (1 - np.exp(-20 * t) * np.cos(60 * t))      # ~40 % overshoot, 7 mm peak
    fig = detail.fig_steps(res, d)
    lo, hi = fig.axes[0].get_ylim()
    peak = float(np.max(tr.x_p_linear - x0)) * 1e3
    assert peak > 1.3 * float(np.max(tr.x_p - x0)) * 1e3 and lo < 0.0 and hi > peak
    assert not fig.texts
    tr.x_p_linear = x0 + 0.005 * np.exp(40 * t)                              # diverges to ~800 m
    fig = detail.fig_steps(res, d)
    lo, hi = fig.axes[0].get_ylim()
    assert hi < 10.0                                                          # mm: the run's scale
    assert any("leaves the axes" in txt.get_text() and tr.label in txt.get_text() for txt in fig.texts)


def test_family_figures_outline_failing_points_only_when_some_pass():
    """The red outline of the family figures marks the failing points among passing ones; when every
    point fails it would mark all and hide the curves, so none is drawn and the legend says so."""
    from servo_design.report.families import marked
    assert marked([True, False, True]) == [True, False, True]
    assert marked([True, True]) == [False, False]
    assert marked([False, False]) == [False, False]
    assert marked([]) == []
