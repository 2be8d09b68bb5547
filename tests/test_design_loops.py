"""Grid designs of velocity, force and pressure loops.

References are independent of the design layer: loop margins from a dense frequency
sweep of the full SI plant (all six states, the free position included) and the
continuous controller; steady errors from the exact DC gain of the sampled closed loop
(ZOH plant by the matrix exponential, the design's discrete controller); step figures
from a plain discrete-time recursion.
"""
import dataclasses
import importlib
from pathlib import Path

import numpy as np
import pytest
from scipy.linalg import expm

from servo_design.components import Environment, Motor
from servo_design.config import load_config
from servo_design.design import DesignSpecs
from servo_design.design import pid as pidmod
from servo_design.design.schedule import check_between_points, design_grid, schedule
from servo_design.linearization import linearize_grid

SCH = importlib.import_module("servo_design.design.schedule")
CFG = load_config(Path(__file__).resolve().parents[1] / "configs" / "industrial-63-36.yaml")
PLANT = CFG.build_plant()
DT = 1e-3
# computation_delay=0: these tests are about the loop designs themselves; the one-sample delay's
# effect is tested against its closed form in tests/test_robust_delay.py (with it, the default, the
# velocity PID misses 3 Hz at one point and the force PID overshoots: the verdict reports both)
BASE = dict(phase_margin=60.0, gain_margin=6.0, sensitivity_peak=2.0, overshoot=0.05, sample_time=DT,
            computation_delay=0)
K_E = 1e7          # a stiff specimen [N/m] (material-testing rig)


def _rebuild(plant, **kw):
    p = dataclasses.replace(plant, **kw)
    return type(plant)(**{f.name: getattr(p, f.name) for f in dataclasses.fields(plant) if f.init})


@pytest.fixture(scope="module")
def vel_grid():
    return linearize_grid(PLANT, np.array([0.1, 0.4]), load_pressures=np.array([-50e5, 0.0, 100e5]))


@pytest.fixture(scope="module")
def vel_design(vel_grid):
    specs = DesignSpecs(loop="velocity", measured=("v_p", "p_A", "p_B"), bandwidth=3.0, **BASE)
    return design_grid(vel_grid, specs, methods=("pid", "lqi", "state_feedback"))


@pytest.fixture(scope="module")
def env_plant():
    return _rebuild(PLANT, environment=Environment(stiffness=K_E, damping=0.0, position=0.25))


@pytest.fixture(scope="module")
def force_grid(env_plant):
    # one position (the specimen's), three load pressures: a 1 x 3 grid
    return linearize_grid(env_plant, np.array([0.25]), outputs=("x_p", "F_L"),
                          load_pressures=np.array([0.0, 50e5, 100e5]))


@pytest.fixture(scope="module")
def force_design(force_grid):
    specs = DesignSpecs(loop="force", measured=("F_L", "p_A", "p_B"), bandwidth=3.0, **BASE)
    return design_grid(force_grid, specs, methods=("pid", "lqi", "state_feedback"))


# ---------------------------------------------------------------------------
# independent references
# ---------------------------------------------------------------------------
def _rows(plant, names):
    return np.array([plant.output_row(n) for n in names])


