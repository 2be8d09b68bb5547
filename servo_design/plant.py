"""The assembled nonlinear valve-cylinder plant.

States ``x = [x_p, v_p, p_A, p_B, x_v, v_v]``: piston position from the
retracted end [m], piston velocity [m/s], chamber pressures (gauge) [Pa],
normalised spool position [-] and velocity [1/s]. Inputs ``u = [u_v, F_ext]``:
normalised valve command [-] and external force [N] (positive opposes
extension). Equations: docs/model.md (thesis 4.3.21-4.3.30, corrected).

The right-hand side and its analytic Jacobians are written once, in
:func:`plant_derivatives` and :func:`plant_jacobian_entries`, as ufunc
arithmetic on a packed parameter vector ``theta``; they broadcast over arrays
of states (numpy) and compile for scalars (numba) unchanged.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .components import (POWER_UNITS, Cylinder, Environment, Fluid, Friction, Line, Load, Motor, Options, PowerUnit,
                         Supply, Valve)
from .physics import cylinder as cyl
from .physics import fluid as fl
from .physics import pipeline as pl
from .physics import supply as sp
from .physics import valve as vl
from .physics._jit import jitable
from .physics.friction import friction_stribeck, friction_stribeck_d
from .physics.smooth import clip_unit, clip_unit_d, contact_ramp_d, contact_ramp_dd, smooth_sign_d

STATES = ("x_p", "v_p", "p_A", "p_B", "x_v", "v_v")
INPUTS = ("u_v", "F_ext")
OUTPUTS = ("x_p", "v_p", "p_A", "p_B", "p_L", "F_L", "p_S")
STATE_UNITS = ("m", "m/s", "Pa", "Pa", "-", "1/s")

# Indices into the packed parameter vector theta (module constants: numba
# folds them; the values themselves are always passed at run time).
(P_S, P_T, K1, K2, K3, K4, LAP, EPS, DELTA, W_V, D_V, K_V, F_HS, W_HS, A_A, A_B, STROKE, V0_A, V0_B,
 K_LI, K_LEA, K_LEB, MASS, RHO_OIL, SIGMA, F_C, F_S, C_S, V_E, K_ES, C_ES, W_ES, V_MIN,
 BM_ID, BM1, BM2, BM3, BM4, BM5, BM_SAT, P_VAP, W_CAV, VOL_K, K_ENV, C_ENV, X_ENV, BM_SCALE, N_THETA) = range(48)
# VOL_K: 1 for a cylinder (chamber volumes change with x_p), 0 for a motor (they do not).
# K_ENV, C_ENV, X_ENV: environment spring and damper on the rod (force servos).
# BM_SAT: Lee's saturation pressure (fluid.lee_saturation_pressure), packed once: a power per chamber
# and call is the dearest operation of the compiled right-hand side otherwise.
# BM_SCALE: factor on E'(p) of every bulk-modulus model (Fluid.bulk_modulus_scale; robustness corners).


@jitable
def bulk_modulus_value(p, th):
    """Effective bulk modulus [Pa]: the selected model times the cavitation factor."""
    return _model_modulus(p, th) * fl.cavitation_factor(p, th[P_VAP], th[W_CAV])


@jitable
def bulk_modulus_slope(p, th):
    """d/dp of :func:`bulk_modulus_value` [-]."""
    g = fl.cavitation_factor(p, th[P_VAP], th[W_CAV])
    dg = fl.cavitation_factor_d(p, th[P_VAP], th[W_CAV])
    return _model_slope(p, th) * g + _model_modulus(p, th) * dg


@jitable
def _model_modulus(p, th):
    """Effective bulk modulus E'(p) [Pa] of the model selected in ``th`` (no cavitation), times
    ``th[BM_SCALE]``."""
    return th[BM_SCALE] * _model_modulus_1(p, th)


@jitable
def _model_modulus_1(p, th):
    """E'(p) [Pa] of the selected model at its own parameters."""
    m = th[BM_ID]
    if m == 1.0:
        return fl.bulk_modulus_lee(p, th[BM1], th[BM2], th[BM3], th[BM4], th[BM5], th[BM_SAT])
    if m == 2.0:
        return fl.bulk_modulus_hoffmann(p, th[BM1])
    if m == 3.0:
        return fl.bulk_modulus_eggerth(p, th[BM1], th[BM2], th[BM3], th[BM4], th[BM5])
    if m == 4.0:
        return fl.bulk_modulus_air(p, th[BM1], th[BM2], th[BM3], th[BM4])
    return fl.bulk_modulus_constant(p, th[BM1])


@jitable
def _model_slope(p, th):
    """dE'/dp [-] of the model selected in ``th`` (no cavitation), times ``th[BM_SCALE]``."""
    return th[BM_SCALE] * _model_slope_1(p, th)


@jitable
def _model_slope_1(p, th):
    """dE'/dp [-] of the selected model at its own parameters."""
    m = th[BM_ID]
    if m == 1.0:
        return fl.bulk_modulus_lee_d(p, th[BM1], th[BM2], th[BM3], th[BM4], th[BM5], th[BM_SAT])
    if m == 2.0:
        return fl.bulk_modulus_hoffmann_d(p, th[BM1])
    if m == 3.0:
        return fl.bulk_modulus_eggerth_d(p, th[BM1], th[BM2], th[BM3], th[BM4], th[BM5])
    if m == 4.0:
        return fl.bulk_modulus_air_d(p, th[BM1], th[BM2], th[BM3], th[BM4])
    return 0.0 * p


@jitable
def bulk_modulus(p, th):
    """Effective bulk modulus E'(p) and dE'/dp for the model selected in ``th``.

    The right-hand side calls :func:`bulk_modulus_value` alone: a compiled
    kernel cannot drop the unused slope (its log may set errno). Here the model
    and the cavitation factor are evaluated once each for both.
    """
    e = _model_modulus(p, th)
    g = fl.cavitation_factor(p, th[P_VAP], th[W_CAV])
    dg = fl.cavitation_factor_d(p, th[P_VAP], th[W_CAV])
    return e * g, _model_slope(p, th) * g + e * dg


