"""Simulator parts against independent references: kernel vs numpy plant, controller tables vs
DiscreteController.matrices_at, scenarios, metrics on closed-form responses, result access."""
from __future__ import annotations

import math
import sys

import numpy as np
import pytest

from servo_design.controller import SIGNALS, DiscreteController
from servo_design.plant import HydraulicServoPlant
from servo_design.sim import kernel as k
from servo_design.sim.closed_loop import (RampScenario, Scenario, SineScenario, StepScenario,
                                   _controller_pack, _pack_controller, make_scenario, plot_simulation, simulate,
                                   step_metrics)


def test_kernel_rhs_and_jacobian_match_the_plant():
    plant = HydraulicServoPlant()
    rng = np.random.default_rng(1)
    J = np.empty((6, 6))
    out = np.empty(6)
    for _ in range(20):
        x = np.array([rng.uniform(0, 0.5), rng.normal(0, 0.1), rng.uniform(1e6, 2e7), rng.uniform(1e6, 2e7),
                      rng.uniform(-1, 1), rng.normal(0, 10)])
        u, f = rng.uniform(-1, 1), rng.normal(0, 1e4)
        k.rhs_into(x, u, f, plant.theta, out)
        np.testing.assert_allclose(out, plant.rhs(x, [u, f]), rtol=1e-12, atol=1e-12)
        k.jac_into(x, u, f, plant.theta, J)
        np.testing.assert_allclose(J, plant.jacobians(x, [u, f])[0], rtol=1e-12, atol=1e-12)


def _close(a, b, rtol, atol_rows, what):
    """|a - b| <= rtol |b| + atol_rows * (largest |b| of each row), with the worst entry in the message."""
    bad = np.abs(a - b) - (rtol * np.abs(b) + atol_rows * np.abs(b).max(axis=1, keepdims=True))
    i, j = np.unravel_index(np.argmax(bad), bad.shape)
    assert bad[i, j] <= 0.0, f"{what}: entry {(int(i), int(j))}: {a[i, j]!r} vs {b[i, j]!r}"


def _core_variants():
    from servo_design.components import Environment, Fluid, Motor, Valve
    plants = {m: HydraulicServoPlant(fluid=Fluid(bulk_modulus_model=m)) for m in ("constant", "lee", "hoffmann",
                                                                                   "eggerth", "air")}
    plants["hysteresis, lap"] = HydraulicServoPlant(valve=Valve(hysteresis=0.02, lap=0.03))
    plants["environment"] = HydraulicServoPlant(environment=Environment(stiffness=2e6, damping=1e3, position=0.2))
    plants["motor"] = HydraulicServoPlant(motor=Motor(displacement=20e-6, inertia=0.05, viscous_torque=0.05))
    return plants


@pytest.mark.parametrize("name", list(_core_variants()))
def test_core_plant_matches_the_plant_and_its_differences(name):
    """The integrator's six-state evaluator (sim.core_plant: right-hand side keeping its terms,
    Jacobian from them) against the numpy plant (plant.rhs, plant.jacobians) over states that
    include the end stops, a clipped spool and the cavitation band, and its Jacobian against
    central differences of its own right-hand side.

    Budget: ~2 s with the numba cache (one compile of the evaluator, ~20 s, on a cold cache)."""
    from servo_design.sim.core_plant import evaluate
    plant = _core_variants()[name]
    th = plant.theta
    rng = np.random.default_rng(4)
    span = plant.stroke if not plant.is_motor else 3.0
    for trial in range(60):
        x = np.array([rng.uniform(-0.02, 1.02) * span, rng.normal(0, 0.2), rng.uniform(-1.2e5, 3.2e7),
                      rng.uniform(-1.2e5, 3.2e7), rng.uniform(-1.3, 1.3), rng.normal(0, 50)])
        u, f = rng.uniform(-1, 1), rng.normal(0, 1e4)
        J = np.zeros((6, 6))
        d = evaluate(x, u, f, th, J)
        np.testing.assert_allclose(d, plant.rhs(x, [u, f]), rtol=1e-13, atol=1e-300)
        Jp = plant.jacobians(x, [u, f])[0]
        _close(J, Jp, 1e-12, 1e-12, f"Jacobian at {x!r}")
        if trial % 6 == 0:        # away from kinks: central differences, steps 1e-6 of each state's scale
            x[0] = rng.uniform(0.1, 0.9) * span
            x[4] = rng.uniform(-0.5, 0.5)
            x[2:4] = rng.uniform(2e6, 2e7, 2)
            J = np.zeros((6, 6))
            evaluate(x, u, f, th, J)
            sc = np.array([span, 0.1, 1e7, 1e7, 1.0, 100.0]) * 1e-6
            Jfd = np.empty((6, 6))
            for j in range(6):
                e = np.zeros(6)
                e[j] = sc[j]
                Jfd[:, j] = (evaluate(x + e, u, f, th, np.zeros((6, 6)))
                             - evaluate(x - e, u, f, th, np.zeros((6, 6)))) / (2 * sc[j])
            _close(J, Jfd, 1e-5, 1e-6, f"Jacobian vs differences at {x!r}")


