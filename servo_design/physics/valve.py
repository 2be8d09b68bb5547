"""Servo valve: orifice and edge flows of a 4/3 spool valve, spool dynamics.

Sign convention: a positive normalised spool position ``x_v`` opens P->A and
B->T (extension). Flow into a chamber is positive. References: thesis eqs.
3.3.4-3.3.9 (orifice), 4.3.1-4.3.5 and 4.3.28-4.3.29 (valve), corrected as in
docs/model.md.
"""
from __future__ import annotations

import numpy as np

from ._jit import jitable

from .smooth import reg_root, reg_root_d, smooth_ramp, smooth_ramp_d


@jitable
def orifice_flow(dp, coefficient, delta):
    """Turbulent orifice flow with a laminar transition near zero [m^3/s].

    ``Q = coefficient * reg_root(dp, delta)``: eq. 3.3.4 written as
    ``Q = c sqrt(|dp|) sign(dp)`` (eq. 4.3.1) for ``|dp| >> delta``, with a
    finite slope ``c / sqrt(delta)`` at ``dp = 0``.

    Parameters
    ----------
    dp : array_like
        Pressure drop upstream minus downstream [Pa].
    coefficient : array_like
        Orifice coefficient, ``alpha_d A sqrt(2/rho)`` [m^3/(s Pa^0.5)].
    delta : float
        Laminar-turbulent transition pressure [Pa].
    """
    return coefficient * reg_root(dp, delta)


@jitable
def flow_coefficient_geometric(spool_diameter, discharge_coefficient, density):
    """Valve flow coefficient per metre of spool travel, thesis eq. 3.3.7.

    ``c_v = pi d_v alpha_d sqrt(2 / rho)`` [m^2/(s Pa^0.5)] for a full
    circumferential port of spool diameter ``d_v`` [m].
    """
    return np.pi * spool_diameter * discharge_coefficient * np.sqrt(2.0 / density)


@jitable
def rated_flow_geometric(spool_diameter, spool_stroke, discharge_coefficient, density, dp_rated):
    """Flow through one land at full stroke and ``dp_rated`` [m^3/s] (eqs. 3.3.6-3.3.7)."""
    cv = flow_coefficient_geometric(spool_diameter, discharge_coefficient, density)
    return cv * spool_stroke * np.sqrt(dp_rated)


@jitable
def edge_openings(x_v, lap, eps):
    """Openings of the four metering edges for a spool of lap ``lap`` [-].

    ``lap > 0`` is overlap (dead band ``|x_v| < lap``), ``lap < 0`` underlap
    (all four edges open by ``-lap`` at centre), 0 critical centre. Openings
    are fractions of the spool stroke, smoothed by :func:`smooth_ramp`.

    Returns
    -------
    tuple of ndarray
        (P->A, A->T, P->B, B->T) openings [-].
    """
    pos = smooth_ramp(x_v - lap, eps)
    neg = smooth_ramp(-x_v - lap, eps)
    return pos, neg, neg, pos


@jitable
def edge_openings_d(x_v, lap, eps):
    """d(opening)/dx_v of the four edges, same order as :func:`edge_openings`."""
    pos = smooth_ramp_d(x_v - lap, eps)
    neg = -smooth_ramp_d(-x_v - lap, eps)
    return pos, neg, neg, pos


@jitable
def valve_flows(x_v, p_A, p_B, p_s, p_T, k_edges, lap, eps, delta):
    """Chamber flows Q_A, Q_B of a 4/3 spool valve [m^3/s], corrected eqs. 4.3.28-4.3.29.

    ``Q_A = k1 o_PA R(p_s - p_A) - k2 o_AT R(p_A - p_T)``,
    ``Q_B = k3 o_PB R(p_s - p_B) - k4 o_BT R(p_B - p_T)``, with R the
    regularized root and o the edge openings. Positive flow enters the chamber.

    Parameters
    ----------
    x_v : array_like
        Normalised spool position [-], clipped to [-1, 1] by the caller.
    p_A, p_B, p_s, p_T : array_like
        Chamber, supply and tank pressures [Pa].
    k_edges : sequence of 4 float
        Edge coefficients per unit opening [m^3/(s Pa^0.5)], order P->A, A->T, P->B, B->T.
    lap, eps, delta : float
        Lap [-], opening smoothing [-], transition pressure [Pa].
    """
    o1, o2, o3, o4 = edge_openings(x_v, lap, eps)
    k1, k2, k3, k4 = k_edges
    q_a = k1 * o1 * reg_root(p_s - p_A, delta) - k2 * o2 * reg_root(p_A - p_T, delta)
    q_b = k3 * o3 * reg_root(p_s - p_B, delta) - k4 * o4 * reg_root(p_B - p_T, delta)
    return q_a, q_b