@jitable
def _k_edges(th):
    return th[K1], th[K2], th[K3], th[K4]


@jitable
def plant_flows(x_p, v_p, p_A, p_B, x_v, th):
    """Valve flows, leakages and chamber volumes at a state.

    Returns
    -------
    tuple
        (Q_A, Q_B, Q_Li, Q_LeA, Q_LeB, V_A, V_B) in [m^3/s] and [m^3]; Q_A, Q_B
        into the chambers, Q_Li from A to B.
    """
    xc = clip_unit(x_v)
    q_a, q_b = vl.valve_flows(xc, p_A, p_B, th[P_S], th[P_T], _k_edges(th), th[LAP], th[EPS], th[DELTA])
    v_a, v_b = cyl.chamber_volumes(x_p, th[A_A] * th[VOL_K], th[A_B] * th[VOL_K], th[STROKE], th[V0_A], th[V0_B])
    q_li = cyl.leakage_laminar(p_A, p_B, th[K_LI])
    return (q_a, q_b, q_li, th[K_LEA] * p_A, th[K_LEB] * p_B,
            np.maximum(v_a, th[V_MIN]), np.maximum(v_b, th[V_MIN]))


@jitable
def plant_forces(x_p, v_p, p_A, p_B, th):
    """(hydraulic force, friction force, contact force, moving mass) [N, N, N, kg].

    The contact force is the end-stop force minus the environment force
    ``F_L = k_e (x_p - x_e) + c_e v_p`` (both extension positive on the piston).
    """
    v_a, v_b = cyl.chamber_volumes(x_p, th[A_A] * th[VOL_K], th[A_B] * th[VOL_K], th[STROKE], th[V0_A], th[V0_B])
    f_h = th[A_A] * p_A - th[A_B] * p_B
    f_f = friction_stribeck(v_p, th[SIGMA], th[F_C], th[F_S], th[C_S], th[V_E])
    f_es = cyl.end_stop_force(x_p, v_p, th[STROKE], th[K_ES], th[C_ES], th[W_ES])
    m = th[MASS] + cyl.oil_mass(th[RHO_OIL], v_a, v_b)
    return f_h, f_f, f_es - environment_force(x_p, v_p, th), m


@jitable
def environment_force(x_p, v_p, th):
    """Force of the environment spring and damper on the rod, F_L [N] (opposes extension)."""
    return th[K_ENV] * (x_p - th[X_ENV]) + th[C_ENV] * v_p


@jitable
def plant_derivatives(x_p, v_p, p_A, p_B, x_v, v_v, u_v, f_ext, th):
    """Right-hand side f(x, u) of the 6-state plant, component by component."""
    q_a, q_b, q_li, q_lea, q_leb, v_a, v_b = plant_flows(x_p, v_p, p_A, p_B, x_v, th)
    return _core_rates(x_p, v_p, p_A, p_B, x_v, v_v, u_v, f_ext, q_a, q_b, q_li, q_lea, q_leb, v_a, v_b, th)


@jitable
def _core_rates(x_p, v_p, p_A, p_B, x_v, v_v, u_v, f_ext, q_a, q_b, q_li, q_lea, q_leb, v_a, v_b, th):
    """The six core rates, given the flows ``q_a``, ``q_b`` that enter the chambers."""
    e_a = bulk_modulus_value(p_A, th)
    e_b = bulk_modulus_value(p_B, th)
    f_h, f_f, f_es, m = plant_forces(x_p, v_p, p_A, p_B, th)
    dv = (f_h - f_f - f_ext + f_es) / m
    dpa = cyl.chamber_pressure_rate(e_a, v_a, q_a - q_li - q_lea, th[A_A] * v_p)
    dpb = cyl.chamber_pressure_rate(e_b, v_b, q_b + q_li - q_leb, -th[A_B] * v_p)
    dvv = vl.spool_acceleration(x_v, v_v, u_v, th[W_V], th[D_V], th[K_V], th[F_HS], th[W_HS])
    return v_p, dv, dpa, dpb, v_v, dvv


