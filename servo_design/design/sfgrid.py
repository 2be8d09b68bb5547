"""State-feedback grid designs (LQR, LQI, pole placement), designed in discrete time
over every grid point, with the candidate weights and pole sets they try.
"""
from __future__ import annotations

import numpy as np

from . import pid as _pid
from . import statefeedback as _sf
from .griddata import _GridData, _loop_measured, _meas_rows, _point
from .gridanalysis import _check_candidate, _choose


#: Kalman filter noise (scaled units): valve-command process noise variance and measurement
#: noise standard deviations, x_p 1e-5 of the stroke-scale (5 um on 0.5 m, an incremental
#: encoder), pressures 1e-3 of p_s (0.2 bar on 210 bar, ~0.1 % of a 250 bar transducer).
KALMAN_Q = 0.05 ** 2
KALMAN_R = {"x_p": 1e-5, "p_A": 1e-3, "p_B": 1e-3, "p_L": 1.4e-3, "v_p": 1e-3, "x_v": 1e-3, "v_v": 1e-3}


def _sf_grid(g: _GridData, specs, method, discretization, Q=None, R=None, reference_weight=0.0, neighbours=None):
    """LQR / LQI / pole placement designed in discrete time at the sample time.

    ZOH-sampled scaled plant; gains from the discrete Riccati equation (Bryson weights
    times dt) or discrete pole placement (z = e^{s dt} of the continuous prototype);
    measured states fed back directly, the others from a current-estimator observer
    (discrete Kalman for LQ, discrete pole placement for ``state_feedback``). The
    continuous A..D are the Tustin inverse of the sampled controller (for the
    continuous-time analysis); the sampled one is exact.

    With integral action the reference path is I-PD (``reference_weight`` b: the
    reference enters through the integrator and the feed-forward ``b K_xp r``), or
    with ``reference_weight=None`` the error form ``x_p - r`` (see
    :func:`statefeedback.discrete_observer_controller`); the loop is the same.
    """
    import control as ct
    n1, n2, n, _ = g.A.shape
    N = n1 * n2
    dt = specs.sample_time
    full = set(g.states) <= set(specs.measured)
    meas = tuple(s for s in g.states if s in specs.measured) if full else _loop_measured(g, specs.measured)
    T = np.diag(g.scales)
    As = (np.linalg.inv(T) @ g.A @ T).reshape(N, n, n)
    Bs = (g.B / g.scales[:, None]).reshape(N, n, 1)
    Phi, Gam = _pid.zoh_modal(As, Bs, dt)
    pt0 = _point(g, 0, 0)
    s_y = np.array([_sf._signal_scale(pt0, s) for s in meas])
    Cm = _meas_rows(g, meas) @ T / s_y[:, None]                  # scaled measurement rows
    # the controlled signal (x_p, v_p, p_L or F_L): its scaled row, scale and measured index
    ictl = meas.index(specs.controlled)
    c_ctl, s_ctl = Cm[ictl], s_y[ictl]
    integral = method != "lqr"
    if integral:
        Pa = np.zeros((N, n + 1, n + 1))
        Pa[:, :n, :n] = Phi
        Pa[:, n, :n] = -dt * c_ctl
        Pa[:, n, n] = 1.0
        Ga = np.concatenate([Gam, np.zeros((N, 1, 1))], axis=1)
    else:
        Pa, Ga = Phi, Gam
    shp = lambda M_: M_.reshape((n1, n2) + M_.shape[1:])  # noqa: E731
    s_w = np.concatenate([[s_ctl], s_y])
    M_kal = None
    if not full and method in ("lqi", "lqr"):
        rn = np.array([KALMAN_R.get(s, 1e-3) for s in meas]) ** 2
        M_kal = _sf.kalman_current_gain(Phi, Gam, Cm, KALMAN_Q, rn)

    def build(K, poles=None):
        Kx = K[:, :n]
        Kq = -K[:, n] * dt if integral else None
        kr = None
        if not integral:
            # DC gain 1 from r to the controlled signal of the state-feedback loop
            Acl = Phi - Gam @ Kx[:, None, :]
            dc = np.einsum("i,pi->p", c_ctl, np.linalg.solve(np.eye(n) - Acl, Gam)[..., 0])
            kr = 1.0 / dc
        M = M_kal
        if not full and M is None:
            M = np.zeros((N, n, len(meas)))
            for k in range(N):
                cl = np.log(poles[k]) / dt
                w_obs = min(3.0 * float(np.median(np.abs(cl))), 0.25 * np.pi / dt)
                zo = np.exp(_sf.prototype_poles("bessel", n, w_obs) * dt)
                Lp = np.asarray(ct.place(Phi[k].T, Cm.T, zo)).T
                M[k] = np.linalg.solve(Phi[k], Lp)
        Ad, Bd, Cd, Dd = _sf.discrete_observer_controller(
            Phi, Gam, Cm, ictl, Kx, Kq, kr, M, error_coordinates=reference_weight is None,
            setpoint_weight=0.0 if reference_weight is None else reference_weight)
        Bd, Dd = Bd / s_w, Dd / s_w          # SI deviation inputs: w_s = (w - w0) / s_w
        A, B, C, D = _sf.tustin_inverse(Ad, Bd, Cd, Dd, dt)
        mats = tuple(shp(M_) for M_ in (A, B, C, D))
        mats_d = tuple(shp(M_) for M_ in (Ad, Bd, Cd, Dd))
        return {"Kx": Kx, "Kq": Kq, "kr": kr, "mats": mats, "mats_d": mats_d}

    horizon = 3.0 * (specs.settling_time or 0.0) + 40.0 / (2 * np.pi * (specs.bandwidth or 1.0)) \
        if specs.overshoot is not None else None

    cands = []
    if method in ("lqi", "lqr"):
        Qd, Rd = _sf.bryson_weights(g.states, specs, integral)
        if specs.loop != "position" and "x_p" in g.states:
            # a force loop's x_p is not regulated for itself: the integral of the force error is
            Qd[g.states.index("x_p"), g.states.index("x_p")] = 1.0 / _sf.BRYSON_MAX["v_p"] ** 2
        Qm = Qd if Q is None else np.asarray(Q, float)
        Rm = Rd if R is None else np.atleast_2d(np.asarray(R, float))
        # Bryson's weights, heavier valve weights (lower loop gain at the valve, more margin)
        # and lighter integral weights (less overshoot of the integrating loop)
        r_scales = LQ_R_SCALES if Q is None and R is None else (1.0,)
        q_scales = LQ_INTEGRAL_SCALES if Q is None and R is None and integral else (1.0,)
        for qs in q_scales:
            Qc = Qm.copy()
            if integral:
                Qc[-1, -1] *= qs
            for rs in r_scales:
                cands.append({"weights": (qs, rs), "args": (Qc, rs)})
    else:
        for bm, zd in SF_CANDIDATES:
            cands.append({"weights": (bm, zd), "args": (bm, zd)})

    def make(k):
        c_ = cands[k]
        if "mats" in c_:
            return c_
        if method in ("lqi", "lqr"):
            Qc, rs = c_["args"]
            # a pure pressure-level integrator (no leakage, at rest) is uncontrollable on |z| = 1:
            # pull the model a hair inside the unit circle so the Riccati solution exists
            K = _sf.dlqr_batch(Pa * (1 - 1e-9), Ga, Qc * dt, Rm * rs * dt)[:, 0, :]
            c_.update(build(K))
        else:
            bm, zd = c_["args"]
            K = np.zeros((N, Pa.shape[-1]))
            poles = []
            for q in range(N):
                pt = _point(g, *np.unravel_index(q, (n1, n2)))
                zp = np.exp(_sf.placement_poles(pt, specs, "bessel", True, bandwidth_scale=bm, damp_to=zd) * dt)
                if reference_weight is not None:
                    zp = _cancel_slow_zeros(zp, Phi[q], Gam[q], c_ctl, dt, _sf._default_bandwidth(pt, specs))
                K[q] = np.asarray(ct.place(Pa[q], Ga[q], zp)).reshape(-1)
                poles.append(zp)
            c_.update(build(K, poles))
        return c_

    # LQ: from the gentlest weights to the most aggressive, the first meeting everything
    # (see _sequential_pick for the fallbacks); pole sets in their listed order
    order = list(range(len(cands)))[::-1] if method in ("lqi", "lqr") else list(range(len(cands)))

    def evaluate(k, idx):
        c_ = make(order[k])
        return _check_candidate(g, c_["mats"], c_["mats_d"], meas, specs, idx, horizon)
    def gains_of(k):
        c_ = make(order[k])
        out_ = {f"K_{s_}": c_["Kx"][:, q] / g.scales[q] for q, s_ in enumerate(g.states)}
        if integral:
            out_["K_i"] = c_["Kq"] / dt / s_ctl
        else:
            out_["k_r"] = c_["kr"] / s_ctl
        return out_
    pk = _choose(len(order), evaluate, (n1, n2), gains_of, neighbours)
    pick = np.asarray(order)[pk]
    for k in set(pick.tolist()):
        make(k)
    cands = [c_ if "mats" in c_ else dict(c_, Kx=np.zeros((N, n)), Kq=np.zeros(N), kr=np.zeros(N),
                                          mats=tuple(np.zeros_like(M_) for M_ in cands[pick[0]]["mats"]),
                                          mats_d=tuple(np.zeros_like(M_) for M_ in cands[pick[0]]["mats_d"]))
             for c_ in cands]

    def sel(arrs):
        st = np.stack([np.asarray(a_).reshape((N,) + np.shape(a_)[2:])
                       if np.ndim(a_) >= 2 and np.shape(a_)[:2] == (n1, n2) else np.asarray(a_) for a_ in arrs])
        return np.take_along_axis(st, pick.reshape((1, N) + (1,) * (st.ndim - 2)), 0)[0]
    Kx = sel([c_["Kx"] for c_ in cands])
    mats = tuple(shp(sel([c_["mats"][q] for c_ in cands])) for q in range(4))
    mats_d = tuple(shp(sel([c_["mats_d"][q] for c_ in cands])) for q in range(4))
    gains = {f"K_{s_}": shp(Kx[:, k] / g.scales[k]) for k, s_ in enumerate(g.states)}
    if integral:
        gains["K_i"] = shp(sel([c_["Kq"] if c_["Kq"] is not None else np.zeros(N) for c_ in cands]) / dt
                           / s_ctl)
    else:
        gains["k_r"] = shp(sel([c_["kr"] if c_["kr"] is not None else np.zeros(N) for c_ in cands])
                           / s_ctl)
    w = np.array([c_["weights"] for c_ in cands], float)[pick]
    if method in ("lqi", "lqr"):
        gains["Q_integral_scale"], gains["R_scale"] = shp(w[:, 0]), shp(w[:, 1])
    else:
        gains["bandwidth_scale"], gains["hydraulic_damping"] = shp(w[:, 0]), shp(w[:, 1])
    info = {"discrete": mats_d,
            "observer": None if full else ("kalman" if method in ("lqi", "lqr") else "luenberger")}
    return meas, gains, mats, g.u0.copy(), info


