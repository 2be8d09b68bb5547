"""The six-state plant as the integrator evaluates it: a right-hand side that keeps its terms, and
the Jacobian built from them.

The Rosenbrock integrator of :mod:`.kernel` evaluates the Jacobian at the state whose right-hand
side it already has (the last stage of the accepted step, FSAL). :func:`plant.plant_jacobian_entries`
recomputes from scratch everything that evaluation computed: the four orifice roots, the edge
openings, the bulk moduli (a logarithm each for Lee's model), the friction's tanh and exp. Here
:func:`core_rhs` stores those terms in a small array (``aux``) as it goes, and :func:`core_jac`
forms df/dx from them with a few multiplications and divisions. Measured on the default plant
(compiled, one core): 0.06 us for the Jacobian against 0.25 us for plant_jacobian_entries, and
0.11 us for the right-hand side against 0.18 us for plant_derivatives (the same terms in one
straight function, the chamber volumes once instead of twice; where the rest of the difference
comes from in the compiled code was not isolated).

The equations are those of :mod:`servo_design.plant` (:func:`~servo_design.plant.plant_derivatives`,
:func:`~servo_design.plant.plant_jacobian_entries`), term for term in the same order, so the right-hand
side agrees to rounding (bit for bit on the default plant) and so does the Jacobian;
tests/test_simulate_parts.py holds them to 1e-13 and 1e-12 over all bulk-modulus models, hysteresis,
end stops and the motor layout. A change of the plant equations must be made in both places (the test fails otherwise).
"""
from __future__ import annotations

import numpy as np
from numba import njit

from ..physics import cylinder as cyl
from ..physics import fluid as fl
from ..physics import valve as vl
from ..physics.smooth import contact_ramp_d, contact_ramp_dd, smooth_sign_d
from ..plant import (A_A, A_B, BM1, BM2, BM3, BM4, BM5, BM_ID, BM_SAT, BM_SCALE, C_ENV, C_ES, C_S, D_V, DELTA,
                     EPS, F_C, F_HS, F_S, K1, K2, K3, K4, K_ENV, K_ES, K_LEA, K_LEB, K_LI, K_V, LAP, MASS, P_S,
                     P_T, P_VAP, RHO_OIL, SIGMA, STROKE, V0_A, V0_B, V_E, V_MIN, VOL_K, W_CAV, W_ES, W_HS, W_V,
                     _model_modulus, _model_slope, environment_force)

# slots of aux: the terms of one right-hand side evaluation that its Jacobian needs
(X_C, Z_POS, Z_NEG, SQ_POS, SQ_NEG, O_POS, O_NEG, DP1, DP2, DP3, DP4, S1, S2, S3, S4, Q1, Q2, Q3, Q4,
 R1, R2, R3, R4, LOG_A, LOG_B, E_A, E_B, G_A, G_B, EM_A, EM_B, Q_A, Q_B, Q_LI, Q_LEA, Q_LEB, V_A, V_B,
 TH_V, EX_V, F_H, F_F, F_ES, M, N_AUX) = range(45)
_LN10 = float(np.log(10.0))


@njit(cache=True, error_model="numpy", inline="always")
def _root(dp, delta, aux, i):
    """reg_root(dp, delta) (physics.smooth), keeping dp, s = dp^2 + delta^2 and s^(1/4) in aux."""
    s = dp * dp + delta * delta
    q = np.sqrt(np.sqrt(s))
    aux[DP1 + i] = dp
    aux[S1 + i] = s
    aux[Q1 + i] = q
    r = dp / q
    aux[R1 + i] = r
    return r


@njit(cache=True, error_model="numpy", inline="always")
def _modulus(p, th, aux, k):
    """(E'(p) times the cavitation factor) as plant.bulk_modulus_value, keeping its parts in aux
    (k = 0: chamber A, 1: chamber B)."""
    if th[BM_ID] == 1.0 and th[BM_SAT] >= 0.0:     # Lee's model (fluid.bulk_modulus_lee, packed p_sat)
        pc = np.minimum(np.maximum(p, 0.0), th[BM_SAT])
        arg = th[BM2] * pc / th[BM5] + th[BM3]
        aux[LOG_A + k] = arg
        em = th[BM_SCALE] * (th[BM1] * th[BM4] * np.log10(arg))
    else:
        em = _model_modulus(p, th)
    g = fl.cavitation_factor(p, th[P_VAP], th[W_CAV])
    aux[EM_A + k] = em
    aux[G_A + k] = g
    e = em * g
    aux[E_A + k] = e
    return e


