"""Extended plant: acceptance tests of the assembled plant against independent references.

Distributed lines against the quarter-wave resonance c/(4 l) and against the lumped volume,
the relief valve and the gas accumulator of the power unit against their closed forms, the
motor's steady speed against the flow balance, the environment spring against the force
balance, and volume conservation along a distributed line. Every test runs the real
``HydraulicServoPlant`` (trim, linearize, rhs/jacobians, simulate); the references are closed
forms written out here (or, for the motor, the helper's flow-balance solver).
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from servo_design.components import Environment, Fluid, Friction, Line, Motor, PowerUnit, Valve
from servo_design.controller import DiscreteController
from servo_design.linearization import linearize
from servo_design.operating import trim
from servo_design.physics import supply as sp
from servo_design.physics.motor import motor_displacement_per_radian, motor_steady_speed
from servo_design.plant import HydraulicServoPlant, Lines, bulk_modulus_value
from servo_design.sim.closed_loop import Scenario, simulate

P_ATM = 101325.0
NO_COULOMB = Friction(viscous=2000.0, coulomb=0.0, static=0.0)
CLOSED = Valve(opening_smoothing=1e-9)   # critical centre; at x_v = 0 the P port is shut (residual ~1e-12 m^3/s)


def open_loop(u: float, ts: float = 1e-3):
    """Constant valve command (no feedback)."""
    return DiscreteController("open", ts, ("r",), np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)),
                              np.array([[0.0]]), u_offset=u)


def integrate(plant, x0, u, t_end, *, extra=None, events=None, rtol=1e-9, dense=False):
    """BDF on ``plant.rhs`` with ``plant.jacobians``; ``extra(x)`` appends integrated quantities."""
    n = plant.n_states
    m = 0 if extra is None else len(extra(np.asarray(x0, float)))
    u = np.asarray(u, float)

    def f(_t, y):
        d = plant.rhs(y[:n], u)
        return d if extra is None else np.r_[d, extra(y[:n])]

    def jac(_t, y):
        J = np.zeros((n + m, n + m))
        J[:n, :n] = plant.jacobians(y[:n], u)[0]
        return J

    atol = np.r_[np.maximum(1e-10 * plant.state_scales, 1e-14), np.full(m, 1e-15)]
    y0 = np.r_[np.asarray(x0, float), np.zeros(m)]
    sol = solve_ivp(f, (0.0, t_end), y0, method="BDF", jac=jac, rtol=rtol, atol=atol, events=events,
                    dense_output=dense)
    assert sol.status >= 0, sol.message
    return sol


# --------------------------------------------------------------------------- 1. quarter-wave mode
def _line_mode(plant, lm, side):
    """Lowest oscillatory eigenvalue whose (scaled) eigenvector lies in line ``side``'s states."""
    s = plant.state_scales
    lam, vec = np.linalg.eig(lm.A * s[None, :] / s[:, None])
    idx = [i for i, name in enumerate(plant.state_names) if name[:3] in (f"p_{side}", f"q_{side}")
           and name[3:].isdigit()]
    part = np.sum(np.abs(vec[idx]) ** 2, axis=0) / np.sum(np.abs(vec) ** 2, axis=0)
    ok = (lam.imag > 1.0) & (part > 0.9)
    assert np.any(ok), "no oscillatory mode of the line found"
    return lam[ok][np.argmin(lam[ok].imag)]


def _supply_line_plant(segments, length=3.0, diameter=0.01, valve=CLOSED, fluid=Fluid()):
    return HydraulicServoPlant(fluid=fluid, valve=valve, friction=NO_COULOMB,
                               lines=Lines(p=Line(length=length, diameter=diameter, model="distributed",
                                                  segments=segments)))


def _quarter_wave(plant, length):
    """c / (4 l) [Hz] with c = sqrt(E'(p_s) / rho): the line sits at the supply pressure."""
    e = float(bulk_modulus_value(plant.theta[0], plant.theta))
    return math.sqrt(e / plant.fluid.density) / (4.0 * length), e


