"""State feedback: pole placement (Bessel / ITAE prototypes), LQR and LQI, observers.

Every algorithm runs on the *scaled* model ``x = T x_s`` (T = diag(scales):
position by stroke, pressures by p_s, spool by 1, spool rate by omega_v); the
gains are converted back to SI for the user and the sampled controller.

Control law in deviations from the operating point (x0, u0), scaled units:

    u = u0 + z - K_x x_s                      (LQI / with integral action)
    z' = -K_i (r_s - x_p,s)
    u = u0 - K_x x_s + k_r r_s                (without integral action)

``x_s`` is the measured state, or its estimate from a Luenberger observer or
steady-state Kalman filter when ``specs.measured`` lacks states. The integral
gain sits on the integrator *input* (``z`` is in valve units), so scheduled
gains never scale a stored state.
"""
from __future__ import annotations

import numpy as np

from .. import analysis as an
from ..controller import DiscreteController
from .models import LinearPoint, as_point
from .pid import discretize
from .specs import Design, DesignSpecs, check_specs

#: ITAE-optimal normalised poles (w0 = 1 rad/s) for a step input, orders 1-6
#: (Dorf & Bishop, Modern Control Systems, table "optimum coefficients ... ITAE").
ITAE_POLES = {
    1: [-1.0],
    2: [-0.7071 + 0.7071j, -0.7071 - 0.7071j],
    3: [-0.7081, -0.5210 + 1.0680j, -0.5210 - 1.0680j],
    4: [-0.4240 + 1.2630j, -0.4240 - 1.2630j, -0.6260 + 0.4141j, -0.6260 - 0.4141j],
    5: [-0.8955, -0.3764 + 1.2920j, -0.3764 - 1.2920j, -0.5758 + 0.5339j, -0.5758 - 0.5339j],
    6: [-0.3099 + 1.2634j, -0.3099 - 1.2634j, -0.5805 + 0.7828j, -0.5805 - 0.7828j,
        -0.7346 + 0.2873j, -0.7346 - 0.2873j],
}

#: Bryson maximum deviations of the scaled states (fraction of stroke, of the
#: velocity scale, of p_s, of spool stroke, of omega_v) and of the scaled integral.
BRYSON_MAX = {"x_p": 0.01, "v_p": 0.5, "p_A": 0.5, "p_B": 0.5, "p_L": 0.5, "x_v": 1.0, "v_v": 1.0}
BRYSON_INTEGRAL_MAX = 0.002


def prototype_poles(name: str, order: int, omega: float) -> np.ndarray:
    """Poles of a named prototype at bandwidth ``omega`` [rad/s].

    ``"bessel"``: the Bessel filter normalised to -3 dB at ``omega``
    (``scipy.signal.bessel(norm="mag")``); ``"itae"``: :data:`ITAE_POLES` times ``omega``.
    """
    if order < 1:
        raise ValueError(f"prototype order = {order}: expected >= 1")
    if name == "bessel":
        from scipy.signal import bessel
        _, p, _ = bessel(order, 1.0, analog=True, output="zpk", norm="mag")
        return np.sort_complex(np.asarray(p) * omega)
    if name == "itae":
        if order not in ITAE_POLES:
            raise ValueError(f"ITAE prototype order = {order}: expected 1..6")
        return np.asarray(ITAE_POLES[order]) * omega
    raise ValueError(f"prototype = {name!r}: expected 'bessel' or 'itae'")


def _augment(As, Bs, ixp):
    """Scaled LQI model: integral state xi' = r_s - x_p,s appended."""
    n = As.shape[0]
    Aa = np.zeros((n + 1, n + 1))
    Aa[:n, :n] = As
    Aa[n, ixp] = -1.0
    Ba = np.vstack([Bs, [[0.0]]])
    return Aa, Ba


def bryson_weights(states, specs: DesignSpecs, integral: bool):
    """Diagonal Q (scaled states, then the integral) and R from Bryson's rule."""
    q = [1.0 / BRYSON_MAX.get(s, 1.0) ** 2 for s in states]
    if integral:
        q.append(1.0 / BRYSON_INTEGRAL_MAX ** 2)
    return np.diag(q), np.array([[1.0 / specs.valve_command_limit ** 2]])