def _dense_margins(A, B, Cm, Ak, Bk, Ck, Dk):
    """PM [deg] (closest gain crossover to -180 deg) and GM [dB] (min of up/down) of
    L = -K_y P_y from 400 000 log-spaced frequencies (plant by direct solves)."""
    w = np.logspace(-2, np.log10(3e4), 400_000)
    n = A.shape[0]
    # P_y(jw) by modal decomposition of the full SI plant (no scaling, no model reduction)
    lam, V = np.linalg.eig(A)
    VB = np.linalg.solve(V, B[:, :1].astype(complex))[:, 0]
    X = (V[None, :, :] * (VB[None, :] / (1j * w[:, None] - lam[None, :]))[:, None, :]).sum(-1)   # (n_w, n)
    P = X @ Cm.T                                                                                 # (n_w, m)
    nk = Ak.shape[0]
    if nk:
        mu, W = np.linalg.eig(Ak)
        WB = np.linalg.solve(W, Bk[:, 1:].astype(complex))
        CW = Ck[0].astype(complex) @ W
        K = Dk[0, 1:][None, :] + ((CW[None, :] / (1j * w[:, None] - mu[None, :])) @ WB)
    else:
        K = np.broadcast_to(Dk[0, 1:], (w.size, Cm.shape[0]))
    L = -np.sum(K * P, axis=-1)
    mag = np.abs(L)
    ph = np.degrees(np.unwrap(np.angle(L)))
    gc = np.nonzero(np.diff(np.sign(mag - 1.0)) != 0)[0]
    pm = min(abs(((ph[k] + 180.0) % 360.0) - (360.0 if (ph[k] + 180.0) % 360.0 > 180 else 0.0)) for k in gc)
    pc = np.nonzero(np.diff(np.floor((ph + 180.0) / 360.0)) != 0)[0]
    g = -20 * np.log10(mag[pc])
    up = np.min(g[g > 0], initial=np.inf)
    low = np.max(g[g < 0], initial=-np.inf)
    assert n == A.shape[0]
    return pm, min(up, -low)


def _assert_close_conservative(mg, _, i, j, pm, gm):
    """The batched grid analysis (168 frequencies a point, linear interpolation at the
    crossings) against the dense sweep: never optimistic by more than rounding, and
    pessimistic by at most 3 deg / 1 dB (what it reads between its grid frequencies
    next to the hydraulic resonance; position loops show the same)."""
    pm_g = abs(mg.margins["pm"][i, j])                 # signed (python-control's convention)
    gm_g = min(mg.margins["gm_up"][i, j], -mg.margins["gm_low"][i, j])
    assert -0.05 <= pm - pm_g <= 3.0, (mg.method, i, j, pm_g, pm)
    assert -0.05 <= gm - gm_g <= 1.0, (mg.method, i, j, gm_g, gm)


def _sampled_loop(A, B, Cm, Ad, Bd, Cd, Dd, dt=DT):
    """Closed loop of the ZOH plant and the sampled controller: (Acl, Bcl_r)."""
    n = A.shape[0]
    M = np.zeros((n + 1, n + 1))
    M[:n, :n], M[:n, n:] = A * dt, B[:, :1] * dt
    E = expm(M)
    Phi, Gam = E[:n, :n], E[:n, n:]
    nk = Ad.shape[0]
    Dy, By = Dd[:, 1:], Bd[:, 1:]
    top = np.hstack([Phi + Gam @ Dy @ Cm, Gam @ Cd])
    bot = np.hstack([By @ Cm, Ad])
    Acl = np.vstack([top, bot]) if nk else top
    Br = np.concatenate([Gam[:, 0] * Dd[0, 0], Bd[:, 0]])
    return Acl, Br


def _step(Acl, Br, c, steps):
    x = np.zeros(Acl.shape[0])
    y = np.empty(steps)
    for k in range(steps):
        x = Acl @ x + Br
        y[k] = c @ x
    return y


def _point_arrays(mg, i, j):
    return (mg.A[i, j], mg.B[i, j], mg.C[i, j], mg.D[i, j]), (mg.Ad[i, j], mg.Bd[i, j], mg.Cd[i, j], mg.Dd[i, j])


