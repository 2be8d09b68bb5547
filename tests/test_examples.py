"""The main job on every bundled example: `servo-design run` writes a complete, valid report.

Acceptance of the examples: each example config runs to the end in CI and writes every
output; the HTML has each section and one embedded image per figure file, the
PDF has a page per section and per detail point, and results.json validates
against its documented schema with no NaN or infinity.
"""
from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from servo_design.cli import main
from servo_design.results import results_schema, validate_json

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ["industrial-63-36", "symmetric-high-response", "heavy-load", "long-line-actuator", "motor-speed-drive",
            "force-test-cylinder", "power-unit-rig"]
SECTIONS = ["summary", "system", "characteristics", "maps", "schedule", "points", "warnings"]


def _strict(text):
    def bad(c):
        raise ValueError(f"results.json holds {c}")
    return json.loads(text, parse_constant=bad)


@pytest.mark.slow
@pytest.mark.parametrize("name", EXAMPLES)
def test_example_runs_to_a_complete_report(name, tmp_path, capsys):
    out = tmp_path / name
    rc = main(["run", str(ROOT / "configs" / f"{name}.yaml"), "--out", str(out), "--quiet"])
    err = capsys.readouterr().err
    assert rc == 0, err
    names = {p.name for p in out.iterdir()}
    assert {"report.html", "report.pdf", "results.json", "timings.json", "linear_models.npz",
            "linear_models.mat", "gains.csv", "figures"} <= names

    doc = _strict((out / "results.json").read_text())
    assert validate_json(doc, results_schema()) == []
    assert doc["name"] == name and len(doc["operating_points"]) == doc["grid"]["shape"][0] * doc["grid"]["shape"][1]

    html = (out / "report.html").read_text()
    for s in SECTIONS:
        assert f'id="{s}"' in html, s
    details = doc["detail_points"]
    for i in details:
        assert f'id="point-{i}"' in html
        # every linearization with plots is checked against the nonlinear plant
        fc = doc["operating_points"][i]["frequency_check"]
        assert fc is not None and fc["frequencies_hz"] and fc["amplitude"] > 0, i
    assert ('id="frequency-check"' in html) == bool(details)
    figures = sorted((out / "figures").glob("*.png"))
    assert figures
    # every figure is embedded (base64 PNG), once each; no link out of the file
    assert html.count("data:image/png;base64,") == len(figures)
    assert not re.search(r'src="(https?:|/)', html)

    from pypdf import PdfReader
    pdf = PdfReader(str(out / "report.pdf"))
    # one page at least per section and per detail point, each section starting a page
    assert len(pdf.pages) >= len(SECTIONS) + len(details)
    text = "\n".join(p.extract_text() or "" for p in pdf.pages)
    for heading in ("Summary", "System description", "Maps over the operating grid", "Warnings"):
        assert heading in text
    _check_export(out, doc)
    _check_verdict(doc)


STEP_TYPES = ("step", "velocity_step", "speed_step", "force_step", "pressure_step")
FLAGS = ("cavitation", "end_stop_contact", "solver_failed", "diverged", "limit_cycle")


def _judged_ok(m, sc, specs):
    """Issue 14 acceptance, re-judged here from the raw metrics of a run (the simulator's step metrics and
    trace figures) with the config's specs: True when the run meets every spec."""
    if any(m.get(f) for f in FLAGS if not (f == "end_stop_contact" and sc["type"] == "end_stop")):
        return False
    if sc["type"] in STEP_TYPES:
        ts, spec_ts = m.get("settling_time_s"), specs["settling_time"]
        if not (m["overshoot_pct"] <= 100 * specs["overshoot"]):
            return False
        if spec_ts is not None and not (ts is not None and ts <= spec_ts):
            return False
        if not (abs(m["steady_state_error"]) <= specs["steady_state_error"] * abs(sc["size"])):
            return False
        # long enough to judge settling: at least 3 x the spec (or the 5 s cap)
        if spec_ts is not None and not m["horizon_s"] >= min(3 * spec_ts, 5.0) - 1e-9:
            return False
    if sc["type"] == "load_step":
        lim = specs["load_step_recovery"] if specs["load_step_recovery"] is not None else specs["settling_time"]
        rec = m.get("load_recovery_time_s")
        if lim is not None and not (rec is not None and rec <= lim):
            return False
        dev = specs["load_step_deviation"]
        if dev is not None and not m["load_peak_deviation"] <= dev:
            return False
    return True


