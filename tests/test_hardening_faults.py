"""Hardening, numerical faults through the real run.

Each case is one small real ``servo-design run`` (1 or 2 grid points, one
controller, one short scenario, HTML only; a few seconds) that drives the
nonlinear plant into a fault: an end stop, cavitation, long valve saturation,
near-zero dead volume, grid points next to the stroke ends, extreme stiffness
(tiny volumes), solver failure (step limit). Each must complete with finite
values and a flagged warning in results.json and in report.html, or stop with
exit 1 and one line; results.json must parse with a JSON reader that rejects
NaN/Infinity. One case runs as a subprocess under a timeout (no hang).

Independent references: the no-load velocity bound of a saturated valve
(``v <= Q_N sqrt((p_s - alpha p_T)/(1 + alpha^3)/dp_N)/A_A``, the steady flow balance), the end-stop penetration bound
``F_max / k_stop`` plus the contact width, and a non-negative absolute chamber
pressure.
"""
from __future__ import annotations

import functools
import html
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from servo_design.cli import main
from test_hardening_base import (A_A, A_B, P_S, P_T, V_MAX_EXTEND, all_numbers_finite, strict_json,
                                 write_config)

P_ATM = 101325.0


def run_case(tmp_path: Path, changes: dict, capsys=None):
    """One real run of the base config with ``changes``; (exit code, stderr, results, report text)."""
    cfg = write_config(tmp_path, changes)
    out = tmp_path / "out"
    rc = main(["run", str(cfg), "--out", str(out), "--quiet"])
    err = capsys.readouterr().err if capsys is not None else ""
    if rc != 0:
        return rc, err, None, None
    text = (out / "results.json").read_text()
    return rc, err, check_results_text(text), html.unescape((out / "report.html").read_text())


def check_results_text(text: str) -> dict:
    """results.json text -> dict, after the checks every run must pass (no NaN/inf anywhere)."""
    res = strict_json(text)  # raises on a bare NaN, Infinity or -Infinity token
    assert all_numbers_finite(res)
    return res


def _warning(res: dict, report: str, start: str) -> str:
    """The one warning of results.json starting with ``start``; it must be in the report too."""
    hits = [w for w in res["warnings"] if w.startswith(start)]
    assert len(hits) == 1, res["warnings"]
    assert hits[0] in report
    return hits[0]


def _metrics(res: dict, point: int = 0) -> dict:
    (m,) = [v["metrics"] for v in res["verification"] if v["point"] == point]
    return m


