"""Linearization: exactness against finite differences, thesis zeta-form, scaling, grids, files.

Independent references: scaled central differences (Richardson-extrapolated)
of the nonlinear right-hand side, the closed-form valve coefficients of
thesis 4.4.4-4.4.7 (signs corrected), static steady-state balances, the
Riccati equation itself, and direct loop-gain evaluation.
"""
import warnings

import control as ct
import numpy as np
import pytest
from scipy.io import loadmat

from servo_design.components import Cylinder, Fluid, Friction, Line, Options, Valve
from servo_design.linearization import (LinearGrid, Scaling, linearize, linearize_grid, linearize_thesis,
                                    reduced_models, valve_coefficients)
from servo_design.operating import trim
from servo_design.physics.valve import valve_flow_gradients
from servo_design.plant import HydraulicServoPlant, Lines

POS = np.linspace(0.03, 0.47, 4)
P_L = np.linspace(-80e5, 120e5, 3)


def plants():
    yield "differential", HydraulicServoPlant()
    yield "symmetric", HydraulicServoPlant(cylinder=Cylinder(type="symmetric"))
    yield "overlap", HydraulicServoPlant(valve=Valve(lap=0.03))
    yield "underlap", HydraulicServoPlant(valve=Valve(lap=-0.03))
    yield "hysteresis", HydraulicServoPlant(valve=Valve(hysteresis=0.02))
    yield "leaky-hoffmann", HydraulicServoPlant(
        fluid=Fluid(bulk_modulus_model="hoffmann"),
        cylinder=Cylinder(internal_leakage=2e-12, external_leakage_a=5e-13, external_leakage_b=5e-13))


def fd_jacobian(plant, x, u, sx, su, h=1e-5, h_v=1e-8):
    """Scaled central differences of plant.rhs with one Richardson step: O(h^4), vectorized over points.

    The velocity column uses the much smaller ``h_v``: the Stribeck term
    ``tanh(v/v_e) F_s0 exp(-|v|/c_s)`` is only C1 at v = 0 (it behaves like
    ``v |v|``), so differences there are first order in the step.
    """
    def column(z, scale, j, step, of_x):
        step = h_v * step / h if (of_x and j == 1) else step
        d = np.zeros(z.shape[-1])
        d[j] = step * scale[j]
        fp = plant.rhs(x + d, u) if of_x else plant.rhs(x, u + d)
        fm = plant.rhs(x - d, u) if of_x else plant.rhs(x, u - d)
        return (fp - fm) / (2 * step)                 # d f / d z_scaled, f still in SI
    cols = []
    for z, scale, of_x in ((x, sx, True), (u, su, False)):
        for j in range(z.shape[-1]):
            c1, c2 = column(z, scale, j, h, of_x), column(z, scale, j, h / 2, of_x)
            cols.append((4 * c2 - c1) / 3)
    J = np.stack(cols, axis=-1) / sx[:, None]        # rows to scaled units
    return J[..., :6], J[..., 6:]


def rel_err(J, J_ref):
    """Entrywise relative error; entries below 1e-9 of their row's largest count against that floor."""
    floor = np.maximum(1e-9 * np.max(np.abs(J_ref), axis=-1, keepdims=True), 1e-300)
    return np.max(np.abs(J - J_ref) / np.maximum(np.abs(J_ref), floor))


@pytest.mark.parametrize("name,plant", list(plants()))
@pytest.mark.parametrize("v_p", [0.0, 0.04])
def test_analytic_equals_central_differences(name, plant, v_p):
    grid = linearize_grid(plant, POS, load_pressures=P_L, friction="smoothed", hysteresis="smoothed", v_p=v_p)
    sc = grid.scaling
    As, Bs, _, _ = sc.scale(grid.A, grid.B, grid.C, grid.D)
    A_fd, B_fd = fd_jacobian(plant, grid.ops.x, grid.ops.u, sc.x, sc.u)
    assert rel_err(As, A_fd) < 1e-6
    assert rel_err(Bs, B_fd) < 1e-6