def _scheduled_controller(rng, nz=2, grid=(3, 4)):
    nw = 3
    ax = (np.array([0.0, 0.2, 0.5]), np.array([-1e7, 0.0, 5e6, 1e7]))
    return DiscreteController(
        "sched", 1e-3, ("r", "x_p", "v_p"),
        Ad=rng.normal(0, 0.3, grid + (nz, nz)), Bd=rng.normal(0, 1, grid + (nz, nw)),
        Cd=rng.normal(0, 1, grid + (1, nz)), Dd=rng.normal(0, 1, grid + (1, nw)),
        schedule=("x_p", "p_L"), schedule_grid=ax, u_limit=0.5, u_offset=0.01, Aw=np.array([0.3, -0.2]))


def test_controller_step_matches_discrete_controller_definition():
    """Interpolated tables (inside and outside the grid), output, saturation and anti-windup
    against DiscreteController.matrices_at and the update law written out in numpy."""
    rng = np.random.default_rng(2)
    c = _scheduled_controller(rng)
    S, axes, off, strides, sidx, iidx, aw = _pack_controller(c)
    z = rng.normal(0, 0.1, 2)
    z_ref = z.copy()
    M = np.empty(S.shape[1:])
    for trial in range(40):
        meas = rng.normal(0, 1, len(SIGNALS))
        meas[SIGNALS.index("x_p")] = rng.uniform(-0.2, 0.7)          # also beyond the grid ends
        meas[SIGNALS.index("p_L")] = rng.uniform(-1.5e7, 1.5e7)
        sigma = [meas[SIGNALS.index("x_p")], meas[SIGNALS.index("p_L")]]
        Ad, Bd, Cd, Dd = c.matrices_at(sigma)
        w = meas[[SIGNALS.index(s) for s in c.inputs]]
        u_ref = c.u_offset + (Cd @ z_ref + Dd @ w)[0]
        us_ref = float(np.clip(u_ref, -c.u_limit, c.u_limit))
        z_ref = Ad @ z_ref + Bd @ w + c.Aw * (us_ref - u_ref)
        u, us = k.controller_step(meas, z, S, axes, off, strides, sidx, iidx, c.u_offset, c.u_limit, aw, M)
        assert u == pytest.approx(u_ref, rel=1e-12, abs=1e-12)
        assert us == pytest.approx(us_ref, rel=1e-12, abs=1e-12)
        np.testing.assert_allclose(z, z_ref, rtol=1e-11, atol=1e-12)


def test_controller_pack_cache_follows_the_table_contents():
    """The kept packing is that of the controller's current tables: a controller built anew with
    the same tables gets equal tables, one changed in place gets them packed again."""
    rng = np.random.default_rng(4)
    c = _scheduled_controller(rng)
    first = _controller_pack(c)
    twin = DiscreteController("sched", c.sample_time, c.inputs, c.Ad.copy(), c.Bd.copy(), c.Cd.copy(), c.Dd.copy(),
                              schedule=c.schedule, schedule_grid=c.schedule_grid, u_limit=c.u_limit,
                              u_offset=c.u_offset, Aw=c.Aw.copy())
    for a, b in zip(_controller_pack(twin), first):
        np.testing.assert_array_equal(a, b)
    c.Dd[1, 2, 0, 1] += 0.5                       # in place, behind the frozen dataclass
    S = _controller_pack(c)[0]
    assert S[1 * 4 + 2, 2, 2 + 1] == c.Dd[1, 2, 0, 1]      # row nz (output), column nz + input 1
    for a, b in zip(_controller_pack(c), _pack_controller(c)):
        np.testing.assert_array_equal(a, b)


