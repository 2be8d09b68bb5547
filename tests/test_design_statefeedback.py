"""LQR/LQI and pole placement: closed forms, exact placement, consistent realisation."""
import numpy as np
import pytest
import control as ct

from servo_design.design import DesignSpecs
from servo_design.design import statefeedback as sf
from servo_design.design.models import LinearPoint, as_point
from servo_design.linearization import linearize_grid
from servo_design.plant import HydraulicServoPlant

PLANT = HydraulicServoPlant()
# without the computation delay: the subject is the state-feedback law (the delay's effect is tested in
# tests/test_robust_delay.py; with one sample, pole placement's sampled PM drops to about 43 deg)
FULL = DesignSpecs(measured=("x_p", "v_p", "p_A", "p_B", "x_v", "v_v"), computation_delay=0)


@pytest.fixture(scope="module")
def grid():
    s = PLANT.cylinder.stroke
    return linearize_grid(PLANT, [0.05 * s, 0.5 * s, 0.95 * s], load_pressures=[-4e6, 0.0, 4e6])


def test_lqr_double_integrator_matches_analytic_riccati():
    # x'' = u, J = int q1 x^2 + q2 v^2 + r u^2: K = [sqrt(q1/r), sqrt(q2/r + 2 sqrt(q1/r))]
    q1, q2, r = 4.0, 0.5, 0.25
    pt = LinearPoint(A=np.array([[0.0, 1.0], [0.0, 0.0]]), B=np.array([[0.0], [1.0]]), states=("x_p", "v_p"))
    K, *_ = sf.lq_gain(pt, DesignSpecs(), Q=np.diag([q1, q2]), R=r, integral=False)
    k1 = np.sqrt(q1 / r)
    ref = np.array([k1, np.sqrt(q2 / r + 2 * k1)])
    assert np.allclose(K, ref, rtol=1e-10)
    # the batched Hamiltonian solver gives the same
    Kb = sf.lqr_batch(pt.A[None], pt.B[None], np.diag([q1, q2]), np.array([[r]]), shift=0.0)
    assert np.allclose(Kb[0], ref, rtol=1e-9)


def test_batched_lqr_equals_control_lqr_on_hydraulic_grid(grid):
    Q, R = sf.bryson_weights(grid.states, FULL, True)
    for i, j in ((0, 0), (1, 1), (2, 2)):
        pt = as_point(grid.model(i, j))
        Aa, Ba = sf._augment(*pt.scaled()[:2], 0)
        K_ct = np.asarray(ct.lqr(Aa, Ba, Q, R)[0]).ravel()
        K_b = sf.lqr_batch(Aa[None], Ba[None], Q, R)[0]
        assert np.allclose(K_b, K_ct, rtol=1e-3, atol=1e-6 * np.abs(K_ct).max())


def _classic_point():
    """Third-order valve-controlled cylinder (x_p, v_p, load pressure), SI, with its scales."""
    Ap, m, b, beta, Vt, Kq, Kc = 2e-3, 500.0, 2e3, 1.4e9, 1e-3, 5e-4, 1e-12
    A = np.array([[0, 1, 0], [0, -b / m, Ap / m], [0, -4 * beta / Vt * Ap, -4 * beta / Vt * Kc]])
    B = np.array([[0.0], [0.0], [4 * beta / Vt * Kq]])
    return LinearPoint(A=A, B=B, states=("x_p", "v_p", "p_A"), scales=np.array([0.5, 0.2, 2.1e7]),
                       x0=np.array([0.25, 0.0, 0.0]))


def test_pole_placement_places_requested_poles():
    pt = _classic_point()
    As, Bs, _ = pt.scaled()
    Aa, Ba = sf._augment(As, Bs, 0)
    poles = np.array([-40.0, -60.0, -80 + 30j, -80 - 30j])
    d = sf.design_state_feedback(pt, FULL, poles=poles, step=False)
    K = np.concatenate([d.info["K_scaled"], [d.info["Ki_scaled"]]])
    got = np.sort_complex(np.linalg.eigvals(Aa - Ba @ K[None, :]))
    want = np.sort_complex(poles)
    assert np.allclose(got, want, rtol=1e-8, atol=0)
    # and the SI realisation, closed around the SI plant, has the same poles
    assert np.allclose(np.sort_complex(d.analysis.closed_loop_poles), want, rtol=1e-8)


