"""Designs over the grid, gain schedules and the between-point check."""
import csv
import json

import numpy as np
import pytest
from scipy.io import loadmat

from servo_design.design import DesignSpecs
from servo_design.design.pid import design_pid  # the implementation, without the deprecation wrapper
from servo_design.design import pid as pidmod
from servo_design.design.schedule import check_between_points, design_grid, schedule
from servo_design.design.statefeedback import design_lqi
from servo_design.linearization import linearize_grid
from servo_design.plant import HydraulicServoPlant

PLANT = HydraulicServoPlant()
S = PLANT.cylinder.stroke
FULL = DesignSpecs(measured=("x_p", "v_p", "p_A", "p_B", "x_v", "v_v"))


@pytest.fixture(scope="module")
def grid():
    return linearize_grid(PLANT, np.linspace(0.02 * S, 0.98 * S, 4), load_pressures=[-4e6, 0.0, 4e6])


@pytest.fixture(scope="module")
def gd(grid):
    return design_grid(grid, FULL, methods=("pid", "lqi"))


def test_schedule_equals_local_design_at_grid_points(grid, gd):
    dt = FULL.sample_time
    for method in ("pid", "lqi"):
        ctrl = schedule(gd, method)
        mg = gd[method]
        for i, x in enumerate(grid.positions):
            for j, p in enumerate(grid.load_pressures):
                Ad, Bd, Cd, Dd = ctrl.matrices_at((x, p))
                # the last input is the constant "one": its Dd entry is the local command offset
                # u0 - Dd w0, its Bd entry the state offset -Bd w0 (deviation form, z0 = 0 at the trim)
                assert ctrl.inputs[-1] == "one"
                assert np.allclose(Bd[:, -1], -mg.Bd[i, j] @ mg.w0[i, j], rtol=1e-12, atol=1e-9)
                assert np.allclose(Bd[:, -1], mg.Bd_one[i, j], rtol=1e-12, atol=1e-12)
                u_off = np.broadcast_to(np.asarray(mg.u_offset, float), mg.Dd.shape[:-2])[i, j]
                assert Dd[0, -1] == pytest.approx(u_off, abs=1e-12)
                Bd, Dd = Bd[:, :-1], Dd[:, :-1]
                for got, want in zip((Ad, Bd, Cd, Dd), (mg.Ad[i, j], mg.Bd[i, j], mg.Cd[i, j], mg.Dd[i, j])):
                    assert np.allclose(got, want, rtol=1e-12, atol=1e-12)
                if method == "pid":
                    # the local design rebuilt from its gains gives the same sampled controller
                    # (proportional and derivative setpoint weights b, c; the pressure-feedback
                    # high-pass state and inputs follow the PID's own)
                    gains = [mg.gains[k][i, j] for k in ("Kp", "Ki", "Kd", "Tf")]
                    ref = pidmod.discretize(*pidmod.pid_matrices(*gains, "pi" if gains[2] == 0 else "pid",
                                                                 b=mg.gains["b"][i, j], c=mg.gains["c"][i, j]),
                                            dt, "tustin")
                    k = ref[0].shape[0]
                    # with a computation delay of d samples the command enters the first delay state
                    # (the d states after the controller's own) and D is zero
                    d = mg.info.get("computation_delay", 0)
                    n = Bd.shape[0]
                    D_run = Bd[n - d:n - d + 1, :2] if d else Dd[:, :2]
                    assert np.allclose(Bd[:k, :2], ref[1]) and np.allclose(D_run, ref[3])
                    assert d == 0 or not np.any(Dd)