@jitable
def plant_jacobian_entries(x_p, v_p, p_A, p_B, x_v, v_v, u_v, f_ext, th):
    """Non-zero entries of df/dx and df/du, as a flat tuple.

    Order: (d1/dv, d2/dx, d2/dv, d2/dpA, d2/dpB, d3/dx, d3/dv, d3/dpA, d3/dpB, d3/dxv,
    d4/dx, d4/dv, d4/dpA, d4/dpB, d4/dxv, d5/dvv, d6/dxv, d6/dvv, d2/dF, d6/du),
    with 1..6 the state equations (see :data:`JAC_INDEX`).
    """
    q_a, q_b, q_li, q_lea, q_leb, v_a, v_b = plant_flows(x_p, v_p, p_A, p_B, x_v, th)
    e_a, de_a = bulk_modulus(p_A, th)
    e_b, de_b = bulk_modulus(p_B, th)
    f_h, f_f, f_es, m = plant_forces(x_p, v_p, p_A, p_B, th)
    a_a, a_b, wes = th[A_A], th[A_B], th[W_ES]
    xc = clip_unit(x_v)
    kqa_x, kqa_p, kqb_x, kqb_p = vl.valve_flow_gradients(
        xc, p_A, p_B, th[P_S], th[P_T], _k_edges(th), th[LAP], th[EPS], th[DELTA])
    dclip = clip_unit_d(x_v)
    # mechanics
    lo, hi = -x_p, x_p - th[STROKE]
    dfes_dx = (th[K_ES] * (-contact_ramp_d(lo, wes) - contact_ramp_d(hi, wes))
               - th[C_ES] * v_p * (-contact_ramp_dd(lo, wes) + contact_ramp_dd(hi, wes)))
    dfes_dv = -th[C_ES] * (contact_ramp_d(lo, wes) + contact_ramp_d(hi, wes))
    dfes_dx = dfes_dx - th[K_ENV]
    dfes_dv = dfes_dv - th[C_ENV]
    force = f_h - f_f - f_ext + f_es
    dm_dx = th[RHO_OIL] * (a_a - a_b) * th[VOL_K]
    d2_dx = dfes_dx / m - force / (m * m) * dm_dx
    d2_dv = (-friction_stribeck_d(v_p, th[SIGMA], th[F_C], th[F_S], th[C_S], th[V_E]) + dfes_dv) / m
    # chamber A: p' = E/V * net
    net_a = q_a - q_li - q_lea - a_a * v_p
    ca = e_a / v_a
    dva_dx = a_a * th[VOL_K] * (v_a > th[V_MIN])
    d3_dx = -ca / v_a * dva_dx * net_a
    d3_dv = -ca * a_a
    d3_dpa = de_a / v_a * net_a + ca * (kqa_p - th[K_LI] - th[K_LEA])
    d3_dpb = ca * th[K_LI]
    d3_dxv = ca * kqa_x * dclip
    # chamber B
    net_b = q_b + q_li - q_leb + a_b * v_p
    cb = e_b / v_b
    dvb_dx = -a_b * th[VOL_K] * (v_b > th[V_MIN])
    d4_dx = -cb / v_b * dvb_dx * net_b
    d4_dv = cb * a_b
    d4_dpa = cb * th[K_LI]
    d4_dpb = de_b / v_b * net_b + cb * (kqb_p - th[K_LI] - th[K_LEB])
    d4_dxv = cb * kqb_x * dclip
    # spool
    w = th[W_V]
    d6_dxv = -w * w + 0.0 * x_v
    d6_dvv = (-w * w * th[F_HS] * smooth_sign_d(v_v, th[W_HS]) if th[F_HS] != 0.0 else 0.0 * v_v) - 2.0 * th[D_V] * w
    one = 1.0 + 0.0 * x_p
    return (one, d2_dx, d2_dv, a_a / m, -a_b / m,
            d3_dx, d3_dv, d3_dpa, d3_dpb, d3_dxv,
            d4_dx, d4_dv, d4_dpa, d4_dpb, d4_dxv,
            one, d6_dxv, d6_dvv, -1.0 / m, w * w * th[K_V] * one)


#: (row, column) of each entry of :func:`plant_jacobian_entries`; columns 6, 7 are the inputs.
JAC_INDEX = ((0, 1), (1, 0), (1, 1), (1, 2), (1, 3),
             (2, 0), (2, 1), (2, 2), (2, 3), (2, 4),
             (3, 0), (3, 1), (3, 2), (3, 3), (3, 4),
             (4, 5), (5, 4), (5, 5), (1, 7), (5, 6))


# --------------------------------------------------------------------------- extended plant
# States beyond the six core states (distributed lines, power-unit pressure) are described by a
# layout stored in theta after N_THETA, so every kernel reads it at run time. Per line slot
# (a, b, p, t): number of segments, offset of its states, segment volume, inertance and
# resistance. A line of n segments owns 2n states: node pressures p_0..p_{n-1} (node 0 at the
# valve port) then flows q_1..q_n (positive away from the valve); its far-end node is the
# chamber (a, b), the power-unit node or the ideal supply (p), the tank (t). docs/model_extended.md.
LINE_SLOTS = ("a", "b", "p", "t")
L_N, L_OFF, L_VS, L_LS, L_RS, L_STRIDE = range(6)
X_N = N_THETA                        # total number of states
LINE0 = N_THETA + 1                  # slot s, field k at LINE0 + L_STRIDE * s + k
PU0 = LINE0 + 4 * L_STRIDE
(PU_TYPE, PU_IDX, PU_V, PU_Q, PU_PCR, PU_KRV, PU_W, ACC_P0, ACC_V0, ACC_N, PU_PSET, PU_BAND,
 PU_PATM) = range(PU0, PU0 + 13)
SCALE0 = PU0 + 13                    # finite-difference scales: n states, then the 2 inputs
#: Corner smoothing of the compensator's destroke characteristic, as a fraction of its band: sharp
#: enough that its residual flow above p_set stays below the relief valve's seat residual within
#: 0.1 bar of p_set (a wider corner would let the two residuals balance far above the setting).
COMPENSATOR_EPS = 1e-3


@jitable
def _slot(th, s):
    """(n, offset, V_s, L_s, R_s) of line slot ``s``."""
    b = LINE0 + L_STRIDE * s
    return int(th[b + L_N]), int(th[b + L_OFF]), th[b + L_VS], th[b + L_LS], th[b + L_RS]


@jitable
def _far_flow(x, th, s, q_lumped):
    """Flow leaving line slot ``s`` at its far end (``q_lumped`` if the line is lumped)."""
    n, off, _, _, _ = _slot(th, s)
    return x[off + 2 * n - 1] if n > 0 else q_lumped


@jitable
def _port_pressure(x, th, s, p_far):
    """Pressure at the valve end of line slot ``s`` (``p_far`` if the line is lumped)."""
    n, off, _, _, _ = _slot(th, s)
    return x[off] if n > 0 else p_far


@jitable
def _line_rates(x, out, th, s, q_in, p_far):
    """Rates of the 2n states of line slot ``s``: node continuity, then segment momentum."""
    n, off, vs, ls, rs = _slot(th, s)
    for j in range(n):
        q_j = q_in if j == 0 else x[off + n + j - 1]
        vol = 0.5 * vs if j == 0 else vs
        out[off + j] = bulk_modulus_value(x[off + j], th) / vol * (q_j - x[off + n + j])
    for k in range(n):
        p_dn = p_far if k == n - 1 else x[off + k + 1]
        out[off + n + k] = (x[off + k] - p_dn - rs * x[off + n + k]) / ls


