"""Robustness corners in the verdict, and the computation delay in the sampled law.

References: the closed form of a one-sample delay (z^-1 leaves |L| alone and lags the phase
by omega T_s), a shift register written out in the test, the row scaling that a factor on
E'(p) makes at a trim (the pressure rates are E'(p) times a flow balance that is zero
there), the Lee model with E_max scaled (another route to the same plant), and the closed
loop rebuilt with python-control. Time budget: about 10 s in all (one-point grids).
"""
from __future__ import annotations

import dataclasses
from pathlib import Path

import control as ct
import numpy as np
import pytest

from servo_design.analysis import robust
from servo_design.config import ConfigError, load_config, load_config_text
from servo_design.controller import with_computation_delay
from servo_design.design.schedule import design_grid, sampled_margins_on
from servo_design.design.specs import DesignSpecs, margin_failures
from servo_design.margins import phase_margin_deg
from servo_design.stages import design_points, robustness_check, trim_and_linearize

CFG = Path(__file__).resolve().parents[1] / "configs" / "industrial-63-36.yaml"


@pytest.fixture(scope="module")
def plant():
    return load_config(CFG).build_plant()


def _lin(plant, positions=(0.25,), loads=(0.0,)):
    return trim_and_linearize(plant, np.asarray(positions, float), np.asarray(loads, float), "p_L")


def test_delay_states_are_a_shift_of_the_command():
    """with_computation_delay(d) outputs exactly the undelayed command d samples late."""
    rng = np.random.default_rng(3)
    A = 0.5 * rng.standard_normal((3, 3)) / 3
    B, C, D = rng.standard_normal((3, 2)), rng.standard_normal((1, 3)), rng.standard_normal((1, 2))
    w = rng.standard_normal((40, 2))
    for d in (0, 1, 3):
        Ad, Bd, Cd, Dd = with_computation_delay(A, B, C, D, d)
        assert Ad.shape == (3 + d, 3 + d) and (d == 0 or not np.any(Dd))
        z, zd, u, ud = np.zeros(3), np.zeros(3 + d), [], []
        for wk in w:
            u.append((C @ z + D @ wk).item())
            z = A @ z + B @ wk
            ud.append((Cd @ zd + Dd @ wk).item())
            zd = Ad @ zd + Bd @ wk
        assert np.allclose(ud[d:], u[:len(u) - d], rtol=0, atol=1e-12) and not np.any(ud[:d])
    with pytest.raises(ValueError, match="whole number"):
        with_computation_delay(A, B, C, D, 1.5)


def test_one_sample_delay_lags_every_crossing_by_omega_ts(plant):
    """Same controller, with and without one sample of delay: each gain crossover keeps its
    frequency (|z^-1| = 1) and its PM drops by omega_c T_s, wrapped to [-180, 180).

    Tolerance: the crossings are refined to 1e-12 in log omega on the exact response, so
    frequencies agree to 1e-9 and margins to 1e-6 deg; the closed form is exact."""
    lin = _lin(plant, positions=(0.1, 0.4), loads=(0.0,))
    specs = DesignSpecs(measured=("x_p", "p_A", "p_B"), computation_delay=0)
    gd = design_grid(lin, specs, ["pid"])
    mg = gd["pid"]
    delayed = dataclasses.replace(mg, **dict(zip(("Ad", "Bd", "Cd", "Dd"),
                                                 with_computation_delay(mg.Ad, mg.Bd, mg.Cd, mg.Dd, 1))))
    gd1 = dataclasses.replace(gd, methods={"pid": delayed})
    _, cr1 = sampled_margins_on(gd1, lin, "pid", crossings=True)
    _, cr0 = sampled_margins_on(gd, lin, "pid", crossings=True)
    n = 0
    for i in range(2):
        g0 = [c for c in cr0[i][0] if c.type == "gain"]
        g1 = [c for c in cr1[i][0] if c.type == "gain"]
        assert len(g0) == len(g1) >= 1
        for a, b in zip(g0, g1):
            assert b.frequency_hz == pytest.approx(a.frequency_hz, rel=1e-9)
            lag = np.degrees(2 * np.pi * a.frequency_hz * specs.sample_time)
            want = float(phase_margin_deg(np.exp(1j * np.radians(a.margin - 180.0 - lag))))
            assert b.margin == pytest.approx(want, abs=1e-6)
            n += 1
    assert n >= 2
    # and the run's own sampled margins carry it: design with the default delay of one sample
    assert DesignSpecs().computation_delay == 1
    m1 = design_grid(lin, dataclasses.replace(specs, computation_delay=1), ["pid"])["pid"]
    assert m1.Ad.shape[-1] == mg.Ad.shape[-1] + 1 and not np.any(m1.Dd)


