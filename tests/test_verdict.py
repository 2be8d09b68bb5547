"""The verdict of the nonlinear runs and its assembly (servo_design.verdict), on synthetic traces.

References are independent of the code under test: closed forms of first-order and
oscillating responses (settling time tau ln 50 of an exponential, recovery time tau ln 10 of
a decaying deviation, a sine's amplitude and frequency), written out in each test.
All tests but the last are cheap (< 0.1 s each): no simulation; the last runs one small config.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from servo_design import verdict as vd
from servo_design.design.specs import DesignSpecs
from servo_design.results import DesignEntry, MidpointRun, PointEntry, VerificationRun
from servo_design.sim.result import step_metrics

DT = 1e-3
SPECS = DesignSpecs(measured=("x_p",), phase_margin=60.0, gain_margin=6.0, overshoot=0.05, settling_time=0.3)


def _metrics(t, y, r, step=None, load=False, force=None, floor=0.0):
    """Metrics as the verification computes them: the simulator's step metrics plus the trace checks."""
    m = {"overshoot_pct": float("nan"), "settling_time_s": float("nan")}
    if step is not None:
        m.update(step_metrics(t, y, *step))
    m["steady_state_error"] = float(r[-1] - y[-1])
    m.update(vd.trace_checks(t, y, r, force, step_size=None if step is None else step[2] - step[1],
                             load_step=load, floor=floor))
    return m


def test_a_trace_that_has_not_settled_fails_settling_by_name():
    # first order with tau = 0.3 s: the 2 % band is reached at tau ln 50 = 1.17 s, after the 0.9 s run
    t = np.arange(0.0, 0.9 + DT / 2, DT)
    size = 5e-3
    y = size * (1.0 - np.exp(-t / 0.3))
    r = np.full_like(t, size)
    m = _metrics(t, y, r, step=(0.0, 0.0, size))
    assert math.isnan(m["settling_time_s"])
    texts = [f.text for f in vd.run_failures(m, {"type": "step", "size": size}, "step +5.0 mm", SPECS, 0.9)]
    assert "nonlinear step +5.0 mm: did not settle within 0.9 s (spec 0.3 s)" in texts
    assert all(f.category == "nonlinear" for f in vd.run_failures(m, {"type": "step", "size": size}, "s", SPECS))
    # the same trace run long enough settles at tau ln 50 (closed form), and that time is judged
    t2 = np.arange(0.0, 3.0 + DT / 2, DT)
    y2 = size * (1.0 - np.exp(-t2 / 0.3))
    m2 = _metrics(t2, y2, np.full_like(t2, size), step=(0.0, 0.0, size))
    assert m2["settling_time_s"] == pytest.approx(0.3 * math.log(50.0), abs=2 * DT)
    texts2 = [f.text for f in vd.run_failures(m2, {"type": "step", "size": size}, "step", SPECS, 3.0)]
    assert any("settling time 1.17" in x and "> 0.300 s" in x for x in texts2), texts2


def test_display_never_rounds_a_failure_into_a_pass():
    m = {"overshoot_pct": 0.0, "settling_time_s": 0.3041, "steady_state_error": 0.0, "diverged": False}
    texts = [f.text for f in vd.run_failures(m, {"type": "step", "size": 0.005}, "step", SPECS, 0.9)]
    assert texts == ["nonlinear step: settling time 0.304 s > 0.300 s"]
    m["settling_time_s"] = 0.3000004
    texts = [f.text for f in vd.run_failures(m, {"type": "step", "size": 0.005}, "step", SPECS, 0.9)]
    assert texts == ["nonlinear step: settling time 0.3000004 s > 0.3000000 s"]
    m["settling_time_s"] = 0.3                      # exactly the spec: met (no tolerance either way)
    assert vd.run_failures(m, {"type": "step", "size": 0.005}, "step", SPECS, 0.9) == []


def test_a_limit_cycle_is_detected_by_name_with_its_amplitude_and_frequency():
    # an independent sine that does not decay, around a settled step: +-0.4 mm at 12 Hz
    t = np.arange(0.0, 0.9 + DT / 2, DT)
    size, amp, f = 5e-3, 0.4e-3, 12.0
    r = np.full_like(t, size)
    y = size + amp * np.sin(2 * np.pi * f * t)
    m = _metrics(t, y, r, step=(0.0, 0.0, size))
    assert m["limit_cycle"] and not m["diverged"]
    assert m["tail_amplitude"] == pytest.approx(amp, rel=0.01)
    assert m["oscillation_hz"] == pytest.approx(f, rel=0.1)
    texts = [x.text for x in vd.run_failures(m, {"type": "step", "size": size}, "step +5.0 mm", SPECS, 0.9,
                                             unit=("mm", 1e3))]
    assert any(x.startswith("nonlinear step +5.0 mm: limit cycle ±0.4 mm at 1") for x in texts), texts


