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
    details = []
    for k in (0, n_x * n_l - 1):
        d = res.DetailPoint(k, points[k].grid_index, pts.point_label(points[k], "p_L"))
        d.loops["pid"] = _loop()
        t = np.linspace(0, 0.3, 100)
        x0 = points[k].x_p
        d.traces.append(res.ScenarioTrace("pid", "step", "step +5.0 mm", t, x0 + 0.005 * (1 - np.exp(-20 * t)),
                                         np.full_like(t, x0 + 0.005), x0 + 0.005 * (1 - np.exp(-21 * t)),
                                         t * 0 + 1e7, t * 0 + 5e6, 0.1 * np.exp(-20 * t),
                                         {"rise_time_s": 0.11, "overshoot_pct": 0.0, "cavitation": False,
                                          "saturation_time_s": 0.0, "p_A_min": 9e6, "p_A_max": 1.1e7}))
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
        scenarios=[{"type": "step", "size": 0.005}], detail_rule="test")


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
    # 1 summary + 2 system + 2 maps + 1 schedule + 3 per detail point
    assert len(figs) == 6 + 3 * len(res.details)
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
    heads += [f"6.{k + 1} Operating point" for k in range(len(res.details))] + ["7 All grid points", "8 Warnings"]
    starts = []
    for h in heads:
        hit = [i for i, txt in enumerate(pages) if h in txt]
        assert hit, f"{h!r} not found in the PDF"
        starts.append(hit[0])
    assert starts == sorted(starts) and len(set(starts)) == len(starts), starts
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
    from servo_design.report.plots import fig_bode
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
    assert [i for i in ids if i.startswith("point")] == ["point0_bode", "point0_loci", "point0_step",
                                                          "point1_bode", "point1_loci", "point1_step"]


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
    for fn in (plots.fig_bode, plots.fig_loci, plots.fig_steps):
        plots._REUSE.clear()
        png(fn(res, res.details[0]), "first.png")
        reused = png(fn(res, res.details[1]), "reused.png")
        plots._REUSE.clear()
        fresh = png(fn(res, res.details[1]), "fresh.png")
        assert reused.shape == fresh.shape and np.array_equal(reused, fresh), fn.__name__
    for fn, args in ((plots.fig_pass_fail, ()), (plots.fig_design_maps, ()), (plots.fig_schedule, ("pid",))):
        assert fn(res, *args).get_layout_engine() is None
