"""Nonlinear closed-loop simulator: acceptance tests against independent references."""
from __future__ import annotations

import math

import control as ct
import numpy as np
import pytest

from servo_design.components import Cylinder, Friction, Supply, Valve
from servo_design.controller import DiscreteController
from servo_design.plant import HydraulicServoPlant
from servo_design.sim.closed_loop import (EndStopScenario, LoadStepScenario, Scenario, Sensor, StepScenario,
                                   compare_linear, rest_state, simulate)


def p_controller(kp: float, ts: float = 1e-3, u_offset: float = 0.0, u_limit: float = 1.0):
    """Hand-built P position controller u = u_offset + Kp (r - x_p)."""
    return DiscreteController("P", ts, ("r", "x_p"), np.zeros((0, 0)), np.zeros((0, 2)), np.zeros((1, 0)),
                              np.array([[kp, -kp]]), u_offset=u_offset, u_limit=u_limit)


def open_loop(u: float, ts: float = 1e-3):
    """Constant valve command (no feedback)."""
    return DiscreteController("open", ts, ("r",), np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)),
                              np.array([[0.0]]), u_offset=u)


NO_FRICTION = Friction(viscous=0.0, coulomb=0.0, static=0.0)


# --- steady flow balance of a differential cylinder (closed form) ------------------------------
@pytest.mark.parametrize("direction", ["extend", "retract"])
def test_open_valve_steady_flow_balance(direction):
    """Open loop, constant u_v: steady v, p_A, p_B match the flow balance within 0.5 %.

    Catalogue valve law per land Q = Q_N x_v sqrt(dp / dp_N). No friction, leakage or load.
    Extending (x_v > 0): Q_A = A_A v enters through P-A, Q_B = -A_B v leaves through B-T, so
    sqrt(p_B - p_T) = alpha sqrt(p_s - p_A); force balance A_A p_A = A_B p_B gives p_A = alpha p_B;
    hence p_B (1 + alpha^3) = p_T + alpha^2 p_s and v = Q_N x_v sqrt((p_s - p_A)/dp_N) / A_A.
    Retracting: p_s - p_B = alpha^2 (p_A - p_T), p_B (1 + alpha^3) = p_s + alpha^2 p_T,
    v = -Q_N |x_v| sqrt((p_A - p_T)/dp_N) / A_A.
    """
    D, d = 0.063, 0.036
    q_n, dp_n = 40.0 / 60000.0, 3.5e6
    p_s, p_t = 21e6, 1e5
    plant = HydraulicServoPlant(friction=NO_FRICTION, cylinder=Cylinder(bore=D, rod=d),
                                valve=Valve(rated_flow=q_n, rated_pressure_drop=dp_n),
                                supply=Supply(pressure=p_s, tank_pressure=p_t))
    a_a, a_b = math.pi * D ** 2 / 4, math.pi * (D ** 2 - d ** 2) / 4
    al = a_b / a_a
    x_v = 0.3
    if direction == "extend":
        p_b = (p_t + al ** 2 * p_s) / (1 + al ** 3)
        p_a = al * p_b
        v = q_n * x_v * math.sqrt((p_s - p_a) / dp_n) / a_a
        u, start = x_v, 0.05
    else:
        p_b = (p_s + al ** 2 * p_t) / (1 + al ** 3)
        p_a = al * p_b
        v = -q_n * x_v * math.sqrt((p_a - p_t) / dp_n) / a_a
        u, start = -x_v, 0.45
    res = simulate(plant, open_loop(u), Scenario(duration=0.8, start=start), rtol=1e-6)
    assert not res.solver_failed
    got = res.x[-1]
    assert got[1] == pytest.approx(v, rel=5e-3)
    assert got[2] == pytest.approx(p_a, rel=5e-3)
    assert got[3] == pytest.approx(p_b, rel=5e-3)
    # still inside the stroke: the balance, not an end stop, set the velocity
    assert 0.0 < got[0] < plant.cylinder.stroke


# --- small step: nonlinear vs linear sampled-data closed loop ---------------------------------
@pytest.mark.parametrize("cyl, step, direction", [("differential", 1e-5, "extend"),
                                                   ("differential", 1e-5, "retract"),
                                                   ("symmetric", 1e-4, "extend")])
