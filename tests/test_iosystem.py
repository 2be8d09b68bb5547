"""The scheduled controller as a continuous-time python-control system (servo_design.scheduled_iosystem).

References: the trimmed valve opening of :func:`servo_design.trim` (the controller at rest at a
grid point's trim), the interpolation rule written out in the test (between points), and the
sampled law run by :func:`servo_design.simulate` on the compiled plant (closed loop).
Budget: ~15 s in all (design ~2 s; five ``ct.input_output_response`` runs of 0.2-0.3 s, 1-2 s each).
"""
from __future__ import annotations

import numpy as np
import pytest

import servo_design as sd
from servo_design.sim.closed_loop import rest_state

ct = pytest.importorskip("control")

STEP = 5e-3          # [m], a small step: the valve does not saturate (|u_v| <= 0.15)
DURATION = 0.2       # [s]


@pytest.fixture(scope="module")
def setup():
    import yaml
    raw = yaml.safe_load(open("configs/industrial-63-36.yaml"))
    raw["operating_grid"] = {"positions": ["100 mm", "250 mm", "400 mm"], "load_pressures": ["0 bar", "60 bar"]}
    cfg = sd.parse_config(raw)
    plant = cfg.build_plant()
    grid = sd.linearize_grid(plant, cfg.grid_positions, load_pressures=cfg.grid_load_pressures,
                             outputs=("x_p", "p_A", "p_B"))
    gd = sd.design_grid(grid, cfg.design_specs(), ["pid", "lqi"])
    return plant, grid, gd, cfg


def test_interface_and_units(setup):
    plant, grid, gd, _ = setup
    K = sd.scheduled_iosystem(gd, "pid", filter_tau=0.05)
    assert isinstance(K, ct.NonlinearIOSystem) and K.isctime()
    assert K.input_labels == ["r", "x_p", "p_A", "p_B", "p_L"]        # p_L: the scheduling signal
    assert K.output_labels == ["u_v"] and K.state_labels[-1] == "p_L_f"
    assert K.signal_units["p_A"] == "Pa" and K.signal_units["u_v"] == "-"
    assert np.array_equal(K.initial_state(3e5), np.r_[np.zeros(K.nstates - 1), 3e5])
    K0 = sd.scheduled_iosystem(gd, "pid")
    assert K0.state_labels == [f"z{k}" for k in range(gd["pid"].A.shape[-1])]
    # the valve limit: a 1 m error saturates the command at the spec's limit
    u_lim = gd.specs.valve_command_limit
    assert K0.output(0.0, np.zeros(K0.nstates), [0.25 + 1.0, 0.25, 5e6, 5e6, 0.0])[0] == u_lim
    assert K0.output(0.0, np.zeros(K0.nstates), [0.25 - 1.0, 0.25, 5e6, 5e6, 0.0])[0] == -u_lim


@pytest.mark.parametrize("i, j", [(0, 0), (1, 1), (2, 0)])
def test_at_rest_at_a_grid_point_it_holds_the_trimmed_opening(setup, i, j):
    """z = 0 at a grid point's trim: u_v is the opening that holds the plant there (trim, independent)."""
    plant, grid, gd, _ = setup
    x_p, p_L = gd.coords[0][i], gd.coords[1][j]
    op = sd.trim(plant, x_p, p_L=p_L)
    for method in ("pid", "lqi"):
        K = sd.scheduled_iosystem(gd, method)
        u = K.output(0.0, np.zeros(K.nstates), [x_p, x_p, float(op.p_A), float(op.p_B), float(op.p_L)])[0]
        assert u == pytest.approx(float(op.u[0]), abs=1e-9), method
        # ... and it is at rest there: no state moves
        dz = K.dynamics(0.0, np.zeros(K.nstates), [x_p, x_p, float(op.p_A), float(op.p_B), float(op.p_L)])
        assert np.abs(dz).max() < 1e-6 * max(1.0, np.abs(gd[method].B[i, j]).max()), method