@jitable
def _power_unit_rate(p_u, q_drawn, th):
    """dp/dt of the supply node: pump minus relief minus drawn flow over the node compliance."""
    if th[PU_TYPE] == 2.0:
        q_pump = sp.compensated_pump_flow(p_u, th[PU_Q], th[PU_PSET], th[PU_BAND], COMPENSATOR_EPS)
    else:
        q_pump = th[PU_Q]
    q_rv = sp.relief_valve_flow(p_u, th[PU_PCR], th[PU_KRV], th[PU_W])
    return (q_pump - q_rv - q_drawn) / supply_node_compliance(p_u, th)


@jitable
def supply_node_compliance(p_u, th):
    """dV/dp of the supply node [m^3/Pa]: its oil volume over E', plus the accumulator's gas."""
    comp = th[PU_V] / bulk_modulus_value(p_u, th)
    if th[ACC_V0] > 0.0:
        comp = comp + sp.accumulator_compliance(p_u, th[ACC_P0], th[ACC_V0], th[ACC_N], th[PU_W], th[PU_PATM])
    return comp


@jitable
def extended_rhs(x, u_v, f_ext, th, out):
    """out = f(x, u) of a plant with extension states (1-D ``x`` of any length)."""
    x_p, v_p, p_a, p_b, x_v, v_v = x[0], x[1], x[2], x[3], x[4], x[5]
    has_pu = th[PU_TYPE] > 0.0
    p_sup = x[int(th[PU_IDX])] if has_pu else th[P_S]
    p_va = _port_pressure(x, th, 0, p_a)
    p_vb = _port_pressure(x, th, 1, p_b)
    p_vs = _port_pressure(x, th, 2, p_sup)
    p_vt = _port_pressure(x, th, 3, th[P_T])
    q_pa, q_at, q_pb, q_bt = vl.valve_edge_flows(clip_unit(x_v), p_va, p_vb, p_vs, p_vt, _k_edges(th),
                                                 th[LAP], th[EPS], th[DELTA])
    q_va, q_vb = q_pa - q_at, q_pb - q_bt
    _, _, q_li, q_lea, q_leb, v_a, v_b = plant_flows(x_p, v_p, p_a, p_b, x_v, th)
    d = _core_rates(x_p, v_p, p_a, p_b, x_v, v_v, u_v, f_ext, _far_flow(x, th, 0, q_va),
                    _far_flow(x, th, 1, q_vb), q_li, q_lea, q_leb, v_a, v_b, th)
    for i in range(6):
        out[i] = d[i]
    _line_rates(x, out, th, 0, q_va, p_a)
    _line_rates(x, out, th, 1, q_vb, p_b)
    _line_rates(x, out, th, 2, -(q_pa + q_pb), p_sup)
    _line_rates(x, out, th, 3, q_at + q_bt, th[P_T])
    if has_pu:
        # the P line's far-end flow runs away from the valve, into the supply node
        q_drawn = -_far_flow(x, th, 2, -(q_pa + q_pb))
        out[int(th[PU_IDX])] = _power_unit_rate(p_sup, q_drawn, th)


@jitable
def extended_jacobian(x, u_v, f_ext, th, J):
    """J (n, n + 2) = [df/dx, df/du] by central differences with steps scaled per state.

    The step of state j is ``1e-6`` times its scale (theta, after SCALE0): the
    truncation error is of order 1e-12 and the rounding error 1e-10 relative.
    """
    n = x.shape[0]
    xw = x.copy()
    fp = np.empty(n)
    fm = np.empty(n)
    for j in range(n + 2):
        h = 1e-6 * th[SCALE0 + j]
        if j < n:
            xw[j] = x[j] + h
            extended_rhs(xw, u_v, f_ext, th, fp)
            xw[j] = x[j] - h
            extended_rhs(xw, u_v, f_ext, th, fm)
            xw[j] = x[j]
        elif j == n:
            extended_rhs(x, u_v + h, f_ext, th, fp)
            extended_rhs(x, u_v - h, f_ext, th, fm)
        else:
            extended_rhs(x, u_v, f_ext + h, th, fp)
            extended_rhs(x, u_v, f_ext - h, th, fm)
        for i in range(n):
            J[i, j] = (fp[i] - fm[i]) / (2.0 * h)


_COMPILED: dict = {}


def _compiled(what: str):
    """numba-compiled :func:`extended_rhs` / :func:`extended_jacobian` (compiled once per process)."""
    if what not in _COMPILED:
        from numba import njit
        _COMPILED["rhs"] = njit(error_model="numpy")(extended_rhs)
        _COMPILED["jac"] = njit(error_model="numpy")(extended_jacobian)
    return _COMPILED[what]


def reference_flow(th) -> float:
    """Q_ref: flow of edge P-A at full opening and the full drop p_s - p_T [m^3/s]."""
    from .physics.smooth import reg_root, smooth_ramp
    return float(th[K1] * smooth_ramp(1.0 - th[LAP], th[EPS]) * reg_root(th[P_S] - th[P_T], th[DELTA]))


def hydraulic_natural_frequency(x_p, v_p, p_A, p_B, th):
    """omega_h [rad/s] with frozen volumes and E' (see :meth:`HydraulicServoPlant.natural_frequency`)."""
    _, _, _, _, _, v_a, v_b = plant_flows(x_p, v_p, p_A, p_B, 0.0 * x_p, th)
    m = plant_forces(x_p, v_p, p_A, p_B, th)[3]
    k_h = cyl.hydraulic_stiffness(th[A_A], th[A_B], bulk_modulus_value(p_A, th), bulk_modulus_value(p_B, th),
                                  v_a, v_b)
    return np.sqrt(k_h / m)