def test_pole_placement_on_hydraulic_model(grid):
    # the full 6-state model: the weakly controllable pressure-level mode makes the
    # problem ill-conditioned, placement still holds to 1e-6
    pt = as_point(grid.model(1, 1))
    Aa, Ba = sf._augment(*pt.scaled()[:2], 0)
    poles = np.array([-40.0, -60.0, -80 + 30j, -80 - 30j, -120.0, -300 + 300j, -300 - 300j])
    d = sf.design_state_feedback(pt, FULL, poles=poles, step=False)
    K = np.concatenate([d.info["K_scaled"], [d.info["Ki_scaled"]]])
    got = np.sort_complex(np.linalg.eigvals(Aa - Ba @ K[None, :]))
    assert np.allclose(got, np.sort_complex(poles), rtol=1e-6)


@pytest.mark.parametrize("name,order", [("bessel", 3), ("itae", 4)])
def test_prototype_poles(name, order):
    p = sf.prototype_poles(name, order, 10.0)
    den = np.real(np.poly(p))
    if name == "bessel":
        # normalised to -3 dB at the given frequency
        h = den[-1] / np.polyval(den, 10j)
        assert abs(h) == pytest.approx(1 / np.sqrt(2), rel=1e-9)
    else:
        # ITAE 4th order characteristic polynomial s^4 + 2.1 s^3 + 3.4 s^2 + 2.7 s + 1 (w0 = 1)
        assert np.allclose(den / den[0] / 10.0 ** np.arange(5), [1, 2.1, 3.4, 2.7, 1], rtol=1e-2)


def test_lqi_full_state_margins_from_return_difference(grid):
    # LQR at the plant input: |1 + L| >= 1, so Ms <= 1 and PM >= 60 deg (Kalman's inequality)
    for i, j in ((0, 0), (1, 1), (2, 2)):
        d = sf.design_lqi(grid.model(i, j), FULL, step=False)
        a = d.analysis
        assert a.stable
        assert a.ms <= 1.0 + 1e-3
        assert a.phase_margin_deg >= 60.0 - 1e-6


def test_offsets_reproduce_the_operating_point(grid):
    # at x = x0, r = x_p0 and the controller state z0, the controller is at rest and outputs u0
    m = grid.model(2, 0)
    pt = as_point(m)
    for specs in (FULL, DesignSpecs(measured=("x_p", "p_A", "p_B"))):
        d = sf.design_lqi(m, specs, step=False)
        sys = d.system
        meas = d.info["inputs"][1:]
        w0 = np.concatenate([[pt.x0[0]], pt.measurement(meas) @ pt.x0])
        z0 = d.info["z0"]
        zdot = sys.A @ z0 + sys.B @ w0
        u = (sys.C @ z0 + sys.D @ w0).item() + d.controller.u_offset
        assert np.allclose(zdot, 0, atol=1e-9 * (1 + np.abs(sys.B @ w0).max()))
        assert u == pytest.approx(pt.u0, abs=1e-9)


def test_observer_designs_report_without_raising(grid):
    for obs in ("kalman", "luenberger"):
        d = sf.design_lqi(grid.model(1, 1), DesignSpecs(), observer=obs, step=False)
        assert d.info["observer"] == obs
        assert d.analysis.stable
        assert isinstance(d.failed_specs, list)
        for f in d.failed_specs:
            assert isinstance(f, str) and f