# ---------------------------------------------------------------------------
# velocity loop
# ---------------------------------------------------------------------------
def test_velocity_loop_drops_the_free_position_and_keeps_it_on_a_spring(vel_grid, force_grid):
    vs = DesignSpecs(loop="velocity", measured=("v_p", "x_p"))
    g = SCH._for_loop(SCH._grid_data(vel_grid), vs)
    assert "x_p" not in g.states and g.A.shape[-1] == 5
    # the dropped state is the s = 0 pole; the remaining ones are the plant's others
    full = np.sort_complex(np.linalg.eigvals(vel_grid.A[0, 0]))
    red = np.sort_complex(np.linalg.eigvals(g.A[0, 0]))
    assert np.min(np.abs(full)) < 1e-9 * np.max(np.abs(full))
    assert np.allclose(np.sort_complex(full[np.abs(full) > 1e-6]), red, rtol=1e-9)
    fs = DesignSpecs(loop="force", measured=("F_L",))
    gf = SCH._for_loop(SCH._grid_data(force_grid), fs)
    assert "x_p" in gf.states                       # the spring couples the position to the force
    ps = DesignSpecs(loop="position", measured=("x_p",))
    assert SCH._for_loop(SCH._grid_data(vel_grid), ps).states == tuple(vel_grid.states)


def test_velocity_grid_meets_specs_with_pressure_transducers(vel_design):
    for method in ("pid", "lqi", "state_feedback"):
        mg = vel_design[method]
        assert not mg.failed, (method, mg.failed)
        assert mg.inputs[1] == "v_p" and "x_p" not in mg.inputs
        for m in (mg.margins, mg.margins_discrete):
            assert np.all(m["stable"])
            # the strict rule: |PM|, |GM_dB| and the bandwidth on their specs, no tolerance
            assert np.all(np.abs(m["pm"]) >= vel_design.specs.phase_margin)
            assert np.all(np.abs(m["gm"]) >= 6.0)
            assert np.all(m["ms"] <= 2.0)
            assert np.all(m["bw"] >= 2 * np.pi * 3.0)
    # the PI of the velocity loop is the integrating amplifier: the integral dominates at crossover
    g = vel_design["pid"].gains
    wc = vel_design["pid"].info["design_crossover"]
    assert np.all(g["Ki"] / wc > 50 * g["Kp"])
    assert np.all(g["K_pL"] > 0)                     # dynamic pressure feedback damps the resonance


def test_velocity_margins_equal_a_dense_frequency_sweep(vel_grid, vel_design):
    meas = ("v_p", "p_A", "p_B")
    Cm = _rows(PLANT, meas)
    for method in ("pid", "lqi"):
        mg = vel_design[method]
        for i in range(2):
            for j in range(3):
                (Ak, Bk, Ck, Dk), _ = _point_arrays(mg, i, j)
                pm, gm = _dense_margins(vel_grid.A[i, j], vel_grid.B[i, j], Cm, Ak, Bk, Ck, Dk)
                _assert_close_conservative(mg, 0, i, j, pm, gm)


def test_velocity_sampled_step_reaches_the_speed_without_error(vel_grid, vel_design):
    meas = ("v_p", "p_A", "p_B")
    Cm = _rows(PLANT, meas)
    cv = np.concatenate([PLANT.output_row("v_p"), np.zeros(0)])
    for method in ("pid", "lqi", "state_feedback"):
        mg = vel_design[method]
        for i in range(2):
            for j in range(3):
                _, (Ad, Bd, Cd, Dd) = _point_arrays(mg, i, j)
                Acl, Br = _sampled_loop(vel_grid.A[i, j], vel_grid.B[i, j], Cm, Ad, Bd, Cd, Dd)
                c = np.concatenate([cv, np.zeros(Ad.shape[0])])
                # exact DC gain r -> v_p of the sampled loop (the x_p row is a pure
                # integrator of v_p: leave it out of the steady-state solve)
                keep = np.arange(Acl.shape[0]) != 0
                dc = c[keep] @ np.linalg.solve(np.eye(keep.sum()) - Acl[np.ix_(keep, keep)], Br[keep])
                assert dc == pytest.approx(1.0, abs=1e-9), (method, i, j)
                y = _step(Acl, Br, c, 3000)
                assert abs(y[-1] - 1.0) < 0.02, (method, i, j)
                assert np.max(y) <= 1.0 + 0.05 + 1e-6, (method, i, j, np.max(y))


