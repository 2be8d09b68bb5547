"""Velocity and force loops of the example configs, linear specs and nonlinear plant.

Acceptance items of the velocity, force and pressure loops on the real code path of a run (config -> plant -> trimmed and
linearized grid -> ``design_grid`` -> ``schedule`` -> ``simulate`` on the nonlinear plant):

- "the velocity loop meets its specs on the linear model and is verified nonlinearly"
  (configs/motor-speed-drive.yaml);
- "The force loop on a spring load reaches the commanded force; with load-pressure feedback
  the steady error equals the friction force divided by the area"
  (configs/force-test-cylinder.yaml, and the same file with ``design.measured: [p_L]``).

References are independent of the design layer: the loop margins and the closed-loop
bandwidth from a dense frequency sweep of the SI plant by direct solves of
``(jw I - A) x = B`` (not the design's modal batch), with the crossings refined by root
finding; the exact ZOH-sampled loop from the matrix exponential; the steady ramp speed
``v = A_A dp_L/dt / k_e`` and the force balance at constant speed (docs/model_extended.md,
eq. F1: ``A_A p_L = F_L + F_f(v) + m dv/dt``) with the friction curve evaluated at the
predicted speed.
"""
from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import yaml
from scipy.linalg import expm
from scipy.optimize import brentq

from servo_design import stages
from servo_design.config import load_config, parse_config
from servo_design.design.schedule import design_grid, schedule
from servo_design.physics.friction import friction_stribeck
from servo_design.plant import K_ENV, X_ENV
from servo_design.sim.scenarios import Scenario
from servo_design.sim.closed_loop import make_scenario, simulate

CONFIGS = Path(__file__).resolve().parents[1] / "configs"
RPM = 2 * np.pi / 60.0


# ---------------------------------------------------------------------------
# the run's path, as workflow.compute takes it
# ---------------------------------------------------------------------------
@dataclasses.dataclass
class Loop:
    cfg: object
    plant: object
    specs: object
    lin: object
    gd: object
    ctrl: object

    @property
    def mg(self):
        return self.gd["pid"]


def _loop(cfg) -> Loop:
    plant = cfg.build_plant()
    specs = cfg.design_specs()
    positions, load_axis, loads = stages.grid_axes(cfg)
    lin = stages.trim_and_linearize(plant, positions, loads, load_axis)
    gd = design_grid(lin, specs, methods=("pid",))
    sg = stages.schedulable(gd, lin)
    ctrl = schedule(sg, "pid", filter_tau=stages.schedule_filter(sg, "pid", plant))    # as the run schedules it
    return Loop(cfg, plant, specs, lin, gd, ctrl)


@pytest.fixture(scope="module")
def motor():
    return _loop(load_config(CONFIGS / "motor-speed-drive.yaml"))


@pytest.fixture(scope="module")
def force_cell():
    return _loop(load_config(CONFIGS / "force-test-cylinder.yaml"))


@pytest.fixture(scope="module")
def force_pl():
    d = yaml.safe_load((CONFIGS / "force-test-cylinder.yaml").read_text(encoding="utf-8"))
    d["design"]["measured"] = ["p_L"]          # no load cell: the force loop regulates A_A p_L
    # the tests below need a loop that follows a slow ramp tightly (its own error well under the
    # friction they measure): the strongest integral, whose step overshoots more than the example's
    # 5 %, so this variant allows 30 % (the design then meets every spec there); with 5 % the design
    # keeps a weaker integral that meets the step specs but not the bandwidth, and lags the ramp by ~34 N
    d["design"]["specs"]["overshoot"] = "30 %"
    return _loop(parse_config(d, source="force-test-cylinder (p_L only)"))


@dataclasses.dataclass(frozen=True)
class SignalRamp(Scenario):
    """Ramp of the loop's reference (in ``signal``'s unit) from ``base`` at ``rate`` per s.

    (RampScenario ramps from the start *position*; a force or pressure loop needs its
    reference ramped from the signal's rest value.)
    """

    rate: float = 0.0
    t_start: float = 0.0
    ramp_time: float = 1.0
    name = "signal_ramp"

    def reference(self, t, stroke):
        t = np.asarray(t, float)
        t_end = self.t_start + self.ramp_time
        tau = np.clip(t, self.t_start, t_end) - self.t_start
        moving = (t >= self.t_start) & (t < t_end)
        return self.reference_base(stroke) + self.rate * tau, np.where(moving, self.rate, 0.0)