# ---------------------------------------------------------------------------
# controller realisation
# ---------------------------------------------------------------------------
def _signal_scale(pt: LinearPoint, s):
    if s in pt.states:
        return pt.scales[pt.states.index(s)]
    if s in pt.rows:                                     # a non-state output (F_L): its own scale
        sc = pt.row_scales.get(s)
        return float(sc) if sc else float(np.max(np.abs(np.asarray(pt.rows[s], float)) * pt.scales))
    return pt.scales[pt.states.index("p_A")]            # p_L: scaled like the pressures


def controller_matrices(pt: LinearPoint, measured, Kx, Ki=None, kr=None, L=None):
    """Continuous controller (A, B, C, D, u_offset, z0) with inputs [r, measured...] in SI.

    Parameters
    ----------
    Kx : ndarray (n,)
        Scaled state gain.
    Ki : float or None
        Scaled integral gain (None: no integral action, reference gain ``kr`` instead).
    L : ndarray (n, m) or None
        Scaled observer gain (None: all states measured, used directly).

    Returns
    -------
    A, B, C, D : ndarray
    u_offset : float
        Constant command, trim plus offsets of the deviation form [-].
    z0 : ndarray
        Controller state that corresponds to "estimate = operating point" [-].
    """
    As, Bs, T = pt.scaled()
    n = As.shape[0]
    ixp = pt.states.index("x_p")
    measured = tuple(measured)
    m = len(measured)
    Cm = pt.measurement(measured) @ T / np.array([_signal_scale(pt, s) for s in measured])[:, None]
    Kx = np.asarray(Kx, float).reshape(1, n)
    e = np.zeros((1, n))
    e[0, ixp] = 1.0
    iy_xp = measured.index("x_p") if "x_p" in measured else None
    # the law in scaled deviations: u = z - Kx xh + Kr r_s, with Kr = Kx e (integral) or kr
    Kr = 0.0 if Ki is not None else float(kr)      # integral form: r enters through the integrator only
    if L is None:
        # all states measured: x_s = P y_s for a permutation/selection P
        Pm = np.linalg.pinv(Cm)
        Cx, Dx = np.zeros((1, 0)), -Kx @ Pm                                 # u from y
        Ax = np.zeros((0, 0))
        Bx_r, Bx_y = np.zeros((0, 1)), np.zeros((0, m))
    else:
        L = np.asarray(L, float).reshape(n, m)
        Ax = As - L @ Cm - Bs @ Kx
        Bx_r = Bs * Kr
        Bx_y = L
        Cx, Dx = -Kx, np.zeros((1, m))
    nx = Ax.shape[0]
    if Ki is not None:
        if iy_xp is None:
            raise ValueError("integral action: expected 'x_p' among the measured signals")
        nz = nx + 1
        A = np.zeros((nz, nz))
        A[:nx, :nx] = Ax
        if L is not None:
            A[:nx, nx] = Bs[:, 0]                                             # u contains z
        B = np.zeros((nz, 1 + m))
        B[:nx, :1], B[:nx, 1:] = Bx_r, Bx_y
        B[nx, 0] = -Ki
        B[nx, 1 + iy_xp] = Ki
        C = np.hstack([Cx, [[1.0]]])
    else:
        A, C = Ax, Cx
        B = np.hstack([Bx_r, Bx_y])
    D = np.hstack([[[Kr]], Dx])
    # SI inputs: w_s = (w - w0) / s_w
    s_w = np.array([pt.scales[ixp]] + [_signal_scale(pt, s) for s in measured])
    w0 = np.concatenate([[pt.x0[ixp]], pt.measurement(measured) @ pt.x0])
    B = B / s_w[None, :]
    D = D / s_w[None, :]
    # absorb the constant input offset: x = x~ + x_c with A x_c = B w0
    bw0 = B @ w0
    x_c = np.zeros(A.shape[0])
    if A.shape[0]:
        x_c = np.linalg.lstsq(A, bw0, rcond=None)[0]
        if np.linalg.norm(A @ x_c - bw0) > 1e-8 * (1 + np.linalg.norm(bw0)):
            raise ValueError("controller offsets: the trim offsets cannot be absorbed (singular controller)")
    u_offset = float(pt.u0 + (C @ x_c).item() - (D @ w0).item())
    return A, B, C, D, u_offset, -x_c