def test_lqi_agrees_with_create_statefbk_iosystem(grid):
    pt = as_point(grid.model(1, 1))
    d = sf.design_lqi(pt, FULL, step=False)
    ctrl, clsys = d.info["statefbk_iosystem"]
    ours = np.sort_complex(np.linalg.eigvals(clsys.A))
    K = np.concatenate([d.info["K_scaled"], [d.info["Ki_scaled"]]])
    Aa, Ba = sf._augment(*pt.scaled()[:2], 0)
    ref = np.sort_complex(np.linalg.eigvals(Aa - Ba @ K[None, :]))
    assert np.allclose(ours, ref, rtol=1e-8, atol=1e-9)
    # and our SI realisation closes to the same poles
    assert np.allclose(np.sort_complex(d.analysis.closed_loop_poles), ref, rtol=1e-6, atol=1e-9)


# ---------------------------------------------------------------------------
# reference path of the grid designs (I-PD vs error form)
# ---------------------------------------------------------------------------
def _sampled_loop(grid, mg, i, j, dt):
    """Closed loop (Acl, Bcl, Ccl) of the sampled controller of point (i, j) around the
    ZOH-sampled scaled plant (scipy expm), input r, output x_p [m]."""
    from scipy.linalg import expm
    sc = np.asarray(grid.scaling.x, float)
    T = np.diag(sc)
    A = np.linalg.solve(T, grid.A[i, j] @ T)
    B = np.linalg.solve(T, grid.B[i, j][:, :1])
    n = A.shape[0]
    E = expm(np.block([[A, B], [np.zeros((1, n + 1))]]) * dt)
    Phi, Gam = E[:n, :n], E[:n, n:]
    Cy = as_point(grid.model(i, j)).measurement(mg.inputs[1:]) @ T      # SI signals from scaled states
    Ad, Bd, Cd, Dd = mg.Ad[i, j], mg.Bd[i, j], mg.Cd[i, j], mg.Dd[i, j]
    Acl = np.block([[Phi + Gam @ Dd[:, 1:] @ Cy, Gam @ Cd], [Bd[:, 1:] @ Cy, Ad]])
    Bcl = np.vstack([Gam * Dd[0, 0], Bd[:, :1]])
    Ccl = np.hstack([T[:1], np.zeros((1, Ad.shape[0]))])
    return Acl, Bcl, Ccl


def _step_overshoot(grid, mg, i, j, dt, steps=6000):
    """Step overshoot [fraction] of r -> x_p from scipy.signal.dlsim, and the DC gain."""
    from scipy.signal import dlsim
    Acl, Bcl, Ccl = _sampled_loop(grid, mg, i, j, dt)
    dc = (Ccl @ np.linalg.solve(np.eye(Acl.shape[0]) - Acl, Bcl)).item()
    t = np.arange(steps) * dt
    _, y, _ = dlsim((Acl, Bcl, Ccl, np.zeros((1, 1)), dt), np.ones_like(t), t)
    return float(np.max(y) / dc - 1.0), dc


@pytest.fixture(scope="module")
def sf_grids():
    from servo_design.design.schedule import design_grid
    s = PLANT.cylinder.stroke
    g = linearize_grid(PLANT, np.linspace(0.1 * s, 0.9 * s, 3), load_pressures=[-4e6, 4e6])
    return g, {rw: design_grid(g, FULL, methods=("state_feedback",), reference_weight=rw)
               for rw in (0.0, None, "auto")}


def test_grid_pole_placement_step_within_overshoot_spec(sf_grids):
    # I-PD (b = 0): r -> x_p has the closed-loop (Bessel) poles and no zeros but the
    # plant's, so the sampled step stays within the 5 % spec at every point; the error form
    # x_p - r (reference through K_xp) overshoots the spec on the same plants
    g, gds = sf_grids
    dt = FULL.sample_time
    new, old = [], []
    for i in range(g.A.shape[0]):
        for j in range(g.A.shape[1]):
            ov, dc = _step_overshoot(g, gds[0.0]["state_feedback"], i, j, dt)
            assert dc == pytest.approx(1.0, abs=1e-6)                  # integral action: DC gain 1
            new.append(ov)
            old.append(_step_overshoot(g, gds[None]["state_feedback"], i, j, dt)[0])
    assert max(new) < FULL.overshoot
    assert max(old) > FULL.overshoot
    # the grid's own step figures agree with this independent step
    assert not gds[0.0]["state_feedback"].failed
    # "auto" on a grid of several positions keeps the bumpless error form (I-PD would step
    # by K_xp dx_p0 where a schedule changes its held trim)
    a, e = gds["auto"]["state_feedback"], gds[None]["state_feedback"]
    assert np.array_equal(a.Dd, e.Dd) and np.array_equal(a.Bd, e.Bd)