def test_velocity_loop_without_pressures_is_limited_by_the_resonance(vel_grid):
    specs = DesignSpecs(loop="velocity", measured=("v_p", "x_p"), bandwidth=3.0, **BASE)
    gd = design_grid(vel_grid, specs, methods=("pi",))
    mg = gd["pi"]
    # margins kept, bandwidth reported: K_v < 2 zeta_h omega_h (about 0.5 Hz here)
    assert np.all(mg.margins["stable"]) and np.all(np.abs(mg.margins["pm"]) >= specs.phase_margin)
    assert np.all(np.minimum(mg.margins["gm_up"], -mg.margins["gm_low"]) >= 6.0)
    assert all(any("bandwidth" in f for f in fs) for fs in mg.failed.values()) and len(mg.failed) == 6
    wh, zh = vel_grid.metrics["omega_h"], vel_grid.metrics["zeta_h"]
    assert np.all(mg.margins["wc"] <= 2 * zh * wh)


def test_velocity_schedule_between_grid_points():
    # omega_h is lowest near mid-stroke: a grid without a mid-stroke position misses it and
    # the check between the points says so; with one the schedule is safe between points
    specs = DesignSpecs(loop="velocity", measured=("v_p", "p_A", "p_B"), bandwidth=3.0, **BASE)
    coarse = design_grid(linearize_grid(PLANT, np.array([0.1, 0.4]), load_pressures=np.array([-50e5, 100e5])),
                         specs, methods=("pid",))
    assert not coarse["pid"].failed
    ctrl = schedule(coarse, "pid")
    assert ctrl.inputs == ("r", "v_p", "p_A", "p_B", "one")
    rep = check_between_points(coarse, linearize_grid(PLANT, np.array([0.1, 0.25, 0.4]),
                                                      load_pressures=np.array([-50e5, 25e5, 100e5])), "pid")
    assert not rep.safe and any("x_p=0.25" in ln for ln in rep.lines())
    pos, pl = np.array([0.05, 0.15, 0.25, 0.35, 0.45]), np.array([-50e5, 25e5, 100e5])
    gd = design_grid(linearize_grid(PLANT, pos, load_pressures=pl), specs, methods=("pid",))
    assert not gd["pid"].failed
    fine = linearize_grid(PLANT, np.sort(np.concatenate([pos, pos[1:] / 2 + pos[:-1] / 2])),
                          load_pressures=np.array([-50e5, -12.5e5, 25e5, 62.5e5, 100e5]))
    rep = check_between_points(gd, fine, "pid")
    assert rep.safe, rep.lines()


def test_motor_speed_loop_on_a_single_position_grid():
    pm = _rebuild(PLANT, motor=Motor(displacement=20e-6, inertia=0.05, viscous_torque=0.05))
    grid = linearize_grid(pm, np.array([1.0]), load_pressures=np.array([0.0, 50e5, 100e5]))
    specs = DesignSpecs(loop="velocity", measured=("v_p", "p_A", "p_B"), bandwidth=3.0, **BASE)
    gd = design_grid(grid, specs, methods=("pid", "lqi"))
    for method in ("pid", "lqi"):
        assert gd[method].meets_specs.shape == (1, 3)
        assert not gd[method].failed, gd[method].failed
    ctrl = schedule(gd, "pid")
    assert ctrl.matrices_at((1.0, 25e5))[0].shape[0] == gd["pid"].Ad.shape[-1]