def _clean(res):
    """The run finished and flagged nothing (solver, end stop, cavitation, saturation)."""
    assert not res.info["solver_failed"], res.warnings
    assert not res.warnings, res.warnings


# ---------------------------------------------------------------------------
# independent loop analysis: direct frequency sweep of the SI plant
# ---------------------------------------------------------------------------
def _freq(A, B, C, D, s):
    """C (sI - A)^-1 B + D at the complex points ``s`` by direct solves: (n_s, n_out, n_in)."""
    n = A.shape[0]
    if n == 0:
        return np.broadcast_to(D, (s.size,) + D.shape).astype(complex)
    M = s[:, None, None] * np.eye(n)[None] - A[None]
    X = np.linalg.solve(M, np.broadcast_to(B.astype(complex), (s.size,) + B.shape))
    return C[None] @ X + D[None]


class Sweep:
    """Loop ``L = -K_y P_y`` broken at the valve command, and ``T = P_c K_r / (1 + L)``.

    Continuous: plant (A, B_u) and controller (A_k, B_k, C_k, D_k) at ``s = jw``. Sampled
    (``dt``): the plant discretized exactly with a zero-order hold (matrix exponential),
    the sampled controller, both at ``z = e^{jw dt}``.
    """

    def __init__(self, A, Bu, Cm, ctl, K, dt=None):
        self.A, self.Bu, self.Cm, self.ctl, self.K, self.dt = A, Bu, Cm, ctl, K, dt
        if dt:
            n = A.shape[0]
            E = np.zeros((n + 1, n + 1))
            E[:n, :n], E[:n, n:] = A * dt, Bu * dt
            E = expm(E)
            self.Pd = E[:n, :n], E[:n, n:]

    def _pk(self, w):
        w = np.atleast_1d(np.asarray(w, float))
        s = np.exp(1j * w * self.dt) if self.dt else 1j * w
        A, B = self.Pd if self.dt else (self.A, self.Bu)
        P = _freq(A, B, self.Cm, np.zeros((self.Cm.shape[0], 1)), s)[..., 0]      # (n_w, m)
        Ak, Bk, Ck, Dk = self.K
        Kf = _freq(Ak, Bk, Ck, Dk, s)[:, 0, :]                                    # (n_w, 1 + m)
        return P, Kf

    def L(self, w):
        P, Kf = self._pk(w)
        return -np.sum(Kf[:, 1:] * P, axis=-1)

    def T(self, w):
        P, Kf = self._pk(w)
        return P[:, self.ctl] * Kf[:, 0] / (1.0 + self.L(w))

    def margins(self, w_lo, w_hi, n=20_000):
        """(PM [deg], upper GM [dB], -3 dB bandwidth of T [rad/s]); crossings by brentq."""
        w = np.logspace(np.log10(w_lo), np.log10(w_hi), n)
        L = self.L(w)
        lg = np.log(np.abs(L))
        pms = []
        for k in np.nonzero(np.diff(np.sign(lg)) != 0)[0]:
            wc = brentq(lambda x: np.log(np.abs(self.L(x)[0])), w[k], w[k + 1], xtol=1e-12, rtol=1e-13)
            pms.append(abs(np.degrees(np.angle(-self.L(wc)[0]))))        # distance of L(jwc) to -1
        im = L.imag
        gms = []
        for k in np.nonzero((np.diff(np.sign(im)) != 0) & (L.real[:-1] < 0))[0]:
            w180 = brentq(lambda x: self.L(x)[0].imag, w[k], w[k + 1], xtol=1e-12, rtol=1e-13)
            g = -20 * np.log10(np.abs(self.L(w180)[0]))
            if g > 0:
                gms.append(g)
        T = np.abs(self.T(w))
        lvl = np.abs(self.T(np.array([w_lo * 1e-2]))[0]) / np.sqrt(2.0)
        kb = int(np.argmax(T < lvl))
        bw = brentq(lambda x: np.abs(self.T(x)[0]) - lvl, w[kb - 1], w[kb], xtol=1e-12) if kb else np.nan
        return min(pms), min(gms, default=np.inf), bw


def _sweep(loop: Loop, i, j, sampled=False) -> Sweep:
    mg, plant = loop.mg, loop.plant
    meas = mg.inputs[1:]
    Cm = np.array([plant.output_row(s) for s in meas])
    ctl = meas.index(loop.specs.controlled)
    K = (mg.Ad[i, j], mg.Bd[i, j], mg.Cd[i, j], mg.Dd[i, j]) if sampled else (mg.A[i, j], mg.B[i, j],
                                                                              mg.C[i, j], mg.D[i, j])
    return Sweep(loop.lin.A[i, j], loop.lin.B[i, j][:, :1], Cm, ctl, K, loop.specs.sample_time if sampled else None)