def _line_rule(plant, th) -> dict:
    """The lumping rule 4.3.19 per line and the segment count of each distributed line.

    ``f_max`` is the larger of the highest hydraulic natural frequency over the
    stroke (at rest, all lines lumped, load force ``load.force``) and the valve's
    natural frequency; ``c = sqrt(E'/rho)`` at the mean of supply and tank
    pressure. A distributed line gets ``ceil(10 f_max l / c)`` segments (each
    segment then obeys the rule), at least 3 (the first quarter-wave mode within 1.2 %),
    unless ``segments`` is given.
    """
    p_s, p_t = th[P_S], th[P_T]
    a_a, alpha = th[A_A], th[A_B] / th[A_A]
    p_l = plant.load.force / a_a               # (a motor's load torque: __post_init__ puts it there)
    p_b = (p_s + p_t - p_l) / (1.0 + alpha)
    x_p = np.array([1.0]) if plant.is_motor else np.linspace(0.0, th[STROKE], 101)
    p_a = p_l + alpha * p_b
    f_h = float(np.max(hydraulic_natural_frequency(x_p, 0.0 * x_p, p_a + 0 * x_p, p_b + 0 * x_p, th))) / (2 * np.pi)
    c = float(fl.wave_speed(bulk_modulus_value(0.5 * (p_s + p_t), th), plant.fluid.density))
    f_max = max(f_h, plant.valve.natural_frequency)
    limit = float(pl.lumped_length_limit(c, f_max))
    lines = {}
    for side in LINE_SLOTS:
        ln = getattr(plant.lines, side)
        long_ = ln.length > limit
        dist = ln.length > 0 and (ln.model == "distributed" or (ln.model == "auto" and long_))
        n = (ln.segments or int(pl.line_segment_count(ln.length, c, f_max, 3, 200))) if dist else 0
        if ln.length == 0:
            why = "no line"
        elif ln.model != "auto":
            why = f"{ln.model} as configured ({'longer' if long_ else 'shorter'} than c/(10 f_max))"
        else:
            why = f"{'longer' if long_ else 'shorter'} than c/(10 f_max) = {limit:.3g} m"
        lines[side] = {"length_m": ln.length, "limit_m": limit, "distributed": bool(dist), "segments": n,
                       "reason": why}
    return {"wave_speed_m_s": c, "f_max_hz": f_max, "f_h_max_hz": f_h, "lines": lines}


def _power_unit_rest_pressure(plant) -> float:
    """Supply-node pressure with nothing drawn: pump flow equals relief flow (and compensator)."""
    from scipy.optimize import brentq
    pu = plant.power_unit
    w = pu.smoothing_pressure

    def net(p):
        q = (sp.compensated_pump_flow(p, pu.pump_flow, plant.supply.pressure, pu.compensator_band,
                                      COMPENSATOR_EPS)
             if pu.type == "compensated_pump" else pu.pump_flow)
        return q - sp.relief_valve_flow(p, pu.relief_pressure, pu.relief_gradient, w)

    hi = pu.relief_pressure + 10.0 * pu.pump_flow / pu.relief_gradient
    return brentq(net, 0.0, hi, xtol=1e-9 * hi, rtol=1e-14)


@dataclass(frozen=True)
class Lines:
    """The lines: valve to cylinder ports (a, b), supply to valve P (p), valve T to tank (t).

    Lumped lines add their volume to the node they join (chamber, supply node);
    lumped p and t lines with an ideal supply have no effect. Distributed lines
    add states (docs/model_extended.md).
    """

    a: Line = field(default_factory=Line)
    b: Line = field(default_factory=Line)
    p: Line = field(default_factory=lambda: Line(length=0.0))
    t: Line = field(default_factory=lambda: Line(length=0.0))


#: Virtual stroke of a motor [rad]: its "position" is the shaft angle, which has no ends.
MOTOR_SPAN = 1.0e4
P_ATM = 101325.0