# ---------------------------------------------------------------------------
# force loop (load cell) and its load-pressure variant
# ---------------------------------------------------------------------------
def test_force_loop_on_a_spring_meets_specs_and_reaches_the_force(force_grid, force_design, env_plant):
    meas = ("F_L", "p_A", "p_B")
    Cm = _rows(env_plant, meas)
    cF = env_plant.output_row("F_L")
    for method in ("pid", "lqi", "state_feedback"):
        mg = force_design[method]
        assert mg.inputs[:2] == ("r", "F_L")
        assert not mg.failed, (method, mg.failed)
        for j in range(3):
            (Ak, Bk, Ck, Dk), (Ad, Bd, Cd, Dd) = _point_arrays(mg, 0, j)
            Acl, Br = _sampled_loop(force_grid.A[0, j], force_grid.B[0, j], Cm, Ad, Bd, Cd, Dd)
            c = np.concatenate([cF, np.zeros(Ad.shape[0])])
            dc = c @ np.linalg.solve(np.eye(Acl.shape[0]) - Acl, Br)
            assert dc == pytest.approx(1.0, abs=1e-9), (method, j)
            y = _step(Acl, Br, c, 3000)
            assert abs(y[-1] - 1.0) < 0.02 and np.max(y) <= 1.05 + 1e-6, (method, j, y[-1], np.max(y))
            if method == "pid":
                pm, gm = _dense_margins(force_grid.A[0, j], force_grid.B[0, j], Cm, Ak, Bk, Ck, Dk)
                _assert_close_conservative(mg, 0, 0, j, pm, gm)
    # the schedule over the load pressures is the local design at each grid point
    ctrl = schedule(force_design, "pid")
    assert ctrl.inputs[:2] == ("r", "F_L")
    for j, p in enumerate(force_grid.load_pressures):
        assert np.allclose(ctrl.matrices_at((0.25, p))[3][:, :-1], force_design["pid"].Dd[0, j])


def test_force_loop_on_load_pressure_regulates_p_L_exactly(force_grid, env_plant):
    # no load cell: the force loop controls p_L (thesis 2.2.2.2); in the linear model at rest
    # the environment force then follows A_A p_L (the friction error is a nonlinear effect)
    specs = DesignSpecs(loop="force", measured=("p_L",), bandwidth=3.0, **BASE)
    assert specs.controlled == "p_L"
    gd = design_grid(force_grid, specs, methods=("lqi", "pi"))
    assert not gd["lqi"].failed, gd["lqi"].failed
    Cm = _rows(env_plant, ("p_L",))
    for method in ("lqi", "pi"):
        mg = gd[method]
        assert np.all(mg.margins_discrete["stable"])
        for j in range(3):
            _, (Ad, Bd, Cd, Dd) = _point_arrays(mg, 0, j)
            Acl, Br = _sampled_loop(force_grid.A[0, j], force_grid.B[0, j], Cm, Ad, Bd, Cd, Dd)
            xs = np.linalg.solve(np.eye(Acl.shape[0]) - Acl, Br)[:6]
            assert env_plant.output_row("p_L") @ xs == pytest.approx(1.0, abs=1e-9)
            assert env_plant.output_row("F_L") @ xs == pytest.approx(PLANT.areas[0], rel=1e-6)


def test_pressure_loop_i_pd_weight_needs_a_state_signal(force_grid):
    specs = DesignSpecs(loop="pressure", measured=("p_L",), bandwidth=3.0, **BASE)
    with pytest.raises(ValueError, match="reference_weight"):
        design_grid(force_grid, specs, methods=("state_feedback",), reference_weight=0.5)


# ---------------------------------------------------------------------------
# pieces
# ---------------------------------------------------------------------------
def test_pi_structure_clamps_to_the_integrating_amplifier_on_type0_plants():
    wc, phi = 10.0, np.radians(-120.0)           # a type-0 plant at phase 0: PM 60 needs -120 deg
    assert np.isnan(pidmod.structure_at("pi", wc, phi)[0])
    wi, wd = pidmod.structure_at("pi", wc, phi, clamp=True)
    assert wi == pytest.approx(wc * np.tan(pidmod.MAX_INTEGRAL_LAG)) and np.isinf(wd)
    # a phase the structure can give is unchanged by the clamp
    for kind in ("pi", "pid"):
        a = pidmod.structure_at(kind, wc, np.radians(-30.0))
        b = pidmod.structure_at(kind, wc, np.radians(-30.0), clamp=True)
        assert np.allclose(a, b)