def _observer_gain(pt, As, Bs, Cm, observer, cl_poles, specs):
    import control as ct
    if observer == "kalman":
        m = Cm.shape[0]
        # process noise on the valve command (scaled units), measurement noise per channel:
        # 1e-4 of the scale (a 0.05 mm sensor on a 0.5 m stroke, 2 kPa on 210 bar)
        QN = np.array([[1.0]])
        RN = np.eye(m) * 1e-4 ** 2
        # no faster than the sampler can realise (or the plant's own fastest pole)
        cap = max(0.25 * np.pi / specs.sample_time, 1.05 * np.max(np.abs(np.linalg.eigvals(As))))
        for _ in range(16):
            L, _, E = ct.lqe(As, Bs, Cm, QN, RN)
            if np.max(np.abs(E)) <= cap:
                break
            RN = RN * 10.0
        return np.asarray(L)
    if observer == "luenberger":
        # twice as fast as the loop, capped at a quarter of the Nyquist rate of the sampler
        # Bessel poles at 3x the median closed-loop pole, capped by what the sampler realises
        cap = 0.25 * np.pi / specs.sample_time
        w_obs = min(3.0 * float(np.median(np.abs(cl_poles))), cap)
        p = prototype_poles("bessel", As.shape[0], w_obs)
        return np.asarray(ct.place(As.T, Cm.T, p)).T
    raise ValueError(f"observer = {observer!r}: expected 'luenberger', 'kalman' or None")


def _finish(method, pt, specs, Kx_s, Ki_s, kr_s, observer, cl_poles, discretization="zoh", step=True,
            extra_failed=(), info=None):
    import control as ct
    As, Bs, T = pt.scaled()
    measured = specs.measured
    full = set(pt.states) <= set(measured)
    obs = None if full else (observer or "luenberger")
    L = None
    if obs is not None:
        Cm = pt.measurement(measured) @ T / np.array([_signal_scale(pt, s) for s in measured])[:, None]
        L = _observer_gain(pt, As, Bs, Cm, obs, cl_poles, specs)
    meas = tuple(s for s in pt.states if s in measured) if full else measured
    A, B, C, D, u_off, z0 = controller_matrices(pt, meas, Kx_s, Ki_s, kr_s, L)
    inputs = ("r",) + tuple(meas)
    sys_c = ct.ss(A, B, C, D, inputs=list(inputs), outputs=["u_v"], name=method)
    plant = _scaled_plant(pt, meas)
    ictl = meas.index(specs.controlled)
    a = an.analyze_loop(plant, sys_c, controlled=ictl, step=step)
    dt = specs.sample_time
    Ad, Bd, Cd, Dd = discretize(A, B, C, D, dt, discretization)
    a_d = an.analyze_loop(plant, ct.ss(Ad, Bd, Cd, Dd, dt), dt=dt, controlled=ictl, step=step)
    aw = None
    if Ki_s is not None:
        # back-calculation on the integrator with a tracking time of one closed-loop time constant
        aw = np.zeros(A.shape[0])
        bw = 2 * np.pi * a.bandwidth_hz if np.isfinite(a.bandwidth_hz) and a.bandwidth_hz > 0 else 10.0
        aw[-1] = min(1.0, dt * bw)
    ctrl = DiscreteController(name=method, sample_time=dt, inputs=inputs, Ad=Ad, Bd=Bd, Cd=Cd, Dd=Dd,
                              u_limit=specs.valve_command_limit, u_offset=u_off, Aw=aw,
                              info={"method": method, "discretization": discretization, "z0": z0})
    gains = {f"K_{s}": float(k) for s, k in zip(pt.states, np.ravel(Kx_s) / pt.scales)}
    if Ki_s is not None:
        gains["K_i"] = float(Ki_s / pt.scales[pt.states.index("x_p")])
    if kr_s is not None:
        gains["k_r"] = float(kr_s / pt.scales[pt.states.index("x_p")])
    failed = list(extra_failed) + check_specs(a, specs) + check_specs(a_d, specs, label=f"sampled at {dt:g} s")
    return Design(method=method, gains=gains, system=sys_c, controller=ctrl, analysis=a,
                  meets_specs=not failed, failed_specs=failed, analysis_discrete=a_d,
                  info=dict(info or {}, observer=obs, inputs=inputs, K_scaled=np.ravel(Kx_s), Ki_scaled=Ki_s,
                            observer_gain=L, z0=z0))


def _scaled_plant(pt, measured):
    import control as ct
    As, Bs, T = pt.scaled()
    return ct.ss(As, Bs, pt.measurement(measured) @ T, np.zeros((len(measured), 1)))