# ---------------------------------------------------------------------------
# 1. velocity loop: hydraulic-motor speed drive
# ---------------------------------------------------------------------------
def test_motor_speed_loop_meets_its_specs_on_the_linear_model(motor):
    """The design's own margins against the config's specs (no tolerance below the spec),
    and the same figures from an independent dense sweep: PM within 1 deg."""
    mg, specs = motor.mg, motor.specs
    assert motor.specs.controlled == "v_p" and mg.inputs[:2] == ("r", "v_p")
    assert not mg.failed, mg.failed
    n1, n2 = mg.u_offset.shape
    for i in range(n1):
        for j in range(n2):
            for m in (mg.margins, mg.margins_discrete):
                assert m["stable"][i, j]
                assert abs(m["pm"][i, j]) >= specs.phase_margin
                assert min(m["gm_up"][i, j], -m["gm_low"][i, j]) >= specs.gain_margin
                assert m["bw"][i, j] >= 2 * np.pi * specs.bandwidth
            # independent: continuous loop (the design's margins) and exact ZOH-sampled loop
            for sampled, m in ((False, mg.margins), (True, mg.margins_discrete)):
                w_hi = np.pi / specs.sample_time * 0.999 if sampled else 2e4
                pm, gm, bw = _sweep(motor, i, j, sampled).margins(0.1, w_hi)
                # the design's margins are refined on the exact response: they agree closely
                assert pm == pytest.approx(abs(m["pm"][i, j]), abs=0.05), (sampled, pm, m["pm"][i, j])
                assert pm >= specs.phase_margin and gm >= specs.gain_margin, (sampled, pm, gm)
                assert bw >= 2 * np.pi * specs.bandwidth, (sampled, bw)


def test_motor_speed_step_on_the_nonlinear_plant(motor):
    """+100 rpm from standstill: at the end of 0.3 s within 1 % of the reference, and the
    overshoot within the spec (+1 %-point for the nonlinear plant)."""
    size = 100 * RPM
    x0 = float(motor.lin.positions[0])
    sc = make_scenario("step", size=size, direction="extend", signal="v_p", base=0.0, start=x0,
                       duration=0.3, t_step=0.0)
    res = simulate(motor.plant, motor.ctrl, sc)
    _clean(res)
    v = res.signal("v_p")
    assert res.r[-1] == pytest.approx(size)
    assert abs(v[-1] - size) < 0.01 * size, v[-1] / RPM
    overshoot = max(np.max(v) - size, 0.0) / size
    assert overshoot <= motor.specs.overshoot + 0.01, overshoot
    # the shaft really turned at that speed: angle gained = integral of the speed
    x = res.signal("x_p")
    assert x[-1] - x[0] == pytest.approx(np.trapezoid(v, res.t), rel=1e-3)


def test_motor_schedule_on_raw_load_pressure_limit_cycles(motor):
    """Why the run filters p_L for a speed loop scheduled over load torque: on the raw p_L the
    held pressure trims step at the p_L midpoints, and the same load step grows into a limit
    cycle instead of decaying (the filtered schedule of the run is tested just below)."""
    assert motor.ctrl.schedule_tau > 0 and "p_L_f" in motor.ctrl.schedule
    raw = schedule(stages.schedulable(motor.gd, motor.lin), "pid")
    assert raw.schedule_tau == 0 and "p_L" in raw.schedule
    x0 = float(motor.lin.positions[0])
    sc = make_scenario("load_step", force_step=10.0, signal="v_p", base=0.0, start=x0, duration=0.35,
                       t_step=0.05)
    v_raw = simulate(motor.plant, raw, sc).signal("v_p")
    v_f = simulate(motor.plant, motor.ctrl, sc).signal("v_p")
    late = slice(-100, None)                       # the last 0.1 s
    assert np.max(np.abs(v_raw[late])) > 0.2 * 100 * RPM
    assert np.max(np.abs(v_f[late])) < 0.02 * 100 * RPM