def test_friction_options():
    plant = HydraulicServoPlant()
    fr = plant.friction
    op = trim(plant, 0.25, p_L=0.0)
    m = plant.moving_mass + plant.fluid.density * sum(plant.flows(op.x)[k] for k in ("V_A", "V_B"))
    visc = linearize(plant, op)
    smooth = linearize(plant, op, friction="smoothed")
    assert visc.A[1, 1] == pytest.approx(-fr.viscous / m, rel=1e-12)
    # the smoothed Coulomb + static slope at rest: (F_c0 + F_s0) / v_e = 5e5 N s/m with the defaults
    assert smooth.A[1, 1] == pytest.approx(-(fr.viscous + (fr.coulomb + fr.static) / fr.smoothing_velocity) / m,
                                           rel=1e-12)
    assert smooth.metrics["zeta_h"] > 20 * visc.metrics["zeta_h"]       # the dishonest damping
    with pytest.raises(ValueError, match="friction = 'moving' needs a moving operating point"):
        linearize(plant, op, friction="moving")
    with pytest.raises(ValueError, match="friction = 'coulomb'"):
        linearize(plant, op, friction="coulomb")
    # moving point: the true slope of the Stribeck curve, sigma - F_s0/c_s exp(-v/c_s) (+ tanh tail)
    v = 0.05
    mov = linearize(plant, trim(plant, 0.25, p_L=0.0, v_p=v), friction="moving")
    op_m = mov.op
    m = plant.moving_mass + plant.fluid.density * sum(plant.flows(op_m.x)[k] for k in ("V_A", "V_B"))
    h = 1e-7
    ff = lambda w: fr.viscous * w + np.tanh(w / fr.smoothing_velocity) * (  # noqa: E731
        fr.coulomb + fr.static * np.exp(-abs(w) / fr.stribeck_velocity))
    assert mov.A[1, 1] == pytest.approx(-(ff(v + h) - ff(v - h)) / (2 * h) / m, rel=1e-6)


def test_hysteresis_slope_option():
    """Spool hysteresis f_hs tanh(v_v / w): its slope f_hs / w at rest is dropped by default."""
    plant = HydraulicServoPlant(valve=Valve(hysteresis=0.01, hysteresis_smoothing=1.0))
    op = trim(plant, 0.25, p_L=0.0)
    w_v = 2 * np.pi * plant.valve.natural_frequency
    d_v = plant.valve.damping
    assert linearize(plant, op).A[5, 5] == pytest.approx(-2 * d_v * w_v, rel=1e-12)
    sm = linearize(plant, op, hysteresis="smoothed")
    assert sm.A[5, 5] == pytest.approx(-2 * d_v * w_v - w_v ** 2 * 0.01 / 1.0, rel=1e-12)
    sc = sm.scaling
    A_fd, _ = fd_jacobian(plant, op.x, op.u, sc.x, sc.u)
    assert sm.A[5, 5] == pytest.approx(A_fd[5, 5], rel=1e-6)       # the diagonal is scale-free
    with pytest.raises(ValueError, match="hysteresis = 'off'"):
        linearize(plant, op, hysteresis="off")


def zeta_plant(**kw):
    return HydraulicServoPlant(fluid=Fluid(bulk_modulus_model="constant"), options=Options(include_oil_mass=False),
                               friction=Friction(viscous=1500.0, coulomb=0.0, static=0.0), **kw)


@pytest.mark.parametrize("cyl", ["differential", "symmetric"])
@pytest.mark.parametrize("v_p", [0.0, 0.05, -0.05])
def test_thesis_zeta_form_equals_full(cyl, v_p):
    plant = zeta_plant(cylinder=Cylinder(type=cyl, internal_leakage=1e-12))
    for x_p in (0.05, 0.3):
        for p_l in (-50e5, 0.0, 80e5):
            op = trim(plant, x_p, p_L=p_l, v_p=v_p)
            full, th = linearize(plant, op, friction="smoothed"), linearize_thesis(plant, op)
            sc = full.scaling
            Af, Bf, _, _ = sc.scale(full.A, full.B, full.C, full.D)
            At, Bt, _, _ = sc.scale(th.A, th.B, th.C, th.D)
            assert np.max(np.abs(Af - At)) <= 1e-9 * np.max(np.abs(Af))
            assert np.max(np.abs(Bf - Bt)) <= 1e-9 * np.max(np.abs(Bf))
            # entrywise on what the zeta form keeps
            kept = At != 0
            np.testing.assert_allclose(At[kept], Af[kept], rtol=1e-9)