@pytest.mark.parametrize("segments", [10, 20])
def test_supply_line_quarter_wave_resonance(segments):
    """A supply line fed by the ideal supply and closed at the centred valve: f_1 = c/(4 l) within 2 %.

    Independent references: the wave equation of a line closed at one end (velocity node) and
    held at constant pressure at the other (pressure node), f = c/(4 l), c = sqrt(E'/rho)
    (Merritt 1967; Watton 2009), with E' the plant's bulk modulus at the line's pressure p_s;
    and the ladder of N segments with a half-volume node at the closed end, whose exact lossless
    eigenfrequency is f_N = (N c / (pi l)) sin(pi / (4 N)) (docs/model_extended.md; a stringent
    check of the segment volumes and inertances). Laminar friction (default viscosity 46 mm^2/s)
    damps every ladder mode at exactly R/(2L) = 16 nu / d^2 and shifts the frequency by only
    (16 nu / d^2 / omega)^2 / 2 ~ 5e-5: both are checked.
    """
    length, d = 3.0, 0.01
    plant = _supply_line_plant(segments, length, d)
    assert plant.line_rule["lines"]["p"]["distributed"] and plant.line_rule["lines"]["p"]["segments"] == segments
    assert plant.n_states == 6 + 2 * segments
    op = trim(plant, 0.25, p_L=0.0)
    # the line is at rest at the supply pressure (closed P port: no flow along it)
    assert op.x[plant.index("p_p0")] == pytest.approx(plant.supply.pressure, rel=1e-9)
    lam = _line_mode(plant, linearize(plant, op), "p")
    f_qw, e = _quarter_wave(plant, length)
    f_1 = lam.imag / (2 * math.pi)
    assert abs(f_1 / f_qw - 1.0) < 0.02
    c = math.sqrt(e / plant.fluid.density)
    f_ladder = segments * c / (math.pi * length) * math.sin(math.pi / (4 * segments))
    assert f_1 == pytest.approx(f_ladder, rel=2e-4)
    nu = plant.fluid.kinematic_viscosity
    assert -lam.real == pytest.approx(16.0 * nu / d ** 2, rel=1e-3)


def test_first_mode_friction_damps_the_quarter_wave_as_the_exact_laminar_line():
    """friction: first_mode scales the segment resistance by the exact laminar line's factor at
    c/(4 l), so the first mode decays at F 16 nu/d^2 with F from the Womersley number
    a = r sqrt(omega/nu): F = 3/8 + ((5/8)^4 + (a/(4 sqrt 2))^4)^(1/4) (Brown 1962; D'Souza &
    Oldenburger 1964), written out here; the frequency stays the ladder's."""
    length, d = 3.0, 0.01
    steady = _supply_line_plant(10, length, d)
    plant = HydraulicServoPlant(valve=CLOSED, friction=NO_COULOMB, lines=Lines(p=Line(
        length=length, diameter=d, model="distributed", segments=10, friction="first_mode")))
    lam0 = _line_mode(steady, linearize(steady, trim(steady, 0.25, p_L=0.0)), "p")
    lam = _line_mode(plant, linearize(plant, trim(plant, 0.25, p_L=0.0)), "p")
    nu = plant.fluid.kinematic_viscosity
    c = plant.line_rule["wave_speed_m_s"]          # F is evaluated at c/(4 l) of the lumping rule's c
    a = 0.5 * d * math.sqrt(2 * math.pi * c / (4 * length) / nu)
    F = 0.375 + (0.625 ** 4 + (a / (4 * math.sqrt(2))) ** 4) ** 0.25
    assert F > 2.0                                           # the correction matters at this frequency
    assert -lam.real == pytest.approx(F * 16.0 * nu / d ** 2, rel=2e-3)
    assert lam.imag == pytest.approx(lam0.imag, rel=2e-3)


@pytest.mark.parametrize("segments, error", [(1, 1.0 - 4 / math.pi * math.sin(math.pi / 4)),
                                             (2, 1.0 - 8 / math.pi * math.sin(math.pi / 8))])
def test_too_few_segments_miss_the_quarter_wave(segments, error):
    """One or two segments are > 2 % low (9.97 %, 2.55 %): the 2 % test above can fail."""
    length = 3.0
    plant = _supply_line_plant(segments, length, fluid=Fluid(kinematic_viscosity=1e-6))
    lam = _line_mode(plant, linearize(plant, trim(plant, 0.25, p_L=0.0)), "p")
    f_qw, _ = _quarter_wave(plant, length)
    rel = 1.0 - lam.imag / (2 * math.pi) / f_qw
    assert rel > 0.02
    assert rel == pytest.approx(error, rel=1e-3)