def test_cylinder_position_schedule_between_grid_loads():
    """The industrial example's scheduled PID, a 5 mm step at its own load (p_L = 0, between the grid's
    -50 and 25 bar): on the raw p_L the held trims step at the -12.5 bar midpoint as p_L swings and the
    loop keeps a ~30 Hz limit cycle of millimetres; the run's filtered schedule settles (budget ~20 s)."""
    raw = yaml.safe_load((CONFIGS / "industrial-63-36.yaml").read_text())
    raw["operating_grid"]["positions"] = ["150 mm", "250 mm", "350 mm"]
    raw["design"]["controllers"] = ["pid"]
    loop = _loop(parse_config(raw))
    assert loop.ctrl.schedule_tau > 0 and "p_L_f" in loop.ctrl.schedule
    raw_ctrl = schedule(stages.schedulable(loop.gd, loop.lin), "pid")
    assert raw_ctrl.schedule_tau == 0
    sc = make_scenario("step", start=0.25, base=0.25, size=5e-3, duration=1.0)   # load.force = 0: p_L ~ 0
    late = lambda res: res.x[res.t > 0.7, 0]                                      # noqa: E731
    x_raw, x_f = late(simulate(loop.plant, raw_ctrl, sc)), late(simulate(loop.plant, loop.ctrl, sc))
    assert np.ptp(x_raw) > 0.5e-3                  # the limit cycle of the raw schedule
    assert np.ptp(x_f) < 50e-6 and abs(x_f[-1] - 0.255) < 0.03 * 5e-3


def test_motor_load_torque_step_is_rejected(motor):
    """+10 N m load torque at standstill (reference 0): the speed dips (the torque acts) and
    returns within 1 % of 100 rpm."""
    x0 = float(motor.lin.positions[0])
    sc = make_scenario("load_step", force_step=10.0, signal="v_p", base=0.0, start=x0, duration=0.35,
                       t_step=0.05)
    res = simulate(motor.plant, motor.ctrl, sc)
    _clean(res)
    v = res.signal("v_p")
    assert np.min(v) < -0.05 * 100 * RPM          # the load torque drives the shaft backwards first
    assert abs(v[-1]) < 0.01 * 100 * RPM, v[-1] / RPM
    # held against the torque: D/(2 pi) p_L = 10 N m + friction, |friction| <= T_c + T_s at rest
    m = motor.plant.motor
    d_rad = motor.plant.areas[0]
    torque = d_rad * res.signal("p_L")[-1]
    assert abs(torque - 10.0) <= m.coulomb_torque + m.static_torque + m.viscous_torque * abs(v[-1])


# (was a strict xfail: linear_prediction took the friction slope from plant.friction, the cylinder
# default, where a motor plant packs its torques in theta; the prediction overflowed to NaN)
def test_motor_linear_prediction_of_the_speed_step(motor):
    """The linear prediction (plant linearized at rest, sampled loop) ends where the nonlinear
    run ends: the loop is type 1 in speed on both, so within 1 % of the 100 rpm step."""
    from servo_design.sim.closed_loop import linear_prediction
    size = 100 * RPM
    sc = make_scenario("step", size=size, direction="extend", signal="v_p", base=0.0,
                       start=float(motor.lin.positions[0]), duration=0.3)
    with np.errstate(all="ignore"):
        _, x_lin, _ = linear_prediction(motor.plant, motor.ctrl, sc)
    v_nl = simulate(motor.plant, motor.ctrl, sc).signal("v_p")
    assert np.all(np.isfinite(x_lin[:, 1]))
    assert abs(x_lin[-1, 1] - v_nl[-1]) < 0.01 * size


# ---------------------------------------------------------------------------
# 2. force loop with load cell: force-controlled test cylinder
# ---------------------------------------------------------------------------
def _rest_force(loop: Loop, x_p):
    th = loop.plant.theta
    return th[K_ENV] * (x_p - th[X_ENV])


@pytest.mark.parametrize("i", range(4))
def test_force_step_reaches_the_commanded_force(force_cell, i):
    """+2 kN from each grid level F_L0 = k_e (x_p - x_e): steady within 0.5 % of the step.

    The step settles with a slow tail (the PI zero at w_c/50, ~5 rad/s: 1.5-2 % left at
    0.2 s, already 0.7 % in the linear sampled loop), so "steady" is read at 1 s.
    """
    assert force_cell.specs.controlled == "F_L"
    x0 = float(force_cell.lin.positions[i])
    f0 = _rest_force(force_cell, x0)
    assert f0 == pytest.approx(5e3 * (i + 1), rel=1e-9)        # the config's 5 ... 20 kN levels
    sc = make_scenario("step", size=2e3, direction="extend", signal="F_L", base=f0, start=x0, duration=1.0)
    res = simulate(force_cell.plant, force_cell.ctrl, sc)
    _clean(res)
    f = res.signal("F_L")
    assert f[0] == pytest.approx(f0, abs=1.0)
    assert abs(f[-1] - (f0 + 2e3)) < 0.005 * 2e3, f[-1] - f0 - 2e3
    # the piston went where the spring says that force is (load cell = k_e (x - x_e) + c_e v)
    th = force_cell.plant.theta
    assert res.signal("x_p")[-1] - x0 == pytest.approx(2e3 / th[K_ENV], rel=0.01)