def _default_bandwidth(pt, specs):
    if specs.bandwidth is not None:
        return 2 * np.pi * specs.bandwidth
    if specs.crossover is not None:
        return 2 * np.pi * specs.crossover
    if np.isfinite(pt.omega_h):
        return pt.omega_h / 3.0
    raise ValueError("state feedback: specs.bandwidth is None and the model has no omega_h: "
                     "expected a bandwidth [Hz]")


#: PBH controllability measure below which a mode is left where it is by pole placement
#: (the pressure-level mode of a critical-centre valve at rest: moving it costs huge gains).
WEAK_MODE = 0.01


def _modal_controllability(A, B):
    """Eigenvalues and the PBH measure |w^H B| / (|w| |B|) of each (left eigenvector w)."""
    lam, W = np.linalg.eig(A.T)
    meas = np.abs(W.conj().T @ B[:, 0]) / (np.linalg.norm(W, axis=0) * np.linalg.norm(B))
    return lam, meas


def _real_zeros(A, B, c):
    """Finite real transmission zeros of (A, B, c) (SISO) [rad/s]."""
    from scipy.linalg import eigvals
    n = A.shape[0]
    M = np.block([[A, B], [c.reshape(1, n), np.zeros((1, 1))]])
    E = np.zeros((n + 1, n + 1))
    E[:n, :n] = np.eye(n)
    with np.errstate(all="ignore"):
        z = eigvals(M, E)
    z = z[np.isfinite(z)]
    return np.real(z[np.abs(z.imag) <= 1e-9 * np.maximum(np.abs(z), 1.0)])


def placement_poles(pt: LinearPoint, specs: DesignSpecs, prototype="bessel", integral=True,
                    bandwidth_scale=1.0, damp_to=0.5) -> np.ndarray:
    """Closed-loop poles for pole placement: prototype at the bandwidth, some plant poles kept.

    Kept where they are: well-damped (zeta >= 0.5) plant poles faster than 4x the
    bandwidth (the valve), weakly controllable ones (PBH measure < WEAK_MODE) and stable
    real ones slower than the bandwidth (the pressure-level mode); an unstable weak mode
    is mirrored; the position integrator (pole at 0) is always moved. Lightly damped pairs
    above twice the bandwidth (the hydraulic resonance) keep their natural frequency
    and get damping ``damp_to`` (what pressure feedback does; pulling omega_h down to
    the bandwidth costs gains no sampled loop tolerates). The prototype (order
    n + integral - the others, at ``bandwidth_scale`` x the bandwidth) replaces the
    rest, the integral pole included.
    """
    As, Bs, _ = pt.scaled()
    wb = _default_bandwidth(pt, specs) * bandwidth_scale
    ol, ctrb = _modal_controllability(As, Bs)
    zeta = -ol.real / np.maximum(np.abs(ol), 1e-300)
    fast = (np.abs(ol) > 4 * wb) & (zeta >= 0.5)
    # weakly controllable modes stay, except the position integrator (pole at 0), which the
    # loop must move however weakly the valve reaches it in scaled units
    # (also kept: stable real modes slower than the bandwidth, the pressure-level mode that a
    # leaking valve makes stable: the reference barely excites it and moving it costs gain)
    # (a velocity, pressure or force loop keeps such a mode only where a zero of u_v -> the
    # controlled signal nearly cancels it, within a factor 1.5: otherwise, like the slow
    # mode of leakage against a load spring, it is the one that builds the controlled force)
    nonzero = np.abs(ol) > 1e-6 * np.max(np.abs(ol))
    slow = (np.abs(ol.imag) == 0) & (ol.real < 0) & (np.abs(ol) < wb)
    if specs.loop != "position":
        z = _real_zeros(As, Bs, pt.measurement((specs.controlled,)) @ np.diag(pt.scales))
        near = np.array([z.size > 0 and bool(np.min(np.abs(np.log(np.abs(z) / max(abs(p_), 1e-300)))) < np.log(1.5))
                         for p_ in ol])
        slow = slow & near
    weak = ((ctrb < WEAK_MODE) | slow) & nonzero
    light = ~fast & ~weak & (np.abs(ol.imag) > 0) & (zeta < damp_to) & (np.abs(ol) > 2 * wb)
    keep = ol[fast | weak]
    keep = np.where(keep.real > 0, -keep.conj(), keep)
    wn = np.abs(ol[light & (ol.imag > 0)])
    damped = np.concatenate([wn * (-damp_to + 1j * np.sqrt(1 - damp_to ** 2)),
                             wn * (-damp_to - 1j * np.sqrt(1 - damp_to ** 2))])
    na = As.shape[0] + (1 if integral else 0)
    return np.concatenate([keep, damped, prototype_poles(prototype, na - keep.size - damped.size, wb)])


