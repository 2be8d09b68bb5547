"""User-given controllers (design.controllers entries with gains, tables or a state-space file).

References independent of the code under test:
- the P position loop's stability boundary in closed form, K_v = K_p K_Qx / A_A = 2 zeta_h omega_h
  (third-order valve-controlled cylinder; A_A = pi/4 (D^2 - d^2) computed here), and the
  closed-loop poles python-control computes on the SI model;
- the tool's own designed PID: its gains written as a table must give the same verdict, margins
  and nonlinear runs; its exported controllers.npz / linear_models.mat read back must give the
  same margins (round trip);
- hand-computed unit conversions and a bilinear function the table must interpolate exactly.
"""
from __future__ import annotations

import copy
from pathlib import Path

import control as ct
import numpy as np
import pytest
import yaml

from servo_design.config import ConfigError, load_config, parse_config
from servo_design.design.given import GivenPID, given_grid
from servo_design.stages import design_points, grid_axes, point_entries, trim_and_linearize

ROOT = Path(__file__).resolve().parent.parent
INDUSTRIAL = yaml.safe_load((ROOT / "servo_design" / "examples" / "industrial-63-36.yaml").read_text())

# --------------------------------------------------------------------------- the P-loop boundary
#: Zero-lap 1 kHz valve, symmetric cylinder, viscous damping only (no Coulomb or static friction).
P_LOOP = {
    "name": "p-loop", "fluid": {"oil": "ISO VG 32", "bulk_modulus": {"model": "constant", "value": "1.4 GPa"}},
    "supply": {"pressure": "160 bar", "tank_pressure": "0 bar"},
    "valve": {"rated_flow": "10 l/min", "rated_pressure_drop": "35 bar", "natural_frequency": "1000 Hz",
              "damping": 0.7, "lap": "0 %"},
    "cylinder": {"type": "symmetric", "bore": "40 mm", "rod": "28 mm", "stroke": "200 mm"},
    "load": {"mass": "20 kg", "force": "0 N"},
    "friction": {"viscous": "500 N*s/m", "coulomb": "0 N", "static": "0 N"},
    "operating_grid": {"positions": ["100 mm"], "load_pressures": ["0 bar"]},
    "design": {"loop": "position", "measured": ["x_p"], "sample_time": "0.1 ms",
               "controllers": [{"name": "site_p", "type": "pid", "gains": {"Kp": "1 1/m"}}]},
    "verification": {"scenarios": [{"type": "step", "size": "1 mm", "duration": "0.2 s"}]},
}
A_A = np.pi / 4 * (0.040 ** 2 - 0.028 ** 2)          # annulus of the 40/28 double-rod cylinder [m^2]
#: How far the model's gain margin may sit from the closed form -20 log10(factor) [dB]: the 1 kHz
#: valve (damping 0.7) lags ~5 deg at the ~70 Hz phase crossover, which the third-order closed form
#: leaves out; at 0.9x and 1.1x the boundary is 0.9 dB away, so the side is never in doubt.
VALVE_LAG_DB = 0.25


@pytest.fixture(scope="module")
def p_loop():
    # one grid point; the first test of a session also pays the simulator's JIT load (~10 s alone)
    cfg = parse_config(copy.deepcopy(P_LOOP))
    plant = cfg.build_plant()
    pos, axis, loads = grid_axes(cfg)
    lin = trim_and_linearize(plant, pos, loads, axis)
    m = lin.metrics
    zeta, wh = float(np.ravel(m["zeta_h"])[0]), float(np.ravel(m["omega_h"])[0])
    kqx = float(np.ravel(m["K_Qx_A"])[0])
    return cfg, lin, 2.0 * zeta * wh * A_A / kqx          # K_p at the boundary [1/m]


@pytest.mark.parametrize("factor", [0.9, 1.1])
def test_p_loop_boundary_api(p_loop, factor):
    cfg, lin, kp_crit = p_loop
    kp = factor * kp_crit
    mg = given_grid(lin, cfg.design_specs(), GivenPID("p", {"Kp": kp}))["p"]
    stable = factor < 1.0
    assert bool(mg.margins["stable"][0, 0]) is stable
    assert bool(mg.margins_discrete["stable"][0, 0]) is stable
    gm = float(mg.margins["gm"][0, 0])                       # signed: negative when the gain must drop
    assert abs(gm - (-20 * np.log10(factor))) < VALVE_LAG_DB
    assert ("closed loop unstable" in mg.failed[(0, 0)]) is not stable
    # python-control on the SI model: the closed loop of u_v = kp (r - x_p)
    G = lin.ss(0, 0, scaled=True)["x_p", "u_v"]
    poles = ct.feedback(kp * G, 1).poles()
    assert bool(np.all(poles.real < 0)) is stable