def test_trace_extremes_match_numpy():
    rng = np.random.default_rng(6)
    X = rng.normal(0, 1, (50, 6))
    U = rng.normal(0, 1.2, 50)
    ext = np.zeros(4)
    for n_rec in (1, 2, 37, 50):
        k.trace_extremes(X, U, n_rec, 1.0, ext)
        x = X[:n_rec]
        assert ext[0] == x[:, 0].min() and ext[1] == x[:, 0].max() and ext[2] == x[:, 2:4].min()
        assert ext[3] == np.count_nonzero(np.abs(U[:n_rec - 1]) > 1.0 * (1 + 1e-12))


def test_one_noise_row_stands_for_every_sample():
    """The kernel reads a single noise row for all samples exactly as a full table of that row."""
    plant = HydraulicServoPlant()
    c = DiscreteController("P", 1e-3, ("r", "x_p"), np.zeros((0, 0)), np.zeros((0, 2)), np.zeros((1, 0)),
                           np.array([[30.0, -30.0]]))
    x0 = np.array([0.25, 0.0, 5e6, 6e6, 0.0, 0.0])
    row = np.zeros((1, len(SIGNALS)))
    row[0, SIGNALS.index("x_p")] = 2e-4           # a constant sensor offset
    n = 40
    t = np.arange(n) * 1e-3
    outs = []
    for noise in (row, np.repeat(row, n, axis=0)):
        S, axes, off, strides, sidx, iidx, aw = _pack_controller(c)
        X, Uc, Us, st, ext = np.zeros((n, 6)), np.zeros(n), np.zeros(n), np.zeros(3, np.int64), np.zeros(4)
        k.run_closed_loop(plant.theta, x0, t, np.full(n, 0.26), np.zeros(n), np.zeros(n), np.zeros(0), S, axes,
                          off, strides, sidx, iidx, 0.0, 1.0, aw, np.ones(len(SIGNALS)), noise,
                          np.zeros(len(SIGNALS)), 1e-3, 1e-9 * np.ones(6) + 1e-3 * np.array([1e-3, 1e-2, 1e5, 1e5,
                                                                                             1e-2, 6.0]),
                          1e-5, 100000, 3, X, Uc, Us, st, 1.0, np.zeros(0, np.int64), np.zeros((0, 0), np.int64), ext)
        outs.append((X, Uc))
    np.testing.assert_array_equal(outs[0][0], outs[1][0])
    assert outs[0][1][0] == pytest.approx(30.0 * (0.26 - 0.25 - 2e-4), rel=1e-12)   # the offset was read


def test_pack_controller_rejects_bad_shapes():
    with pytest.raises(ValueError, match="Dd"):
        _pack_controller(DiscreteController("bad", 1e-3, ("r", "x_p"), np.zeros((0, 0)), np.zeros((0, 2)),
                                            np.zeros((1, 0)), np.array([[1.0]])))


def test_discrete_integrator_in_the_loop():
    """A PI-like controller with one state: its state is the running sum of Ki*Ts*(r - x_p),
    reproduced from the recorded samples."""
    plant = HydraulicServoPlant()
    ts, kp, ki = 1e-3, 20.0, 40.0
    c = DiscreteController("PI", ts, ("r", "x_p"), np.array([[1.0]]), np.array([[ki * ts, -ki * ts]]),
                           np.array([[1.0]]), np.array([[kp, -kp]]))
    res = simulate(plant, c, StepScenario(size=0.005, duration=0.1))
    e = res.r - res.x[:, 0]
    z = np.concatenate([[0.0], np.cumsum(ki * ts * e)[:-1]])
    np.testing.assert_allclose(res.u_cmd, z + kp * e, rtol=0, atol=1e-12)