@dataclass(frozen=True)
class HydraulicServoPlant:
    """Valve-actuator plant assembled from components.

    Parameters are held by the components; :attr:`theta` packs them (SI
    floats) for the kernels. All methods broadcast over leading axes of ``x``
    (shape ``(..., n)`` with ``n = n_states``) and ``u`` (shape ``(..., 2)``).
    The actuator is the cylinder, or the motor if one is given; the supply is
    ideal unless the power unit says otherwise.
    """

    fluid: Fluid = field(default_factory=Fluid)
    supply: Supply = field(default_factory=Supply)
    valve: Valve = field(default_factory=Valve)
    cylinder: Cylinder = field(default_factory=Cylinder)
    lines: Lines = field(default_factory=Lines)
    load: Load = field(default_factory=Load)
    friction: Friction = field(default_factory=Friction)
    options: Options = field(default_factory=Options)
    environment: Environment = field(default_factory=Environment)
    motor: Motor | None = None
    power_unit: PowerUnit = field(default_factory=PowerUnit)
    theta: np.ndarray = field(init=False, repr=False, compare=False)
    line_rule: dict = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        if self.is_motor and self.load.force != self.motor.load_torque:
            # a motor's constant external load is its load torque (F_ext of the core equations)
            object.__setattr__(self, "load", Load(mass=self.load.mass, force=self.motor.load_torque))
        core = self._pack()
        object.__setattr__(self, "line_rule", _line_rule(self, core))
        th = self._pack()
        th = np.concatenate([th, self._pack_extension(th)]) if self._extended() else th
        object.__setattr__(self, "theta", th)
        self.theta.setflags(write=False)
        v_a, v_b = self.base_volumes
        for name, v in (("A", v_a), ("B", v_b)):
            if v <= 0.0:
                raise ValueError(f"chamber {name} volume at its end of stroke = {v:g} m^3: expected > 0 "
                                 "(dead volume plus line volume)")

    # --- derived geometry (thin: each is one physics call) ---------------
    @property
    def is_motor(self) -> bool:
        """True if the actuator is a hydraulic motor (x_p an angle [rad], v_p a speed [rad/s])."""
        return self.motor is not None

    @property
    def areas(self) -> tuple[float, float]:
        """(A_A, A_B) [m^2]; for a motor both are the displacement per radian [m^3/rad]."""
        if self.is_motor:
            from .physics import motor as mt
            d = float(mt.motor_displacement_per_radian(self.motor.displacement))
            return d, d
        c = self.cylinder
        return tuple(float(a) for a in cyl.piston_areas(c.bore, c.rod, c.type == "symmetric"))

    @property
    def stroke(self) -> float:
        """Cylinder stroke [m], or the motor's virtual span :data:`MOTOR_SPAN` [rad]."""
        return MOTOR_SPAN if self.is_motor else self.cylinder.stroke

    @property
    def area_ratio(self) -> float:
        """alpha = A_B / A_A [-]."""
        a, b = self.areas
        return b / a

    def _distributed(self, side: str) -> int:
        """Segments of line ``side`` (0: lumped), from :attr:`line_rule`."""
        return int(self.line_rule["lines"][side]["segments"]) if hasattr(self, "line_rule") else 0

    @property
    def line_volumes(self) -> tuple[float, float]:
        """Line volumes lumped into the chambers (A side, B side) [m^3].

        A distributed line adds only the half segment at its chamber end.
        """
        out = []
        for side in ("a", "b"):
            ln = getattr(self.lines, side)
            v = float(pl.line_volume(ln.length, ln.diameter))
            n = self._distributed(side)
            out.append(v / (2 * n) if n else v)
        return tuple(out)

    @property
    def base_volumes(self) -> tuple[float, float]:
        """V_A0, V_B0: chamber volume at its own end of stroke, dead plus line [m^3]."""
        la, lb = self.line_volumes
        if self.is_motor:
            return self.motor.volume_a + la, self.motor.volume_b + lb
        return self.cylinder.dead_volume_a + la, self.cylinder.dead_volume_b + lb

    @property
    def edge_coefficients(self) -> tuple[float, float, float, float]:
        """Edge coefficients k1..k4 per unit opening [m^3/(s Pa^0.5)] (P-A, A-T, P-B, B-T)."""
        v = self.valve
        k = float(vl.edge_coefficient_from_rating(v.rated_flow, v.rated_pressure_drop, v.lap,
                                                  v.opening_smoothing, v.transition_pressure))
        return tuple(k * f for f in v.edge_factors)

    @property
    def moving_mass(self) -> float:
        """Load plus piston mass, without oil [kg]; a motor's inertia [kg m^2]."""
        if self.is_motor:
            return self.motor.inertia
        return self.load.mass + self.cylinder.piston_mass

    @property
    def supply_pressure(self) -> float:
        """The supply pressure the valve sees at rest with no consumption [Pa].

        ``supply.pressure`` for an ideal supply; for a pump, the pressure where
        pump flow, relief flow and (compensator) balance with nothing drawn.
        """
        pu = self.power_unit
        if pu.type == "ideal":
            return self.supply.pressure
        return float(_power_unit_rest_pressure(self))

    def _pack(self) -> np.ndarray:
        th = np.zeros(N_THETA)
        v, c, fr = self.valve, self.cylinder, self.friction
        a_a, a_b = self.areas
        v0a, v0b = self.base_volumes
        th[[P_S, P_T]] = self.supply_pressure, self.supply.tank_pressure
        th[[K1, K2, K3, K4]] = self.edge_coefficients
        th[[LAP, EPS, DELTA]] = v.lap, v.opening_smoothing, v.transition_pressure
        th[[W_V, D_V, K_V, F_HS, W_HS]] = (2 * np.pi * v.natural_frequency, v.damping, v.gain, v.hysteresis,
                                           v.hysteresis_smoothing)
        th[[A_A, A_B, STROKE, V0_A, V0_B]] = a_a, a_b, self.stroke, v0a, v0b
        th[[K_LI, K_LEA, K_LEB]] = c.internal_leakage, c.external_leakage_a, c.external_leakage_b
        th[MASS] = self.moving_mass
        th[RHO_OIL] = self.fluid.density if self.options.include_oil_mass else 0.0
        th[[SIGMA, F_C, F_S, C_S, V_E]] = (fr.viscous, fr.coulomb, fr.static, fr.stribeck_velocity,
                                           fr.smoothing_velocity)
        th[[K_ES, C_ES, W_ES, V_MIN]] = c.end_stop_stiffness, c.end_stop_damping, c.end_stop_width, \
            self.options.min_volume
        th[BM_ID:BM5 + 1] = self.fluid.bulk_modulus_args()
        if th[BM_ID] == 1.0:
            th[BM_SAT] = fl.lee_saturation_pressure(th[BM1], th[BM2], th[BM3], th[BM5])
        th[[P_VAP, W_CAV]] = self.fluid.vapour_pressure, self.fluid.cavitation_width
        th[BM_SCALE] = self.fluid.bulk_modulus_scale
        th[VOL_K] = 1.0
        e = self.environment
        th[[K_ENV, C_ENV, X_ENV]] = e.stiffness, e.damping, e.position
        if self.is_motor:
            m = self.motor
            th[VOL_K] = 0.0
            th[RHO_OIL] = 0.0      # the oil in a motor does not move with the shaft as a mass
            th[[K_ES, C_ES]] = 0.0, 0.0
            th[[K_LI, K_LEA, K_LEB]] = m.internal_leakage, m.external_leakage, m.external_leakage
            th[[SIGMA, F_C, F_S, C_S, V_E]] = (m.viscous_torque, m.coulomb_torque, m.static_torque,
                                               m.stribeck_speed, m.smoothing_speed)
        return th

    def _extended(self) -> bool:
        return self.power_unit.type != "ideal" or any(self._distributed(s) for s in LINE_SLOTS)

    def _pack_extension(self, core: np.ndarray) -> np.ndarray:
        """The layout and parameters of the extension states (see :data:`LINE0`, :data:`PU0`)."""
        n = 6
        scales = [self._x_scales_core(core)]
        ext = np.zeros(SCALE0 - N_THETA)
        rho, eta = self.fluid.density, self.fluid.density * self.fluid.kinematic_viscosity
        q_ref, p_s = reference_flow(core), core[P_S]
        node_extra = 0.0
        for s, side in enumerate(LINE_SLOTS):
            ln = getattr(self.lines, side)
            k = self._distributed(side)
            v_line = float(pl.line_volume(ln.length, ln.diameter))
            if side == "p" and not k:
                node_extra += v_line
            if not k:
                continue
            ls = ln.length / k
            b = LINE0 + L_STRIDE * s - N_THETA
            r_s = float(pl.line_resistance_laminar(ls, ln.diameter, eta))
            if ln.friction == "first_mode":
                w1 = 2 * np.pi * float(pl.quarter_wave_frequency(ln.length, self.line_rule["wave_speed_m_s"]))
                r_s *= float(pl.line_resistance_factor(w1, ln.diameter, self.fluid.kinematic_viscosity))
            ext[b:b + 5] = (k, n, v_line / k, float(pl.line_inertance(ls, ln.diameter, rho)), r_s)
            if side == "p":
                node_extra += 0.5 * v_line / k
            scales.append(np.r_[np.full(k, p_s), np.full(k, q_ref)])
            n += 2 * k
        pu = self.power_unit
        if pu.type != "ideal":
            ext[PU0 - N_THETA:SCALE0 - N_THETA] = (
                POWER_UNITS.index(pu.type), n, pu.node_volume + node_extra, pu.pump_flow, pu.relief_pressure,
                pu.relief_gradient, pu.smoothing_pressure, pu.accumulator_precharge, pu.accumulator_volume,
                pu.polytropic_exponent, self.supply.pressure, pu.compensator_band, P_ATM)
            scales.append(np.array([p_s]))
            n += 1
        ext[X_N - N_THETA] = n
        scales.append(np.array([1.0, core[A_A] * p_s]))
        return np.concatenate([ext, *scales])

    def _x_scales_core(self, th) -> np.ndarray:
        q = reference_flow(th)
        span = 2 * np.pi if self.is_motor else th[STROKE]
        return np.array([span, q / th[A_A], th[P_S], th[P_S], 1.0, th[W_V]])

    @property
    def n_states(self) -> int:
        """Number of states: 6, plus 2 per distributed-line segment, plus 1 for a supply-pressure state."""
        return int(self.theta[X_N]) if self.theta.shape[0] > N_THETA else 6

    @property
    def state_names(self) -> tuple[str, ...]:
        """Names of all states: the core six, then line nodes/flows, then p_S."""
        names = list(STATES)
        for side in LINE_SLOTS:
            k = self._distributed(side)
            names += [f"p_{side}{j}" for j in range(k)] + [f"q_{side}{j + 1}" for j in range(k)]
        if self.power_unit.type != "ideal":
            names.append("p_S")
        return tuple(names)

    @property
    def state_units(self) -> tuple[str, ...]:
        """SI unit of each state, as :attr:`state_names`."""
        core = ("rad", "rad/s") + STATE_UNITS[2:] if self.is_motor else STATE_UNITS
        return core + tuple("m^3/s" if n.startswith("q_") else "Pa" for n in self.state_names[6:])

    @property
    def state_scales(self) -> np.ndarray:
        """Typical magnitude of each state (those of the finite-difference steps) [SI]."""
        if self.theta.shape[0] > N_THETA:
            return np.array(self.theta[SCALE0:SCALE0 + self.n_states])
        return self._x_scales_core(self.theta)

    def index(self, name: str) -> int:
        """Index of state ``name`` in :attr:`state_names`."""
        try:
            return self.state_names.index(name)
        except ValueError:
            raise ValueError(f"state {name!r}: expected one of {', '.join(self.state_names)}") from None

    # --- evaluation -------------------------------------------------------
    def rhs(self, x, u) -> np.ndarray:
        """f(x, u), shape broadcast of ``(..., n)``."""
        x, u = np.asarray(x, float), np.asarray(u, float)
        if self.theta.shape[0] > N_THETA:
            return self._pointwise(x, u, "rhs")
        d = plant_derivatives(*np.moveaxis(x, -1, 0), *np.moveaxis(u, -1, 0), self.theta)
        return np.stack(np.broadcast_arrays(*d), axis=-1)

    def jacobians(self, x, u) -> tuple[np.ndarray, np.ndarray]:
        """(df/dx, df/du) of shapes ``(..., n, n)`` and ``(..., n, 2)``.

        Analytic for the six-state plant; central differences with per-state
        steps (:func:`extended_jacobian`) when the plant has extension states.
        """
        x, u = np.asarray(x, float), np.asarray(u, float)
        if self.theta.shape[0] > N_THETA:
            full = self._pointwise(x, u, "jac")
            n = self.n_states
            return full[..., :n], full[..., n:]
        ent = plant_jacobian_entries(*np.moveaxis(x, -1, 0), *np.moveaxis(u, -1, 0), self.theta)
        shape = np.broadcast_shapes(x.shape[:-1], u.shape[:-1])
        full = np.zeros(shape + (6, 8))
        for (i, j), e in zip(JAC_INDEX, ent):
            full[..., i, j] = e
        return full[..., :6], full[..., 6:]

    def _pointwise(self, x, u, what):
        n = self.n_states
        if x.shape[-1] != n:
            raise ValueError(f"x has {x.shape[-1]} states: expected {n} ({', '.join(self.state_names)})")
        shape = np.broadcast_shapes(x.shape[:-1], u.shape[:-1])
        xb = np.broadcast_to(x, shape + (n,)).reshape(-1, n)
        ub = np.broadcast_to(u, shape + (2,)).reshape(-1, 2)
        fn = _compiled(what)
        out = np.zeros((xb.shape[0], n) if what == "rhs" else (xb.shape[0], n, n + 2))
        for k in range(xb.shape[0]):
            fn(np.ascontiguousarray(xb[k]), ub[k, 0], ub[k, 1], self.theta, out[k])
        return out.reshape(shape + out.shape[1:])

    def outputs(self, x) -> dict[str, np.ndarray]:
        """Named outputs x_p, v_p, p_A, p_B, p_L = p_A - alpha p_B, F_L, p_S [SI].

        ``F_L`` is the environment force (what a load cell in the rod reads);
        ``p_S`` the supply pressure (a state with a power unit, else constant).
        """
        x = np.asarray(x, float)
        out = {n: x[..., i] for i, n in enumerate(STATES[:4])}
        out["p_L"] = x[..., 2] - self.area_ratio * x[..., 3]
        out["F_L"] = environment_force(x[..., 0], x[..., 1], self.theta)
        out["p_S"] = (x[..., self.index("p_S")] if self.power_unit.type != "ideal"
                      else np.full(x.shape[:-1], self.theta[P_S]))
        return out

    def output_row(self, name: str) -> np.ndarray:
        """C row (n,) of the linear output ``name`` (states, p_L, F_L, p_S)."""
        row = np.zeros(self.n_states)
        if name == "p_L":
            row[2], row[3] = 1.0, -self.area_ratio
        elif name == "F_L":
            row[0], row[1] = self.theta[K_ENV], self.theta[C_ENV]
        elif name == "p_S" and self.power_unit.type == "ideal":
            pass
        else:
            row[self.index(name)] = 1.0
        return row

    def flows(self, x) -> dict[str, np.ndarray]:
        """Valve flows Q_A, Q_B, leakages and chamber volumes at states ``x`` [SI].

        Q_A, Q_B are the flows at the valve ports (computed with the port
        pressures when lines are distributed).
        """
        x = np.asarray(x, float)
        r = plant_flows(x[..., 0], x[..., 1], x[..., 2], x[..., 3], x[..., 4], self.theta)
        out = dict(zip(("Q_A", "Q_B", "Q_Li", "Q_LeA", "Q_LeB", "V_A", "V_B"), r))
        if self.theta.shape[0] > N_THETA:
            th = self.theta
            ports = {}
            for s, side in enumerate(LINE_SLOTS):
                k, off = self._distributed(side), int(th[LINE0 + L_STRIDE * s + L_OFF])
                ports[side] = x[..., off] if k else None
            p_sup = x[..., self.index("p_S")] if self.power_unit.type != "ideal" else th[P_S]
            p_va = ports["a"] if ports["a"] is not None else x[..., 2]
            p_vb = ports["b"] if ports["b"] is not None else x[..., 3]
            p_vs = ports["p"] if ports["p"] is not None else p_sup
            p_vt = ports["t"] if ports["t"] is not None else th[P_T]
            q = vl.valve_edge_flows(clip_unit(x[..., 4]), p_va, p_vb, p_vs, p_vt, _k_edges(th), th[LAP],
                                    th[EPS], th[DELTA])
            out.update(Q_A=q[0] - q[1], Q_B=q[2] - q[3], Q_P=q[0] + q[2], Q_T=q[1] + q[3])
        return out

    def bulk_moduli(self, x) -> tuple[np.ndarray, np.ndarray]:
        """(E_A, E_B) [Pa] at states ``x``."""
        x = np.asarray(x, float)
        return bulk_modulus(x[..., 2], self.theta)[0], bulk_modulus(x[..., 3], self.theta)[0]

    def natural_frequency(self, x) -> np.ndarray:
        """Hydraulic natural frequency omega_h [rad/s] at states ``x`` (frozen volumes and E').

        Only the core states ``x[..., :6]`` are read; a distributed line's volume
        is not part of the chamber (its half segment at the chamber end is).

        ``omega_h^2 = (A_A^2 E_A / V_A + A_B^2 E_B / V_B) / m_t``.
        """
        x = np.asarray(x, float)
        return hydraulic_natural_frequency(x[..., 0], x[..., 1], x[..., 2], x[..., 3], self.theta)

    def to_iosystem(self, name: str = "plant", outputs=("x_p",)):
        """python-control ``NonlinearIOSystem`` with named states, inputs and outputs.

        ``outputs`` from :data:`OUTPUTS` and the valve states ``x_v``, ``v_v`` (what a
        controller may measure). The system's ``signal_units`` maps every input, output
        and state name to its SI unit.
        """
        import control as ct
        valve = ("x_v", "v_v")
        for o in outputs:
            if o not in OUTPUTS + valve:
                raise ValueError(f"outputs: {o!r}: expected one of {', '.join(OUTPUTS + valve)}")
        cols = {o: self.index(o) for o in outputs if o in valve}

        def updfcn(t, x, u, params):
            return self.rhs(x, u)

        def outfcn(t, x, u, params):
            o = self.outputs(x)
            return np.array([x[cols[k]] if k in cols else o[k] for k in outputs])

        sys = ct.nlsys(updfcn, outfcn, states=list(self.state_names), inputs=list(INPUTS),
                       outputs=list(outputs), name=name)
        from .linearization import signal_unit
        sys.signal_units = dict(zip(self.state_names, self.state_units))
        sys.signal_units.update({s: signal_unit(s, self.is_motor) for s in (*INPUTS, *outputs)})
        return sys
