"""The bundled sweep examples, the YAML of docs/sweep.md, and the sweep report's layout.

The two sweep configs run here on one grid point with fewer variants and samples than
bundled (the full runs take minutes); their swept values are checked against the numbers
written in the files, converted by hand. The report's figures are inspected as matplotlib
objects and its tables measured in WeasyPrint's layout of the PDF.
"""
from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np
import pytest
import yaml

from servo_design.cli import main

ROOT = Path(__file__).resolve().parents[1]
MAIN = ROOT / "configs" / "industrial-63-36.yaml"
STUDY = ROOT / "configs" / "industrial-63-36-study.yaml"
MONTE_CARLO = ROOT / "configs" / "industrial-63-36-montecarlo.yaml"


def _system(path: Path) -> dict:
    d = yaml.safe_load(path.read_text())
    return {k: v for k, v in d.items() if k not in ("name", "description", "sweep")}


@pytest.mark.parametrize("path", [STUDY, MONTE_CARLO], ids=["study", "montecarlo"])
def test_sweep_examples_sweep_the_main_example(path):
    """Their system is the main example's, key for key (so the design tests of configs/*.yaml skip them)."""
    assert _system(path) == _system(MAIN)
    assert "sweep" in yaml.safe_load(path.read_text())


def _docs_blocks() -> list[str]:
    text = (ROOT / "docs" / "sweep.md").read_text()
    return re.findall(r"```yaml\n(.*?)```", text, re.S)


@pytest.mark.parametrize("i", range(len(_docs_blocks())))
def test_docs_sweep_examples_pass_check(i, tmp_path, capsys):
    block = _docs_blocks()[i]
    assert block.startswith("sweep:")
    p = tmp_path / "docs-example.yaml"
    p.write_text(MAIN.read_text() + "\n" + block)
    assert main(["check", str(p)]) == 0, capsys.readouterr().err
    assert "config OK" in capsys.readouterr().out


def test_docs_have_both_kinds_of_sweep():
    kinds = [next(iter(yaml.safe_load(b)["sweep"])) for b in _docs_blocks()]
    assert kinds == ["study", "monte_carlo"]


@pytest.mark.parametrize("path", [STUDY, MONTE_CARLO], ids=["study", "montecarlo"])
def test_bundled_sweeps_pass_check(path, capsys):
    assert main(["check", str(path)]) == 0, capsys.readouterr().err


def test_a_swept_key_without_effect_is_refused(tmp_path, capsys):
    """Under Lee's bulk modulus the air fraction is never read: sweeping it would vary nothing."""
    raw = yaml.safe_load(MONTE_CARLO.read_text())
    raw["sweep"]["monte_carlo"]["parameters"] = {
        "fluid.bulk_modulus.air_fraction": {"distribution": "uniform", "low": "0 %", "high": "2 %"}}
    p = tmp_path / "inert.yaml"
    p.write_text(yaml.safe_dump(raw, sort_keys=False))
    assert main(["check", str(p)]) == 2
    err = capsys.readouterr().err.strip()
    assert err == ("servo-design: error: sweep.monte_carlo.parameters.fluid.bulk_modulus.air_fraction: has no effect "
                   "with fluid.bulk_modulus.model = lee (only air reads it), expected a key that the chosen models "
                   "read (the sweep would vary nothing)")
    # the same distribution under the air model is accepted
    raw["fluid"]["bulk_modulus"] = {"model": "air"}
    p.write_text(yaml.safe_dump(raw, sort_keys=False))
    assert main(["check", str(p)]) == 0, capsys.readouterr().err


def _small(path: Path, tmp_path: Path, **changes) -> Path:
    """The example on one grid point (centre of the stroke, 25 bar), its step only, HTML report."""
    raw = yaml.safe_load(path.read_text())
    raw["operating_grid"] = {"positions": ["250 mm"], "load_pressures": ["25 bar"]}
    raw["verification"] = {"scenarios": [s for s in raw["verification"]["scenarios"] if s["type"] == "step"]}
    raw["report"] = {"formats": ["html"], "detail_points": "none"}
    for where, value in changes.items():
        d = raw["sweep"]
        *head, last = where.split("__")
        for k in head:
            d = d[k]
        d[last] = value
    p = tmp_path / path.name
    p.write_text(yaml.safe_dump(raw, sort_keys=False))
    return p


def _table_overflow(pdf_html: str) -> list[float]:
    """Right edges [CSS px] of tables past the page's content box, in WeasyPrint's layout."""
    import weasyprint

    def walk(b):
        yield b
        for c in getattr(b, "children", None) or []:
            yield from walk(c)
    out = []
    for page in weasyprint.HTML(string=pdf_html).render().pages:
        pb = page._page_box
        right = pb.margin_width() - pb.margin_right
        out += [b.position_x + b.border_width() - right for b in walk(pb)
                if type(b).__name__ == "TableBox" and b.position_x + b.border_width() > right + 0.5]
    return out