def test_small_step_matches_linear_closed_loop(cyl, step, direction):
    """A small step agrees with the linearized, ZOH-discretized closed loop within 2 % of the step.

    Linear model: plant.jacobians at the trimmed rest state (no Coulomb/static friction, so the
    friction slope is the viscous coefficient alone), discretized and closed with python-control.
    "Small" for a critical-centre valve on a differential cylinder means a spool excursion within
    the opening-smoothing width (1e-3): the rest pressures are asymmetric, so the real flow gain
    differs extending and retracting and the linearization at centre holds only inside the
    smoothing (measured: 3 % at 0.1 mm, 10 % at 1 mm). A symmetric cylinder has no such kink.
    """
    plant = HydraulicServoPlant(friction=Friction(viscous=2000.0, coulomb=0.0, static=0.0),
                                cylinder=Cylinder(type=cyl))
    kp, ts, x_start, dur = 30.0, 1e-3, 0.25, 0.3
    signed = step if direction == "extend" else -step
    x0, u0, conv = rest_state(plant, x_start)
    assert conv
    A, B = plant.jacobians(x0, np.array([u0, 0.0]))
    G = ct.c2d(ct.ss(A, B[:, :1], np.eye(6)[:1], 0.0), ts, method="zoh")
    k = np.arange(int(round(dur / ts)) + 1)
    lin = ct.forced_response(ct.feedback(kp * G, 1), T=k * ts, U=np.full(k.size, signed))
    scen = StepScenario(duration=dur, start=x_start, size=step, direction=direction, t_step=0.0)
    res = simulate(plant, p_controller(kp, ts, u_offset=u0), scen, x0=x0, rtol=1e-6)
    cmp = compare_linear(res, lin.time, x_start + lin.outputs)
    assert np.max((res.x[:, 0] - x_start) / signed) > 0.8      # the step happened
    assert cmp["max_rel_step"] < 0.02
    # the comparison is sensitive: a 10 % different gain in the linear model breaks it
    lin_bad = ct.forced_response(ct.feedback(0.9 * kp * G, 1), T=k * ts, U=np.full(k.size, signed))
    assert compare_linear(res, lin_bad.time, x_start + lin_bad.outputs)["max_rel_step"] > 0.02


# --- runs that should be flagged --------------------------------------------------------------
def _finite(res):
    return all(np.all(np.isfinite(a)) for a in (res.x, res.u, res.u_cmd, res.Q_A, res.Q_B, res.p_L))


def test_end_stop_run_is_flagged():
    plant = HydraulicServoPlant()
    res = simulate(plant, p_controller(30.0), EndStopScenario(start=0.45, overtravel=0.02, duration=0.5))
    m = res.metrics()
    assert _finite(res) and not m["solver_failed"]
    assert m["end_stop_contact"]
    # it rests against the stop: just beyond the stroke by the contact penetration (< 1 mm)
    assert 0.0 < res.x[-1, 0] - plant.cylinder.stroke < 1e-3
    assert any("end stop" in w for w in res.warnings)


def test_mostly_saturated_run_is_flagged():
    plant = HydraulicServoPlant()
    res = simulate(plant, p_controller(30.0), StepScenario(size=0.2, start=0.1, duration=0.5))
    m = res.metrics()
    assert _finite(res) and not m["solver_failed"]
    assert m["saturation_fraction"] > 0.5
    assert m["saturation_time_s"] == pytest.approx(m["saturation_fraction"] * 0.5)
    # independent count: samples with |u_cmd| > 1, each held for one sample time
    assert m["saturation_time_s"] == pytest.approx(np.sum(np.abs(res.u_cmd[:-1]) > 1.0) * 1e-3)
    assert np.all(np.abs(res.u) <= 1.0)
    assert any("saturated" in w for w in res.warnings)


def test_run_towards_cavitation_is_flagged():
    """A pulling load beyond what the cylinder can hold drives p_A below vapour pressure."""
    plant = HydraulicServoPlant()
    res = simulate(plant, p_controller(30.0), LoadStepScenario(force_step=-60e3, t_step=0.05, duration=0.3))
    m = res.metrics()
    assert _finite(res) and not m["solver_failed"]
    assert m["cavitation"]
    assert m["p_A_min"] + 101325.0 < plant.fluid.vapour_pressure
    # before the load step the pressures were fine: the flag comes from the load
    assert np.all(res.x[res.t < 0.05, 2] + 101325.0 > plant.fluid.vapour_pressure)


def test_step_limit_stops_with_flag_and_finite_values():
    plant = HydraulicServoPlant()
    res = simulate(plant, p_controller(30.0), StepScenario(size=0.01, duration=0.2), max_steps=50)
    assert res.solver_failed and res.metrics()["solver_failed"]
    assert _finite(res)
    assert res.t[-1] < 0.2
    assert any("solver failed" in w for w in res.warnings)


# --- determinism, sensor ----------------------------------------------------------------------
def test_seeded_noise_runs_are_identical():
    plant = HydraulicServoPlant()
    sensor = Sensor(noise_std={"x_p": 2e-5}, quantization={"x_p": 1e-6})
    scen = StepScenario(size=0.005, duration=0.1)
    a = simulate(plant, p_controller(30.0), scen, sensor=sensor, seed=7)
    b = simulate(plant, p_controller(30.0), scen, sensor=sensor, seed=7)
    c = simulate(plant, p_controller(30.0), scen, sensor=sensor, seed=8)
    assert np.array_equal(a.x, b.x) and np.array_equal(a.u_cmd, b.u_cmd)
    assert not np.array_equal(a.u_cmd, c.u_cmd)      # the noise does reach the loop


