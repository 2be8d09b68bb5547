"""servo-design identify on dedicated experiments: a closed-loop log, friction ramps, valve-lap sweeps, and
two experiments fitted together against either alone.

The data come from the independent model of tests/test_identification.py
(the plant's equations written again and integrated by plain
``scipy.integrate.solve_ivp``, not the project's kernel), here with Stribeck
friction, a lapped valve and, for the closed-loop log, a sampled controller law
written in the test. Noise: 5 um on x_p, 0.3 bar on p_A and p_B.
Budget: ~20 s for the file (small records at 2 kHz, Jacobian intervals; ~12 s CPU here).
"""
from __future__ import annotations

import json
from pathlib import Path
import warnings

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from servo_design.cli import main
from servo_design.config import load_config
from servo_design.datafiles import write_signals
from servo_design.identification.workflow import prepare_identification, run_identification
from test_identification import CONFIG, TS, independent_model

ATOL = [1e-10, 1e-9, 1.0, 1.0, 1e-10, 1e-8]
#: What the steps of tests/test_identification.py identify; known here (the config holds them).
KNOWN = {"fluid.bulk_modulus.value": 1.1e9, "friction.viscous": 4000.0, "valve.rated_flow": 18.0 / 60000}


def rig_config(folder, **values) -> str:
    """The recovery rig's config with the known values (or ``values``) and Jacobian intervals, written out."""
    v = {**KNOWN, "friction.coulomb": 0.0, "friction.static": 0.0, "valve.lap": 0.0, **values}
    text = (CONFIG.replace("bulk_modulus: 1.5 GPa", f"bulk_modulus: {v['fluid.bulk_modulus.value']!r} Pa")
            .replace("rated_flow: 25 l/min", f"rated_flow: {v['valve.rated_flow']!r} m^3/s")
            .replace("lap: 0 %", f"lap: {v['valve.lap']!r}")
            .replace("viscous: 2500 N*s/m, coulomb: 0 N, static: 0 N",
                     f"viscous: {v['friction.viscous']!r} N*s/m, coulomb: {v['friction.coulomb']!r} N, "
                     f"static: {v['friction.static']!r} N"))
    text += "identification: {intervals: jacobian, noise: {x_p: 5 um, p_A: 0.3 bar, p_B: 0.3 bar}}\n"
    path = folder / "rig.yaml"
    path.write_text(text)
    return str(path)


def noisy(t, X, rng):
    return [("x_p", "mm", 1e3 * (X[:, 0] + 5e-6 * rng.standard_normal(t.size))),
            ("p_A", "bar", 1e-5 * (X[:, 2] + 3e4 * rng.standard_normal(t.size))),
            ("p_B", "bar", 1e-5 * (X[:, 3] + 3e4 * rng.standard_normal(t.size)))]


def at_rest(model, x_p):
    """The independent model's rest state at ``x_p``, checked (with an overlap fsolve stalls at ~1e-9 Pa/s)."""
    rhs, rest = model
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        s0 = rest(x_p)
    assert np.all(np.abs(rhs(0.0, s0, s0[4])[:4]) < [1e-12, 1e-6, 1.0, 1.0])
    return s0


def sweep_record(model, knots, seed, x_p=0.15):
    """A record of a piecewise-linear command through ``knots`` [(t, u), ...] from rest at ``x_p``.

    The model is driven by the continuous command; the file logs, per sample
    interval, its value at the interval's midpoint, so that the simulator's
    zero-order hold passes the same valve-command integral over every interval.
    """
    rhs, rest = model
    s0 = at_rest(model, x_p)
    tk, uk = np.array(knots, float).T
    uk = uk + s0[4]                             # about the rest command (the spool where it rests)
    t = np.arange(int(round(tk[-1] / TS)) + 1) * TS
    sol = solve_ivp(lambda tt, s: rhs(tt, s, float(np.interp(tt, tk, uk))), (0.0, t[-1]), s0, method="LSODA",
                    t_eval=t, rtol=1e-9, atol=ATOL)
    assert sol.success
    u = np.interp(t + TS / 2, tk, uk)
    return [("t", "s", t), ("u_v", "-", u)] + noisy(t, sol.y.T, np.random.default_rng(seed))