def test_end_stop_run_in_a_subprocess(tmp_path):
    # retract from 30 mm commanding 20 mm beyond the retracted end (the default overtravel)
    cfg = write_config(tmp_path, {"operating_grid.positions": ["30 mm"], "verification.scenarios": [
        {"type": "end_stop", "direction": "retract", "duration": "2 s"}]})
    r = subprocess.run([sys.executable, "-m", "servo_design.cli", "run", str(cfg), "--out", str(tmp_path / "out"),
                        "--quiet"], capture_output=True, text=True, timeout=180, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert "Traceback" not in r.stderr
    res = check_results_text((tmp_path / "out" / "results.json").read_text())
    report = html.unescape((tmp_path / "out" / "report.html").read_text())
    m = _metrics(res)
    assert m["end_stop_contact"] is True
    assert _warning(res, report, "End-stop contact with PID: the piston reached an end stop in 1 of 1 nonlinear verification runs")
    # pressed against the stop by at most F = p_s A_B - p_T A_A (+ friction at rest, which only reduces it):
    # penetration <= F / k_stop + contact width = 43.8 kN / 1e9 N/m + 10 um = 53.8 um
    f_max = P_S * A_B - P_T * A_A
    assert -(f_max / 1e9 + 1e-5) * 1.05 <= m["final_position"] < 0.0
    # whether the command saturates depends on the design's gains; if it does, it is flagged
    sat = [w for w in res["warnings"] if w.startswith("Valve saturation with PID: the valve command reached its limit in 1 of 1")]
    assert len(sat) == (1 if m["saturation_time_s"] > 0.0 else 0)


def test_pulling_load_step_towards_cavitation(tmp_path, capsys):
    # -40 kN pulls the piston out (positive F_ext opposes extension): chamber A is sucked empty
    rc, err, res, report = run_case(tmp_path, {"verification.scenarios": [{"type": "load_step", "force": "-40 kN"}]},
                                    capsys)
    assert rc == 0, err
    m = _metrics(res)
    assert m["cavitation"] is True
    _warning(res, report, "Cavitation with PID: a chamber pressure fell to the vapour pressure in 1 of 1")
    # absolute pressure cannot go (much) below zero: the model must not invent tension in the oil
    assert m["p_A_min"] + P_ATM > -0.05e5
    # step metrics of a load step are undefined (NaN inside): written as null, with a notice, never as NaN
    assert m["rise_time_s"] is None
    assert any(w.startswith("The rise time") and "undefined in 1 nonlinear verification runs at the grid points: a "
               "load step or hold has no reference step" in w for w in res["warnings"]), res["warnings"]


def test_long_valve_saturation(tmp_path, capsys):
    # a 300 mm step from 100 mm: the PID drives the valve into saturation at the start of the travel
    # (this small valve cannot reach the 8 Hz asked: the tuned Kp ~ 5 1/m saturates above ~200 mm)
    rc, err, res, report = run_case(tmp_path, {"operating_grid.positions": ["100 mm"], "design.controllers": ["pid"],
                                               "verification.scenarios": [{"type": "step", "size": "300 mm"}]},
                                    capsys)
    assert rc == 0, err
    m = _metrics(res)
    _warning(res, report, "Valve saturation with PID: the valve command reached its limit in 1 of 1 nonlinear verification runs (longest")
    # the config already says the valve is too small for this step at the requested bandwidth
    _warning(res, report, "config: valve.rated_flow: 40 l/min moves the piston at most ")
    # the piston moves at most V_MAX_EXTEND = 0.4578 m/s (fully open valve, no load, no friction): over the
    # simulated time T (= saturation time / saturated fraction) it travels at most V_MAX_EXTEND T, and
    # 10 ... 90 % of 300 mm takes at least 0.24 m / 0.4578 m/s = 0.524 s
    assert m["saturation_time_s"] > 0.0
    total = m["saturation_time_s"] / m["saturation_fraction"]
    assert 0.0 < m["final_position"] - 0.1 <= 1.01 * V_MAX_EXTEND * total
    if m["rise_time_s"] is not None:  # null when the run ends before 90 % (the workflow's horizon)
        assert m["rise_time_s"] >= 0.8 * 0.3 / V_MAX_EXTEND


def test_near_zero_dead_volume(tmp_path, capsys):
    # no dead volume on A (the line still holds 39 cm^3), a drop on B
    rc, err, res, report = run_case(tmp_path, {"cylinder.dead_volume_a": 0, "cylinder.dead_volume_b": "1e-6 l"},
                                    capsys)
    assert rc == 0, err
    m = _metrics(res)
    assert not m["solver_failed"] and not m["cavitation"]
    assert abs(m["final_position"] - 0.255) < 2.5e-3  # moved to the 5 mm step target (within half of it)


def test_grid_points_next_to_the_stroke_ends(tmp_path, capsys):
    # 10 um off each end (exactly at an end is a config error: test_hardening_input.py)
    rc, err, res, report = run_case(tmp_path, {"operating_grid.positions": ["0.01 mm", "499.99 mm"]}, capsys)
    assert rc == 0, err
    assert len(res["operating_points"]) == 2
    # the +5 mm step from 499.99 mm runs into the extended end: flagged at that point only
    assert _metrics(res, 1)["end_stop_contact"] is True
    assert _metrics(res, 0)["end_stop_contact"] is False
    _warning(res, report, "End-stop contact with PID: the piston reached an end stop in 1 of 2 nonlinear verification runs (points 1)")


def test_extreme_stiffness_tiny_volumes(tmp_path, capsys):
    # 1 mm^3 dead volumes and no lines: a hydraulic resonance in the kHz range at the ends
    changes = {"cylinder.dead_volume_a": "1e-6 l", "cylinder.dead_volume_b": "1e-6 l", "lines.a.length": 0,
               "lines.b.length": 0}
    rc, err, res, report = run_case(tmp_path, changes, capsys)
    assert rc == 0, err
    w = _warning(res, report, "config: design.sample_time: 1 ms samples the hydraulic resonance (up to ")
    f_h_max = float(w.split("(up to ")[1].split(" Hz")[0])
    assert f_h_max > 1000.0
    m = _metrics(res)
    assert not m["solver_failed"]
    assert abs(m["final_position"] - 0.255) < 2.5e-3  # moved to the 5 mm step target (within half of it)


def test_solver_failure_is_flagged(tmp_path, monkeypatch, capsys):
    # the step limit is the simulator's guard against a hang; force it low for every run of the workflow
    import servo_design.sim.closed_loop as sim
    monkeypatch.setattr(sim, "simulate", functools.partial(sim.simulate, max_steps=30))
    rc, err, res, report = run_case(tmp_path, {}, capsys)
    assert rc == 0, err
    m = _metrics(res)
    assert m["solver_failed"] is True
    _warning(res, report, "Solver failure with PID: the simulation failed and was truncated in 1 of 1 nonlinear verification runs")
    assert res["operating_points"][0]["designs"]["pid"]["nonlinear"]["solver_failed"] is True


def test_stiff_plant_direct_simulation_is_finite_or_flagged(tmp_path):
    # the simulator itself on the stiffest plant, from the retracted end (1 mm^3 + 1 mm x A_A of oil)
    from servo_design.config import load_config
    from servo_design.controller import DiscreteController
    from servo_design.sim.closed_loop import StepScenario, simulate
    cfg = load_config(write_config(tmp_path, {"cylinder.dead_volume_a": "1e-6 l", "cylinder.dead_volume_b": "1e-6 l",
                                              "lines.a.length": 0, "lines.b.length": 0}))
    plant = cfg.build_plant()
    kp = 30.0
    ctrl = DiscreteController("P", 1e-3, ("r", "x_p"), np.zeros((0, 0)), np.zeros((0, 2)), np.zeros((1, 0)),
                              np.array([[kp, -kp]]))
    for max_steps in (2_000_000, 200):
        r = simulate(plant, ctrl, StepScenario(size=0.005, duration=0.1, start=0.001), max_steps=max_steps)
        assert np.all(np.isfinite(r.x)) and np.all(np.isfinite(r.u))
        if r.solver_failed:
            assert any(w.startswith("solver failed at t = ") for w in r.warnings)
            assert r.t[-1] < 0.1
        else:
            assert r.t[-1] == pytest.approx(0.1)
    assert r.solver_failed  # 200 steps cannot cover 100 samples of a kHz resonance