@njit(cache=True, error_model="numpy", inline="always")
def core_rhs(x_p, v_p, p_A, p_B, x_v, v_v, u_v, f_ext, th, aux):
    """f(x, u) of the six-state plant (:func:`servo_design.plant.plant_derivatives`), keeping the
    terms :func:`core_jac` needs in ``aux`` (N_AUX,)."""
    # valve (plant.plant_flows, physics.valve.valve_flows)
    xc = np.minimum(np.maximum(x_v, -1.0), 1.0)
    lap, eps, delta = th[LAP], th[EPS], th[DELTA]
    zp = xc - lap
    zn = -xc - lap
    sp = np.sqrt(zp * zp + eps * eps)
    sn = np.sqrt(zn * zn + eps * eps)
    o_pos = 0.5 * (zp + sp)
    o_neg = 0.5 * (zn + sn)
    aux[X_C] = xc
    aux[Z_POS] = zp
    aux[Z_NEG] = zn
    aux[SQ_POS] = sp
    aux[SQ_NEG] = sn
    aux[O_POS] = o_pos
    aux[O_NEG] = o_neg
    p_s, p_t = th[P_S], th[P_T]
    q_a = th[K1] * o_pos * _root(p_s - p_A, delta, aux, 0) - th[K2] * o_neg * _root(p_A - p_t, delta, aux, 1)
    q_b = th[K3] * o_neg * _root(p_s - p_B, delta, aux, 2) - th[K4] * o_pos * _root(p_B - p_t, delta, aux, 3)
    v_a, v_b = cyl.chamber_volumes(x_p, th[A_A] * th[VOL_K], th[A_B] * th[VOL_K], th[STROKE], th[V0_A], th[V0_B])
    q_li = cyl.leakage_laminar(p_A, p_B, th[K_LI])
    q_lea = th[K_LEA] * p_A
    q_leb = th[K_LEB] * p_B
    vca = np.maximum(v_a, th[V_MIN])
    vcb = np.maximum(v_b, th[V_MIN])
    aux[Q_A] = q_a
    aux[Q_B] = q_b
    aux[Q_LI] = q_li
    aux[Q_LEA] = q_lea
    aux[Q_LEB] = q_leb
    aux[V_A] = vca
    aux[V_B] = vcb
    e_a = _modulus(p_A, th, aux, 0)
    e_b = _modulus(p_B, th, aux, 1)
    # forces (plant.plant_forces, physics.friction.friction_stribeck)
    f_h = th[A_A] * p_A - th[A_B] * p_B
    tv = np.tanh(v_p / th[V_E])
    ev = np.exp(-np.abs(v_p) / th[C_S])
    f_f = th[SIGMA] * v_p + tv * (th[F_C] + th[F_S] * ev)
    f_es = cyl.end_stop_force(x_p, v_p, th[STROKE], th[K_ES], th[C_ES], th[W_ES]) - environment_force(x_p, v_p, th)
    m = th[MASS] + cyl.oil_mass(th[RHO_OIL], v_a, v_b)
    aux[TH_V] = tv
    aux[EX_V] = ev
    aux[F_H] = f_h
    aux[F_F] = f_f
    aux[F_ES] = f_es
    aux[M] = m
    # rates (plant._core_rates)
    dv = (f_h - f_f - f_ext + f_es) / m
    dpa = cyl.chamber_pressure_rate(e_a, vca, q_a - q_li - q_lea, th[A_A] * v_p)
    dpb = cyl.chamber_pressure_rate(e_b, vcb, q_b + q_li - q_leb, -th[A_B] * v_p)
    dvv = vl.spool_acceleration(x_v, v_v, u_v, th[W_V], th[D_V], th[K_V], th[F_HS], th[W_HS])
    return v_p, dv, dpa, dpb, v_v, dvv


@njit(cache=True, error_model="numpy", inline="always")
def _slope(p, th, aux, k):
    """dE/dp of plant.bulk_modulus (the selected model and the cavitation factor) from aux."""
    if th[BM_ID] == 1.0 and th[BM_SAT] >= 0.0:     # fluid.bulk_modulus_lee_d, its argument as the value's
        inside = (p > 0.0) & (p < th[BM_SAT])
        ms = th[BM_SCALE] * (inside * th[BM1] * th[BM4] * th[BM2] / (th[BM5] * _LN10 * aux[LOG_A + k]))
    else:
        ms = _model_slope(p, th)
    dg = fl.cavitation_factor_d(p, th[P_VAP], th[W_CAV])
    return ms * aux[G_A + k] + aux[EM_A + k] * dg


@njit(cache=True, error_model="numpy", inline="always")
def _root_d(aux, i, delta):
    """reg_root_d (physics.smooth) from the terms :func:`_root` kept."""
    dp = aux[DP1 + i]
    s = aux[S1 + i]
    return (0.5 * dp * dp + delta * delta) / (s * aux[Q1 + i])