def test_a_decaying_oscillation_is_no_limit_cycle_and_a_growing_one_diverges():
    t = np.arange(0.0, 0.9 + DT / 2, DT)
    size, amp, f = 5e-3, 1e-3, 12.0
    r = np.full_like(t, size)
    # decay rate 3 1/s: over the tail's halves (0.15 s apart) the envelope falls to exp(-0.45) = 0.64 < 0.9
    y = size + amp * np.exp(-3.0 * t) * np.sin(2 * np.pi * f * t)
    m = _metrics(t, y, r, step=(0.0, 0.0, size))
    assert not m["limit_cycle"] and not m["diverged"]
    assert m["envelope_ratio"] == pytest.approx(math.exp(-3.0 * 0.15), rel=0.1)
    # growth 3 1/s: exp(+0.45) = 1.57 >= 1.5 -> diverges, named
    y = size + 1e-4 * np.exp(3.0 * t) * np.sin(2 * np.pi * f * t)
    m = _metrics(t, y, r, step=(0.0, 0.0, size))
    assert m["diverged"]
    texts = [x.text for x in vd.run_failures(m, {"type": "step", "size": size}, "step", SPECS, 0.9)]
    assert any("diverges" in x for x in texts)
    # a monotonic runaway from the reference diverges too; a non-finite trace as well
    y = size + 1e-3 * t ** 2
    assert _metrics(t, y, r, step=(0.0, 0.0, size))["diverged"]
    y = np.where(t > 0.5, np.nan, size)
    assert vd.trace_checks(t, y, r)["diverged"]


def test_oscillations_within_the_band_or_the_sensor_noise_count_for_nothing():
    t = np.arange(0.0, 0.9 + DT / 2, DT)
    size = 5e-3
    r = np.full_like(t, size)
    y = size + 0.5 * 0.02 * size * np.sin(2 * np.pi * 12.0 * t)     # half the 2 % band
    m = _metrics(t, y, r, step=(0.0, 0.0, size))
    assert not m["limit_cycle"] and not m["diverged"]
    # a hold whose jitter stays below 3 sensor noise std: not significant
    rng = np.random.default_rng(0)
    y = size + 1e-6 * rng.standard_normal(t.size)
    m = vd.trace_checks(t, y, r, floor=3 * 1e-6 * 2)
    assert not m["limit_cycle"] and not m["diverged"]


def test_moving_references_get_no_envelope_verdict():
    # a sine reference tracked with a lag has a periodic error: not a limit cycle
    t = np.arange(0.0, 1.0 + DT / 2, DT)
    r = 5e-3 * np.sin(2 * np.pi * 2.0 * t)
    y = 5e-3 * np.sin(2 * np.pi * 2.0 * (t - 0.01))
    m = vd.trace_checks(t, y, r, step_size=5e-3)
    assert not m["quiet_tail"] and not m["limit_cycle"] and not m["diverged"]


#: A load step at T0 whose deviation decays as P exp(-(t - T0)/TAU): within a band b of P after TAU ln(1/b).
T0, P, TAU = 0.1, 2e-4, 0.08


def _decaying_load_step():
    t = np.arange(0.0, 1.0 + DT / 2, DT)
    force = np.where(t >= T0, 5e3, 0.0)
    y = np.where(t >= T0, P * np.exp(-(t - T0) / TAU), 0.0)
    return t, y, np.zeros_like(t), force


def test_load_step_recovery_against_the_closed_form():
    # within 10 % of P after tau ln 10
    t, y, r, force = _decaying_load_step()
    t0, tau = T0, TAU
    m = _metrics(t, y, r, load=True, force=force)
    assert m["load_peak_deviation"] == pytest.approx(P, rel=1e-9)
    assert m["load_recovery_time_s"] == pytest.approx(tau * math.log(10.0), abs=2 * DT)
    specs = DesignSpecs(measured=("x_p",), settling_time=0.3, load_step_deviation=1.5e-4, load_step_recovery=0.15)
    texts = [x.text for x in vd.run_failures(m, {"type": "load_step", "force": 5e3}, "load step +5.0 kN", specs,
                                             0.9, unit=("mm", 1e3))]
    assert texts == ["nonlinear load step +5.0 kN: peak deviation 0.200 mm > 0.150 mm",
                     "nonlinear load step +5.0 kN: recovery time 0.185 s > 0.150 s (band 10 % of the peak "
                     "deviation)"]
    # an offset that stays (no integral action): it does not recover, judged by name against settling_time
    y = np.where(t >= t0, P * (0.5 + 0.5 * np.exp(-(t - t0) / tau)), 0.0)
    m = _metrics(t, y, r, load=True, force=force)
    assert math.isnan(m["load_recovery_time_s"])
    texts = [x.text for x in vd.run_failures(m, {"type": "load_step", "force": 5e3}, "load step", SPECS, 0.9)]
    assert any("did not recover within 0.9 s (spec 0.3 s" in x for x in texts)