@pytest.mark.parametrize("factor", [0.9, 1.1])
def test_p_loop_boundary_yaml(p_loop, factor):
    """The same loop given in YAML as a PID with Ki = 0 (the default), judged by the run's stages."""
    _, lin, kp_crit = p_loop
    d = copy.deepcopy(P_LOOP)
    d["design"]["controllers"] = [{"name": "site_p", "type": "pid",
                                   "gains": {"Kp": f"{factor * kp_crit * 1e-3!r} 1/mm", "Ki": "0 1/(m*s)"}}]
    cfg = parse_config(d)
    given = cfg.given_controllers["site_p"]
    assert given.at({})["Kp"] == pytest.approx(factor * kp_crit, rel=1e-12)
    designs = {"site_p": design_points(lin, cfg.design_specs(), "site_p", given)}
    e = point_entries(cfg.build_plant(), lin, designs, ["site_p"], "p_L")[0].designs["site_p"]
    assert not e.meets_specs                                 # 0.9x: GM 0.8 dB < 6 dB; 1.1x: unstable
    assert ("closed loop unstable" in e.failed_specs) is (factor > 1.0)
    assert (e.gain_margin_db > 0) is (factor < 1.0)
    assert (e.step["overshoot_pct"] is None) is (factor > 1.0)   # no step figures of an unstable loop


# --------------------------------------------------------------------------- designed vs given
def small_industrial(controllers) -> dict:
    d = copy.deepcopy(INDUSTRIAL)
    d["operating_grid"] = {"positions": ["50 mm", "250 mm"], "load_pressures": ["-50 bar", "25 bar"]}
    d["report"] = {"detail_points": "corners"}
    d["design"]["controllers"] = controllers
    return d


def grid_axes_of(cfg):
    """(positions, loads, load axis) of a config, in corner_grids' argument order."""
    pos, axis, loads = grid_axes(cfg)
    return pos, loads, axis


@pytest.fixture(scope="module")
def designed():
    from servo_design.design.schedule import design_grid
    cfg = parse_config(small_industrial(["pid"]))
    plant = cfg.build_plant()
    pos, axis, loads = grid_axes(cfg)
    lin = trim_and_linearize(plant, pos, loads, axis)
    # as the run designs it: robust over the box's corner plants
    from servo_design.stages import corner_grids
    corners = [g for _, g in corner_grids(plant, pos, loads, axis, dict(cfg.robustness))]
    return cfg, lin, design_grid(lin, cfg.design_specs(), ["pid"], robust=corners)


def test_pid_table_reproduces_designed_verdict(designed):
    """The tool's scheduled PID gains written as a table: the same verdict, margins and nonlinear runs.

    Time budget: ~10 s (one run of a 2 x 2 grid with two controllers and two scenarios).
    """
    from servo_design.workflow import compute
    _, _, gd = designed
    gains = {k: v.tolist() for k, v in gd["pid"].gains.items()}
    table = {"name": "site_table", "type": "pid",
             "schedule": {"x_p": ["50 mm", "250 mm"], "p_L": ["-50 bar", "25 bar"], **gains}}
    r = compute(parse_config(small_industrial(["pid", table])))
    assert r.controllers == ["pid", "site_table"]
    for p in r.points:
        a, b = p.designs["pid"], p.designs["site_table"]
        # between-point texts name their controller ("scheduled pid", "scheduled site_table")
        same = [f.replace("scheduled site_table", "scheduled pid") for f in b.failed_specs]
        assert (a.meets_specs, a.failed_specs) == (b.meets_specs, same)
        for k in ("gain_margin_db", "phase_margin_deg", "crossover_hz", "bandwidth_hz"):
            assert getattr(b, k) == pytest.approx(getattr(a, k), rel=1e-9), k
        for k in ("gain_margin_db", "phase_margin_deg"):
            assert b.sampled[k] == pytest.approx(a.sampled[k], rel=1e-9), k
        assert b.gains == pytest.approx(a.gains, rel=1e-12)
        assert b.nonlinear == pytest.approx(a.nonlinear, rel=1e-9, nan_ok=True)
    runs = {(v.controller, v.point, v.scenario): v.metrics for v in r.runs}
    # the table is read at the trims, whose p_L sits a few ulp off the table's axis, so the two
    # controllers' gains agree to ~1e-16 (asserted to 1e-12 above), not bitwise; the adaptive
    # integrator's step decisions turn that into ~1e-9 in ratios of small decayed amplitudes
    # (envelope_ratio), so the run metrics are compared to 1e-7 (the verdicts above are exact)
    for (c, i, s), m in runs.items():
        if c == "pid":
            assert runs[("site_table", i, s)] == pytest.approx(m, rel=1e-7, abs=1e-15, nan_ok=True)
    assert set(r.controller_exports) == {"pid", "site_table"}