def test_between_grid_points_the_gains_interpolate_and_the_trims_are_held(setup):
    """At x_p between two positions: D and the trimmed opening interpolated linearly, the signal
    trims w0 of the nearest grid point (the rule of the sampled schedule), written out here."""
    plant, grid, gd, _ = setup
    mg = gd["pid"]
    x = 0.2                                              # between 0.1 and 0.25, nearer 0.25
    t = (x - 0.1) / 0.15
    j = 0                                                # at the p_L = 0 grid column
    u0 = mg.u_offset + np.einsum("abj,abj->ab", mg.Dd[..., 0, :], mg.w0)     # trimmed openings
    D = (1 - t) * mg.D[0, j, 0] + t * mg.D[1, j, 0]
    w0 = mg.w0[1, j]                                     # nearest grid point: x_p = 0.25
    w = np.array([x + 1e-3, x, 6e6, 6e6 / plant.area_ratio])   # r, x_p, p_A, p_B: p_L = 0, this column
    expected = (1 - t) * u0[0, j] + t * u0[1, j] + D @ (w - w0)
    K = sd.scheduled_iosystem(gd, "pid")
    got = K.output(0.0, np.zeros(K.nstates), [*w, w[2] - plant.area_ratio * w[3]])[0]
    assert got == pytest.approx(expected, rel=1e-12, abs=1e-12)


def _sampled_and_continuous(plant, gd, method, x_start, step=STEP, duration=DURATION, anti_windup=True):
    from servo_design.stages import schedule_filter
    tau = schedule_filter(gd, method)
    K = sd.scheduled_iosystem(gd, method, filter_tau=tau)
    if not anti_windup:
        K.Aw = np.zeros_like(K.Aw)
    G = plant.to_iosystem(outputs=("x_p", "p_A", "p_B", "p_L"))
    loop = ct.interconnect([G, K], inplist=["r", "F_ext"], outlist=["x_p", "u_v"])
    x0, _, conv = rest_state(plant, x_start, plant.load.force)
    assert conv
    T = np.linspace(0.0, duration, 801)
    U = np.vstack([np.full_like(T, x_start + step), np.full_like(T, plant.load.force)])
    res = ct.input_output_response(loop, T, U, X0=[x0, K.initial_state(x0[2] - plant.area_ratio * x0[3])],
                                   solve_ivp_method="LSODA",
                                   solve_ivp_kwargs={"rtol": 1e-6, "atol": 1e-9})
    assert res.success
    sim = sd.simulate(plant, sd.schedule(gd, method, filter_tau=tau),
                      sd.make_scenario("step", start=x_start, size=step, duration=duration))
    return T, res.outputs[0] - x_start, sim.t, sim.x[:, 0] - x_start, sim.u, res.outputs[1]


def _linear_difference(grid, gd, method, i, j, lag):
    """The sampling's own effect on the step, on the loops linearized at grid point (i, j): the
    continuous law's loop against the sampled law's (plant ZOH-sampled, python-control), as
    (largest difference with the continuous response delayed by ``lag``, final value, peak) / STEP."""
    mg = gd[method]
    G = grid.ss(i, j, scaled=True)[["x_p", "p_A", "p_B"], "u_v"]
    G.name = "G"
    Kc = ct.ss(mg.A[i, j], mg.B[i, j], mg.C[i, j], mg.D[i, j], inputs=list(mg.inputs), outputs=["u_v"], name="K")
    Kd = gd.controller_ss(method, i, j)
    Kd.name = "K"
    Gd = ct.c2d(G, Kd.dt, "zoh")
    Gd.name = "G"
    T = np.linspace(0.0, DURATION, 801)
    yc = ct.step_response(ct.interconnect([G, Kc], inplist=["r"], outlist=["x_p"]), T).outputs
    yd = ct.step_response(ct.interconnect([Gd, Kd], inplist=["r"], outlist=["x_p"]),
                          np.arange(0.0, DURATION + 1e-9, Kd.dt)).outputs
    td = np.arange(yd.size) * Kd.dt
    return (np.abs(np.interp(td, T + lag, yc, left=0.0) - yd).max(), abs(yc[-1] - yd[-1]),
            abs(yc.max() - yd.max()))