# ---------------------------------------------------------------------------
# 3. force loop on load pressure: the friction error
# ---------------------------------------------------------------------------
PL_RATE = 20e5          # 20 bar/s reference ramp of p_L
RAMP_T0, RAMP_TIME = 0.05, 1.0
WINDOW = (0.8, RAMP_T0 + RAMP_TIME)   # last quarter of the ramp: transients of the start gone


def _ramp(loop: Loop, i, signal, rate):
    x0 = float(loop.lin.positions[i])
    base = float(loop.lin.ops.p_L[i, 0]) if signal == "p_L" else _rest_force(loop, x0)
    sc = SignalRamp(duration=RAMP_T0 + RAMP_TIME, start=x0, signal=signal, base=base, rate=rate,
                    t_start=RAMP_T0, ramp_time=RAMP_TIME)
    res = simulate(loop.plant, loop.ctrl, sc)
    _clean(res)
    win = (res.t >= WINDOW[0] - 1e-12) & (res.t <= WINDOW[1] + 1e-12)
    return res, win


def _friction_at(plant, v):
    fr = plant.friction
    return np.asarray(friction_stribeck(np.asarray(v, float), fr.viscous, fr.coulomb, fr.static,
                                        fr.stribeck_velocity, fr.smoothing_velocity), float)


def _mean_speed(res, win):
    """Mean piston speed over the window [m/s] from the travel (not the speed trace)."""
    t, x = res.t[win], res.signal("x_p")[win]
    return (x[-1] - x[0]) / (t[-1] - t[0])


def _predicted_speed(plant):
    """Steady ramp: d/dt of A_A p_L = k_e (x - x_e) + c_e v + F_f(v) at constant v is k_e v."""
    return plant.areas[0] * PL_RATE / plant.theta[K_ENV]


@pytest.fixture(scope="module")
def pl_ramps(force_pl):
    return [_ramp(force_pl, i, "p_L", PL_RATE) for i in range(4)]


@pytest.fixture(scope="module")
def cell_ramps(force_cell):
    return [_ramp(force_cell, i, "F_L", force_cell.plant.areas[0] * PL_RATE) for i in range(4)]


def test_load_pressure_variant_controls_p_L(force_pl):
    assert force_pl.specs.controlled == "p_L"
    assert force_pl.mg.inputs == ("r", "p_L")
    assert force_pl.plant.areas[0] == pytest.approx(np.pi / 4 * (0.063 ** 2 - 0.045 ** 2), rel=1e-12)


@pytest.mark.parametrize("i", range(4))
def test_load_pressure_force_error_is_the_friction_force(force_pl, pl_ramps, i):
    """On a slow p_L ramp the load cell reads A_A p_L less the friction at the ramp speed.

    Tolerance 1 % of F_f: the only other term of the force balance is m dv/dt, bounded
    here from the trace (it is ~1e-3 N at a constant 0.3 mm/s).
    """
    plant = force_pl.plant
    res, win = pl_ramps[i]
    a_a = plant.areas[0]
    v_pred = _predicted_speed(plant)
    assert _mean_speed(res, win) == pytest.approx(v_pred, rel=0.01)    # 0.305 mm/s
    f_pred = float(_friction_at(plant, v_pred))
    assert f_pred > 50.0                                               # an error worth measuring (~88 N)
    v = res.signal("v_p")[win]
    f_f = _friction_at(plant, v)                                       # at the speed of each sample
    gap = a_a * res.signal("p_L")[win] - res.signal("F_L")[win]
    acc = np.gradient(res.signal("v_p"), res.t)[win]
    assert np.max(np.abs(plant.load.mass * 1.1 * acc)) < 0.005 * f_pred  # inertia negligible (oil < 10 %)
    assert np.max(np.abs(gap - f_f)) < 0.01 * f_pred, np.max(np.abs(gap - f_f))
    # in the loop's own signal the error is F_f / A_A [Pa]: about 0.58 bar here
    assert np.mean(gap) / a_a == pytest.approx(f_pred / a_a, rel=0.02)