@pytest.mark.parametrize("fmt", ["npz", "mat"])
def test_state_space_round_trip(designed, tmp_path, fmt):
    """Export (controllers.npz / linear_models.mat arrays) -> config -> the same margins and verdict."""
    from scipy.io import savemat

    from servo_design.outputs.export import controller_arrays
    from servo_design.stages import schedule_design
    cfg0, lin, gd = designed
    from servo_design.stages import corner_grids
    corners = corner_grids(cfg0.build_plant(), *grid_axes_of(cfg0), dict(cfg0.robustness))
    dp = design_points(lin, cfg0.design_specs(), "pid", corners=corners)
    arrays = controller_arrays("pid", gd["pid"], schedule_design(dp, "pid"), cfg0.design["sample_time"], 1.0)
    f = tmp_path / f"ctrl.{fmt}"
    if fmt == "npz":
        np.savez_compressed(f, **arrays)
    else:
        savemat(f, arrays)
    d = small_industrial(["pid", {"name": "plc", "type": "state_space", "file": f.name}])
    (tmp_path / "axis.yaml").write_text(yaml.safe_dump(d))
    cfg = load_config(tmp_path / "axis.yaml")                # the file is relative to the config
    plc = design_points(lin, cfg.design_specs(), "plc", cfg.given_controllers["plc"]).mg
    ref = gd["pid"]
    for k in ("pm", "gm", "ms", "wc", "bw"):
        np.testing.assert_allclose(plc.margins[k], ref.margins[k], rtol=1e-9)
        np.testing.assert_allclose(plc.margins_discrete[k], ref.margins_discrete[k], rtol=1e-12)
    assert plc.failed == ref.failed
    np.testing.assert_array_equal(plc.anti_windup(1e-3), arrays["pid_anti_windup"])
    # the file's bytes are part of config_sha256 (sweep --resume sees a change)
    sha = cfg.config_sha256
    arrays["pid_C"] = arrays["pid_C"] * 1.01       # (D is 0: the delay states carry the direct term)
    np.savez_compressed(f, **arrays) if fmt == "npz" else savemat(f, arrays)
    assert load_config(tmp_path / "axis.yaml").config_sha256 != sha


def test_scheduled_given_equals_scheduled_designed(designed):
    """``simulate --controller NAME`` schedules a given table as the designed one (same matrices)."""
    from servo_design.stages import scheduled_controller
    cfg0, _, gd = designed
    gains = {k: v.tolist() for k, v in gd["pid"].gains.items()}
    cfg = parse_config(small_industrial(["pid", {"name": "t", "type": "pid", "schedule": {
        "x_p": ["50 mm", "250 mm"], "p_L": ["-50 bar", "25 bar"], **gains}}]))
    a, b = scheduled_controller(cfg, "pid"), scheduled_controller(cfg, "t")
    assert a.schedule == b.schedule and a.schedule_tau == pytest.approx(b.schedule_tau, rel=1e-9)
    for m in ("Ad", "Bd", "Cd", "Dd"):          # the same realisation, to rounding (a few ulp)
        np.testing.assert_allclose(getattr(b, m), getattr(a, m), rtol=1e-14, atol=0)


# --------------------------------------------------------------------------- units and tables
def test_valve_command_units():
    """Gains in mA per unit as the drive shows them: u_v = (2 i - hi - lo) / (hi - lo)."""
    base = {"name": "a", "type": "pid", "gains": {"Kp": "400 mA/m", "Ki": "80 mA/(m*s)", "Kd": "2 mA*s/m",
                                                  "Tf": "1 ms"}, "pressure_feedback": {"K_pL": "1e-7 mA/Pa"}}
    d = small_industrial([base])
    d["design"]["valve_command"] = {"unit": "mA", "range": ["-10 mA", "10 mA"]}
    g = parse_config(d).given_controllers["a"].gains
    assert g == pytest.approx({"Kp": 40.0, "Ki": 8.0, "Kd": 0.2, "Tf": 1e-3, "K_pL": 1e-8}, rel=1e-12)
    d["design"]["valve_command"] = {"unit": "mA", "range": ["4 mA", "20 mA"]}       # half span 8 mA
    assert parse_config(d).given_controllers["a"].gains["Kp"] == pytest.approx(50.0, rel=1e-12)


def test_table_bilinear_and_held_outside():
    f = lambda x, p: 10.0 + 100.0 * x + 2e-6 * p + 3e-5 * x * p      # bilinear: interpolated exactly
    xs, ps = np.array([0.1, 0.2, 0.4]), np.array([-2e6, 0.0, 5e6])
    g = GivenPID("t", {"Ki": 3.0}, {"x_p": xs, "p_L": ps}, {"Kp": f(xs[:, None], ps[None, :])})
    for x, p in [(0.15, -1e6), (0.3, 2.5e6), (0.4, 0.0)]:
        assert g.at({"x_p": x, "p_L": p})["Kp"] == pytest.approx(f(x, p), rel=1e-13)
    assert g.at({"x_p": 0.9, "p_L": -9e6})["Kp"] == pytest.approx(f(0.4, -2e6), rel=1e-13)   # nearest corner
    assert g.at({"x_p": 0.3, "p_L": 9e6})["Kp"] == pytest.approx(f(0.3, 5e6), rel=1e-13)
    assert g.at({"x_p": 0.3, "p_L": 0.0})["Ki"] == 3.0 and g.at({"x_p": 0.3, "p_L": 0.0})["b"] == 1.0