@pytest.mark.parametrize("f_valve", [80.0, 250.0])
def test_automatic_segment_count_meets_two_percent(f_valve):
    """segments = 0: the count from the lumping rule per segment, ceil(10 f_max l / c), keeps c/(4 l) within 2 %.

    f_max is the larger of the hydraulic and the valve natural frequency (80 Hz: below this
    line's quarter-wave mode of ~115 Hz, where only the lower bound on N protects the mode;
    250 Hz: above it, where every segment is shorter than c/(10 f_max) < l/4). The expected
    count is recomputed here from line_rule's f_max and wave speed.
    """
    length = 3.0
    plant = _supply_line_plant(0, length, valve=Valve(opening_smoothing=1e-9, natural_frequency=f_valve))
    rule = plant.line_rule
    n = rule["lines"]["p"]["segments"]
    assert rule["f_max_hz"] >= f_valve
    assert n >= math.ceil(10.0 * rule["f_max_hz"] * length / rule["wave_speed_m_s"] - 1e-9)
    lam = _line_mode(plant, linearize(plant, trim(plant, 0.25, p_L=0.0)), "p")
    f_qw, _ = _quarter_wave(plant, length)
    assert abs(lam.imag / (2 * math.pi) / f_qw - 1.0) < 0.02


# --------------------------------------------------------------------------- 2. short line = lumped
def _line_pair(length):
    out = []
    for model, seg in (("lumped", 0), ("distributed", 4)):
        ln = Line(length=length, model=model, segments=seg)
        plant = HydraulicServoPlant(friction=NO_COULOMB, lines=Lines(a=ln, b=ln))
        out.append(linearize(plant, trim(plant, 0.25, p_L=5e6)))
    return out


def _hydraulic_omega(lm):
    """Natural frequency of the slowest oscillatory pole pair (the hydraulic one) [rad/s]."""
    lam = np.linalg.eigvals(lm.A)
    osc = lam[lam.imag > 1.0]
    return float(np.abs(osc[np.argmin(np.abs(osc))]))


def test_short_line_distributed_equals_lumped():
    """A 0.3 m line, 4 segments vs lumped: u_v -> x_p within 1 % and 1 deg up to 2 omega_h.

    Measured: 0.49 %, 0.10 deg. The difference is the line's own acoustic mode (its
    quarter-wave, c/(4 l) ~ 1 kHz, with the fluid inertance the lumped volume lacks), growing
    like (omega l / c)^2: at 0.5 m it is 1.3 % at 2 omega_h (0.4 % at omega_h).
    """
    lumped, dist = _line_pair(0.3)
    w_h = _hydraulic_omega(lumped)
    assert _hydraulic_omega(dist) == pytest.approx(w_h, rel=2e-3)
    w = np.logspace(0.0, math.log10(2.0 * w_h), 200)
    r = dist.response(w) / lumped.response(w)
    assert np.max(np.abs(np.abs(r) - 1.0)) < 0.01
    assert np.max(np.abs(np.degrees(np.angle(r)))) < 1.0


def test_long_line_is_not_the_lumped_volume():
    """The comparison can fail: a 1 m line already differs by ~5 % up to 2 omega_h."""
    lumped, dist = _line_pair(1.0)
    w = np.logspace(0.0, math.log10(2.0 * _hydraulic_omega(lumped)), 200)
    r = dist.response(w) / lumped.response(w)
    assert np.max(np.abs(np.abs(r) - 1.0)) > 0.02


# --------------------------------------------------------------------------- 3. relief valve
@pytest.mark.parametrize("q_lpm", [20.0, 40.0])
def test_relief_valve_holds_pressure_into_blocked_valve(q_lpm):
    """Fixed pump into a closed valve: p_S settles at p_cr + Q/G (the relief's linear characteristic).

    Independent reference: all pump flow passes the relief valve, Q = G (p - p_cr). The plant's
    smoothed characteristic sits G w^2 / (4 Q) (12.5 Pa here) below it, far inside the smoothing
    width w; the gradient term Q/G is 1-2 MPa, so a missing or misapplied gradient fails.
    Checked by trim, by the simulator (supply-pressure transient from 20 bar) and, at the
    start of the transient, by the node's compressibility rate dp/dt = Q E'(p) / V_u.
    """
    q = q_lpm / 60000.0
    p_cr, g = 2.0e7, (40.0 / 60000.0) / 2e6       # 40 l/min over 20 bar of override
    pu = PowerUnit(type="fixed_pump", pump_flow=q, relief_pressure=p_cr, relief_gradient=g)
    plant = HydraulicServoPlant(friction=NO_COULOMB, valve=CLOSED, power_unit=pu)
    i = plant.index("p_S")
    p_hold = p_cr + q / g
    w = pu.smoothing_pressure
    op = trim(plant, 0.25, p_L=0.0)
    assert abs(op.x[i] - p_hold) < w
    assert op.x[i] == pytest.approx(p_hold - g * w ** 2 / (4 * q), abs=0.1)   # the smoothed characteristic
    assert abs(plant.supply_pressure - p_hold) < w
    x0 = op.x.copy()
    x0[i] = 2.0e6
    rate = plant.rhs(x0, op.u)[i]
    # rel 1e-5: the relief's smoothing residual G w^2 / (4 (p_cr - p)) is 1.3e-6 of Q at 20 bar
    assert rate == pytest.approx(q * float(bulk_modulus_value(2.0e6, plant.theta)) / pu.node_volume, rel=1e-5)
    res = simulate(plant, open_loop(float(op.u[0])), Scenario(duration=0.1, start=0.25), x0=x0, rtol=1e-8)
    assert not res.info["solver_failed"]
    assert res.x[0, i] == 2.0e6
    assert abs(res.x[-1, i] - p_hold) < w
    assert res.x[-1, 0] == pytest.approx(0.25, abs=1e-9)     # blocked: the piston did not move


