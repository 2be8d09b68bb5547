"""Hydraulic behaviour of the grid designs on the industrial example.

References are independent of the design code: python-control's step response and
``step_info``, the closed form K_v < 2 zeta_h omega_h of an x_p-only loop, scipy's DARE,
and finite differences of the scheduled controller's output.
"""
import dataclasses
from pathlib import Path

import control as ct
import numpy as np
import pytest

from servo_design import analysis as an
from servo_design.config import load_config
from servo_design.design.schedule import design_grid, schedule
from servo_design.linearization import linearize_grid

CONFIG = Path(__file__).resolve().parents[1] / "configs" / "industrial-63-36.yaml"


@pytest.fixture(scope="module")
def setup():
    cfg = load_config(CONFIG)
    plant = cfg.build_plant()
    # a 3 x 2 corner-and-middle grid keeps the test quick
    lin = linearize_grid(plant, [0.05, 0.25, 0.45], load_pressures=[-5e6, 1e7], outputs=("x_p",))
    # without the computation delay: these tests are about the PID rule on the integrating plant
    # (the delay's own effect on the margins is tested against its closed form in test_robust_delay)
    import dataclasses
    return cfg, plant, lin, dataclasses.replace(cfg.design_specs(), computation_delay=0)


def _rows(signals, alpha):
    """Output rows (SI) of the named signals of the state [x_p, v_p, p_A, p_B, x_v, v_v]."""
    names = ("x_p", "v_p", "p_A", "p_B", "x_v", "v_v")
    out = []
    for s in signals:
        r = np.zeros(6)
        if s == "p_L":
            r[2], r[3] = 1.0, -alpha
        else:
            r[names.index(s)] = 1.0
        out.append(r)
    return np.array(out)


def _closed_loop_step(lin, mg, i, j, plant):
    """python-control step of r -> x_p with the grid design's continuous controller."""
    sc = np.asarray(lin.scaling.x, float)
    A = lin.A[i, j] * sc[None, :] / sc[:, None]
    B = lin.B[i, j][:, :1] / sc[:, None]
    C = _rows(mg.inputs[1:], plant.area_ratio) * sc[None, :]
    P = ct.ss(A, B, C, np.zeros((C.shape[0], 1)))
    K = ct.ss(mg.A[i, j], mg.B[i, j], mg.C[i, j], mg.D[i, j])
    Acl, Bcl, Ccl, Dcl = an.closed_loop(P, K, 1)
    cl = ct.ss(Acl, Bcl[:, :1], Ccl[:1], Dcl[:1, :1])
    resp = ct.step_response(cl, T=np.linspace(0, 3.0, 6001))
    return ct.step_info(resp.outputs.squeeze(), T=resp.time, SettlingTimeThreshold=0.02)


def test_pid_step_overshoot_below_spec_where_the_target_pm_pi_overshoots(setup):
    cfg, plant, lin, specs = setup
    gd = design_grid(lin, specs, methods=("pid",))
    mg = gd["pid"]
    for i in range(3):
        for j in range(2):
            info = _closed_loop_step(lin, mg, i, j, plant)
            assert info["Overshoot"] <= 100 * specs.overshoot
    # the same loop with the integral corner that gives the target PM exactly (no cap)
    # overshoots: the integrating plant makes it a type-2 loop
    free = design_grid(lin, specs, methods=("pid",), setpoint_weight=1.0)
    assert np.all(free["pid"].gains["integral_cap"] > 0)
    import importlib
    sch = importlib.import_module("servo_design.design.schedule")
    caps, sch.INTEGRAL_CAPS = sch.INTEGRAL_CAPS, ()
    pos_caps, sch.POSITION_INTEGRAL_CAPS = sch.POSITION_INTEGRAL_CAPS, ()
    try:
        plain = design_grid(lin, specs, methods=("pid",))
    finally:
        sch.INTEGRAL_CAPS, sch.POSITION_INTEGRAL_CAPS = caps, pos_caps
    over = [_closed_loop_step(lin, plain["pid"], i, j, plant)["Overshoot"] for i in range(3) for j in range(2)]
    assert max(over) > 100 * specs.overshoot


def test_setpoint_weight_lowers_the_overshoot_of_a_type2_pi(setup):
    cfg, plant, lin, specs = setup
    import importlib
    sch = importlib.import_module("servo_design.design.schedule")
    caps, sch.INTEGRAL_CAPS = sch.INTEGRAL_CAPS, ()
    pos_caps, sch.POSITION_INTEGRAL_CAPS = sch.POSITION_INTEGRAL_CAPS, ()
    try:
        one = design_grid(lin, specs, methods=("pid",), setpoint_weight=1.0)
        two = design_grid(lin, specs, methods=("pid",), setpoint_weight="auto")
    finally:
        sch.INTEGRAL_CAPS, sch.POSITION_INTEGRAL_CAPS = caps, pos_caps
    # same loop (feedback part), reference weighted: the 2-DOF step overshoots less
    np.testing.assert_allclose(one["pid"].gains["Kp"], two["pid"].gains["Kp"])
    o1 = [_closed_loop_step(lin, one["pid"], i, j, plant)["Overshoot"] for i in range(3) for j in range(2)]
    o2 = [_closed_loop_step(lin, two["pid"], i, j, plant)["Overshoot"] for i in range(3) for j in range(2)]
    assert max(o1) > 100 * specs.overshoot
    assert all(b <= a for a, b in zip(o1, o2)) and max(o2) < max(o1)
    assert np.all(two["pid"].gains["b"] < 1.0)