@njit(cache=True, error_model="numpy", inline="always")
def core_jac(x_p, v_p, p_A, p_B, x_v, v_v, f_ext, th, aux, J):
    """J = df/dx at the state of the :func:`core_rhs` evaluation that filled ``aux`` (the entries of
    :func:`servo_design.plant.plant_jacobian_entries`; J's other entries are left alone, zero)."""
    delta = th[DELTA]
    # valve gradients (physics.valve.valve_flow_gradients)
    d_pos = 0.5 * (1.0 + aux[Z_POS] / aux[SQ_POS])
    d_neg = -(0.5 * (1.0 + aux[Z_NEG] / aux[SQ_NEG]))
    o_pos, o_neg = aux[O_POS], aux[O_NEG]
    k1, k2, k3, k4 = th[K1], th[K2], th[K3], th[K4]
    kqa_x = k1 * d_pos * aux[R1] - k2 * d_neg * aux[R2]
    kqa_p = -k1 * o_pos * _root_d(aux, 0, delta) - k2 * o_neg * _root_d(aux, 1, delta)
    kqb_x = k3 * d_neg * aux[R3] - k4 * d_pos * aux[R4]
    kqb_p = -k3 * o_neg * _root_d(aux, 2, delta) - k4 * o_pos * _root_d(aux, 3, delta)
    dclip = 1.0 * (np.abs(x_v) < 1.0)
    de_a = _slope(p_A, th, aux, 0)
    de_b = _slope(p_B, th, aux, 1)
    a_a, a_b, wes, m = th[A_A], th[A_B], th[W_ES], aux[M]
    # mechanics
    lo, hi = -x_p, x_p - th[STROKE]
    dfes_dx = (th[K_ES] * (-contact_ramp_d(lo, wes) - contact_ramp_d(hi, wes))
               - th[C_ES] * v_p * (-contact_ramp_dd(lo, wes) + contact_ramp_dd(hi, wes)))
    dfes_dv = -th[C_ES] * (contact_ramp_d(lo, wes) + contact_ramp_d(hi, wes))
    dfes_dx = dfes_dx - th[K_ENV]
    dfes_dv = dfes_dv - th[C_ENV]
    force = aux[F_H] - aux[F_F] - f_ext + aux[F_ES]
    dm_dx = th[RHO_OIL] * (a_a - a_b) * th[VOL_K]
    tv, ev = aux[TH_V], aux[EX_V]
    dfric = (th[SIGMA] + (1.0 - tv * tv) / th[V_E] * (th[F_C] + th[F_S] * ev)
             - tv * th[F_S] * ev * np.sign(v_p) / th[C_S])
    J[0, 1] = 1.0
    J[1, 0] = dfes_dx / m - force / (m * m) * dm_dx
    J[1, 1] = (-dfric + dfes_dv) / m
    J[1, 2] = a_a / m
    J[1, 3] = -a_b / m
    # chamber A
    v_a, v_b = aux[V_A], aux[V_B]
    net_a = aux[Q_A] - aux[Q_LI] - aux[Q_LEA] - a_a * v_p
    ca = aux[E_A] / v_a
    dva_dx = a_a * th[VOL_K] * (v_a > th[V_MIN])
    J[2, 0] = -ca / v_a * dva_dx * net_a
    J[2, 1] = -ca * a_a
    J[2, 2] = de_a / v_a * net_a + ca * (kqa_p - th[K_LI] - th[K_LEA])
    J[2, 3] = ca * th[K_LI]
    J[2, 4] = ca * kqa_x * dclip
    # chamber B
    net_b = aux[Q_B] + aux[Q_LI] - aux[Q_LEB] + a_b * v_p
    cb = aux[E_B] / v_b
    dvb_dx = -a_b * th[VOL_K] * (v_b > th[V_MIN])
    J[3, 0] = -cb / v_b * dvb_dx * net_b
    J[3, 1] = cb * a_b
    J[3, 2] = cb * th[K_LI]
    J[3, 3] = de_b / v_b * net_b + cb * (kqb_p - th[K_LI] - th[K_LEB])
    J[3, 4] = cb * kqb_x * dclip
    # spool
    w = th[W_V]
    J[4, 5] = 1.0
    J[5, 4] = -w * w
    J[5, 5] = (-w * w * th[F_HS] * smooth_sign_d(v_v, th[W_HS]) if th[F_HS] != 0.0 else 0.0) - 2.0 * th[D_V] * w


@njit(cache=True, error_model="numpy")
def evaluate(x, u_v, f_ext, th, J):
    """f(x, u) and J = df/dx (filled into ``J`` (6, 6), which must start zero) as the integrator
    computes them, for checks against the plant (tests/test_simulate_parts.py)."""
    aux = np.zeros(N_AUX)
    d = core_rhs(x[0], x[1], x[2], x[3], x[4], x[5], u_v, f_ext, th, aux)
    core_jac(x[0], x[1], x[2], x[3], x[4], x[5], f_ext, th, aux, J)
    return np.array(d)