def test_volume_terms_vanish_at_trim_but_not_off_trim():
    """d p'/d x_p = -E/V^2 dV/dx_p * (net flow): zero at a trim, non-zero elsewhere."""
    plant = zeta_plant()
    op = trim(plant, 0.2, p_L=30e5, v_p=0.05)
    A, _ = plant.jacobians(op.x, op.u)
    sc = Scaling.from_plant(plant)
    As = A * sc.x[None, :] / sc.x[:, None]
    assert np.max(np.abs(As[2:4, 0])) < 1e-9 * np.max(np.abs(As[2:4]))
    x_off = op.x + np.array([0, 0, 1e5, -1e5, 0, 0])
    A_off, _ = plant.jacobians(x_off, op.u)
    As_off = A_off * sc.x[None, :] / sc.x[:, None]
    assert np.min(np.abs(As_off[2:4, 0])) > 1e-4 * np.max(np.abs(As_off[2:4]))


def test_printed_thesis_row4_is_wrong():
    """4.4.11 prints A[3,3] = -zeta6 (zeta9 + zeta4); with signed K_Qp it must be zeta6 (zeta9 - zeta4)."""
    plant = zeta_plant(cylinder=Cylinder(internal_leakage=1e-12))
    op = trim(plant, 0.3, p_L=0.0, v_p=0.05)
    th = linearize_thesis(plant, op)
    z = th.metrics["zeta"]
    printed = -z[5] * (z[8] + z[3])
    sc = th.scaling
    A_fd, _ = fd_jacobian(plant, op.x, op.u, sc.x, sc.u)
    exact = A_fd[3, 3]                              # scaled; the diagonal is scale-invariant
    assert th.A[3, 3] == pytest.approx(exact, rel=1e-6)
    assert abs(printed - exact) > 0.5 * abs(exact)


def test_valve_coefficients_closed_form():
    """Sharp-edged valve far from centre: thesis 4.4.4-4.4.7 with signs for flow into the chamber."""
    plant = HydraulicServoPlant(valve=Valve(transition_pressure=1.0, opening_smoothing=1e-7))
    k = plant.edge_coefficients[0]
    p_s, p_t = 2.1e7, 1e5
    for v in (0.08, -0.08):
        op = trim(plant, 0.25, p_L=10e5, v_p=v)
        c = valve_coefficients(plant, op)
        x, pa, pb = float(op.x_v), float(op.p_A), float(op.p_B)
        if v > 0:
            ref = (k * np.sqrt(p_s - pa), -k * np.sqrt(pb - p_t), -k * x / (2 * np.sqrt(p_s - pa)),
                   -k * x / (2 * np.sqrt(pb - p_t)))
        else:
            ref = (k * np.sqrt(pa - p_t), -k * np.sqrt(p_s - pb), k * x / (2 * np.sqrt(pa - p_t)),
                   k * x / (2 * np.sqrt(p_s - pb)))
        got = (c["K_Qx_A"], c["K_Qx_B"], c["K_Qp_A"], c["K_Qp_B"])
        np.testing.assert_allclose(got, ref, rtol=1e-6)
        assert c["K_px_A"] == pytest.approx(-ref[0] / ref[2], rel=1e-6)
        # per-edge sums equal the physics-layer chamber gradients
        g = valve_flow_gradients(x, pa, pb, p_s, p_t, plant.edge_coefficients, 0.0, 1e-7, 1.0)
        np.testing.assert_allclose(got, (g[0], g[2], g[1], g[3]), rtol=1e-12)