# about 10 s: four full runs on one grid point and the report (its PDF layout measured)
def test_bundled_study_runs_on_a_small_grid(tmp_path):
    from servo_design.sweep import run_sweep
    p = _small(STUDY, tmp_path, study__parameters={"supply.pressure": ["160 bar", "250 bar"],
                                                   "valve.rated_flow": ["25 l/min", "63 l/min"]})
    res = run_sweep(p, executor="serial", out=tmp_path / "out", progress=False, formats=("html",))
    assert all(r["ok"] for r in res.rows), [r["error"] for r in res.rows]
    # grid order, SI by hand: 160 bar = 1.6e7 Pa, 25 l/min = 25e-3 / 60 m^3/s
    assert [r["supply.pressure"] for r in res.rows] == pytest.approx([1.6e7, 1.6e7, 2.5e7, 2.5e7], rel=1e-12)
    assert [r["valve.rated_flow"] for r in res.rows] == pytest.approx([25e-3 / 60, 63e-3 / 60] * 2, rel=1e-12)
    # the objective's constraint: the best variant meets every spec, and none that does has a higher bandwidth
    if res.best is not None:
        assert res.best["all_specs_met"] is True
        assert res.best["pid.bandwidth.worst"] == max(r["pid.bandwidth.worst"] for r in res.rows
                                                      if r["all_specs_met"])
    else:
        assert not any(r["all_specs_met"] for r in res.rows)
    html = (tmp_path / "out" / "sweep_report.html").read_text()
    assert html.count("data:image/png;base64,") == 2           # one figure per swept parameter
    assert _table_overflow(html) == []


# about 8 s: the nominal design and three samples on one grid point
def test_bundled_monte_carlo_runs_on_a_small_grid(tmp_path):
    from servo_design.sweep import run_sweep
    p = _small(MONTE_CARLO, tmp_path, monte_carlo__samples=3)
    res = run_sweep(p, executor="serial", out=tmp_path / "out", progress=False, formats=("html",))
    assert all(r["ok"] for r in res.rows), [r["error"] for r in res.rows]
    e = [r["fluid.bulk_modulus.E_max"] for r in res.rows]
    assert all(1.2e9 <= v <= 1.8e9 for v in e) and len(set(e)) == 3     # 1.2 ... 1.8 GPa, as written
    assert all(r["load.mass"] >= 300.0 for r in res.rows)
    doc = json.loads((tmp_path / "out" / "sweep.json").read_text())
    assert set(doc["statistics"]["probability"]) >= {"all_specs_met", "pid.phase_margin.met"}
    assert _table_overflow((tmp_path / "out" / "sweep_report.html").read_text()) == []


# ----------------------------------------------------------------------------- the report alone
def _fake_result(kind: str, rows: list[dict], study: dict | None = None, uncertain=()):
    from servo_design.design.specs import DesignSpecs
    from servo_design.sweep import SweepResult, SweepSpec, _columns
    spec = SweepSpec(study or {}, "grid", len(rows) if kind == "monte_carlo" else 0, 1, tuple(uncertain),
                     ("maximize", "pid.bandwidth.worst"), "all_specs")
    first = ["index", "ok"] + (list(spec.study) if kind == "study" else ["seed"] + [d.path for d in uncertain])
    specs = DesignSpecs(loop="position", measured=("x_p",), phase_margin=60.0, gain_margin=6.0, bandwidth=3.0,
                        overshoot=0.05, settling_time=0.3)
    prov = {"config_sha256": "0" * 64}
    return SweepResult("fake", kind, spec, rows, _columns(rows, first), None, {}, prov, [], specs)


def _capture(monkeypatch):
    import servo_design.report.sweep as rs
    figs = []
    monkeypatch.setattr(rs, "_png", lambda fig: figs.append(fig) or "data:image/png;base64,")
    return rs, figs