@pytest.mark.parametrize("method, x_start, i", [("pid", 0.25, 1), ("pid", 0.2, 1), ("lqi", 0.2, 1)])
def test_closed_loop_with_the_plant_follows_the_sampled_law(setup, method, x_start, i):
    """ct.interconnect with plant.to_iosystem() steps like the sampled law in servo_design.simulate.

    At a grid point (x_p = 0.25 m, p_L = 0) and between positions (0.2 m; its nearest grid
    point is i). The sampled law acts (d + 1/2) T_s later than the continuous one (d samples of
    computation delay, half a sample of hold): 1.5 ms here, up to 6 % of the step where the
    piston moves fastest (~0.2 m/s). Shifted by that lag, what is left is the sampling's effect
    on the loop itself (less damping of the hydraulic mode). Its size is measured on the
    linearized loops at the grid point, continuous against sampled
    (:func:`_linear_difference`, 0.8 to 3.5 % of the step); the nonlinear loops must agree as
    closely, with 50 % for what the linearization leaves out (friction, the valve's curve, the
    schedule moving during the step). So must the final value and the peak, unshifted.
    """
    plant, grid, gd, _ = setup
    T, x_ct, t_s, x_s, u_s, _ = _sampled_and_continuous(plant, gd, method, x_start)
    d = int(gd[method].info["computation_delay"])
    lag = (d + 0.5) * gd.specs.sample_time
    lin_err, lin_final, lin_peak = _linear_difference(grid, gd, method, i, 0, lag)
    err = np.abs(np.interp(t_s, T + lag, x_ct, left=0.0) - x_s).max() / STEP
    print(f"{method} at {x_start}: shifted difference {err:.2%} (linear {lin_err:.2%}), final "
          f"{x_ct[-1] / STEP:.4f} vs {x_s[-1] / STEP:.4f} (linear {lin_final:.2%}), peak {x_ct.max() / STEP:.4f} "
          f"vs {x_s.max() / STEP:.4f} (linear {lin_peak:.2%})")
    assert err < 1.5 * lin_err
    assert abs(x_ct[-1] - x_s[-1]) / STEP < 1.5 * lin_final
    assert abs(x_ct.max() - x_s.max()) / STEP < 1.5 * lin_peak
    assert np.abs(u_s).max() < gd.specs.valve_command_limit      # small step: linear valve range
    assert x_s[-1] > 0.5 * STEP                                  # and it does move towards the target


def test_a_saturating_step_winds_up_as_little_as_the_sampled_law(setup):
    """A 100 mm step saturates the valve for about a third of 0.3 s: the continuous
    back-calculation (rate a / T_s) ends where the sampled law's does, the law without it
    far off (its integrator winds up). While saturated both command the valve limit; the
    sampled law leaves saturation up to (d + 1/2) T_s later, the piston then at most at its
    full-opening speed: the final positions may differ by twice v_max (d + 1/2) T_s."""
    plant, grid, gd, cfg = setup
    step, duration = 0.1, 0.3
    T, x_ct, t_s, x_s, u_s, u_ct = _sampled_and_continuous(plant, gd, "pid", 0.15, step, duration)
    sat_ct = np.mean(np.abs(u_ct) >= gd.specs.valve_command_limit)
    sat_s = np.mean(np.abs(u_s) >= gd.specs.valve_command_limit)
    assert 0.2 < sat_s < 0.5 and abs(sat_ct - sat_s) < 0.02
    lag = (gd["pid"].info["computation_delay"] + 0.5) * gd.specs.sample_time
    tol = 2 * cfg.derived()["v_max_extend"] * lag
    print(f"final: continuous {x_ct[-1] * 1e3:.2f} mm, sampled {x_s[-1] * 1e3:.2f} mm (tolerance {tol * 1e3:.2f} mm)")
    assert abs(x_ct[-1] - x_s[-1]) < tol
    x_wound = _sampled_and_continuous(plant, gd, "pid", 0.15, step, duration, anti_windup=False)[1]
    assert abs(x_wound[-1] - x_s[-1]) > 10 * tol


def test_plant_iosystem_gives_the_valve_states_and_units(setup):
    plant = setup[0]
    P = plant.to_iosystem(outputs=("x_p", "x_v", "p_L"))
    x = np.array([0.2, 0.01, 8e6, 4e6, 0.3, -2.0])
    y = P.output(0.0, x, [0.0, 0.0])
    np.testing.assert_array_equal(y, [0.2, 0.3, 8e6 - plant.area_ratio * 4e6])
    assert P.signal_units == {"x_p": "m", "v_p": "m/s", "p_A": "Pa", "p_B": "Pa", "x_v": "-", "v_v": "1/s",
                              "u_v": "-", "F_ext": "N", "p_L": "Pa"}
    with pytest.raises(ValueError, match="outputs: 'q_A'"):
        plant.to_iosystem(outputs=("q_A",))