def test_metrics_against_closed_forms():
    plant = HydraulicServoPlant(cylinder=Cylinder(type="symmetric"))
    op = trim(plant, 0.25, p_L=0.0)
    lm = linearize(plant, op)
    met = lm.metrics
    # omega_h: frozen-volume stiffness formula (damping ~1 %, so the pole modulus agrees closely)
    assert met["omega_h"] == pytest.approx(met["omega_h_stiffness"], rel=1e-3)
    # zeta_h, light-damping perturbation result: sigma / (2 m w) plus the chamber relaxation rates
    # r = E |K_Qp| / V weighted by each column's share k_i = A_i^2 E_i / V_i of the hydraulic stiffness
    m = 1.0 / -lm.B[1, 1]
    w = met["omega_h"]
    e_a, e_b = plant.bulk_moduli(op.x)
    fl = plant.flows(op.x)
    a_a, a_b = plant.areas
    k_a, k_b = a_a ** 2 * e_a / fl["V_A"], a_b ** 2 * e_b / fl["V_B"]
    r_a, r_b = -e_a * met["K_Qp_A"] / fl["V_A"], -e_b * met["K_Qp_B"] / fl["V_B"]
    zeta_ref = plant.friction.viscous / (2 * m * w) + (k_a * r_a + k_b * r_b) / (k_a + k_b) / (2 * w)
    assert met["zeta_h"] == pytest.approx(zeta_ref, rel=1e-3)
    assert met["zeta_h"] > 1.01 * plant.friction.viscous / (2 * m * w)     # the valve term is resolved
    # velocity gain from the static balances: Q_A = A v, Q_B = -A v, force A (dpA - dpB) = sigma v
    a_a, a_b = plant.areas
    A3 = np.array([[met["K_Qp_A"], 0.0, -a_a], [0.0, met["K_Qp_B"], a_b], [a_a, -a_b, -plant.friction.viscous]])
    rhs = -np.array([met["K_Qx_A"], met["K_Qx_B"], 0.0]) * plant.valve.gain
    assert met["velocity_gain"] == pytest.approx(np.linalg.solve(A3, rhs)[2], rel=1e-9)
    # poles: eigenvalues of the SI matrix agree with the scaled ones (similarity transform)
    np.testing.assert_allclose(np.sort_complex(met["poles"]), np.sort_complex(lm.ss().poles()),
                               rtol=1e-6, atol=1e-6)
    assert met["omega_v"] == pytest.approx(2 * np.pi * plant.valve.natural_frequency)


def test_outputs_and_names():
    plant = HydraulicServoPlant()
    op = trim(plant, 0.2, p_L=20e5)
    lm = linearize(plant, op, outputs=("x_p", "p_L", "v_p", "p_A"))
    sys = lm.ss()
    assert sys.state_labels == ["x_p", "v_p", "p_A", "p_B", "x_v", "v_v"]
    assert sys.input_labels == ["u_v", "F_ext"]
    assert sys.output_labels == ["x_p", "p_L", "v_p", "p_A"]
    np.testing.assert_allclose(lm.C @ op.x, [0.2, 20e5, 0.0, op.p_A], rtol=1e-9)
    with pytest.raises(ValueError, match="'Q_A' is not an output"):
        linearize(plant, op, outputs=("Q_A",))
    with pytest.raises(ValueError, match="grid shape"):
        linearize(plant, trim(plant, POS, p_L=0.0))
    scaled = lm.ss(scaled=True)              # states scaled only: signals keep their SI names and units
    assert scaled.input_labels == ["u_v", "F_ext"] and scaled.state_labels[0] == "x_p_s"
    assert scaled.signal_units["x_p"] == "m" and scaled.signal_units["F_ext"] == "N"


def test_scaled_and_si_give_same_physical_answer():
    plant = HydraulicServoPlant()
    lm = linearize(plant, trim(plant, 0.3, p_L=30e5))
    w = np.logspace(0, 3, 7)
    g_scaled = lm.response(w)                          # computed on scaled matrices, returned in SI
    g_direct = np.array([lm.C[0] @ np.linalg.solve(1j * wi * np.eye(6) - lm.A, lm.B[:, 0]) for wi in w])
    np.testing.assert_allclose(g_scaled, g_direct, rtol=1e-9)
    g_ct_scaled = ct.frequency_response(lm.ss(scaled=True)[0, 0], w).complex.ravel()
    np.testing.assert_allclose(g_ct_scaled, g_direct, rtol=1e-9)
    # python-control's frequency response of the raw SI realization is off by up to ~1 % here
    g_ct_si = ct.frequency_response(lm.ss()[0, 0], w).complex.ravel()
    assert np.max(np.abs(g_ct_si / g_direct - 1)) > 1e-4