def design_state_feedback(lin_model, specs: DesignSpecs = DesignSpecs(), prototype: str = "bessel",
                          poles=None, observer: str | None = "luenberger", integral: bool = True,
                          discretization: str = "zoh", step: bool = True) -> Design:
    """Pole placement with prototype or explicit poles, observer if states are unmeasured.

    Parameters
    ----------
    lin_model : LinearModel-like
    prototype : {"bessel", "itae"}
        Used when ``poles`` is None, at ``specs.bandwidth`` (default omega_h / 3).
        Well-damped (zeta >= 0.5) open-loop poles faster than 4x the bandwidth (the
        valve) are kept where they are; the prototype replaces the others.
    poles : array_like, optional
        Closed-loop poles [rad/s] of the (augmented) scaled model, n (+1 with integral).
    observer : {"luenberger", "kalman", None}
    integral : bool
        Add integral action on the position error (the integral pole is part of the prototype).
    """
    import control as ct
    pt = as_point(lin_model)
    As, Bs, _ = pt.scaled()
    ixp = pt.states.index("x_p")
    Aa, Ba = _augment(As, Bs, ixp) if integral else (As, Bs)
    na = Aa.shape[0]
    if poles is None:
        poles = placement_poles(pt, specs, prototype, integral)
    poles = np.asarray(poles, complex)
    if poles.size != na:
        raise ValueError(f"poles: {poles.size} given, expected {na} (states of the "
                         f"{'augmented ' if integral else ''}model)")
    K = np.asarray(ct.place(Aa, Ba, poles)).reshape(-1)
    Kx, Ki = (K[:-1], K[-1]) if integral else (K, None)
    kr = None
    if not integral:
        Acl = As - Bs @ Kx[None, :]
        kr = float(1.0 / (-(np.eye(1, As.shape[0], ixp) @ np.linalg.solve(Acl, Bs))).item())
    return _finish("state_feedback", pt, specs, Kx, Ki, kr, observer, poles, discretization, step,
                   info={"poles": poles, "prototype": prototype})


def lq_gain(lin_model, specs: DesignSpecs, Q=None, R=None, integral=True):
    """Scaled LQR/LQI gain ``K`` (n (+1)), the weights and the closed-loop poles (``control.lqr``)."""
    import control as ct
    pt = as_point(lin_model)
    As, Bs, _ = pt.scaled()
    Aa, Ba = _augment(As, Bs, pt.states.index("x_p")) if integral else (As, Bs)
    Qd, Rd = bryson_weights(pt.states, specs, integral)
    Q = Qd if Q is None else np.asarray(Q, float)
    R = Rd if R is None else np.atleast_2d(np.asarray(R, float))
    if Q.shape != Aa.shape:
        raise ValueError(f"Q of shape {Q.shape}: expected {Aa.shape} (scaled states"
                         f"{' and the integral' if integral else ''})")
    K, S, E = ct.lqr(Aa, Ba, Q, R)
    return np.asarray(K).reshape(-1), Q, R, np.asarray(E), pt