# --------------------------------------------------------------------------- 4. accumulator
def test_accumulator_delivers_polytropic_volume():
    """Pump (nearly) off, valve open: the oil the accumulator gives between 200 and 120 bar is V0[(P0/P2)^(1/n) - (P0/P1)^(1/n)].

    The cylinder draws oil through the open valve until p_S falls to p2. The accumulator's
    oil is the integrated supply-port flow Q_P (plant.flows) minus the pump flow plus the relief
    flow, minus what the node's own oil gives by decompression, V_u (p1 - p2) / E (constant
    bulk modulus). Reference: P V^n = const in absolute pressures (Watton 2009), n = 1.4,
    pre-charge 100 bar, 1 l. Measured agreement ~1e-11; the isothermal value (n = 1) would
    be 13 % off.
    """
    v0, p0, n, v_u, q_pump, e = 1e-3, 1e7, 1.4, 1e-4, 1e-7, 1.6e9
    pu = PowerUnit(type="fixed_pump", pump_flow=q_pump, relief_pressure=3.5e7, relief_gradient=1e-9,
                   node_volume=v_u, accumulator_volume=v0, accumulator_precharge=p0, polytropic_exponent=n)
    plant = HydraulicServoPlant(fluid=Fluid(bulk_modulus_model="constant", bulk_modulus=e), friction=NO_COULOMB,
                                power_unit=pu)
    i = plant.index("p_S")
    p1, p2 = 2.0e7, 1.2e7
    x0 = trim(plant, 0.1, p_L=0.0).x.copy()
    x0[i], x0[4] = p1, 1.0                 # spool fully open (held by u_v = 1)

    def extra(x):
        q_rv = sp.relief_valve_flow(x[i], pu.relief_pressure, pu.relief_gradient, pu.smoothing_pressure)
        return np.array([float(plant.flows(x)["Q_P"]), float(q_rv)])

    def reached(_t, y):
        return y[i] - p2
    reached.terminal = True
    sol = integrate(plant, x0, [1.0, 0.0], 2.0, extra=extra, events=reached)
    assert sol.status == 1                  # stopped at p2, not at the time limit
    y = sol.y[:, -1]
    n_x = plant.n_states
    assert 0.1 < y[0] < plant.cylinder.stroke and y[1] > 0.0     # it drew the oil by extending
    delivered = y[n_x] - q_pump * sol.t[-1] + y[n_x + 1] - v_u / e * (p1 - p2)
    P0, P1, P2 = p0 + P_ATM, p1 + P_ATM, p2 + P_ATM
    ref = v0 * ((P0 / P2) ** (1 / n) - (P0 / P1) ** (1 / n))
    assert delivered == pytest.approx(ref, rel=1e-6)
    assert float(sp.accumulator_usable_volume(p2, p1, p0, v0, n)) == pytest.approx(ref, rel=1e-12)
    assert abs(v0 * (P0 / P2 - P0 / P1) / ref - 1.0) > 0.1       # n matters: the test can fail


# --------------------------------------------------------------------------- 5. motor
MOTOR = Motor(displacement=20e-6, inertia=0.05, internal_leakage=5e-12, external_leakage=1e-12,
              viscous_torque=0.02, coulomb_torque=1.0, load_torque=10.0)