def test_bulk_modulus_scale_scales_the_pressure_rows_in_every_model(plant):
    """E'(p) x 0.7: at a trim the pressure rows of A and B scale by 0.7, the rest is unchanged."""
    for model in ("lee", "hoffmann", "eggerth", "air", "constant"):
        p0 = dataclasses.replace(plant, fluid=dataclasses.replace(plant.fluid, bulk_modulus_model=model))
        p1 = robust.perturbed_plant(p0, {"bulk_modulus": 0.7})
        a, b = _lin(p0, (0.1, 0.3)), _lin(p1, (0.1, 0.3))
        rows = [p0.state_names.index(s) for s in ("p_A", "p_B")]
        other = [k for k in range(a.A.shape[-1]) if k not in rows]
        assert np.allclose(b.A[..., rows, :], 0.7 * a.A[..., rows, :], rtol=1e-9, atol=0), model
        assert np.allclose(b.B[..., rows, :], 0.7 * a.B[..., rows, :], rtol=1e-9, atol=0), model
        assert np.allclose(b.A[..., other, :], a.A[..., other, :], rtol=1e-12, atol=0), model
    # Lee's E' is proportional to E_max: the same plant by the other route
    lee = dataclasses.replace(plant, fluid=dataclasses.replace(plant.fluid, bulk_modulus_model="lee"))
    by_emax = dataclasses.replace(lee, fluid=dataclasses.replace(lee.fluid, E_max=0.7 * lee.fluid.E_max))
    assert np.allclose(_lin(by_emax).A, _lin(robust.perturbed_plant(lee, {"bulk_modulus": 0.7})).A, rtol=1e-12)


def test_box_corners_and_labels(plant):
    c = robust.box_corners({"bulk_modulus": 0.3, "mass": 0.2, "valve_frequency": 0.0})
    assert c == [{"bulk_modulus": 0.7, "mass": 0.8}, {"bulk_modulus": 0.7, "mass": 1.2},
                 {"bulk_modulus": 1.3, "mass": 0.8}, {"bulk_modulus": 1.3, "mass": 1.2}]
    assert robust.corner_label(c[1]) == "E' x 0.7, m x 1.2"
    assert robust.box_corners({}) == []
    p = robust.perturbed_plant(plant, {"mass": 1.2, "valve_frequency": 0.8})
    assert p.moving_mass == pytest.approx(1.2 * plant.moving_mass)
    assert p.valve.natural_frequency == pytest.approx(0.8 * plant.valve.natural_frequency)
    with pytest.raises(ValueError, match="fraction"):
        robust.box_corners({"mass": 1.0})


