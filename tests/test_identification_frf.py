"""servo-design identify --frf: the H1 estimate of a simulated chirp against the linearized plant.

The chirp is simulated by the nonlinear plant (small command, about rest);
the reference is the plant's analytic Jacobian at the start, evaluated by
python-control: the estimate must match it within 1 dB and 5 deg wherever
the coherence is > 0.9 below half the hydraulic natural frequency.
Budget: ~6 s.
"""
from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from servo_design.cli import main
from servo_design.config import load_config
from servo_design.controller import open_loop
from servo_design.datafiles import write_signals
from servo_design.sim.closed_loop import rest_state, simulate
from servo_design.sim.scenarios import make_scenario

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "configs" / "identification-rig.yaml"


def test_frf_of_a_simulated_chirp_matches_the_linear_model(tmp_path):
    cfg = load_config(CONFIG)
    plant = cfg.build_plant()
    ts = 5e-4
    t = np.arange(8001) * ts
    u = 0.02 * np.sin(2 * np.pi * (1.0 * t + 0.5 * (80.0 - 1.0) / t[-1] * t ** 2))
    sc = make_scenario("sampled", times=tuple(t), values=tuple(u), signal="u_v", duration=float(t[-1]))
    x0, _, _ = rest_state(plant, 0.15, 0.0)
    res = simulate(plant, open_loop(ts), sc, x0=x0, rtol=1e-7)
    x = np.asarray(res.x)
    write_signals(tmp_path / "chirp.csv", [("t", "s", t), ("u_v", "-", u), ("x_p", "m", x[:, 0]),
                                           ("v_p", "m/s", x[:, 1]), ("p_A", "Pa", x[:, 2]), ("p_B", "Pa", x[:, 3])])
    out = tmp_path / "out"
    assert main(["identify", str(CONFIG), "--data", str(tmp_path / "chirp.csv"), "--frf", "v_p", "--out", str(out),
                 "--formats", "html", "--quiet"]) == 0
    with open(out / "frf.csv") as fh:
        rows = list(csv.reader(fh))
    assert rows[0] == ["f [Hz]", "gain [m/s]", "phase [deg]", "coherence [-]", "model_gain [m/s]",
                       "model_phase [deg]"]
    f, g, ph, coh, mg, mph = np.array(rows[1:], float).T
    f_h = float(np.min(plant.natural_frequency(x0[None, :]))) / (2 * np.pi)
    ok = (coh > 0.9) & (f < 0.5 * f_h)
    assert ok.sum() >= 10, (ok.sum(), f_h)
    assert np.max(np.abs(20 * np.log10(g[ok] / mg[ok]))) < 1.0
    dph = (ph[ok] - mph[ok] + 180.0) % 360.0 - 180.0
    assert np.max(np.abs(dph)) < 5.0
    html = (out / "report.html").read_text()
    assert "H1 estimate" in html and "frf.png" in html and "RMS" in html


def test_closed_loop_log_gets_the_indirect_estimate():
    from servo_design.identification.data import Experiment
    from servo_design.identification.frf import estimate
    rng = np.random.default_rng(3)
    n, h = 4096, 1e-3
    t = np.arange(n) * h
    r = rng.standard_normal(n)
    v = 0.5 * rng.standard_normal(n)
    # plant y = 2 u + v (an output disturbance), controller u = r - y: y = (2 r + v) / 3, u = (r - v) / 3.
    # H1 = S_uy / S_uu tends to (2 - 0.25) / (1 + 0.25) = 1.4, the indirect S_ry / S_ru to 2
    y = (2.0 * r + v) / 3.0
    u = r - y
    e = Experiment("log", t, 0.0, u, r, None, {"v_p": y}, h, True, 1)
    est = estimate(e, "v_p", 1.0)
    assert est.method == "indirect"
    assert abs(np.median(np.abs(est.H)) - 2.0) < 0.05
    h1 = estimate(Experiment("log", t, 0.0, u, None, None, {"v_p": y}, h, True, 1), "v_p", 1.0)
    assert h1.method == "H1" and abs(np.median(np.abs(h1.H)) - 1.4) < 0.05         # the bias the indirect estimate avoids