def test_load_step_recovery_band_is_a_spec():
    t, y, r, force = _decaying_load_step()
    for band in (0.05, 0.1, 0.25):
        m = vd.trace_checks(t, y, r, force, load_step=True, recovery_band=band)
        assert m["load_recovery_time_s"] == pytest.approx(TAU * math.log(1.0 / band), abs=2 * DT)
    # 25 %: recovered after tau ln 4 = 0.111 s, inside a 0.15 s spec the 10 % band (0.184 s) fails
    wide = DesignSpecs(measured=("x_p",), load_step_recovery=0.15, load_step_recovery_band=0.25)
    m = vd.trace_checks(t, y, r, force, load_step=True, recovery_band=wide.load_step_recovery_band)
    assert vd.run_failures(m, {"type": "load_step", "force": 5e3}, "load step", wide, 0.9) == []
    narrow = DesignSpecs(measured=("x_p",), load_step_recovery=0.15)
    assert narrow.load_step_recovery_band == 0.1
    m = vd.trace_checks(t, y, r, force, load_step=True, recovery_band=narrow.load_step_recovery_band)
    texts = [x.text for x in vd.run_failures(m, {"type": "load_step", "force": 5e3}, "load step", narrow, 0.9)]
    assert texts == ["nonlinear load step: recovery time 0.185 s > 0.150 s (band 10 % of the peak deviation)"]
    for bad in (0.0, 1.0, -0.1, True):
        with pytest.raises(ValueError, match="load_step_recovery_band"):
            DesignSpecs(measured=("x_p",), load_step_recovery_band=bad)


def test_flags_fail_by_name():
    m = {"end_stop_contact": True, "cavitation": True, "p_A_min": -0.99e5, "p_B_min": 1e5, "solver_failed": True}
    texts = " | ".join(x.text for x in vd.run_failures(m, {"type": "ramp"}, "ramp", SPECS))
    for word in ("end stop", "cavitation (lowest chamber pressure -0.99 bar gauge)", "solver"):
        assert word in texts
    # an end_stop scenario runs into the stop on purpose
    assert vd.run_failures({"end_stop_contact": True}, {"type": "end_stop"}, "end stop", SPECS) == []


def test_required_horizon():
    assert vd.required_horizon(SPECS, 0.12, None, 5.0) == pytest.approx(0.9)        # 3 x the 0.3 s spec
    assert vd.required_horizon(SPECS, 0.5, None, 5.0) == pytest.approx(1.5)         # 3 x the linear 0.5 s
    assert vd.required_horizon(SPECS, 0.1, 2.0, 5.0) == pytest.approx(2.0)          # its own duration
    assert vd.required_horizon(SPECS, 4.0, None, 5.0) == pytest.approx(5.0)         # the cap
    assert vd.required_horizon(SPECS, None, None, 5.0) == pytest.approx(5.0)        # not settling: the cap


def test_neighbours_of_refined_points():
    assert vd.neighbours((1, 0), (3, 1)) == [(0, 0), (1, 0)]
    assert vd.neighbours((2, 0), (3, 1)) == [(1, 0)]
    assert vd.neighbours((1, 3), (5, 3)) == [(0, 1), (0, 2), (1, 1), (1, 2)]


def _entry(failed=()):
    return DesignEntry("pid", {}, 10.0, 65.0, 3.0, 4.0, {"rise_time_s": 0.05, "overshoot_pct": 1.0,
                                                          "settling_time_s": 0.1}, not failed, list(failed))


def _point(i, n_loads=1):
    p = PointEntry(i, (i, 0), 0.1 * (i + 1), 0.0, 0.0, 0.0, 0.0, 0.0, 40.0, 0.01, np.zeros(0), {})
    p.designs["pid"] = _entry()
    return p


def test_a_midpoint_failure_marks_both_neighbours_as_schedule():
    points = [_point(i) for i in range(3)]
    fail = vd.Failure("schedule", "schedule: nonlinear at x_p = 150.0 mm, p_L = 0.0 bar, step: limit cycle").as_dict()
    mids = [MidpointRun((1, 0), [0, 1], 0.15, 0.0, 0.0, "pid", "step", "step", {}, [fail]),
            MidpointRun((3, 0), [1, 2], 0.25, 0.0, 0.0, "pid", "step", "step", {}, [])]
    runs = [VerificationRun(i, "pid", "step", "step", {}) for i in range(3)]
    vd.assemble(points, ["pid"], runs, mids, {}, (3, 1), lambda ab: str(ab))
    cats = [[f["category"] for f in p.designs["pid"].failures] for p in points]
    assert cats == [["schedule"], ["schedule"], []]
    assert [p.designs["pid"].meets_specs for p in points] == [False, False, True]
    assert points[0].designs["pid"].failed_specs == [fail["text"]]