def test_design_fine_nominally_but_unstable_at_bulk_modulus_0_7_fails_robustness(plant):
    """A high-gain PI (the designed one times the gain that leaves GM = 1.2 dB) meets its (lenient)
    specs on the nominal plant; E' x 0.7 lowers omega_h and its damping product, the loop goes
    unstable, and the verdict says so. The instability is confirmed independently: the plant
    rebuilt with Lee's E_max x 0.7, the loop closed with python-control."""
    pos, loads = np.array([0.25]), np.array([0.0])
    lin = _lin(plant)
    specs = DesignSpecs(measured=("x_p",), phase_margin=5.0, gain_margin=1.0, sensitivity_peak=50.0, overshoot=1.0)
    d = design_points(lin, specs, "pi")
    mg = d.mg
    k = 10 ** ((mg.margins_discrete["gm"][0, 0] - 1.2) / 20)
    mg.Cd *= k
    mg.Dd *= k
    m = sampled_margins_on(d.gd, lin, "pi")
    assert bool(m["stable"][0, 0])
    assert margin_failures(m["pm"][0, 0], m["gm"][0, 0], m["ms"][0, 0], specs) == []
    assert not mg.failed
    robustness_check({"pi": d}, plant, pos, loads, "p_L", {"bulk_modulus": 0.3}, ["pi"])
    fails = d.point((0, 0)).failed_specs
    assert fails and all(f.startswith("robustness: ") for f in fails)
    assert "robustness: closed loop unstable at E' x 0.7" in fails
    assert d.point((0, 0)).meets_specs is False
    w = d.point((0, 0)).robustness
    assert w["unstable_corners"] == ["E' x 0.7"] and w["n_corners"] == 2
    # independent: Lee's E_max x 0.7, ZOH plant, the sampled controller, python-control's poles
    assert plant.fluid.bulk_modulus_model == "lee"
    soft = dataclasses.replace(plant, fluid=dataclasses.replace(plant.fluid, E_max=0.7 * plant.fluid.E_max))
    for p_, unstable in ((plant, False), (soft, True)):
        g = _lin(p_)
        sx = np.asarray(g.scaling.x, float)
        A = g.A[0, 0] * sx[None, :] / sx[:, None]
        B = g.B[0, 0][:, :1] / sx[:, None]
        C = g.C[0, 0][:1] * sx
        G = ct.c2d(ct.ss(A, B, C, 0), specs.sample_time, "zoh")
        K = ct.ss(mg.Ad[0, 0], mg.Bd[0, 0][:, 1:], mg.Cd[0, 0], mg.Dd[0, 0][:, 1:], specs.sample_time)
        poles = ct.poles(ct.feedback(-ct.series(G, K), 1))
        assert bool(np.max(np.abs(poles)) > 1.0) == unstable
    # a repeated check replaces its failures, it does not add to them
    robustness_check({"pi": d}, plant, pos, loads, "p_L", {"bulk_modulus": 0.3}, ["pi"])
    assert d.point((0, 0)).failed_specs == fails


def test_config_keys():
    text = CFG.read_text()
    cfg = load_config_text(text.replace("design:\n", "design:\n  computation_delay: 2\n"
                                        "  robustness: {bulk_modulus: 10 %, mass: 0}\n", 1))
    assert cfg.design_specs().computation_delay == 2
    assert cfg.robustness == {"bulk_modulus": 0.1, "mass": 0.0, "valve_frequency": 0.2}
    assert load_config(CFG).robustness == {"bulk_modulus": 0.3, "mass": 0.2, "valve_frequency": 0.2}
    for bad, where in (("computation_delay: 0.5", "design.computation_delay"),
                       ("robustness: {mass: 100 %}", "design.robustness.mass")):
        with pytest.raises(ConfigError, match=where.replace(".", r"\.")):
            load_config_text(text.replace("design:\n", f"design:\n  {bad}\n", 1))