def lqr_batch(A, B, Q, R, shift=None) -> np.ndarray:
    """LQR gains of a batch of scaled models from the stable invariant subspace of the Hamiltonian.

    ``K = R^-1 B^T X`` with ``X = U_2 U_1^-1`` from the n stable eigenvectors of
    ``[[A, -B R^-1 B^T], [-Q, -A^T]]`` (one batched ``eig``; ``control.lqr`` costs about
    8 ms a point on these models). ``shift`` (default 1e-8 max|A|) moves ``A``
    slightly left so that a pure, uncontrollable pressure-level mode at 0 (critical
    centre, no leakage, at rest) does not put Hamiltonian eigenvalues on the imaginary
    axis; it changes K by O(shift) and leaves that mode where it is.

    Parameters
    ----------
    A : ndarray (..., n, n), B : ndarray (..., n, 1), Q : ndarray (n, n), R : ndarray (1, 1)
    """
    A = np.asarray(A, float)
    n = A.shape[-1]
    if shift is None:
        shift = 1e-8 * np.max(np.abs(A))
    A = A - shift * np.eye(n)
    Ri = np.linalg.inv(np.atleast_2d(R))
    Bt = np.swapaxes(B, -1, -2)
    G = B @ Ri @ Bt
    H = np.concatenate([np.concatenate([A, -G], -1),
                        np.concatenate([-np.broadcast_to(Q, A.shape), -np.swapaxes(A, -1, -2)], -1)], -2)
    lam, V = np.linalg.eig(H)
    idx = np.argsort(lam.real, axis=-1)[..., :n]
    Vs = np.take_along_axis(V, idx[..., None, :], -1)
    X = np.real(Vs[..., n:, :] @ np.linalg.inv(Vs[..., :n, :]))
    X = 0.5 * (X + np.swapaxes(X, -1, -2))
    return (Ri @ Bt @ X)[..., 0, :]


def design_lqr(lin_model, specs: DesignSpecs = DesignSpecs(), Q=None, R=None, observer="kalman",
               discretization="zoh", step=True) -> Design:
    """LQR on the scaled states (Bryson weights by default), reference gain for zero DC error."""
    K, Q, R, E, pt = lq_gain(lin_model, specs, Q, R, integral=False)
    As, Bs, _ = pt.scaled()
    ixp = pt.states.index("x_p")
    Acl = As - Bs @ K[None, :]
    kr = float(1.0 / (-(np.eye(1, As.shape[0], ixp) @ np.linalg.solve(Acl, Bs))).item())
    return _finish("lqr", pt, specs, K, None, kr, observer, E, discretization, step, info={"Q": Q, "R": R})


def design_lqi(lin_model, specs: DesignSpecs = DesignSpecs(), Q=None, R=None, observer="kalman",
               discretization="zoh", step=True) -> Design:
    """LQI: LQR with integral action on the position error, on scaled states (Bryson default)."""
    K, Q, R, E, pt = lq_gain(lin_model, specs, Q, R, integral=True)
    d = _finish("lqi", pt, specs, K[:-1], K[-1], None, observer, E, discretization, step,
                info={"Q": Q, "R": R})
    d.info["statefbk_iosystem"] = statefbk_iosystem(pt, K)
    return d


def statefbk_iosystem(pt: LinearPoint, K):
    """python-control's own LQI closed loop on the scaled model, (ctrl, clsys).

    ``control.create_statefbk_iosystem`` with ``integral_action`` on x_p: its
    integrator is ``z' = x_p,s - x_d``, ours ``xi' = r_s - x_p,s``, so the integral
    gain changes sign. Inputs of clsys: ``[x_d (n), u_d]`` in scaled units.
    (feedfwd_pattern "trajgen": the "refgain" pattern with integral action builds a
    wrong D in 0.10.2, upstream bug python-control#1189.)
    """
    import control as ct
    As, Bs, _ = pt.scaled()
    n = As.shape[0]
    sys_s = ct.ss(As, Bs, np.eye(n), np.zeros((n, 1)))
    c_int = np.eye(1, n, pt.states.index("x_p"))
    Kpc = np.concatenate([np.ravel(K)[:-1], [-np.ravel(K)[-1]]])[None, :]
    return ct.create_statefbk_iosystem(sys_s, Kpc, integral_action=c_int)