def _cancel_slow_zeros(zp, Phi, Gam, c, dt, wb):
    """Discrete poles ``zp`` with each kept slow real pole moved onto the nearby real zero of
    the sampled plant u -> c x (``c``: the row of the controlled signal, e.g. x_p's unit row).

    The pressure-level mode that pole placement leaves where it is (weakly controllable)
    sits next to a plant zero (e.g. -0.11 and -0.095 rad/s): in the I-PD reference path,
    which has the closed-loop poles and the plant zeros, that dipole is a slow creep of
    p/z - 1 (18 %) above the final value. On the zero it cancels; it moves by less than
    a factor of 2, slower than a tenth of the bandwidth ``wb`` [rad/s], so the gains barely change.
    """
    from scipy.linalg import eigvals
    n = Phi.shape[0]
    M = np.zeros((n + 1, n + 1))
    M[:n, :n], M[:n, n:], M[n, :n] = Phi, Gam, c
    E = np.zeros((n + 1, n + 1))
    E[:n, :n] = np.eye(n)
    with np.errstate(all="ignore"):
        zz = eigvals(M, E)
    zz = zz[np.isfinite(zz)]
    zz = np.real(zz[(np.abs(zz.imag) < 1e-12) & (zz.real > 0) & (zz.real < 1)])
    out = np.array(zp, complex)
    for z in zz:
        sz = np.log(z) / dt
        if -sz > 0.1 * wb:
            continue
        real = np.nonzero((np.abs(out.imag) < 1e-12) & (out.real > 0) & (out.real < 1))[0]
        if real.size == 0:
            continue
        sp = np.log(out[real].real) / dt
        k = int(np.argmin(np.abs(np.log(sp / sz))))
        if 0.5 <= sp[k] / sz <= 2.0:
            out[real[k]] = z
    return out


#: Valve-command weight multipliers of R tried by the grid LQ designs (Bryson's R first).
LQ_R_SCALES = (1.0, 4.0, 16.0, 64.0, 256.0, 1024.0)
#: Integral-weight multipliers tried by the grid LQI design.
LQ_INTEGRAL_SCALES = (1.0, 0.1, 0.01)
#: (Prototype bandwidth multiplier of the spec, damping given to the hydraulic mode) pairs
#: tried by the grid pole placement, in order; the last two (damping 0.2: more phase margin
#: at the crossover) for points where no other pair meets everything.
SF_CANDIDATES = tuple((bm, zd) for zd in (0.3, 0.5, 0.7) for bm in (0.8, 1.2, 1.6, 2.2)) + ((1.2, 0.2), (1.6, 0.2))