def _check_verdict(doc):
    """meets_specs implies that every nonlinear scenario meets every spec at that point, and at the
    midpoints next to it; all_specs_met and the summary agree with the points."""
    specs = doc["parameters"]["design"]["specs"]
    scenarios = doc["parameters"]["verification"]["scenarios"]
    runs: dict = {}
    for v in doc["verification"]:
        runs.setdefault((v["point"], v["controller"]), []).append(v)
    mids: dict = {}
    by_mid: dict = {}
    for m in doc["midpoints"]:      # each midpoint's runs come in the order of the scenarios
        by_mid.setdefault((tuple(m["refined_index"]), m["controller"]), []).append(m)
    for group in by_mid.values():
        assert len(group) == len(scenarios)
        for m, sc in zip(group, scenarios):
            for i in m["neighbours"]:
                mids.setdefault((i, m["controller"]), []).append((m, sc))
    n_pass: dict = {}
    for p in doc["operating_points"]:
        for c, d in p["designs"].items():
            rs = runs.get((p["index"], c), [])
            assert [v["label"] for v in rs] == [x["label"] for x in d["nonlinear_verdict"]]
            assert len(rs) == len(scenarios)
            assert d["meets_specs"] == (not d["failed_specs"]) == (not d["failures"])
            for v, sc in zip(rs, scenarios):
                # the tool's verdict of each run is the independent re-judgement
                assert v["met"] == _judged_ok(v["metrics"], sc, specs), (p["index"], c, v["label"], v["failures"])
            if d["meets_specs"]:
                n_pass[c] = n_pass.get(c, 0) + 1
                assert all(v["met"] for v in rs)
                for m, sc in mids.get((p["index"], c), []):
                    assert m["met"] and _judged_ok(m["metrics"], sc, specs), (p["index"], c, m["failures"])
    assert doc["all_specs_met"] == all(d["meets_specs"] for p in doc["operating_points"]
                                       for d in p["designs"].values())
    for row in doc["summary"]:
        assert row["n_pass"] == n_pass.get(row["controller"], 0)
        failing = sum(not p["designs"][row["controller"]]["meets_specs"] for p in doc["operating_points"])
        assert max(k["count"] for k in row["categories"].values()) <= failing
    # the midpoints of the refined grid: every new point, every controller with a schedule, every scenario
    n1, n2 = doc["grid"]["shape"]
    new = (2 * n1 - 1) * (2 * n2 - 1) - n1 * n2 if n2 > 1 else n1 - 1
    if doc["midpoints"]:
        n_c = len({m["controller"] for m in doc["midpoints"]})
        assert len(doc["midpoints"]) == new * n_c * len(scenarios)
    if doc["name"] == "industrial-63-36":
        assert new == 30 and doc["midpoints"]


def _sampled_loop(lin, ctrl, c, i, j):
    """-K_y(z) G_y(z) rebuilt from linear_models.npz and controllers.npz alone (python-control, scaled states)."""
    import control as ct
    import numpy as np
    sx = lin["scale_x"]
    A = lin["A"][i, j] * sx[None, :] / sx[:, None]
    B = lin["B"][i, j][:, :1] / sx[:, None]
    outputs = [str(s) for s in lin["outputs"]]
    meas = [str(s) for s in ctrl[f"{c}_inputs"]][1:]
    C = np.array([lin["C"][i, j][outputs.index(s)] * sx for s in meas])
    G = ct.c2d(ct.ss(A, B, C, np.zeros((len(meas), 1))), float(ctrl[f"{c}_dt"]), "zoh")
    K = ct.ss(ctrl[f"{c}_A"][i, j], ctrl[f"{c}_B"][i, j][:, 1:], ctrl[f"{c}_C"][i, j], ctrl[f"{c}_D"][i, j][:, 1:],
              float(ctrl[f"{c}_dt"]))
    return -ct.series(G, K)


def _check_export(out, doc):
    """Every sampled loop rebuilt from the exported files matches the reported margins.

    Reference: python-control's stability_margins (frd method on a dense grid up to Nyquist; its poly
    method is numerically off on these sampled loops, see tests/test_margins.py), the reported PM and
    GM being the crossings of smallest magnitude, signs kept; stability from the closed-loop poles.
    """
    import warnings
    import control as ct
    import numpy as np
    lin, ctrl = np.load(out / "linear_models.npz"), np.load(out / "controllers.npz")
    for p in doc["operating_points"]:
        i, j = p["grid_index"]
        for c, d in p["designs"].items():
            s = d["sampled"]
            # the loop's own modes: minreal drops the ones neither u_v nor the measured signals see (a
            # motor's shaft angle in a speed loop is such an integrator, at z = 1 exactly)
            L = ct.minreal(_sampled_loop(lin, ctrl, c, i, j), verbose=False)
            poles = ct.poles(ct.feedback(L, 1))
            assert bool(np.all(np.abs(poles) < 1)) == s["stable"], (c, i, j)
            dt = float(ctrl[f"{c}_dt"])
            w = np.logspace(-1, np.log10(np.pi / dt), 3001)[:-1]
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                gm, pm, _, wpc, wgc, _ = ct.stability_margins(ct.frd(L, w), returnall=True)
            gains = [(f, m) for f, m in zip(np.asarray(wgc) / (2 * np.pi), np.asarray(pm, float))]
            phases = [(f, 20 * np.log10(g)) for f, g in zip(np.asarray(wpc) / (2 * np.pi), np.asarray(gm, float))
                      if np.isfinite(g) and g > 0]
            ours_g = sorted(x["frequency_hz"] for x in s["crossings"] if x["type"] == "gain")
            assert len(ours_g) == len(gains), (c, i, j, ours_g, gains)
            for f, (fr, _) in zip(ours_g, sorted(gains)):
                assert f == pytest.approx(fr, rel=0.01)
            if gains:
                f_sel, pm_sel = min(gains, key=lambda x: abs(x[1]))
                assert s["phase_margin_deg"] == pytest.approx(pm_sel, abs=0.5), (c, i, j)
                assert s["crossover_hz"] == pytest.approx(f_sel, rel=0.01), (c, i, j)
            if phases:
                f_sel, gm_sel = min(phases, key=lambda x: abs(x[1]))
                assert s["gain_margin_db"] == pytest.approx(gm_sel, abs=0.2), (c, i, j)
                assert s["phase_crossover_hz"] == pytest.approx(f_sel, rel=0.01), (c, i, j)