# ---------------------------------------------------------------------------
# discrete-time designs (the sampled loop is what runs)
# ---------------------------------------------------------------------------
def dare_batch(A, B, Q, R, iters=60, tol=1e-12):
    """Stabilising solutions X of discrete Riccati equations by structure-preserving doubling.

    ``X = A^T X A - A^T X B (R + B^T X B)^-1 B^T X A + Q`` for a batch (Chu, Fan & Lin,
    "A structure-preserving doubling algorithm for discrete-time algebraic Riccati
    equations", Lin. Alg. Appl. 396, 2005): quadratic convergence, one batched
    ``solve`` per step.

    Parameters
    ----------
    A : ndarray (N, n, n), B : ndarray (N, n, m), Q : ndarray (n, n) or (N, n, n), R : ndarray (m, m)
    """
    A = np.asarray(A, float)
    n = A.shape[-1]
    I = np.eye(n)
    G = np.array(np.broadcast_to(B @ np.linalg.inv(np.atleast_2d(R)) @ np.swapaxes(B, -1, -2), A.shape))
    H = np.broadcast_to(np.asarray(Q, float), A.shape).copy()
    Ak = A.copy()
    # each member stops at its own convergence, so that its solution does not depend on the
    # rest of the batch (one grid point designed alone gets the grid's design)
    flat = (H.reshape(-1, n, n), G.reshape(-1, n, n), Ak.reshape(-1, n, n))
    active = np.arange(flat[0].shape[0])
    for _ in range(iters):
        if active.size == 0:
            break
        Hk, Gk, Akk = (M_[active] for M_ in flat)
        W = I + Gk @ Hk
        WiA = np.linalg.solve(W, Akk)
        WiG = np.linalg.solve(W, Gk)
        At = np.swapaxes(Akk, -1, -2)
        H_new = Hk + At @ Hk @ WiA
        flat[1][active] = Gk + Akk @ WiG @ At
        flat[2][active] = Akk @ WiA
        flat[0][active] = H_new
        change = np.max(np.abs(H_new - Hk), axis=(-2, -1))
        active = active[change > tol * np.maximum(1.0, np.max(np.abs(H_new), axis=(-2, -1)))]
    H = flat[0].reshape(A.shape)
    return 0.5 * (H + np.swapaxes(H, -1, -2))


def dlqr_batch(A, B, Q, R):
    """Discrete LQR gains ``K = (R + B^T X B)^-1 B^T X A`` of a batch (:func:`dare_batch`)."""
    X = dare_batch(A, B, Q, R)
    Bt = np.swapaxes(B, -1, -2)
    return np.linalg.solve(np.atleast_2d(R) + Bt @ X @ B, Bt @ X @ A)


def kalman_current_gain(Phi, Gam, Cm, qn, rn):
    """Current-estimator Kalman gains M (N, n, m): ``x[k|k] = x[k|k-1] + M (y - C x[k|k-1])``.

    Process noise of variance ``qn`` on the valve command, measurement noise ``rn`` (m,).
    """
    Pa = dare_batch(np.swapaxes(Phi, -1, -2), np.broadcast_to(Cm.T, Phi.shape[:-2] + Cm.T.shape),
                    qn * Gam @ np.swapaxes(Gam, -1, -2), np.diag(rn))
    S = Cm @ Pa @ Cm.T + np.diag(rn)
    return Pa @ Cm.T @ np.linalg.inv(S)


def _is_selection(Cm):
    return bool(np.all(np.sum(np.abs(Cm) > 0, axis=1) == 1) and np.allclose(np.max(np.abs(Cm), axis=1), 1.0))