def test_grid_designs_agree_with_single_designs(grid, gd):
    # the grid LQI is designed in discrete time: its gains equal scipy's DARE solution on the
    # ZOH-sampled scaled model with the integrator xi+ = xi - dt x_p (an independent solver)
    from scipy.linalg import expm, solve_discrete_are
    from servo_design.design.schedule import LQ_INTEGRAL_SCALES, LQ_R_SCALES
    from servo_design.design import statefeedback as sf
    dt = FULL.sample_time
    for i, j in ((0, 0), (2, 1)):
        sc = np.asarray(grid.scaling.x, float)
        A = grid.A[i, j] * sc[None, :] / sc[:, None]
        B = grid.B[i, j][:, :1] / sc[:, None]
        E = expm(np.block([[A, B], [np.zeros((1, 7))]]) * dt)
        Pa = np.zeros((7, 7))
        Pa[:6, :6], Pa[6, 0], Pa[6, 6] = E[:6, :6], -dt, 1.0
        Ga = np.vstack([E[:6, 6:], [[0.0]]])
        Q, R = sf.bryson_weights(("x_p", "v_p", "p_A", "p_B", "x_v", "v_v"), FULL, True)
        # (Bryson's weights times the per-point multipliers the grid design picked)
        rs, qs = gd["lqi"].gains["R_scale"][i, j], gd["lqi"].gains["Q_integral_scale"][i, j]
        assert rs in LQ_R_SCALES and qs in LQ_INTEGRAL_SCALES
        Q = Q.copy()
        Q[6, 6] *= qs
        X = solve_discrete_are(Pa, Ga, Q * dt, R * rs * dt)
        K = np.linalg.solve(R * rs * dt + Ga.T @ X @ Ga, Ga.T @ X @ Pa)[0]
        for k, s_ in enumerate(("x_p", "v_p", "p_A", "p_B", "x_v", "v_v")):
            want = K[k] / sc[k]
            assert gd["lqi"].gains[f"K_{s_}"][i, j] == pytest.approx(want, rel=1e-6, abs=1e-9 * abs(K[0] / sc[0]))
        assert gd["lqi"].gains["K_i"][i, j] == pytest.approx(-K[6] / sc[0], rel=1e-5)
        # the grid PID (with dynamic pressure feedback here, all signals measured) keeps the
        # phase margin at the valve input, continuous and sampled, with no tolerance (|PM|: a
        # crossing on the lead side of -1 has a negative PM; it may exceed the target: the
        # integral corner is capped for less overshoot); the single-point tuner hits it
        pid = design_pid(grid.model(i, j), FULL, kind="pid", step=False)
        assert abs(gd["pid"].margins["pm"][i, j]) >= FULL.phase_margin
        assert abs(gd["pid"].margins_discrete["pm"][i, j]) >= FULL.phase_margin
        assert abs(pid.analysis.phase_margin_deg) == pytest.approx(60.0, abs=1.0)
        assert gd["pid"].margins_discrete["stable"][i, j]


def test_between_point_check_finds_unsafe_coarse_schedule():
    # designs only at the two stroke ends, where omega_h is highest: the interpolated gain at
    # mid-stroke (lowest omega_h) is too high for it
    coarse = linearize_grid(PLANT, [0.02 * S, 0.98 * S], load_pressures=[0.0])
    fine = linearize_grid(PLANT, np.linspace(0.02 * S, 0.98 * S, 9), load_pressures=[0.0])
    gdc = design_grid(coarse, FULL, methods=("pid",))
    assert not gdc["pid"].failed                                      # each local design is fine
    rep = check_between_points(gdc, fine, "pid")
    assert not rep.safe
    bad = sorted(i for i, _ in rep.failed)
    assert 0 not in bad and 8 not in bad                               # the design points themselves pass
    assert 4 in bad                                                    # mid-stroke fails
    assert any("gain margin" in line or "Ms" in line for line in rep.lines())
    # a schedule designed at every fine point is safe on the same plants
    gdf = design_grid(fine, FULL, methods=("pid",))
    assert check_between_points(gdf, fine, "pid").safe


def test_unmeetable_spec_everywhere_is_reported(grid):
    specs = DesignSpecs(measured=FULL.measured, bandwidth=80.0)
    g = design_grid(grid, specs, methods=("pid",))
    lines = g.report("pid")
    n = grid.shape[0] * grid.shape[1]
    assert len(g["pid"].failed) == n
    assert sum("bandwidth" in line for line in lines) >= n
    assert lines[-1].startswith(f"pid: {n} of {n} points fail")


def test_exports_round_trip(tmp_path, gd):
    gd.to_csv(tmp_path / "pid.csv", "pid")
    with open(tmp_path / "pid.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == gd["pid"].u_offset.size
    assert float(rows[5]["Kp"]) == pytest.approx(gd["pid"].gains["Kp"].ravel()[5], rel=1e-12)
    gd.to_json(tmp_path / "g.json")
    js = json.loads((tmp_path / "g.json").read_text())
    assert np.allclose(js["methods"]["lqi"]["gains"]["K_x_p"], gd["lqi"].gains["K_x_p"])
    gd.to_mat(tmp_path / "c.mat")
    mat = loadmat(tmp_path / "c.mat")
    assert np.array_equal(mat["lqi_Bd"], gd["lqi"].Bd) and np.array_equal(mat["pid_Ad"], gd["pid"].Ad)
    assert np.array_equal(mat["grid_1"].ravel(), gd.coords[0])


def test_benchmark_smoke(capsys):
    # CI-sized run of benchmarks/design_grid.py: it runs and prints its figures (no timing asserted)
    import importlib.util
    from pathlib import Path
    path = Path(__file__).resolve().parents[1] / "benchmarks" / "design_grid.py"
    spec = importlib.util.spec_from_file_location("design_grid_bench", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    mod.main(3)
    out = capsys.readouterr().out
    assert "ms/point" in out and "between-point check" in out and "versus python-control" in out