def test_reference_structure_leaves_the_loop_unchanged(grid):
    # same gains and observer, I-PD (b = 0, 0.5) vs error form: the columns of the measured
    # signals (the loop) are identical, so margins and closed-loop poles are; only the
    # reference column differs (b K_xp r feed-forward, r into the integrator)
    from scipy.linalg import expm
    from servo_design.design.schedule import _analyze_batch, _grid_data
    dt = FULL.sample_time
    pt = as_point(grid.model(1, 1))
    As, Bs, T = pt.scaled()
    n = As.shape[0]
    E = expm(np.block([[As, Bs], [np.zeros((1, n + 1))]]) * dt)
    Phi, Gam = E[:n, :n], E[:n, n:]
    Pa = np.zeros((n + 1, n + 1))
    Pa[:n, :n], Pa[n, 0], Pa[n, n] = Phi, -dt, 1.0
    Ga = np.vstack([Gam, [[0.0]]])
    zp = np.exp(sf.placement_poles(pt, FULL, "bessel", True) * dt)
    K = np.asarray(ct.place(Pa, Ga, zp)).ravel()
    meas = ("x_p", "p_A", "p_B")
    Cm = pt.measurement(meas) @ T / np.array([pt.scales[0], pt.scales[2], pt.scales[2]])[:, None]
    L = np.asarray(ct.place(Phi.T, Cm.T, np.exp(sf.prototype_poles("bessel", n, 300.0) * dt))).T
    M = np.linalg.solve(Phi, L)
    args = (Phi, Gam, Cm, 0, K[:n], -K[n] * dt, None, M)
    err = sf.discrete_observer_controller(*args, error_coordinates=True)
    gd = _grid_data(grid)
    sub = lambda X: X[None, None]  # noqa: E731
    m_err = _analyze_batch(gd.__class__(**{**vars(gd), "A": gd.A[1:2, 1:2], "B": gd.B[1:2, 1:2],
                                           "x0": gd.x0[1:2, 1:2], "u0": gd.u0[1:2, 1:2],
                                           "omega_h": gd.omega_h[1:2, 1:2]}),
                           *(sub(X) for X in err), meas, 0, dt=dt)
    for b in (0.0, 0.5):
        ipd = sf.discrete_observer_controller(*args, setpoint_weight=b)
        assert np.array_equal(ipd[0], err[0]) and np.array_equal(ipd[2], err[2])
        assert np.array_equal(ipd[1][:, 1:], err[1][:, 1:]) and np.array_equal(ipd[3][:, 1:], err[3][:, 1:])
        assert ipd[3][0, 0] == pytest.approx(b * K[0], rel=1e-12, abs=0.0)
        assert ipd[1][-1, 0] == pytest.approx(-K[n] * dt, rel=1e-12)       # r into the integrator
        assert not np.allclose(ipd[1][:, 0], err[1][:, 0])
        m = _analyze_batch(gd.__class__(**{**vars(gd), "A": gd.A[1:2, 1:2], "B": gd.B[1:2, 1:2],
                                           "x0": gd.x0[1:2, 1:2], "u0": gd.u0[1:2, 1:2],
                                           "omega_h": gd.omega_h[1:2, 1:2]}),
                           *(sub(X) for X in ipd), meas, 0, dt=dt)
        for k in ("pm", "gm_up", "gm_low", "ms", "stable"):
            assert np.array_equal(m[k], m_err[k])
    with pytest.raises(ValueError, match="setpoint_weight"):
        sf.discrete_observer_controller(*args, setpoint_weight=1.5)