def discrete_observer_controller(Phi, Gam, Cm, ixp, Kx, Kq=None, kr=None, M=None, error_coordinates=False,
                                 setpoint_weight=0.0):
    """Sampled output-feedback controller in scaled deviations, inputs [r_s, y_s], states [x^(k|k-1), z_i].

    Current estimator ``f = x^ + M (y - C x^)``; measured states are used directly
    (``x~ = (I - C^T C) f + C^T y`` when every measured signal is a state), the
    estimate only for the others; ``u = z_i - Kx x~ (+ kr r)``,
    ``x^+ = Phi f + Gam u``, integrator in valve units ``z_i+ = z_i + Kq (r - x_p)``
    (its gain on the input, so scheduled gains never rescale a stored integral).
    Without ``M`` all states must be measured (no estimator states).

    Reference path with integral action (the loop, columns of the measured signals, is the
    same in every case): by default the I-PD structure, the reference enters through the
    integrator only, plus the feed-forward ``setpoint_weight * K_xp r`` (0 <= b <= 1,
    applied to the command and to the estimator's prediction), so r -> x_p has the
    closed-loop poles and (b = 0) no zeros. With ``error_coordinates`` the position
    enters the estimator and the state feedback as ``x_p - r`` (trim-free, but the
    reference then acts through K_xp and puts closed-loop zeros in r -> x_p: overshoot).

    Parameters
    ----------
    setpoint_weight : float
        Weight b in [0, 1] of ``K_xp r`` (I-PD form; ignored with ``error_coordinates``).

    Returns
    -------
    Ad, Bd, Cd, Dd : ndarray (batched over leading axes)
    """
    N = Phi.shape[:-2]
    n = Phi.shape[-1]
    m = Cm.shape[0]
    I = np.eye(n)
    Kx = Kx.reshape(N + (1, n))
    if M is None:
        Gy = np.broadcast_to(np.linalg.pinv(Cm), N + (n, m))
        Gp = np.zeros(N + (n, 0))
        Ax, Bxy = np.zeros(N + (0, 0)), np.zeros(N + (0, m))
        Bxz = np.zeros(N + (0, 1))
    else:
        F = I - M @ Cm
        if _is_selection(Cm):
            E = I - Cm.T @ Cm
            Gp, Gy = E @ F, E @ M + Cm.T
        else:
            Gp, Gy = F, M
        Ax = Phi @ F - Gam @ Kx @ Gp
        Bxy = Phi @ M - Gam @ Kx @ Gy
        Bxz = Gam
    nx = Ax.shape[-1]
    Cx = -Kx @ Gp
    Dy = -Kx @ Gy
    if Kq is not None:
        nz = nx + 1
        Ad = np.zeros(N + (nz, nz))
        Ad[..., :nx, :nx] = Ax
        Ad[..., :nx, nx:] = Bxz
        Ad[..., nx, nx] = 1.0
        Bd = np.zeros(N + (nz, 1 + m))
        Bd[..., :nx, 1:] = Bxy
        Kq = np.asarray(Kq, float).reshape(N)
        Bd[..., nx, 0] = Kq
        Bd[..., nx, 1 + ixp] = -Kq
        Cd = np.concatenate([Cx, np.ones(N + (1, 1))], axis=-1)
        Dd = np.concatenate([np.zeros(N + (1, 1)), Dy], axis=-1)
        if error_coordinates:
            # the position enters the estimator and the state feedback as x_p - r (the loop
            # is unchanged, the reference also acts through K_xp): no position trim is needed,
            # so the law stays right when scheduled on the measured x_p
            Bd[..., :nx, 0] = -Bd[..., :nx, 1 + ixp]
            Dd[..., 0, 0] = -Dd[..., 0, 1 + ixp]
        else:
            b = float(setpoint_weight)
            if not 0.0 <= b <= 1.0:
                raise ValueError(f"setpoint_weight = {b!r}: expected 0 <= b <= 1")
            # I-PD: r acts through the integrator (above) and the feed-forward b K_xp r, which
            # the estimator predicts with (it is part of the applied command)
            ixs = int(np.argmax(np.abs(Cm[ixp])))          # the state measured as x_p
            kff = b * np.asarray(Kx[..., 0, ixs])
            Dd[..., 0, 0] = kff
            if nx:
                Bd[..., :nx, 0] = Gam[..., :, 0] * kff[..., None]
    else:
        kr = np.asarray(kr, float).reshape(N + (1, 1))
        Ad = Ax
        Bd = np.concatenate([Bxz @ kr if nx else np.zeros(N + (0, 1)), Bxy], axis=-1)
        Cd = Cx
        Dd = np.concatenate([kr, Dy], axis=-1)
    return Ad, Bd, Cd, Dd


def tustin_inverse(Ad, Bd, Cd, Dd, dt):
    """The continuous (A, B, C, D) whose Tustin sampling (:func:`pid.discretize`) is (Ad, Bd, Cd, Dd).

    A = (2/dt) (Ad - I) (Ad + I)^-1, and B, C, D undo the realisation of :func:`pid.discretize`
    (Bd = (I - A dt/2)^-1 B dt, Cd = C (I - A dt/2)^-1, Dd = D + Cd B dt/2), so that sampling the
    result gives the given matrices back (an eigenvalue of Ad at -1 has no continuous inverse).
    ``I - A dt/2`` equals ``2 (Ad + I)^-1``, so one inverse serves A, B and C (no second
    inversion of a matrix that is ill-conditioned when Ad has an eigenvalue near -1).
    Works on stacks of matrices (leading axes).
    """
    Ad, Bd, Cd, Dd = (np.asarray(M_, float) for M_ in (Ad, Bd, Cd, Dd))
    n = Ad.shape[-1]
    if n == 0:
        return Ad.copy(), Bd.copy(), Cd.copy(), Dd.copy()
    I = np.eye(n)
    Pi = np.linalg.inv(Ad + I)
    A = (2.0 / dt) * (Ad - I) @ Pi
    B = 2.0 * Pi @ Bd / dt
    C = 2.0 * Cd @ Pi
    D = Dd - Cd @ B * (dt / 2)
    return A, B, C, D