def test_one_verdict_over_every_category():
    points = [_point(i) for i in range(2)]
    points[0].designs["pid"] = _entry(["sampled at 0.001 s: phase margin |PM| 59.960 deg < 60.000 deg (PM +59.960 "
                                       "deg at 3 Hz)"])
    nl = vd.Failure("nonlinear", "nonlinear step: overshoot 7.0 % > 5.0 %", 1.4).as_dict()
    runs = [VerificationRun(0, "pid", "step", "step", {}), VerificationRun(1, "pid", "step", "step", {}, failures=[nl])]
    # a failure at the midpoint (1, 0) counts against both neighbours; one at the grid point (2, 0) of the
    # refined grid does not count (the schedule is that point's own design there, judged by its own items)
    between = {"pid": {"points": [{"refined_index": [1, 0], "failures": ["scheduled pid: closed loop unstable"]},
                                  {"refined_index": [2, 0], "failures": ["scheduled pid: bandwidth 1 Hz < 2 Hz"]}]}}
    rob = {(0, "pid"): [vd.Failure("robustness", "robustness: PM 41 deg at E' x 0.7")]}
    vd.assemble(points, ["pid"], runs, [], between, (2, 1), lambda ab: "x_p = 200.0 mm", extra=rob)
    d0, d1 = points[0].designs["pid"], points[1].designs["pid"]
    assert [f["category"] for f in d0.failures] == ["sampled", "robustness", "schedule"]
    assert [f["category"] for f in d1.failures] == ["nonlinear", "schedule"]
    assert not any("bandwidth 1 Hz" in t for t in d0.failed_specs + d1.failed_specs)
    assert d1.failed_specs[1] == "schedule: linear at x_p = 200.0 mm: scheduled pid: closed loop unstable"
    assert d1.scenarios == [{"scenario": "step", "label": "step", "met": False, "failures": [nl["text"]]}]
    assert not d0.meets_specs and not d1.meets_specs
    counts = vd.category_counts([(0, d0), (1, d1)])
    assert counts["nonlinear"] == {"count": 1, "worst_index": 1, "worst": nl["text"]}
    assert counts["linear"]["count"] == 0 and counts["robustness"]["worst_index"] == 0
    # assembling twice gives the same verdict (the texts are re-judged, not doubled)
    vd.assemble(points, ["pid"], runs, [], between, (2, 1), lambda ab: "x_p = 200.0 mm", extra=rob)
    assert len(points[1].designs["pid"].failures) == 2


def test_the_run_judges_load_steps_with_the_configured_band(tmp_path):
    # time budget ~10 s: one grid point, one PID, one 2 kN load step on the small hardening config.
    # The recovery time in the run's metrics equals the one recomputed here from its own trace with
    # the configured 25 % band (the last sample outside 25 % of the peak deviation after the step).
    from servo_design import compute
    from servo_design.config import parse_config
    from test_hardening_base import mutated
    cfg = parse_config(mutated({"design.specs.load_step_recovery_band": "25 %",
                                "verification.scenarios": [{"type": "load_step", "force": "2 kN", "time": "0.05 s",
                                                            "duration": "0.4 s"}]}))
    assert cfg.design_specs().load_step_recovery_band == 0.25
    run = compute(cfg)
    (tr,) = [t for d in run.details for t in d.traces]
    t, y = np.asarray(tr.t), np.asarray(tr.y if tr.y is not None else tr.x_p)
    k = int(np.searchsorted(t, 0.05))          # first sample at or after the step
    dev = np.abs(y[k:] - y[k - 1])
    outside = np.flatnonzero(dev > 0.25 * dev.max())
    assert 0 < outside[-1] < dev.size - 1      # it leaves the band and comes back before the end
    assert tr.metrics["load_recovery_time_s"] == t[k + outside[-1] + 1] - t[k]


def test_refined_label_is_the_point_label():
    """A refined-grid point is labelled once (points.refined_label), for the linear and the nonlinear
    schedule texts alike: the grid points' label of its operating point, without the index."""
    from types import SimpleNamespace
    from servo_design.points import refined_label
    ops = SimpleNamespace(**{k: np.array([[0.15, 0.2]]) if k == "x_p" else np.array([[-12.5e5, 3e5]])
                             for k in ("x_p", "p_L", "p_A", "p_B", "x_v", "F_ext")})
    fine = SimpleNamespace(ops=ops)
    assert refined_label(fine, (0, 0)) == "x_p = 150.0 mm, p_L = -12.5 bar"
    assert refined_label(fine, (0, 1), SimpleNamespace(is_motor=True)) == "p_L = 3.0 bar"
    assert refined_label(None, (1, 2)) == "refined point (1, 2)"