def fit(cfg_path, files, keys):
    cfg = load_config(cfg_path)
    return run_identification(prepare_identification(cfg, cfg_path, [str(f) for f in files], fit=keys),
                              progress=False)


# =============================================================================
# friction from a slow ramp, lap from a slow sweep through zero
# =============================================================================
def test_coulomb_and_static_friction_from_a_slow_ramp(tmp_path):
    truth = {"friction.coulomb": 300.0, "friction.static": 200.0}
    model = independent_model(KNOWN["fluid.bulk_modulus.value"], KNOWN["friction.viscous"],
                              KNOWN["valve.rated_flow"], coulomb=300.0, static=200.0, stribeck=0.01)
    # the velocity swept slowly through 0 and the Stribeck region (c_s = 10 mm/s) up to ~25 mm/s, both ways
    write_signals(tmp_path / "ramp.csv", sweep_record(model, [(0, 0), (0.02, 0), (0.35, 0.09), (1.0, -0.09),
                                                             (1.2, 0)], 4))
    cfg = rig_config(tmp_path, **{"friction.coulomb": 200.0, "friction.static": 300.0})    # 33 % and 50 % off
    run = fit(cfg, [tmp_path / "ramp.csv"], list(truth))
    for key, value in truth.items():
        assert abs(run.estimates[key] / value - 1) < 0.10, (key, run.estimates[key], value)


@pytest.mark.parametrize("lap", [0.02, -0.02])
def test_valve_lap_from_a_slow_sweep_through_zero(tmp_path, lap):
    model = independent_model(KNOWN["fluid.bulk_modulus.value"], KNOWN["friction.viscous"],
                              KNOWN["valve.rated_flow"], lap=lap)
    write_signals(tmp_path / "sweep.csv", sweep_record(model, [(0, 0), (0.02, 0), (0.2, -0.06), (0.6, 0.06),
                                                              (0.8, 0)], 5))
    run = fit(rig_config(tmp_path), [tmp_path / "sweep.csv"], ["valve.lap"])      # from a critical centre
    assert abs(run.estimates["valve.lap"] - lap) < 0.001, (run.estimates["valve.lap"], lap)


# =============================================================================
# a closed-loop log: r and the measured signals, no u_v
# =============================================================================
def closed_loop_record(model, controller, steps, duration, seed):
    """A position loop run on the independent model: the controller's law written here, its tables read.

    Per sample n: ``w = [r, x_p, 1]`` at t_n, ``u = Cd z + Dd w`` (clipped) held
    to t_{n+1}, ``z <- Ad z + Bd w``, the matrices interpolated linearly in the
    sampled x_p (the controller is scheduled over position, one load point).
    """
    assert controller.inputs == ("r", "x_p", "one") and controller.schedule[0] == "x_p"
    assert len(controller.schedule_grid[1]) == 1 and controller.Aw is None and controller.schedule_tau == 0
    assert controller.sample_time == TS
    grid = controller.schedule_grid[0]

    def at(M, y):
        cols = M[:, 0].reshape(grid.size, -1).T
        return np.array([np.interp(y, grid, c) for c in cols]).reshape(M.shape[2:])
    rhs, _ = model
    s = at_rest(model, 0.15)
    t = np.arange(int(round(duration / TS)) + 1) * TS
    r = np.full(t.size, 0.15)
    for t0, v in steps:
        r[t >= t0 - 1e-12] = v
    X = np.zeros((t.size, 6))
    X[0] = s
    z = np.zeros(controller.n_states) if controller.z0 is None else np.array(controller.z0, float)
    for n in range(t.size - 1):
        w = np.array([r[n], s[0], 1.0])
        Ad, Bd, Cd, Dd = (at(M, s[0]) for M in (controller.Ad, controller.Bd, controller.Cd, controller.Dd))
        u = float(np.clip((Cd @ z + Dd @ w)[0] + controller.u_offset, -controller.u_limit, controller.u_limit))
        z = Ad @ z + Bd @ w
        sol = solve_ivp(rhs, (t[n], t[n + 1]), s, method="LSODA", args=(u,), rtol=1e-9, atol=ATOL)
        assert sol.success
        s = X[n + 1] = sol.y[:, -1]
    return [("t", "s", t), ("r", "mm", 1e3 * r)] + noisy(t, X, np.random.default_rng(seed))