def test_two_dimensional_study_draws_one_line_per_value_of_the_other_parameter(monkeypatch):
    rs, figs = _capture(monkeypatch)
    p_s = [1.6e7, 2.1e7, 2.5e7]
    q = [25e-3 / 60, 40e-3 / 60]
    rows, i = [], 0
    for a in p_s:            # grid order: the flow changes fastest, so index order zigzags in p_s
        for b in q:
            rows.append({"index": i, "ok": True, "supply.pressure": a, "valve.rated_flow": b,
                         "all_specs_met": True, "pid.bandwidth.worst": a * 1e-7 + b * 1e4,
                         "pid.bandwidth.met": True})
            i += 1
    res = _fake_result("study", rows, {"supply.pressure": p_s, "valve.rated_flow": q})
    rs.study_figures(res)
    assert len(figs) == 2
    ax = figs[0].axes[0]                                     # bandwidth against supply pressure [bar]
    data = [ln for ln in ax.lines if len(ln.get_xdata()) > 1 and ln.get_linestyle() == "-"]
    assert len(data) == 2                                    # one per rated flow
    for ln, b in zip(data, q):
        x, y = np.asarray(ln.get_xdata()), np.asarray(ln.get_ydata())
        assert x == pytest.approx([160.0, 210.0, 250.0], rel=1e-12)   # sorted along the axis, in bar
        assert y == pytest.approx(np.array(p_s) * 1e-7 + b * 1e4)
    # the 3 Hz bandwidth limit is drawn
    assert any(np.allclose(ln.get_ydata(), 3.0) and ln.get_linestyle() == "--" for ln in ax.lines)


def test_monte_carlo_histograms_have_units_and_spec_lines(monkeypatch):
    from servo_design.sweep import Distribution
    rs, figs = _capture(monkeypatch)
    rng = np.random.default_rng(0)
    rows = [{"index": k, "ok": True, "seed": k, "load.mass": 500.0 + k, "pid.phase_margin.worst": pm,
             "pid.phase_margin.met": abs(pm) >= 60.0, "pid.gain_margin.worst": 8.0, "pid.gain_margin.met": True,
             "pid.nl.step.overshoot_pct.worst": 3.0 + k % 3, "pid.nl.step.overshoot.met": 3.0 + k % 3 <= 5.0,
             "all_specs_met": False} for k, pm in enumerate(rng.uniform(40.0, 80.0, 30))]
    res = _fake_result("monte_carlo", rows, uncertain=(Distribution("load.mass", "normal", 500.0, 50.0),))
    assert len(rs.mc_figures(res)) == 1
    axes = {a.get_title(): a for a in figs[0].axes if a.get_visible() and a.get_title()}
    assert set(axes) == {"PID: worst phase margin [deg]", "PID: worst gain margin [dB]",
                         "PID: worst nonlinear step: overshoot [%]"}
    limits = {"PID: worst phase margin [deg]": 60.0, "PID: worst gain margin [dB]": 6.0,
              "PID: worst nonlinear step: overshoot [%]": 5.0}
    for title, ax in axes.items():
        assert ax.get_xlabel().startswith("[") and ax.get_ylabel() == "samples"
        xs = [ln.get_xdata()[0] for ln in ax.lines if ln.get_linestyle() == "--"]
        assert limits[title] in xs, (title, xs)
    # the share meeting the phase-margin spec, printed on the panel, from the flags
    share = 100.0 * np.mean([r["pid.phase_margin.met"] for r in rows])
    assert any(t.get_text() == f"meets spec: {share:.1f} %" for t in axes["PID: worst phase margin [deg]"].texts)


def test_a_wide_sweep_table_is_split_to_fit_the_page(tmp_path, monkeypatch):
    """Three controllers' metrics (25 columns) in blocks; no table wider than the page in the PDF layout."""
    import servo_design.report.sweep as rs
    from servo_design.report.sweep import TABLE_COLUMNS, render_sweep_report, table_columns
    monkeypatch.setattr(rs, "study_figures", lambda result: [])      # the table only
    rows = []
    for k in range(4):
        r = {"index": k, "ok": True, "supply.pressure": 1.6e7 + k * 1e6, "all_specs_met": True}
        for c in ("pid", "lqi", "state_feedback"):
            r[f"{c}.n_pass"] = 15
            for m in ("phase_margin", "gain_margin", "bandwidth", "overshoot", "settling_time"):
                r[f"{c}.{m}.worst"], r[f"{c}.{m}.met"] = 1234.5678 + k, True
            r[f"{c}.nl.step.settling_time_s.worst"] = 0.2
        rows.append(r)
    res = _fake_result("study", rows, {"supply.pressure": [r["supply.pressure"] for r in rows]})
    render_sweep_report(res, tmp_path, formats=("html",))
    html = (tmp_path / "sweep_report.html").read_text()
    cols = table_columns(res)
    # index, ok, the swept pressure, all_specs_met, three n_pass and 3 x 6 worst values
    assert len(cols) == 3 + 1 + 3 + 18
    assert html.count('<table class="sweep') == math.ceil((len(cols) - 1) / (TABLE_COLUMNS - 1)) > 1
    assert _table_overflow(html) == []