def test_xp_only_loop_is_limited_by_hydraulic_damping_and_pressure_feedback_lifts_it(setup):
    cfg, plant, lin, specs = setup
    xp = dataclasses.replace(specs, measured=("x_p",), bandwidth=None, settling_time=None)
    gx = design_grid(lin, xp, methods=("pid",))["pid"]
    gp = design_grid(lin, dataclasses.replace(specs, bandwidth=None, settling_time=None), methods=("pid",))["pid"]
    wh, zh = np.asarray(lin.metrics["omega_h"]), np.asarray(lin.metrics["zeta_h"])
    # gain crossover of the x_p-only loop below the velocity-gain bound 2 zeta_h omega_h
    assert np.all(gx.margins["wc"] <= 2 * zh * wh)
    # with the pressures fed back the loop crosses over several times higher, margins kept
    assert np.all(gp.margins_discrete["bw"] >= 3 * gx.margins_discrete["bw"])
    assert not gp.failed
    assert "p_A" in gp.inputs and np.all(gp.gains["K_pL"] > 0)


def test_lqi_with_pressures_sampled_loop_stable_and_margins_met(setup):
    cfg, plant, lin, specs = setup
    mg = design_grid(lin, specs, methods=("lqi",))["lqi"]
    assert mg.inputs == ("r", "x_p", "p_A", "p_B")
    md = mg.margins_discrete
    assert np.all(md["stable"])
    gm = np.minimum(md["gm_up"], -md["gm_low"])
    assert np.all(np.abs(md["pm"]) >= specs.phase_margin) and np.all(gm >= specs.gain_margin)
    # independent closed-loop eigenvalues of the sampled loop (ZOH plant, scipy expm)
    from scipy.linalg import expm
    sc = np.asarray(lin.scaling.x, float)
    dt = specs.sample_time
    for i, j in ((0, 0), (2, 1)):
        A = lin.A[i, j] * sc[None, :] / sc[:, None]
        B = lin.B[i, j][:, :1] / sc[:, None]
        E = expm(np.block([[A, B], [np.zeros((1, 7))]]) * dt)
        Ap, Bp = E[:6, :6], E[:6, 6:]
        Cm = _rows(mg.inputs[1:], plant.area_ratio) * sc[None, :]
        Ad, Bd, Cd, Dd = mg.Ad[i, j], mg.Bd[i, j][:, 1:], mg.Cd[i, j], mg.Dd[i, j][:, 1:]
        Acl = np.block([[Ap + Bp @ Dd @ Cm, Bp @ Cd], [Bd @ Cm, Ad]])
        assert np.max(np.abs(np.linalg.eigvals(Acl))) < 1.0


def test_scheduled_controller_keeps_pressure_feedback_between_grid_points(setup):
    cfg, plant, lin, specs = setup
    gd = design_grid(lin, specs, methods=("pid",))
    ctrl = schedule(gd, "pid")
    mg = gd["pid"]
    i_pa, i_pb = ctrl.inputs.index("p_A"), ctrl.inputs.index("p_B")
    al = plant.area_ratio

    def u_of(x_p, p_a, p_b):
        # controller output at state z = 0, scheduled on the measured x_p and p_L = p_A - alpha p_B
        Ad, Bd, Cd, Dd = ctrl.matrices_at((x_p, p_a - al * p_b))
        w = np.zeros(len(ctrl.inputs))
        w[ctrl.inputs.index("r")] = w[ctrl.inputs.index("x_p")] = x_p
        w[i_pa], w[i_pb], w[-1] = p_a, p_b, 1.0
        return (Dd @ w).item()

    # at the trim of grid point (1, 0), the static feedback d u / d p_A (finite differences,
    # the schedule moving with p_L) equals the local design's feedthrough
    x0 = lin.ops.x[1, 0]
    h = 2e4                                                   # 0.2 bar: inside the held half cell
    du = (u_of(x0[0], x0[2] + h, x0[3]) - u_of(x0[0], x0[2] - h, x0[3])) / (2 * h)
    assert du == pytest.approx(mg.Dd[1, 0, 0, i_pa], rel=2e-2)
    assert abs(du) > 0
    # and at the trim the command is the trimmed valve opening
    assert u_of(x0[0], x0[2], x0[3]) == pytest.approx(float(lin.ops.u[1, 0, 0]), abs=1e-9)