# --- scenarios --------------------------------------------------------------------------------
def test_scenario_references():
    stroke = 0.5
    t = np.linspace(0, 1, 1001)
    r, rd = StepScenario(size=0.01, direction="retract", t_step=0.2, start=0.3).reference(t, stroke)
    assert r[0] == 0.3 and r[-1] == pytest.approx(0.29) and np.all(rd == 0) and r[199] == 0.3 and r[200] == 0.29
    r, rd = RampScenario(rate=0.1, t_start=0.1, ramp_time=0.5).reference(t, stroke)
    assert r[0] == 0.25 and r[-1] == pytest.approx(0.25 + 0.05) and rd[300] == 0.1 and rd[900] == 0.0
    s = SineScenario(amplitude=0.01, frequency=2.0)
    r, rd = s.reference(t, stroke)
    np.testing.assert_allclose(np.gradient(r, t)[5:-5], rd[5:-5], atol=0.01 * 2 * math.pi * 2 * 0.01 * 0.05)


def test_trajectory_from_csv(tmp_path):
    path = tmp_path / "traj.csv"
    path.write_text("time,position\n0,0.1\n0.5,0.2\n1.0,0.2\n")
    s = make_scenario("trajectory", csv=str(path))
    assert s.duration == 1.0
    r, rd = s.reference(np.array([0.0, 0.25, 0.75, 1.0]), 0.5)
    np.testing.assert_allclose(r, [0.1, 0.15, 0.2, 0.2])
    np.testing.assert_allclose(rd, [0.2, 0.2, 0.0, 0.0])
    assert s.start_position(0.5) == 0.1


def test_make_scenario_validates():
    assert make_scenario("step", size=0.02, duration=0.3).size == 0.02
    with pytest.raises(ValueError, match="scenario type"):
        make_scenario("wobble")
    with pytest.raises(ValueError, match="unknown parameter"):
        make_scenario("step", amplitude=1.0)
    with pytest.raises(ValueError, match="direction"):
        make_scenario("step", direction="up")
    with pytest.raises(ValueError, match="duration"):
        make_scenario("sine", duration=-1.0)


def test_start_outside_stroke_is_rejected():
    plant = HydraulicServoPlant()
    c = DiscreteController("P", 1e-3, ("r", "x_p"), np.zeros((0, 0)), np.zeros((0, 2)), np.zeros((1, 0)),
                           np.array([[10.0, -10.0]]))
    with pytest.raises(ValueError, match="start"):
        simulate(plant, c, Scenario(start=0.7, duration=0.01))
    with pytest.raises(ValueError, match="method"):
        simulate(plant, c, Scenario(duration=0.01), method="euler")


# --- metrics ----------------------------------------------------------------------------------
def test_step_metrics_first_order_closed_form():
    """y = 1 - exp(-t/tau): rise time tau ln 9, settling (2 %) tau ln 50, no overshoot."""
    tau = 0.05
    t = np.linspace(0, 1, 200001)
    y = 1 - np.exp(-t / tau)
    m = step_metrics(t, y, 0.0, 0.0, 1.0)
    assert m["rise_time_s"] == pytest.approx(tau * math.log(9), abs=2e-5)
    assert m["settling_time_s"] == pytest.approx(tau * math.log(50), abs=2e-5)
    assert m["overshoot_pct"] == 0.0


def test_step_metrics_second_order_overshoot():
    """Underdamped: overshoot = 100 exp(-zeta pi / sqrt(1 - zeta^2))."""
    zeta, wn = 0.3, 20.0
    t = np.linspace(0, 3, 300001)
    wd = wn * math.sqrt(1 - zeta ** 2)
    y = 1 - np.exp(-zeta * wn * t) * (np.cos(wd * t) + zeta / math.sqrt(1 - zeta ** 2) * np.sin(wd * t))
    m = step_metrics(t, 0.2 + 0.01 * y, 0.0, 0.2, 0.21)        # offset and scaled: a 10 mm step at 0.2 m
    assert m["overshoot_pct"] == pytest.approx(100 * math.exp(-zeta * math.pi / math.sqrt(1 - zeta ** 2)),
                                               rel=1e-4)