def _motor_reference(plant, x_v, internal_leakage, external_leakage):
    m, v = plant.motor, plant.valve
    return motor_steady_speed(x_v, v.rated_flow, v.rated_pressure_drop, plant.supply.pressure,
                              plant.supply.tank_pressure, motor_displacement_per_radian(m.displacement),
                              m.load_torque, internal_leakage, external_leakage, m.viscous_torque,
                              m.coulomb_torque, m.static_torque, m.stribeck_speed, m.smoothing_speed)


@pytest.mark.parametrize("u_v", [0.5, -0.5])
def test_motor_steady_speed_matches_flow_balance(u_v):
    """Held opening, integrated to steady state: the speed equals the flow balance within 0.5 %.

    Reference: motor_steady_speed (matched critical-centre valve with ideal roots, cross-port
    and external leakage, Stribeck friction with the plant's tanh smoothing, load torque).
    The load torque is applied as the plant input F_ext (u[1]). Measured 1.2e-6 (the plant's
    smoothed roots and openings at x_v = 0.5). Without the leakages the balance is 1.4-4.9 % off,
    so the 0.5 % test can fail.
    """
    plant = HydraulicServoPlant(motor=MOTOR, valve=Valve(lap=0.0))
    assert plant.is_motor and plant.n_states == 6
    x0 = np.zeros(6)
    x0[2:4] = 1.1e7, 1.0e7
    sol = integrate(plant, x0, [u_v, MOTOR.load_torque], 3.0, rtol=1e-8)
    x = sol.y[:, -1]
    assert x[4] == pytest.approx(u_v * plant.valve.gain, rel=1e-9)        # spool at K_v u_v
    assert abs(plant.rhs(x, [u_v, MOTOR.load_torque])[1]) < 1e-6 * abs(x[1])   # steady
    w_ref = _motor_reference(plant, u_v, MOTOR.internal_leakage, MOTOR.external_leakage)
    assert x[1] == pytest.approx(w_ref, rel=5e-3)
    assert x[1] == pytest.approx(w_ref, rel=1e-4)        # what it actually achieves
    assert abs(_motor_reference(plant, u_v, 0.0, 0.0) / w_ref - 1.0) > 0.01


# --------------------------------------------------------------------------- 6. environment
@pytest.mark.parametrize("x_p", [0.25, 0.21])
@pytest.mark.parametrize("load", [{"p_L": 5e6}, {"F_ext": 1e4}])
def test_environment_spring_force_balance(x_p, load):
    """Trimmed at rest against k_e: A_A p_A - A_B p_B = F_ext + k_e (x_p - x_e), F_L = k_e (x_p - x_e).

    Friction is zero at rest. x_e = 0.24 m: the spring pushes back at 0.25 m and pulls at 0.21 m.
    """
    k_e, x_e = 1e6, 0.24
    plant = HydraulicServoPlant(environment=Environment(stiffness=k_e, position=x_e))
    op = trim(plant, x_p, **load)
    a_a = math.pi * plant.cylinder.bore ** 2 / 4
    a_b = a_a - math.pi * plant.cylinder.rod ** 2 / 4
    f_spring = k_e * (x_p - x_e)
    assert a_a * op.x[2] - a_b * op.x[3] == pytest.approx(float(op.F_ext) + f_spring, abs=1e-6 * a_a * 2.1e7)
    assert float(plant.outputs(op.x)["F_L"]) == pytest.approx(f_spring, rel=1e-12)
    if "F_ext" in load:
        assert float(op.F_ext) == load["F_ext"]
    else:
        assert float(op.p_L) == pytest.approx(load["p_L"], rel=1e-12)


def test_environment_damper_at_constant_velocity():
    """Moving at v_p: A_A p_A - A_B p_B = F_ext + k_e (x_p - x_e) + c_e v_p + F_f(v_p); F_L includes c_e v_p.

    F_f from eq. 4.3.18 written out: sigma v + tanh(v / v_e) (F_c + F_s exp(-|v| / c_s)).
    """
    k_e, c_e, x_e, v = 1e6, 2e4, 0.24, 0.05
    fr = Friction()
    plant = HydraulicServoPlant(environment=Environment(stiffness=k_e, damping=c_e, position=x_e), friction=fr)
    op = trim(plant, 0.25, F_ext=2e3, v_p=v)
    a_a = math.pi * plant.cylinder.bore ** 2 / 4
    a_b = a_a - math.pi * plant.cylinder.rod ** 2 / 4
    f_f = fr.viscous * v + math.tanh(v / fr.smoothing_velocity) * (
        fr.coulomb + fr.static * math.exp(-v / fr.stribeck_velocity))
    f_l = k_e * (0.25 - x_e) + c_e * v
    assert float(plant.outputs(op.x)["F_L"]) == pytest.approx(f_l, rel=1e-12)
    assert a_a * op.x[2] - a_b * op.x[3] == pytest.approx(2e3 + f_l + f_f, abs=1e-6 * a_a * 2.1e7)