def test_sensor_gain_and_quantization_reach_the_controller():
    """With measured x_p = q round(g x_p / q), the P command is u = Kp (r - measured)."""
    plant = HydraulicServoPlant()
    g, q, kp = 0.98, 1e-4, 30.0
    res = simulate(plant, p_controller(kp), StepScenario(size=0.005, duration=0.05),
                   sensor=Sensor(gain={"x_p": g}, quantization={"x_p": q}))
    meas = q * np.round(g * res.x[:, 0] / q)
    np.testing.assert_allclose(res.u_cmd, kp * (res.r - meas), rtol=0, atol=1e-12)


# --- integrator against SciPy references --------------------------------------------------------
@pytest.mark.parametrize("method", ["bdf", "lsoda"])
def test_rosenbrock_agrees_with_scipy(method):
    plant = HydraulicServoPlant()
    scen = StepScenario(size=0.005, duration=0.05)
    ref = simulate(plant, p_controller(30.0), scen, method=method, rtol=1e-8)
    ours = simulate(plant, p_controller(30.0), scen)
    assert not ref.solver_failed and not ours.solver_failed
    assert np.max(np.abs(ours.x[:, 0] - ref.x[:, 0])) < 0.01 * 0.005
    assert np.max(np.abs(ours.x[:, 2:4] - ref.x[:, 2:4])) < 0.01 * plant.supply.pressure


def test_rest_state_is_at_rest_under_load():
    plant = HydraulicServoPlant()
    f = 8000.0
    x0, u0, conv = rest_state(plant, 0.2, f)
    assert conv
    d = plant.rhs(x0, np.array([u0, f]))
    a_a, a_b = plant.areas
    assert abs(d[1]) < 1e-9 and abs(d[2]) < 1e-3 and abs(d[3]) < 1e-3
    assert a_a * x0[2] - a_b * x0[3] == pytest.approx(f, rel=1e-9)    # force balance


def test_holding_at_rest_stays_at_rest():
    """Starting from the trim with its command held, nothing moves (trim and integrator consistent)."""
    plant = HydraulicServoPlant()
    x0, u0, _ = rest_state(plant, 0.3)
    res = simulate(plant, open_loop(u0), Scenario(duration=0.2, start=0.3), x0=x0)
    assert np.max(np.abs(res.x[:, 0] - 0.3)) < 1e-9
    assert np.max(np.abs(res.x[:, 2:4] - x0[2:4])) < 1.0


def test_linear_prediction_matches_python_control_and_nonlinear():
    """linear_prediction (expm ZOH, own loop) equals python-control's c2d + feedback with the
    friction slope replaced by the viscous one; without Coulomb friction a small nonlinear step
    agrees with it within 2 % of the step. (With the default Coulomb friction a 10 um step
    sticks: 24 % deviation, physics no linear model holds.)"""
    from servo_design.sim.closed_loop import linear_prediction
    plant = HydraulicServoPlant()          # default friction: Coulomb + Stribeck, smoothed
    kp, ts, x_start, step = 30.0, 1e-3, 0.25, 1e-5
    x0, u0, _ = rest_state(plant, x_start)
    scen = StepScenario(duration=0.3, start=x_start, size=step)
    ctrl = p_controller(kp, ts, u_offset=u0)
    t, X, U = linear_prediction(plant, ctrl, scen)
    A, B = plant.jacobians(x0, np.array([u0, 0.0]))
    fr = plant.friction
    m = plant.moving_mass + plant.fluid.density * sum(plant.flows(x0)[v] for v in ("V_A", "V_B"))
    A[1, 1] = -fr.viscous / m          # no end-stop term inside the stroke
    G = ct.c2d(ct.ss(A, B[:, :1], np.eye(6)[:1], 0.0), ts, method="zoh")
    lin = ct.forced_response(ct.feedback(kp * G, 1), T=t, U=np.full(t.size, step))
    np.testing.assert_allclose(X[:, 0] - x_start, lin.outputs, rtol=1e-6, atol=1e-6 * step)
    smooth = HydraulicServoPlant(friction=Friction(viscous=2000.0, coulomb=0.0, static=0.0))
    x0s, u0s, _ = rest_state(smooth, x_start)
    ctrl_s = p_controller(kp, ts, u_offset=u0s)
    t, X, U = linear_prediction(smooth, ctrl_s, scen)
    res = simulate(smooth, ctrl_s, scen, x0=x0s, rtol=1e-6)
    assert compare_linear(res, t, X[:, 0])["max_rel_step"] < 0.02
    np.testing.assert_allclose(U, u0s + kp * (res.r - X[:, 0]))
