"""Hardening, robust defaults at their edges.

The simulator's knobs (rtol, atol, max_steps, method) reject bad values with
one line; the step limit is exact (a run needing N attempted steps passes
with max_steps = N and fails, flagged and truncated, with N - 1); and the
model's regularizations (friction tanh width, laminar transition pressure,
opening smoothing, end-stop width, cavitation band, hysteresis scale,
Stribeck velocity, end-stop stiffness) at the edges the config accepts give
finite or flagged simulations, and finite or one-line-failed runs. The
documented values are listed in docs/hardening.md.
"""
from __future__ import annotations

import numpy as np
import pytest

from servo_design.cli import main
from servo_design.config import load_config
from servo_design.controller import DiscreteController
from servo_design.sim.closed_loop import EndStopScenario, StepScenario, simulate
from test_hardening_base import all_numbers_finite, strict_json, write_config

KP = 30.0


def p_controller():
    return DiscreteController("P", 1e-3, ("r", "x_p"), np.zeros((0, 0)), np.zeros((0, 2)), np.zeros((1, 0)),
                              np.array([[KP, -KP]]))


@pytest.fixture(scope="module")
def plant(tmp_path_factory):
    return load_config(write_config(tmp_path_factory.mktemp("plant"))).build_plant()


@pytest.mark.parametrize("kw, message", [
    ({"rtol": 0.0}, "rtol = 0.0: expected a finite number > 0"),
    ({"rtol": -1e-3}, "rtol = -0.001: expected a finite number > 0"),
    ({"rtol": float("nan")}, "rtol = nan: expected a finite number > 0"),
    ({"rtol": float("inf")}, "rtol = inf: expected a finite number > 0"),
    ({"max_steps": 0}, "max_steps = 0: expected >= 1"),
    ({"method": "rk45"}, "method = 'rk45': expected one of rosenbrock, bdf, lsoda, radau"),
])
def test_solver_knobs_reject_bad_values(plant, kw, message):
    with pytest.raises(ValueError) as info:
        simulate(plant, p_controller(), StepScenario(size=0.005, duration=0.05), **kw)
    assert str(info.value) == message


@pytest.mark.parametrize("atol", [0.0, -1.0, [1e-6] * 5 + [0.0], float("nan")])
def test_atol_must_be_positive(plant, atol):
    with pytest.raises(ValueError, match=r"^atol = .*: expected > 0 for every state$"):
        simulate(plant, p_controller(), StepScenario(size=0.005, duration=0.05), atol=atol)


def test_step_limit_is_exact(plant):
    sc = StepScenario(size=0.005, duration=0.1)
    ref = simulate(plant, p_controller(), sc)
    assert not ref.solver_failed
    n = ref.info["n_steps"] + ref.info["n_rejected"]  # attempted steps, what max_steps limits
    ok = simulate(plant, p_controller(), sc, max_steps=n)
    assert not ok.solver_failed
    np.testing.assert_array_equal(ok.x, ref.x)  # deterministic integrator: the same steps
    short = simulate(plant, p_controller(), sc, max_steps=n - 1)
    assert short.solver_failed and short.info["message"]
    assert short.t[-1] < sc.duration and np.all(np.isfinite(short.x))
    np.testing.assert_array_equal(short.x, ref.x[:short.t.size])  # truncated at the last good sample
    assert short.warnings[-1].startswith("solver failed at t = ")


# (config key, which edge): each is a regularization or a contact parameter; the value is the declared bound
# itself (or just inside an open bound; 1e-9 of the SI unit inside an open zero bound)
EDGE_KEYS = [
    ("friction.smoothing_velocity", "low"), ("friction.smoothing_velocity", "high"),
    ("friction.stribeck_velocity", "low"),
    ("valve.transition_pressure", "low"), ("valve.transition_pressure", "high"),
    ("valve.opening_smoothing", "low"), ("valve.opening_smoothing", "high"),
    ("valve.hysteresis_smoothing", "low"), ("valve.hysteresis_smoothing", "high"),
    ("cylinder.end_stop_width", "low"), ("cylinder.end_stop_width", "high"),
    ("cylinder.end_stop_stiffness", "low"), ("cylinder.end_stop_stiffness", "high"),
    ("fluid.cavitation_width", "low"), ("fluid.cavitation_width", "high"),
]


def _edge(key: str, side: str) -> float:
    from servo_design.config import param_spec
    spec = param_spec(key)
    if side == "high":
        return spec.high * (1 - 1e-9) if spec.high_open else spec.high
    if spec.low_open:
        return spec.low * (1 + 1e-9) if spec.low > 0 else 1e-9
    return spec.low


EDGES = [(k, _edge(k, side)) for k, side in EDGE_KEYS]


@pytest.mark.parametrize("key, value", EDGES, ids=[f"{k}={v:g}" for k, v in EDGES])
def test_regularization_edges_simulate_finite_or_flagged(tmp_path, key, value):
    plant = load_config(write_config(tmp_path, {key: value})).build_plant()
    for sc in (StepScenario(size=0.005, duration=0.2),
               EndStopScenario(direction="retract", start=0.01, duration=0.3)):  # into the stop
        r = simulate(plant, p_controller(), sc)
        assert np.all(np.isfinite(r.x)) and np.all(np.isfinite(r.u))
        m = r.metrics()
        if r.solver_failed:
            assert any(w.startswith("solver failed at t = ") for w in r.warnings)
        else:
            assert r.t[-1] == pytest.approx(sc.duration)
            if sc.name == "end_stop":
                assert m["end_stop_contact"] and "piston reached an end stop" in r.warnings


# degenerate values the declared (open) lower bounds still admit; the run must not produce a silent NaN
DEGENERATE = [("valve.opening_smoothing", 1e-300), ("friction.smoothing_velocity", 1e-300),
              ("valve.transition_pressure", 1e-300), ("cylinder.end_stop_width", 1e-300)]


@pytest.mark.parametrize("key, value", DEGENERATE, ids=[k for k, _ in DEGENERATE])
def test_degenerate_regularization_run_finite_or_one_line(tmp_path, capsys, key, value):
    cfg = write_config(tmp_path, {key: value})
    out = tmp_path / "out"
    rc = main(["run", str(cfg), "--out", str(out), "--quiet"])
    err = capsys.readouterr().err
    assert "Traceback" not in err
    if rc == 0:
        res = strict_json((out / "results.json").read_text())
        assert all_numbers_finite(res)
    else:
        assert rc in (1, 2)
        assert err.startswith("servo-design: error: ") and err.endswith("\n")
        assert len([line for line in err.splitlines() if line.startswith("servo-design: error:")]) == 1
        assert not out.exists()
        assert sorted(p.name for p in tmp_path.iterdir()) == ["cfg.yaml"]