def test_closed_loop_log_is_fitted_by_simulating_the_loop(tmp_path, capsys):
    from servo_design.stages import scheduled_controller
    # the catalogue plant (bulk modulus 1.5 GPa, 25 l/min) designs the loop on the machine and starts the fit
    start = {"fluid.bulk_modulus.value": 1.5e9, "valve.rated_flow": 25.0 / 60000}
    cfg_path = rig_config(tmp_path, **start)
    cfg = load_config(cfg_path)
    ctrl = scheduled_controller(cfg, "p", cfg.build_plant())
    model = independent_model(KNOWN["fluid.bulk_modulus.value"], KNOWN["friction.viscous"], KNOWN["valve.rated_flow"])
    write_signals(tmp_path / "loop.csv", closed_loop_record(model, ctrl, [(0.01, 0.16), (0.12, 0.145)], 0.25, 6))
    out = tmp_path / "out"
    assert main(["identify", cfg_path, "--data", str(tmp_path / "loop.csv"), "--controller", "p",
                 "--fit", *start, "--out", str(out), "--formats", "html", "--quiet"]) == 0
    doc = json.loads((out / "identification.json").read_text())
    assert doc["provenance"]["controller"] == "p"
    for key, tol in (("fluid.bulk_modulus.value", 0.03), ("valve.rated_flow", 0.01)):
        p = doc["parameters"][key]
        assert abs(p["initial"] / KNOWN[key] - 1) >= 0.3
        assert abs(p["estimate"] / KNOWN[key] - 1) < tol, (key, p["estimate"], KNOWN[key])
    assert min(doc["fit"]["experiments"][0]["fit_pct"].values()) > 90
    Path(cfg_path).write_text(Path(cfg_path).read_text().replace("intervals: jacobian", "intervals: jacobian, segments: 2"))
    assert main(["identify", cfg_path, "--data", str(tmp_path / "loop.csv"), "--controller", "p", "--fit", *start,
                 "--out", str(tmp_path / "out2"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "is a closed-loop log" in err and len(err.strip().splitlines()) == 1


# =============================================================================
# two experiments together against either alone, on a held-out third
# =============================================================================
def steps(levels, duration):
    """Knots of a command staircase [(t, u), ...] with 1 ms edges."""
    knots = [(0.0, 0.0)]
    for t0, u in levels:
        knots += [(t0, knots[-1][1]), (t0 + 0.001, u)]
    return knots + [(duration, knots[-1][1])]


def test_two_positions_fitted_together_beat_either_alone_on_a_third(tmp_path):
    # At one position a chamber's pressure sees only E / V(x_p): the bulk modulus and the two dead volumes
    # lie on a ridge. Steps at two positions separate them; the check is a third position.
    truth = {"fluid.bulk_modulus.value": KNOWN["fluid.bulk_modulus.value"], "cylinder.dead_volume_a": 1e-4,
             "cylinder.dead_volume_b": 1e-4}
    model = independent_model(KNOWN["fluid.bulk_modulus.value"], KNOWN["friction.viscous"], KNOWN["valve.rated_flow"])
    command = steps([(0.01, 0.1), (0.04, -0.1), (0.07, 0.0)], 0.1)
    for name, x_p, seed in (("near_a", 0.07, 11), ("near_b", 0.23, 12), ("middle", 0.15, 13)):
        write_signals(tmp_path / f"{name}.csv", sweep_record(model, command, seed, x_p=x_p))
    cfg = rig_config(tmp_path, **{"fluid.bulk_modulus.value": 1.5e9})
    text = Path(cfg).read_text().replace("dead_volume_a: 0.1 l, dead_volume_b: 0.1 l",
                                         "dead_volume_a: 0.14 l, dead_volume_b: 0.14 l")       # 36 %, 40 % off
    Path(cfg).write_text(text)
    runs = {}
    for files in (("near_a",), ("near_b",), ("near_a", "near_b")):
        c = load_config(cfg)
        runs[files] = run_identification(prepare_identification(
            c, cfg, [str(tmp_path / f"{f}.csv") for f in files], fit=list(truth),
            validate=[str(tmp_path / "middle.csv")]), progress=False)
    both = runs[("near_a", "near_b")]
    for key, value in truth.items():
        assert abs(both.estimates[key] / value - 1) < 0.02, (key, both.estimates[key], value)
    held_out = both.validation_stats[0]["fit_pct"]
    assert set(held_out) == {"x_p", "p_A", "p_B"}
    for alone in (runs[("near_a",)], runs[("near_b",)]):
        assert any("not separable" in w for w in alone.warnings), alone.warnings
        for signal, pct in alone.validation_stats[0]["fit_pct"].items():
            assert held_out[signal] > pct + 1.0, (signal, held_out[signal], pct)


def test_load_force_with_the_pressures_not_measured(tmp_path):
    # Where p_A and p_B are not logged the start pressures are the trim of each trial plant, which moves
    # with the load force (a trim kept from the first plant held them at the starting guess's force).
    model = independent_model(KNOWN["fluid.bulk_modulus.value"], KNOWN["friction.viscous"], KNOWN["valve.rated_flow"],
                              force=2000.0)
    rec = sweep_record(model, steps([(0.01, 0.1), (0.06, -0.1), (0.11, 0.0)], 0.15), 14)
    write_signals(tmp_path / "x_only.csv", [c for c in rec if c[0] in ("t", "u_v", "x_p")])
    cfg = rig_config(tmp_path)
    Path(cfg).write_text(Path(cfg).read_text().replace("load: {mass: 200 kg}", "load: {mass: 200 kg, force: 1 kN}"))
    run = fit(cfg, [tmp_path / "x_only.csv"], ["load.force"])
    assert abs(run.estimates["load.force"] / 2000.0 - 1) < 0.03, run.estimates


# =============================================================================
# multiple shooting
# =============================================================================
def test_multiple_shooting_recovers_what_single_shooting_does(tmp_path):
    # A 1 s record of x_p alone under a 2 kN load, fitted in 4 segments, each from its own fitted start
    # state, joined by the continuity defects: the estimates match the truth, and the whole record
    # simulated from its start with them (the fit % reported) matches the data.
    model = independent_model(KNOWN["fluid.bulk_modulus.value"], KNOWN["friction.viscous"], KNOWN["valve.rated_flow"],
                              force=2000.0)
    rec = sweep_record(model, steps([(0.05, 0.02), (0.25, -0.02), (0.45, 0.02), (0.65, -0.02), (0.85, 0.0)], 1.0),
                       15)
    write_signals(tmp_path / "long.csv", [c for c in rec if c[0] in ("t", "u_v", "x_p")])
    cfg = rig_config(tmp_path, **{"valve.rated_flow": 25.0 / 60000})
    Path(cfg).write_text(Path(cfg).read_text().replace("load: {mass: 200 kg}", "load: {mass: 200 kg, force: 1 kN}")
                         .replace("intervals: jacobian", "intervals: jacobian, segments: 4"))
    run = fit(cfg, [tmp_path / "long.csv"], ["load.force", "valve.rated_flow"])
    assert abs(run.estimates["load.force"] / 2000.0 - 1) < 0.03, run.estimates
    assert abs(run.estimates["valve.rated_flow"] / KNOWN["valve.rated_flow"] - 1) < 0.01, run.estimates
    assert len(run.fit_stats) == 1 and run.fit_stats[0]["fit_pct"]["x_p"] > 95