@jitable
def valve_edge_flows(x_v, p_A, p_B, p_s, p_T, k_edges, lap, eps, delta):
    """The four edge flows of a 4/3 spool valve [m^3/s], each positive in its nominal direction.

    ``(Q_PA, Q_AT, Q_PB, Q_BT)``: P to A, A to T, P to B, B to T (the terms of
    :func:`valve_flows`, so ``Q_A = Q_PA - Q_AT``, ``Q_B = Q_PB - Q_BT``). The
    supply port delivers ``Q_PA + Q_PB``, the tank port receives ``Q_AT + Q_BT``.
    Arguments as in :func:`valve_flows`.
    """
    o1, o2, o3, o4 = edge_openings(x_v, lap, eps)
    k1, k2, k3, k4 = k_edges
    return (k1 * o1 * reg_root(p_s - p_A, delta), k2 * o2 * reg_root(p_A - p_T, delta),
            k3 * o3 * reg_root(p_s - p_B, delta), k4 * o4 * reg_root(p_B - p_T, delta))


@jitable
def edge_coefficient_from_rating(rated_flow, rated_pressure_drop, lap, eps, delta):
    """Edge coefficient per unit opening from a catalogue rating [m^3/(s Pa^0.5)].

    Chosen so that one land passes exactly ``rated_flow`` at full command
    (``x_v = 1``) and ``rated_pressure_drop`` across that land:
    ``Q = Q_N x_v sqrt(dp / dp_N)`` for a critical-centre valve.
    """
    return rated_flow / (smooth_ramp(1.0 - lap, eps) * reg_root(rated_pressure_drop, delta))


@jitable
def valve_flow_gradients(x_v, p_A, p_B, p_s, p_T, k_edges, lap, eps, delta):
    """Partial derivatives of :func:`valve_flows`.

    Returns
    -------
    tuple of ndarray
        (dQ_A/dx_v, dQ_A/dp_A, dQ_B/dx_v, dQ_B/dp_B), units [m^3/s] per unit
        x_v and [m^3/(s Pa)]. These are the valve sensitivity coefficients
        K_Qx and K_Qp of eqs. 4.4.4-4.4.7 (corrected).
    """
    o1, o2, o3, o4 = edge_openings(x_v, lap, eps)
    d1, d2, d3, d4 = edge_openings_d(x_v, lap, eps)
    k1, k2, k3, k4 = k_edges
    r1, r2 = reg_root(p_s - p_A, delta), reg_root(p_A - p_T, delta)
    r3, r4 = reg_root(p_s - p_B, delta), reg_root(p_B - p_T, delta)
    dqa_dx = k1 * d1 * r1 - k2 * d2 * r2
    dqa_dp = -k1 * o1 * reg_root_d(p_s - p_A, delta) - k2 * o2 * reg_root_d(p_A - p_T, delta)
    dqb_dx = k3 * d3 * r3 - k4 * d4 * r4
    dqb_dp = -k3 * o3 * reg_root_d(p_s - p_B, delta) - k4 * o4 * reg_root_d(p_B - p_T, delta)
    return dqa_dx, dqa_dp, dqb_dx, dqb_dp


@jitable
def spool_acceleration(x_v, v_v, u_v, omega_v, damping, gain, hysteresis, hyst_width):
    """Second-order spool dynamics, thesis eq. 4.3.5 (corrected) [1/s^2].

    ``x_v'' = omega_v**2 (K_v u_v - x_v - f_hs tanh(x_v' / w)) - 2 D_v omega_v x_v'``.
    The hysteresis term acts on the spool *velocity* sign (the thesis's
    4.3.21 writes sign(x5); it must be sign(x6)).

    Parameters
    ----------
    x_v, v_v : array_like
        Normalised spool position [-] and velocity [1/s].
    u_v : array_like
        Normalised valve command [-].
    omega_v : float
        Natural frequency [rad/s].
    damping, gain, hysteresis : float
        D_v [-], K_v [-], f_hs [-].
    hyst_width : float
        Smoothing velocity of the hysteresis sign [1/s].
    """
    # (no tanh without hysteresis, the default: it is the dearest term of a compiled right-hand side)
    hyst = hysteresis * np.tanh(v_v / hyst_width) if hysteresis != 0.0 else 0.0 * v_v
    return omega_v * omega_v * (gain * u_v - x_v - hyst) - 2.0 * damping * omega_v * v_v


@jitable
def no_load_velocity(rated_flow, rated_pressure_drop, area_a, alpha, p_s, p_T, extend=True):
    """Steady piston velocity with the valve fully open, no load, no friction [m/s].

    Flow balance over the two open lands of a matched critical-centre valve on a
    differential cylinder (area ratio alpha = A_B/A_A): extending,
    ``p_s - p_A = (p_s - alpha p_T) / (1 + alpha^3)``; retracting,
    ``p_A - p_T = (alpha p_s - p_T) / (1 + alpha^3)``; then
    ``v = Q_N sqrt(dp_land / dp_N) / A_A``. alpha = 1 gives ``sqrt((p_s - p_T)/2)``.
    """
    den = 1.0 + alpha ** 3
    dp = (p_s - alpha * p_T) / den if extend else (alpha * p_s - p_T) / den
    return rated_flow * np.sqrt(np.maximum(dp, 0.0) / rated_pressure_drop) / area_a