# --------------------------------------------------------------------------- 7. conservation
def test_volume_conservation_along_distributed_line():
    """Open valve into a 6 m distributed A line: the oil entering at the valve port is stored, or moves the piston.

    Integral of the valve's port flow Q_A (plant.flows) = change of the line's oil
    (V_line / N)(dp_0 / 2 + sum_{j>=1} dp_j) / E (node 0 is a half segment) + oil compressed
    in chamber A, integral of V_A dp_A / E with V_A = V_dead + V_line / (2 N) + A_A x_p along the
    trajectory, + A_A dx_p. Constant bulk modulus, no leakage. Measured: 3e-13 relative.
    """
    e, n_seg, length, d = 1.6e9, 8, 6.0, 0.01
    plant = HydraulicServoPlant(fluid=Fluid(bulk_modulus_model="constant", bulk_modulus=e), friction=NO_COULOMB,
                                lines=Lines(a=Line(length=length, diameter=d, model="distributed", segments=n_seg)))
    op = trim(plant, 0.2, p_L=0.0)
    x0 = op.x
    t_end = 0.08
    sol = integrate(plant, x0, [0.3, 0.0], t_end, extra=lambda x: np.array([float(plant.flows(x)["Q_A"])]),
                    dense=True)
    n_x = plant.n_states
    y = sol.y[:, -1]
    assert y[0] - x0[0] > 0.005                     # it moved
    i0 = plant.index("p_a0")
    v_line = math.pi * d * d / 4 * length
    dp = y[i0:i0 + n_seg] - x0[i0:i0 + n_seg]
    d_line = v_line / n_seg * (0.5 * dp[0] + np.sum(dp[1:])) / e
    a_a = math.pi * plant.cylinder.bore ** 2 / 4
    t = np.linspace(0.0, t_end, 40001)
    Y = sol.sol(t)
    v_a = plant.cylinder.dead_volume_a + v_line / (2 * n_seg) + a_a * Y[0]
    d_chamber = np.sum(0.5 * (v_a[1:] + v_a[:-1]) * np.diff(Y[2])) / e + a_a * (y[0] - x0[0])
    assert y[n_x] > 0.0
    assert d_line + d_chamber == pytest.approx(y[n_x], rel=1e-3)
    assert abs(d_line) > 1e-3 * y[n_x]               # the line's storage is part of the balance


# --------------------------------------------------------------------------- once defects, now regressions
# (the compensated pump rested at p_set + (p_cr - p_set)/(1 + G band/q_max), 218.5 bar for 210 bar, while
# its corner smoothing was as wide as the relief's; the motor's load torque was ignored)
def test_compensated_pump_holds_its_setting_into_blocked_valve():
    """Nothing drawn: a pressure-compensated pump destrokes to zero at its setting p_set (supply.pressure).

    Independent reference: Q_pump(p) = q_max clip((p_set - p) / band, 0, 1) = 0 exactly at p_set,
    below the relief's cracking pressure, so the blocked node holds p_set (within the
    compensator band). Measured: plant.supply_pressure = 21.85 MPa for p_set = 21 MPa, band
    0.5 MPa, whatever smoothing width.
    """
    plant = HydraulicServoPlant(friction=NO_COULOMB, valve=CLOSED, power_unit=PowerUnit(type="compensated_pump"))
    p_set, band = plant.supply.pressure, plant.power_unit.compensator_band
    assert p_set - band <= plant.supply_pressure <= p_set + 0.1 * band


def test_motor_load_torque_is_the_default_load():
    """trim without a load and simulate use the motor's load torque, as they use load.force for a cylinder."""
    plant = HydraulicServoPlant(motor=Motor(displacement=20e-6, load_torque=10.0))
    d_rad = 20e-6 / (2 * math.pi)
    op = trim(plant, 1.0)
    assert float(op.p_L) == pytest.approx(10.0 / d_rad, rel=1e-9)
    res = simulate(plant, open_loop(0.5), Scenario(duration=0.01, start=1.0))
    assert res.F_ext[0] == 10.0