def test_result_access_and_pandas_fallback(monkeypatch):
    plant = HydraulicServoPlant()
    c = DiscreteController("P", 1e-3, ("r", "x_p"), np.zeros((0, 0)), np.zeros((0, 2)), np.zeros((1, 0)),
                           np.array([[30.0, -30.0]]))
    res = simulate(plant, c, StepScenario(size=0.005, duration=0.05))
    fl = plant.flows(res.x)
    np.testing.assert_allclose(res.Q_A, fl["Q_A"])
    np.testing.assert_allclose(res.p_L, plant.outputs(res.x)["p_L"])
    monkeypatch.setitem(sys.modules, "pandas", None)          # import pandas -> ImportError
    d = res.to_pandas()
    assert isinstance(d, dict) and set(d) >= {"t", "x_p", "p_A", "u", "u_cmd", "Q_A", "Q_B", "p_L", "r"}
    assert d["x_p"].shape == res.t.shape
    import matplotlib
    matplotlib.use("Agg")
    fig = plot_simulation(res, linear=(res.t, res.x[:, 0]))
    assert len(fig.axes) == 3


def test_metrics_with_linear_prediction():
    from servo_design.sim.closed_loop import compare_linear
    plant = HydraulicServoPlant()
    c = DiscreteController("P", 1e-3, ("r", "x_p"), np.zeros((0, 0)), np.zeros((0, 2)), np.zeros((1, 0)),
                           np.array([[30.0, -30.0]]))
    res = simulate(plant, c, StepScenario(size=0.005, duration=0.05))
    shifted = res.x[:, 0] + 1e-4           # a "prediction" 0.1 mm off everywhere: 2 % of the 5 mm step
    m = res.metrics(linear=(res.t, shifted))
    assert m["linear_max_abs"] == pytest.approx(1e-4, rel=1e-9)
    assert m["linear_max_rel_step"] == pytest.approx(0.02, rel=1e-9)
    with pytest.raises(ValueError, match="overlap"):
        compare_linear(res, [10.0, 11.0], [0.0, 0.0])


def test_plant_structure_the_kernel_relies_on():
    """The kernel moves the FSAL derivative to a new valve command by adding
    omega_v^2 K_v du to the spool equation, and keeps the Jacobian across a command change:
    both hold only if f is affine in u_v through that one entry and df/dx does not depend on u_v."""
    from servo_design.components import Valve
    plant = HydraulicServoPlant(valve=Valve(hysteresis=0.02, gain=1.3))
    th = plant.theta
    w = 2 * math.pi * plant.valve.natural_frequency
    x = np.array([0.2, 0.05, 9e6, 1.1e7, 0.1, 3.0])
    f1, f2 = np.empty(6), np.empty(6)
    k.rhs_into(x, 0.1, 500.0, th, f1)
    k.rhs_into(x, -0.4, 500.0, th, f2)
    expected = f1.copy()
    expected[5] += w * w * plant.valve.gain * (-0.4 - 0.1)
    np.testing.assert_allclose(f2, expected, rtol=1e-13, atol=1e-9)
    J1, J2 = np.empty((6, 6)), np.empty((6, 6))
    k.jac_into(x, 0.1, 500.0, th, J1)
    k.jac_into(x, -0.4, 500.0, th, J2)
    np.testing.assert_array_equal(J1, J2)


def test_jacobian_reuse_matches_exact_jacobian_runs():
    """W-method reuse (default jac_max_age=3) and the plain scheme (1) agree with a tight run."""
    plant = HydraulicServoPlant()
    c = DiscreteController("P", 1e-3, ("r", "x_p"), np.zeros((0, 0)), np.zeros((0, 2)), np.zeros((1, 0)),
                           np.array([[30.0, -30.0]]))
    scen = StepScenario(size=0.01, duration=0.15)
    ref = simulate(plant, c, scen, rtol=1e-7, jac_max_age=1)
    err = {age: np.max(np.abs(simulate(plant, c, scen, jac_max_age=age).x[:, 0] - ref.x[:, 0]))
           for age in (1, 3, 50)}
    assert err[1] < 1e-3 * 0.01 and err[3] < 1e-3 * 0.01          # 0.1 % of the step
    assert err[3] < 1.1 * err[1]                                  # reuse by 3 costs no accuracy
    assert err[50] < 2e-3 * 0.01                                  # even stale, the error control holds