# --------------------------------------------------------------------------- bad entries
BAD = [
    ({"name": "a", "type": "pid", "gains": {"Kp": "40 1/s"}}, "design.controllers[0].gains.Kp",
     "'40 1/s' has unit 1/s, expected a quantity (1/m)"),
    ({"name": "a", "type": "pid", "gains": {"Kq": 4}}, "design.controllers[0].gains.Kq",
     "unknown gain, expected one of Kp, Ki, Kd, Tf, b, c, integral_cap, K_pL, w_hp"),
    ({"name": "a", "type": "pid", "gains": {"Ki": 4}}, "design.controllers[0].gains.Kp",
     "missing required value, expected the proportional gain (in gains or schedule)"),
    ({"name": "pid", "type": "pid", "gains": {"Kp": 4}}, "design.controllers[0].name",
     "'pid' is the name of a designed controller, expected another name"),
    ({"name": "a", "type": "pdi"}, "design.controllers[0].type",
     "'pdi' is not a given controller type: pid, state_space (did you mean 'pid'?)"),
    ({"name": "a", "type": "pid", "gains": {"Kp": 4, "Kd": 0.1}}, "design.controllers[0].gains.Tf",
     "0 s with a derivative gain Kd, expected a derivative filter time constant > 0 s"),
    ({"name": "a", "type": "pid", "gains": {"Kp": 4, "w_hp": "50 Hz"}, "pressure_feedback": {"K_pL": 1e-8}},
     "design.controllers[0].gains.w_hp", "'50 Hz' is a frequency in Hz, expected an angular frequency (rad/s), "
                                         "e.g. '300 rad/s'"),
    ({"name": "a", "type": "pid", "schedule": {"x_p": ["50 mm", "250 mm"], "Kp": [1, 2, 3]}},
     "design.controllers[0].schedule.Kp", "[1, 2, 3] does not have the shape of the axes, expected 2 values (x_p)"),
    ({"name": "a", "type": "pid", "schedule": {"x_p": ["250 mm", "50 mm"], "Kp": [1, 2]}},
     "design.controllers[0].schedule.x_p[1]", "'50 mm' is not above the value before, expected increasing values"),
    ({"name": "a", "type": "pid", "gains": {"Kp": 1}, "schedule": {"x_p": ["50 mm"], "Kp": [1]}},
     "design.controllers[0].schedule.Kp", "Kp is also given as a constant, expected it once"),
    ({"name": "a", "type": "state_space", "file": "nothere.npz"}, "design.controllers[0].file", None),
    ({"name": "a", "type": "state_space"}, "design.controllers[0].file",
     "None is not a file name, expected the path of a .npz or .mat file (relative to the config)"),
]


@pytest.mark.parametrize("entry, path, message", BAD, ids=[f"{b[1].split('.')[-1]}-{k}" for k, b in enumerate(BAD)])
def test_bad_entry_one_line(entry, path, message):
    with pytest.raises(ConfigError) as e:
        parse_config(small_industrial([entry]))
    assert e.value.path == path
    text = str(e.value)
    assert "\n" not in text and text.startswith(f"{path}: ")
    if message is not None:
        assert text == f"{path}: {message}"


def test_pressure_feedback_needs_pressures():
    d = small_industrial([{"name": "a", "type": "pid", "gains": {"Kp": 4}, "pressure_feedback": {"K_pL": 1e-8}}])
    d["design"]["measured"] = ["x_p"]
    with pytest.raises(ConfigError, match=r"^design.controllers\[0\].pressure_feedback.K_pL: pressure feedback "
                                          r"needs p_L, or p_A and p_B, among design.measured = \[x_p\]$"):
        parse_config(d)


def test_bad_valve_command():
    d = small_industrial(["pid"])
    d["design"]["valve_command"] = {"unit": "mA", "range": ["10 mA", "-10 mA"]}
    with pytest.raises(ConfigError, match=r"^design.valve_command.range\[1\]: '-10 mA' is not above '10 mA'"):
        parse_config(d)
    d["design"]["valve_command"] = {"unit": "mA", "range": ["-10 V", "10 V"]}
    with pytest.raises(ConfigError, match=r"^design.valve_command.range\[0\]: '-10 V' has unit V"):
        parse_config(d)