def test_designed_pid_keeps_its_margins_at_every_corner(plant):
    """Designed with the corner plants of the default box (design_grid ``robust``), the PID's sampled
    loop keeps stability, |PM|, |GM_dB| and Ms at every corner; designed on the nominal plant alone it
    does not (the negative control: this test can fail). Stability at each corner is confirmed
    independently: python-control's closed-loop poles of the ZOH corner plant with the exported sampled
    law (delay states included). design_point reproduces the robust grid design of a point alone.
    Time budget: about 15 s (two-point grid, 8 corners)."""
    from servo_design.design.griddata import _grid_data, _meas_rows
    from servo_design.design.schedule import design_point
    from servo_design.stages import corner_grids
    pos, loads = np.array([0.1, 0.4]), np.array([0.0])
    lin = _lin(plant, pos, loads)
    specs = DesignSpecs(measured=("x_p", "p_A", "p_B"), phase_margin=60.0, gain_margin=6.0, sensitivity_peak=2.0,
                        bandwidth=3.0, overshoot=0.05, settling_time=0.3, sample_time=1e-3)
    box = {"bulk_modulus": 0.3, "mass": 0.2, "valve_frequency": 0.2}
    corners = corner_grids(plant, pos, loads, "p_L", box)
    assert len(corners) == 8

    def corner_failures(d):
        res = robust.RobustResult(box=box, corners=[c for c, _ in corners],
                                  margins=[sampled_margins_on(d.gd, g, "pid") for _, g in corners])
        return robust.robust_verdict(res, specs)
    nominal = design_points(lin, specs, "pid")
    assert corner_failures(nominal), "the nominal design was expected to fail a corner (negative control)"
    robust_d = design_points(lin, specs, "pid", corners=corners)
    assert corner_failures(robust_d) == {}
    mg = robust_d.mg
    dt = specs.sample_time
    for _, g_c in corners:
        g = _grid_data(g_c)
        T = np.diag(g.scales)
        Cm = _meas_rows(g, ("x_p", "p_A", "p_B")) @ T
        for i in range(pos.size):
            A = np.linalg.solve(T, g.A[i, 0] @ T)
            B = g.B[i, 0][:, :1] / g.scales[:, None]
            G = ct.c2d(ct.ss(A, B, Cm, 0), dt, "zoh")
            K = ct.ss(mg.Ad[i, 0], mg.Bd[i, 0][:, 1:], mg.Cd[i, 0], mg.Dd[i, 0][:, 1:], dt)
            poles = ct.poles(ct.feedback(-ct.series(G, K), 1))
            assert np.max(np.abs(poles)) < 1.0
    one = design_point(lin, 1, 0, specs, "pid", neighbours=mg.neighbour_gains(1, 0),
                       robust=[g for _, g in corners])
    for k in ("Kp", "Ki", "K_pL", "w_hp"):
        assert np.isclose(float(one.gains[k][0, 0]), float(mg.gains[k][1, 0]), rtol=1e-9, atol=0), k


@pytest.mark.parametrize("island", [33, 37, 2])
def test_robust_search_finds_a_band_narrower_than_its_stride(monkeypatch, island):
    """The robust crossover search screens every ROBUST_STRIDE-th of its candidates first; where the
    robust crossovers form a band narrower than that (one candidate, between two screened ones, as
    the pressure loop's crossing near omega_h makes it at a corner of heavy-load), it must still
    find it (the screen alone gave up there and fell back to a near-zero gain). The feasibility is
    stubbed: only candidate ``island`` of point 1 is robust, every candidate of point 0 is."""
    from servo_design.design import pidtune as PT
    n_pts, n_w = 2, 400
    omega = np.broadcast_to(np.geomspace(0.1, 1e3, n_w), (n_pts, n_w))
    lo_nom = np.array([300, 320])
    targets = omega[np.arange(n_pts), lo_nom][:, None] * np.geomspace(1.0 / PT.ROBUST_SPAN, 1.0,
                                                                       PT.ROBUST_CANDIDATES)[None, :]
    cand = PT._grid_index(omega, targets)
    robust_idx = cand[1, island]

    def fake_evaluate(om, P, ph, specs, kind, sel, plant_poles, light=False, robust=(), target=None, **kw):
        feas = np.ones(sel.shape, bool)
        rows = np.arange(sel.shape[0])
        # the point-1 rows: those whose omega row is ours (the search may pass a subset of rows)
        is1 = np.array([P[r, 0] == 1.0 for r in rows])
        feas[is1] = sel[is1] == robust_idx
        return {"feas": feas}
    monkeypatch.setattr(PT, "_evaluate", fake_evaluate)
    P = np.stack([np.zeros(n_w), np.ones(n_w)]).astype(complex)
    idx, found = PT._robust_band(omega, P, np.zeros((n_pts, n_w)), DesignSpecs(), 60.0, "pi", np.zeros((n_pts, 1)),
                                 {}, (PT.RobustPlant(P, None, np.zeros((n_pts, 1))),), lo_nom, np.ones(n_pts, bool))
    assert found.tolist() == [True, True]
    assert idx[0] == cand[0, -1]                 # all robust: the highest
    assert idx[1] == robust_idx                  # the island, between the screened candidates