# (point 0 was a strict xfail while the p_L-only PI at 49.5 mm had its integral corner at w_c/100; the
# smoothed schedule's integral now tracks the ramp there too)


@pytest.mark.parametrize("i", range(4))
def test_load_pressure_loop_tracks_and_the_force_misses_by_the_friction(force_pl, pl_ramps, i):
    """The p_L loop follows its ramp within 5 % of the friction force (force terms), so the
    force error against the command A_A r is the friction's: F_f(v) within 6 %."""
    plant = force_pl.plant
    res, win = pl_ramps[i]
    a_a = plant.areas[0]
    f_f = float(_friction_at(plant, _predicted_speed(plant)))
    loop_err = a_a * (res.signal("p_L")[win] - res.r[win])
    assert np.max(np.abs(loop_err)) < 0.05 * f_f, np.max(np.abs(loop_err))
    force_err = a_a * res.r[win] - res.signal("F_L")[win]
    assert force_err == pytest.approx(f_f, rel=0.06), (force_err.min(), force_err.max(), f_f)


@pytest.mark.parametrize("i", range(4))
def test_load_cell_loop_has_no_friction_error_on_the_same_ramp(force_cell, cell_ramps, i):
    """The same ramp (A_A x 20 bar/s of force) on the load-cell loop: the force follows its
    reference within 5 % of the friction force that the load-pressure loop misses by."""
    plant = force_cell.plant
    res, win = cell_ramps[i]
    assert _mean_speed(res, win) == pytest.approx(_predicted_speed(plant), rel=0.01)
    f_f = float(_friction_at(plant, _predicted_speed(plant)))
    err = res.signal("F_L")[win] - res.r[win]
    assert np.max(np.abs(err)) < 0.05 * f_f, np.max(np.abs(err))
    # while the load pressure does carry the friction: A_A p_L - F_L = F_f(v) here too
    gap = plant.areas[0] * res.signal("p_L")[win] - res.signal("F_L")[win]
    assert np.max(np.abs(gap - _friction_at(plant, res.signal("v_p")[win]))) < 0.01 * f_f


# ---------------------------------------------------------------------------
# position servo on the motor's shaft angle
# ---------------------------------------------------------------------------
@pytest.fixture(scope="module")
def motor_position():
    d = yaml.safe_load((CONFIGS / "motor-speed-drive.yaml").read_text(encoding="utf-8"))
    d["design"].update(loop="position", measured=["x_p", "p_A", "p_B"])
    d["design"]["specs"]["bandwidth"] = "2 Hz"
    d["verification"]["scenarios"] = [{"type": "step", "size": 0.5}, {"type": "load_step", "force": 10}]
    return _loop(parse_config(d, source="motor position servo"))


def test_motor_position_servo_on_the_shaft_angle(motor_position):
    """The motor's angle loop (x_p is the shaft angle): stable with the margins the specs ask at
    every load, a 0.5 rad step ends within 1 % of it, and a 10 N m load step leaves the angle
    within 0.01 rad of where it was (integral action holds the torque). The PID's integral is
    slow at light load (Ki/Kp ~ 0.6 rad/s): the last percent creeps in over seconds, hence 3 s."""
    m, sp = motor_position.gd.methods["pid"], motor_position.specs
    assert np.all(np.asarray(m.margins["stable"]) == 1)
    assert np.min(np.abs(m.margins["pm"])) >= sp.phase_margin and np.min(np.abs(m.margins["gm"])) >= sp.gain_margin
    plant, ctrl = motor_position.plant, motor_position.ctrl
    x0 = float(motor_position.lin.positions[0])
    res = simulate(plant, ctrl, make_scenario("step", size=0.5, direction="extend", start=x0, duration=3.0))
    _clean(res)
    assert abs(res.signal("x_p")[-1] - (x0 + 0.5)) < 0.005
    res = simulate(plant, ctrl, make_scenario("load_step", force_step=10.0, start=x0, duration=3.0, t_step=0.05))
    _clean(res)
    th = res.signal("x_p")
    assert np.min(th) < x0 - 0.02                     # the torque acts (the shaft is pushed back)
    assert abs(th[-1] - x0) < 0.01                    # and the loop brings it back