def test_raw_si_lqr_and_margins_go_wrong_scaled_do_not():
    """python-control's lqr and stability_margins on unscaled SI matrices vs the scaled model."""
    plant = HydraulicServoPlant()
    grid = linearize_grid(plant, np.linspace(0.05, 0.45, 3), load_pressures=[-50e5, 0.0, 80e5])
    sc = grid.scaling
    Tx_inv = np.diag(1 / sc.x)
    Qs, Rs = np.diag([1.0, 0.1, 1e-3, 1e-3, 1e-3, 1e-6]), np.array([[1.0]])
    Q_si = Tx_inv @ Qs @ Tx_inv                         # the same weights on SI states
    wrong_lqr = wrong_gm = 0
    for i in range(3):
        for j in range(3):
            A, B = grid.A[i, j], grid.B[i, j][:, :1]
            As, Bs = A * sc.x[None, :] / sc.x[:, None], B / sc.x[:, None]
            Ks, Ss, _ = ct.lqr(As, Bs, Qs, Rs)
            K_ok = Ks @ Tx_inv                          # SI gain from the scaled solution
            # reference check: the scaled solution satisfies the SI Riccati equation
            S_si = Tx_inv @ Ss @ Tx_inv
            ric = A.T @ S_si + S_si @ A - S_si @ B @ B.T @ S_si + Q_si
            ric_s = np.diag(sc.x) @ ric @ np.diag(sc.x)     # measure it in scaled units
            assert np.max(np.abs(ric_s)) < 1e-8 * np.max(np.abs(Qs))
            assert np.all(np.linalg.eigvals(A - B @ K_ok).real < 0)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                try:
                    K_raw = ct.lqr(A, B, Q_si, Rs)[0]
                    wrong_lqr += not np.allclose(K_raw, K_ok, rtol=1e-3, atol=0)
                except Exception:
                    wrong_lqr += 1
            # P position loop: gain margin by direct evaluation at the phase crossover
            kp = 2.0                                    # [1/m]
            L_s = ct.ss(As, Bs, np.array([[sc.x[0] * kp, 0, 0, 0, 0, 0]]), 0)
            res = ct.stability_margins(L_s)
            gm, wpc = res[0], res[3]
            g_pc = kp * grid.model(i, j).response([wpc])[0]
            assert np.angle(g_pc, deg=True) == pytest.approx(-180.0, abs=0.5) or \
                np.angle(g_pc, deg=True) == pytest.approx(180.0, abs=0.5)
            assert gm == pytest.approx(1 / abs(g_pc), rel=1e-3)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                gm_raw = ct.stability_margins(ct.ss(A, B, np.array([[kp, 0, 0, 0, 0, 0]]), 0))[0]
            wrong_gm += not np.isclose(gm_raw, gm, rtol=1e-2)
    assert wrong_lqr == 9                       # the raw SI Riccati solve is wrong at every point here
    assert wrong_gm >= 1                        # and the raw margins at some (inf instead of the value)


def test_grid_indexing_files_and_consistency(tmp_path):
    plant = HydraulicServoPlant()
    grid = linearize_grid(plant, POS, load_pressures=P_L, outputs=("x_p", "p_L"))
    assert grid.A.shape == (4, 3, 6, 6) and grid.C.shape == (4, 3, 2, 6)
    assert grid.load_pressures is P_L or np.array_equal(grid.load_pressures, P_L)
    assert grid.load_forces is None and grid.velocities is None
    for i, j in ((0, 0), (3, 2), (1, 1)):
        sys = grid.ss(i, j)
        np.testing.assert_allclose(np.sort_complex(sys.poles()), np.sort_complex(grid.metrics["poles"][i, j]),
                                   rtol=1e-6, atol=1e-6)
        one = linearize(plant, trim(plant, POS[i], p_L=P_L[j]), outputs=("x_p", "p_L"))
        # equal to round-off (entries at trim-residual level, e.g. d p'/d x_p ~ 1e-10, are noise)
        np.testing.assert_allclose(grid.A[i, j], one.A, rtol=1e-12, atol=1e-9)
        assert grid.metrics["omega_h"][i, j] == pytest.approx(one.metrics["omega_h"], rel=1e-12)
    assert grid.nearest(0.17, 10e5) is grid.ss(1, 1)         # cached, nearest coordinates
    with pytest.raises(ValueError, match="grid index"):
        grid.ss(4, 0)
    # npz round trip
    grid.save_npz(tmp_path / "g.npz")
    back = LinearGrid.load_npz(tmp_path / "g.npz")
    for k in "ABCD":
        np.testing.assert_array_equal(getattr(back, k), getattr(grid, k))
    np.testing.assert_array_equal(back.ops.x, grid.ops.x)
    np.testing.assert_array_equal(back.metrics["poles"], grid.metrics["poles"])
    assert back.outputs == grid.outputs and back.axis_names == ("x_p", "p_L")
    np.testing.assert_array_equal(back.ss(2, 1).A, grid.ss(2, 1).A)
    # .mat round trip
    grid.save_mat(tmp_path / "g.mat")
    m = loadmat(tmp_path / "g.mat")
    for k in "ABCD":
        np.testing.assert_array_equal(m[k], getattr(grid, k))
    np.testing.assert_array_equal(m["x_p"].ravel(), POS)
    np.testing.assert_array_equal(m["p_L"].ravel(), P_L)
    assert [str(s[0]) for s in m["state_names"].ravel()] == list(grid.states)
    assert [str(s[0]) for s in m["output_names"].ravel()] == ["x_p", "p_L"]


