"""servo-design identify: recovery from an independent model, outputs, and one-line errors.

The recovery data come from the valve-cylinder equations written here again
and integrated with plain ``scipy.integrate.solve_ivp`` (not the project's
kernel): spool 2nd order, four metering edges with orifice flows, chamber
pressures with a constant bulk modulus, piston with viscous friction.
Budget: ~15 s for the file (one fit through the CLI, the rest cheap).
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import fsolve

from servo_design.cli import main
from servo_design.datafiles import write_signals

CONFIG = """\
name: recovery-rig
fluid: {bulk_modulus: 1.5 GPa}
supply: {pressure: 160 bar, tank_pressure: 0 bar}
valve: {rated_flow: 25 l/min, rated_pressure_drop: 35 bar, natural_frequency: 100 Hz, damping: 0.7, lap: 0 %}
cylinder: {bore: 50 mm, rod: 28 mm, stroke: 300 mm, dead_volume_a: 0.1 l, dead_volume_b: 0.1 l}
lines: {a: {length: 0 m}, b: {length: 0 m}}
load: {mass: 200 kg}
friction: {viscous: 2500 N*s/m, coulomb: 0 N, static: 0 N}
options: {include_oil_mass: false}
design: {sample_time: 0.5 ms, controllers: [p]}
"""
TRUTH = {"fluid.bulk_modulus.value": 1.1e9, "friction.viscous": 4000.0, "valve.rated_flow": 18.0 / 60000}
TS = 5e-4


def independent_model(E, sigma, q_n, coulomb=0.0, static=0.0, stribeck=0.01, lap=0.0, force=0.0):
    """The right-hand side of the 6-state plant, written from docs/model.md (no servo_design code).

    Friction ``sigma v + tanh(v / v_e) (coulomb + static exp(-|v| / stribeck))`` with v_e = 1 mm/s;
    ``lap`` as a fraction of the spool stroke (> 0 overlap, < 0 underlap); a constant external
    ``force`` opposing extension.
    """
    a_a = math.pi / 4 * 0.05 ** 2
    a_b = math.pi / 4 * (0.05 ** 2 - 0.028 ** 2)
    p_s, p_t, dp_n, m, L, v0 = 160e5, 0.0, 35e5, 200.0, 0.3, 1e-4
    w, d = 2 * math.pi * 100.0, 0.7
    eps, delta, v_e = 1e-3, 1e4, 1e-3           # the model's opening smoothing, laminar transition, sign width

    def ramp(z):                                # smooth max(z, 0)
        return 0.5 * (z + math.sqrt(z * z + eps * eps))

    def root(dp):                               # signed square root with a laminar slope at 0
        return dp / (dp * dp + delta * delta) ** 0.25

    k = q_n / (ramp(1.0 - lap) * root(dp_n))    # one land passes q_n at full opening and dp_n

    def flows(p_a, p_b, x_v):
        x = min(max(x_v, -1.0), 1.0)
        o_pa, o_at = ramp(x - lap), ramp(-x - lap)             # P->A and B->T, A->T and P->B openings
        q_a = k * o_pa * root(p_s - p_a) - k * o_at * root(p_a - p_t)
        q_b = k * o_at * root(p_s - p_b) - k * o_pa * root(p_b - p_t)
        return q_a, q_b

    def rhs(t, s, u):
        x_p, v_p, p_a, p_b, x_v, v_v = s
        q_a, q_b = flows(p_a, p_b, x_v)
        f_f = sigma * v_p + math.tanh(v_p / v_e) * (coulomb + static * math.exp(-abs(v_p) / stribeck))
        return [v_p, (a_a * p_a - a_b * p_b - f_f - force) / m,
                E / (v0 + a_a * x_p) * (q_a - a_a * v_p), E / (v0 + a_b * (L - x_p)) * (q_b + a_b * v_p),
                v_v, w * w * (u - x_v) - 2 * d * w * v_v]

    def rest(x_p):
        """Rest at x_p: no chamber flows and no net force (the spool a little off centre)."""
        def eqs(z):
            p_a, p_b, x_v = z[0] * 1e7, z[1] * 1e7, z[2] * 1e-3
            q_a, q_b = flows(p_a, p_b, x_v)
            return [q_a * 1e6, q_b * 1e6, (a_a * p_a - a_b * p_b - force) * 1e-4]
        z = fsolve(eqs, [0.6, 0.9, 0.0], xtol=1e-13)
        return np.array([x_p, 0.0, z[0] * 1e7, z[1] * 1e7, z[2] * 1e-3, 0.0])
    return rhs, rest


def record(truth, commands, duration, seed):
    """Noisy samples (5 um on x_p, 0.3 bar on p_A and p_B) of a staircase command, solve_ivp per stair."""
    rhs, rest = independent_model(truth["fluid.bulk_modulus.value"], truth["friction.viscous"],
                                  truth["valve.rated_flow"])
    s0 = rest(0.15)
    t = np.arange(int(round(duration / TS)) + 1) * TS
    u = np.full(t.size, s0[4])                  # at rest the command holds the spool where it is
    for t0, v in commands:
        u[t >= t0 - 1e-12] = v
    X = np.zeros((t.size, 6))
    edges = [0] + [int(np.argmax(t >= t0 - 1e-12)) for t0, _ in commands] + [t.size - 1]
    s = s0
    for a, b in zip(edges[:-1], edges[1:]):
        sol = solve_ivp(rhs, (t[a], t[b]), s, method="LSODA", t_eval=t[a:b + 1], args=(u[a],), rtol=1e-10,
                        atol=[1e-10, 1e-9, 1.0, 1.0, 1e-10, 1e-8])
        assert sol.success
        X[a:b + 1] = sol.y.T
        s = sol.y[:, -1]
    rng = np.random.default_rng(seed)
    return [("t", "s", t), ("u_v", "-", u), ("x_p", "mm", 1e3 * (X[:, 0] + 5e-6 * rng.standard_normal(t.size))),
            ("p_A", "bar", 1e-5 * (X[:, 2] + 3e4 * rng.standard_normal(t.size))),
            ("p_B", "bar", 1e-5 * (X[:, 3] + 3e4 * rng.standard_normal(t.size)))]


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    folder = tmp_path_factory.mktemp("rig")
    (folder / "rig.yaml").write_text(CONFIG)
    write_signals(folder / "steps.csv", record(TRUTH, [(0.02, 0.3), (0.15, -0.25), (0.32, 0.15)], 0.5, 1))
    write_signals(folder / "check.csv", record(TRUTH, [(0.03, -0.2), (0.2, 0.25)], 0.4, 2))
    return folder


@pytest.fixture(scope="module")
def fitted(rig):
    out = rig / "out"
    code = main(["identify", str(rig / "rig.yaml"), "--data", str(rig / "steps.csv"), "--validate",
                 str(rig / "check.csv"), "--fit", "fluid.bulk_modulus.value", "friction.viscous=100..50000 N*s/m",
                 "valve.rated_flow", "--out", str(out), "--formats", "html", "--quiet"])
    assert code == 0
    return out


def test_recovers_independent_model_within_tolerances(fitted):
    doc = json.loads((fitted / "identification.json").read_text())
    assert doc["parameter_order"] == list(TRUTH)
    for key, tol in (("fluid.bulk_modulus.value", 0.03), ("friction.viscous", 0.10), ("valve.rated_flow", 0.01)):
        p = doc["parameters"][key]
        assert abs(p["initial"] / TRUTH[key] - 1) >= 0.3          # the start is 30-50 % off
        assert abs(p["estimate"] / TRUTH[key] - 1) < tol, (key, p["estimate"], TRUTH[key])
        lo, hi = p["ci95"]
        assert lo <= p["estimate"] <= hi and p["ci95_method"] == "profile"
        assert p["ci95_jacobian"][0] < p["estimate"] < p["ci95_jacobian"][1]
    assert np.allclose(np.diag(doc["correlation"]), 1.0)
    fit = doc["fit"]["experiments"][0]
    assert set(fit["fit_pct"]) == {"x_p", "p_A", "p_B"} and min(fit["fit_pct"].values()) > 90
    assert doc["validation"]["experiments"][0]["fit_pct"]["x_p"] > 90


def test_identified_yaml_is_a_run_config_with_the_estimates(fitted):
    from servo_design.config import load_config
    doc = json.loads((fitted / "identification.json").read_text())
    cfg = load_config(fitted / "identified.yaml")
    est = {k: v["estimate"] for k, v in doc["parameters"].items()}
    assert cfg.components["fluid"].bulk_modulus == pytest.approx(est["fluid.bulk_modulus.value"], rel=1e-12)
    assert cfg.components["friction"].viscous == pytest.approx(est["friction.viscous"], rel=1e-12)
    assert cfg.components["valve"].rated_flow == pytest.approx(est["valve.rated_flow"], rel=1e-12)
    assert cfg.components["load"].mass == 200.0
    html = (fitted / "report.html").read_text()
    assert "profile likelihood" in html and "optimistic" in html and "fit_1.png" in html


def test_trajectory_csv_reads_back_with_measurable_columns_only(tmp_path):
    from servo_design.identification.data import read_experiment
    cols = [("t", "s", np.arange(5) * 1e-3), ("r", "-", np.ones(5)), ("x_p", "m", np.full(5, 0.1)),
            ("v_p", "m/s", np.zeros(5)), ("p_A", "Pa", np.full(5, 5e6)), ("p_B", "Pa", np.full(5, 7e6)),
            ("x_v", "-", np.zeros(5)), ("v_v", "1/s", np.zeros(5)), ("p_L", "Pa", np.zeros(5)),
            ("u_v", "-", np.ones(5)), ("F_ext", "N", np.zeros(5))]
    write_signals(tmp_path / "trajectory.csv", cols)
    e = read_experiment(str(tmp_path / "trajectory.csv"), reference_unit="m")
    assert set(e.signals) == {"x_p", "v_p", "p_A", "p_B"} and e.r is None and e.F_ext is not None


@pytest.mark.parametrize("rows, args, message", [
    ("t [s],u_v [-],x_p [mm]\n0,0,1\n0.001,0,1\n0.001,0,1\n", [], "expected strictly increasing times"),
    ("t [s],u_v [-],x_p [mm]\n0,0,1\n0.001,nan,1\n0.002,0,1\n", [], "not a finite number"),
    ("t [s],x_p [mm]\n0,1\n0.001,1\n", [], "no column u_v"),
    ("t [s],u_v [-],F_ext [kN]\n0,0,1\n0.001,0,1\n", [], "no measured signal"),
    ("t [s],u_v [-],p_A [mm]\n0,0,1\n0.001,0,1\n", [], "wrong dimension"),
    ("t [s],u_v [-],x_p [mm]\n0,0,1\n0.001,0,1\n", ["--fit", "friction.coulomb", "friction.stribeck_velocity"],
     "friction.stribeck_velocity does not act with friction.static = 0"),
    ("t [s],u_v [-],x_p [mm]\n0,0,1\n0.001,0,1\n", ["--fit", "fluid.bulk_modulus.E_max"],
     "fluid.bulk_modulus.E_max does not act with fluid.bulk_modulus.model = constant"),
    ("t [s],u_v [-],x_p [mm]\n0,0,1\n0.001,0,1\n", ["--fit", "valve.preset"], "not a numeric plant key"),
    ("t [s],u_v [-],x_p [mm]\n0,0,1\n0.001,0,1\n", ["--fit", "friction.viscous=5000..500"], "is not below MAX"),
    ("t [s],u_v [-],x_p [mm]\n0,0,1\n0.001,0,1\n", [], "neither given"),
])
def test_bad_input_is_one_line_and_exit_2(tmp_path, capsys, rows, args, message):
    (tmp_path / "rig.yaml").write_text(CONFIG)
    (tmp_path / "d.csv").write_text(rows)
    extra = args or (["--fit", "friction.viscous"] if message != "neither given" else [])
    code = main(["identify", str(tmp_path / "rig.yaml"), "--data", str(tmp_path / "d.csv"), *extra,
                 "--out", str(tmp_path / "out"), "--quiet"])
    err = capsys.readouterr().err
    assert code == 2, err
    assert message in err and len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert not (tmp_path / "out").exists()