def test_specs_force_loop_controls_the_load_cell_when_measured():
    assert DesignSpecs(loop="force", measured=("F_L", "p_L")).controlled == "F_L"
    assert DesignSpecs(loop="force", measured=("p_L",)).controlled == "p_L"
    assert DesignSpecs(loop="pressure", measured=("p_L", "F_L")).controlled == "p_L"
    with pytest.raises(ValueError, match="controlled"):
        DesignSpecs(loop="velocity", measured=("x_p",))
    with pytest.raises(ValueError, match="'F_L'"):
        DesignSpecs(loop="force", measured=("p_A", "p_B"))


def test_force_trim_comes_from_the_grid_outputs_when_it_has_them(force_grid):
    # F_L = k_e (x_p - x_e) + c_e v_p has an offset C x0 does not carry: a grid's own output
    # values at the trims (attribute y0, grid + (n_y,)) are the trims of r and F_L
    import types
    iF = force_grid.outputs.index("F_L")
    y0 = np.einsum("abyi,abi->aby", force_grid.C, force_grid.ops.x)
    y0[..., iF] -= K_E * 0.25                                    # the specimen's x_e
    keys = ("A", "B", "C", "scaling", "ops", "coords", "axis_names", "metrics", "states", "outputs")
    g = types.SimpleNamespace(**{k: getattr(force_grid, k) for k in keys}, y0=y0)
    bare = types.SimpleNamespace(**{k: getattr(force_grid, k) for k in keys})     # no trims of its own
    specs = DesignSpecs(loop="force", measured=("F_L", "p_A", "p_B"), bandwidth=3.0, **BASE)
    with_y0, plain = (design_grid(gr, specs, methods=("pid",))["pid"] for gr in (g, bare))
    assert np.allclose(with_y0.w0[..., 0], y0[..., iF]) and np.allclose(with_y0.w0[..., 1], y0[..., iF])
    assert np.allclose(plain.w0[..., :2] - with_y0.w0[..., :2], K_E * 0.25)
    # linearize_grid carries the outputs at the trims itself (y0, row_trims): the same trims as with y0
    own = design_grid(force_grid, specs, methods=("pid",))["pid"]
    assert np.allclose(own.w0[..., :2], with_y0.w0[..., :2], rtol=1e-12, atol=1e-6)
    # the loop is the same; at its trim inputs the command is the trimmed opening either way
    for mg in (with_y0, plain):
        u_at_trim = mg.u_offset + np.einsum("abj,abj->ab", mg.Dd[..., 0, :], mg.w0)
        assert np.allclose(u_at_trim, force_grid.ops.u[..., 0], atol=1e-12)
    assert np.allclose(with_y0.Dd, plain.Dd) and np.allclose(with_y0.Bd, plain.Bd)


def test_force_loop_reads_the_load_cell_row_from_the_grid_rows(env_plant, force_design):
    # a grid linearized for x_p only still carries F_L in its rows (linearize.signal_rows)
    grid = linearize_grid(env_plant, np.array([0.25]), load_pressures=np.array([0.0, 50e5, 100e5]))
    assert "F_L" not in grid.outputs
    specs = DesignSpecs(loop="force", measured=("F_L", "p_A", "p_B"), bandwidth=3.0, **BASE)
    mg = design_grid(grid, specs, methods=("pid",))["pid"]
    ref = force_design["pid"]
    assert mg.inputs == ref.inputs and not mg.failed
    for k in ("Kp", "Ki", "K_pL"):
        assert np.allclose(mg.gains[k], ref.gains[k], rtol=1e-9)