def test_numba_cache_keys_carry_the_plant_source_fingerprint(tmp_path):
    """The compiled kernels inline plant/physics code from other files; their cache keys must
    change when those sources change (numba itself only watches kernel.py)."""
    a = tmp_path / "a.py"
    a.write_text("x = 1\n")
    fp1 = k._source_fingerprint([a])
    a.write_text("x = 2\n")
    assert k._source_fingerprint([a]) != fp1
    names = {p.name for p in k._dependency_sources()}
    assert {"plant.py", "valve.py", "fluid.py", "cylinder.py", "friction.py", "smooth.py"} <= names
    for fn in (k.run_closed_loop, k.integrate_interval, k.rhs_into, k.jac_into, k.controller_step):
        assert hasattr(fn._cache._index_key, "__wrapped__")
    key = k.rhs_into._cache._index_key(k.rhs_into.signatures[0] if k.rhs_into.signatures else (),
                                        k.rhs_into.targetctx.codegen())
    assert key[-1] == k.DEPENDENCY_FINGERPRINT


def test_structured_factorization_of_the_six_state_w():
    """_lu6/_solve6 (block-triangular W = I - h d J, no pivoting) solve W y = b as accurately as
    a dense solver, over the plant's states and step sizes up to the sample time, and leave W as
    it was (the pivoted _lu falls back on it)."""
    plant = HydraulicServoPlant()
    rng = np.random.default_rng(5)
    J, F = np.empty((6, 6)), np.zeros(14)
    for _ in range(50):
        x = np.array([rng.uniform(0, 0.5), rng.normal(0, 0.1), rng.uniform(1e6, 2e7), rng.uniform(1e6, 2e7),
                      rng.uniform(-1, 1), rng.normal(0, 10)])
        k.jac_into(x, rng.uniform(-1, 1), rng.normal(0, 1e4), plant.theta, J)
        W = np.eye(6) - 10 ** rng.uniform(-7, -3) * k._D * J
        W0 = W.copy()
        assert k._lu6(W, F)
        np.testing.assert_array_equal(W, W0)
        B = rng.normal(size=(8, 6)) * np.array([1e-3, 1e-2, 1e5, 1e5, 1e-2, 10.0])
        b = B[2].copy()
        y = np.linalg.solve(W0, b)
        k._solve6(W, F, B, 2)
        np.testing.assert_allclose(B[2], y, rtol=1e-7, atol=0)
        # backward stable: the residual is at rounding level of |W| |y| in every row
        assert np.all(np.abs(W0 @ B[2] - b) <= 1e-14 * (np.abs(W0) @ np.abs(B[2]) + np.abs(b)))
    W = np.eye(6)
    W[1, 1] = 1e-3                      # a small pivot: not usable, the pivoted LU takes over
    assert not k._lu6(W, F)


def test_grouped_jacobian_of_an_extended_plant_equals_the_column_by_column_one():
    from servo_design.components import Line
    from servo_design.plant import Lines
    plant = HydraulicServoPlant(lines=Lines(a=Line(length=6.0, diameter=0.012), b=Line(length=6.0, diameter=0.012)))
    from servo_design.sim.closed_loop import rest_state
    x0, u0, _ = rest_state(plant, 0.25)
    grp, cols = k.jacobian_groups(x0, u0, 0.0, plant.theta)
    n = plant.n_states
    assert cols.shape[0] < n // 3                      # the lines' chains need few groups
    rng = np.random.default_rng(3)
    J1, J2 = np.empty((n, n)), np.empty((n, n))
    for _ in range(5):
        x = x0 + 0.05 * np.asarray(plant.state_scales) * rng.standard_normal(n)
        u = rng.uniform(-1, 1)
        k._jac_forward(x, u, 0.0, plant.theta, J1)
        k._jac_grouped(x, u, 0.0, plant.theta, J2, grp, cols)
        np.testing.assert_allclose(J2, J1, rtol=1e-9, atol=1e-12 * np.abs(J1).max())