def test_force_and_velocity_axes():
    plant = HydraulicServoPlant()
    gf = linearize_grid(plant, POS, load_forces=[-5e3, 0.0, 5e3])
    assert gf.axis_names == ("x_p", "F_ext")
    np.testing.assert_allclose(gf.ops.F_ext[0], [-5e3, 0.0, 5e3])
    gv = linearize_grid(plant, POS, velocities=[-0.05, 0.05], friction="moving", F_ext=1000.0)
    np.testing.assert_array_equal(gv.ops.v_p[2], [-0.05, 0.05])
    np.testing.assert_allclose(gv.ops.F_ext, 1000.0)
    with pytest.raises(ValueError, match="at most one second axis"):
        linearize_grid(plant, POS, load_forces=[0.0], velocities=[0.1])


def test_reduced_models():
    plant = HydraulicServoPlant()
    grid = linearize_grid(plant, POS, load_pressures=P_L)
    red = reduced_models(grid)
    assert red.dev3_db.shape == (4, 3)
    # low end of the band: |s G(s)| of the full model equals the fitted gain
    w0 = red.band[0][1, 1]
    g_full = grid.model(1, 1).response([w0])[0]
    assert abs(g_full) * w0 == pytest.approx(red.gain[1, 1], rel=2e-3)
    # ... and the DC velocity gain to ~1 % (the slow pressure-level mode makes the difference)
    assert red.gain[1, 1] == pytest.approx(grid.metrics["velocity_gain"][1, 1], rel=2e-2)
    # adding the valve's second order always brings the phase closer in the band up to omega_h
    assert np.all(red.dev5_deg < red.dev3_deg)
    # deviation reported = deviation evaluated independently with python-control at one point
    tf5 = red.fifth_order((2, 0))
    lo, hi = red.band[0][2, 0], red.band[1][2, 0]
    w = np.exp(np.linspace(np.log(lo), np.log(hi), 60))
    full = ct.frequency_response(grid.ss(2, 0, scaled=True)[0, 0], w).complex.ravel()
    red5 = ct.frequency_response(tf5, w).complex.ravel()
    assert red.dev5_db[2, 0] == pytest.approx(np.max(np.abs(20 * np.log10(np.abs(red5 / full)))), rel=1e-6)
    # symmetric cylinder, fast valve: the 3rd-order model is close below omega_h/2
    # (lumped lines: at f_max = 2 kHz the lumping rule would make 0.5 m lines distributed)
    lumped = Lines(a=Line(length=0.5, model="lumped"), b=Line(length=0.5, model="lumped"))
    fast = HydraulicServoPlant(cylinder=Cylinder(type="symmetric"), valve=Valve(natural_frequency=2000.0),
                               lines=lumped)
    lm = linearize(fast, trim(fast, 0.25, p_L=0.0))
    r = reduced_models(lm, band=(1.0, 0.5 * lm.metrics["omega_h"]))
    assert r.dev3_db < 0.2 and r.dev3_deg < 5.0
    assert r.dev5_db < 0.05 and r.dev5_deg < 0.5
