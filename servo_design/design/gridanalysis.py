"""Batched loop analysis of the grid designs.

Frequency grids and modal responses of stacked plants, margins, bandwidth and exact
closed-loop stability of a batch of loops (continuous and sampled), unit-step figures,
and the exact check and choice of candidate designs per grid point
(:func:`_check_candidate`, :func:`_choose`), shared by the PID and state-feedback grid
designs.
"""
from __future__ import annotations

import numpy as np

from .. import analysis as an
from ..controller import with_computation_delay
from . import pid as _pid
from . import smoothing as _sm
from .griddata import _GridData, _meas_rows
from .specs import margin_failures, shown

#: Frequencies of the batched analysis: log base grid + dense points per lightly damped pair.
N_BASE, N_RES = 120, 24
MAX_RESONANCES = 12
#: Share of the overshoot spec the linear step may use when the setpoint weight is chosen
#: (the rest is left for the nonlinear plant: friction, valve flow nonlinearity).
STEP_OVERSHOOT_SHARE = 0.8


def _omega_grid(poles, dt=None, with_base=True, n_res=None):
    """Per-point frequency grids (n_pts, N_BASE + 2 N_RES), see :func:`analysis.frequency_grid`;
    without ``with_base`` only the points clustered at the lightly damped poles (n_pts, 2 N_RES);
    ``n_res``: points per lightly damped pole (default N_RES)."""
    n_res = N_RES if n_res is None else n_res
    n_pts = poles.shape[0]
    top = np.max(np.abs(poles), axis=-1) * 30.0
    if dt:
        top = np.minimum(top, 0.999 * np.pi / dt)
    base = np.exp(np.log(top)[:, None] + np.log(1e-6) * np.linspace(1, 0, N_BASE)[None, :])
    res = []
    pp = np.where(poles.imag > 0, poles, np.nan)
    zeta = -pp.real / np.abs(pp)
    order = np.argsort(np.where(np.isfinite(zeta), zeta, np.inf), axis=-1)
    # every lightly damped pair gets its own points: the hydraulic mode (and the spool's), plus the
    # acoustic modes of distributed lines, whose peaks a coarse grid would step over
    n_light = int(np.max(np.sum(np.isfinite(zeta) & (zeta < 0.5), axis=-1), initial=0))
    for k in range(min(max(2, n_light), MAX_RESONANCES, pp.shape[-1])):
        q = pp[np.arange(n_pts), order[:, k]]
        wn, z = np.abs(q), -q.real / np.abs(q)
        ok = np.isfinite(wn) & (z < 0.5) & (wn < top)
        cl = wn[:, None] * np.exp(np.linspace(-4, 4, n_res)[None, :] * np.maximum(z, 1e-4)[:, None])
        res.append(np.where(ok[:, None], cl, base[:, :n_res]))
    return np.sort(np.concatenate(([base] if with_base else []) + res, axis=-1), axis=-1)


def _modal(A, B):
    """Eigenvalues and modal factors (V, V^-1 B) of a batch of (A, B)."""
    lam, V = np.linalg.eig(A)
    VB = np.linalg.solve(V, B.astype(complex))[..., 0]
    return lam, V, VB


def _modal_response(lam, V, VB, s):
    """State response ``(sI - A)^-1 B`` at s (n_pts, n_w): shape (n_pts, n_w, n)."""
    return np.einsum("pik,pwk->pwi", V, VB[:, None, :] / (s[..., None] - lam[:, None, :]))


def _solve_response(A, B, C, D, s):
    """``C (sI - A)^-1 B + D`` of loops ``A`` (k, n, n), ``B`` (k, n, m), ``C`` (p, n) or
    (k, p, n), ``D`` (k, p, m) or None, each at its own ``s`` (k,): shape (k, p, m)."""
    n = A.shape[-1]
    C = np.broadcast_to(C, (A.shape[0],) + np.shape(C)[-2:])
    if n == 0:
        out = np.zeros((A.shape[0], C.shape[-2], B.shape[-1]), complex)
    else:
        X = np.linalg.solve(s[:, None, None] * np.eye(n) - A, B.astype(complex))
        out = C @ X
    return out if D is None else out + D


def _loop_functions(As, Bs, Cm, Ak, Bk, Ck, Dk, controlled, dt=None):
    """Exact responses of a batch of loops: ``fun(idx, w) -> (L, T_r)`` at one frequency per
    entry of ``idx``; the loop ``L = -K_y P`` broken at the valve and the reference-to-controlled
    closed loop. With ``dt`` the plant is ZOH-sampled (``(As, Bs)`` are then its ``(Phi, Gamma)``)
    and everything is evaluated at ``z = e^{jw dt}``, the sampled loop as python-control sees
    ``-K_y(z) G_y(z)``."""
    def fun(idx, w):
        s = np.exp(1j * w * dt) if dt else 1j * w
        P = _solve_response(As[idx], Bs[idx], Cm, None, s)[..., 0]            # (k, m)
        K = _solve_response(Ak[idx], Bk[idx], Ck[idx], Dk[idx], s)[:, 0, :]   # (k, 1 + m)
        L = -np.sum(K[:, 1:] * P, axis=-1)
        return L, P[:, controlled] * K[:, 0] / (1.0 + L)
    return fun


def _grid_loop_response(As, Bs, Cm, Ak, Bk, Ck, Dk, controlled, omega, dt=None):
    """``(L, T_r)`` of :func:`_loop_functions` on per-point grids ``omega`` (N, n_w), by modal
    decomposition (plant and controller), the fast path for the search grid."""
    z = np.exp(1j * omega * dt) if dt else 1j * omega
    lam, V, VB = _modal(As, Bs)
    P = np.einsum("mi,pwi->pwm", Cm, _modal_response(lam, V, VB, z))          # (N, n_w, m)
    K = np.broadcast_to(Dk[:, None, 0, :], z.shape + (Dk.shape[-1],)).astype(complex)
    if Ak.shape[-1]:
        mu, W = np.linalg.eig(Ak)
        WB = np.linalg.solve(W, Bk.astype(complex))
        CW = np.einsum("pk,pkj->pj", Ck[:, 0, :].astype(complex), W)
        K = K + np.einsum("pk,pkj,pwk->pwj", CW, WB, 1.0 / (z[..., None] - mu[:, None, :]))
    L = -np.sum(K[..., 1:] * P, axis=-1)
    return L, P[..., controlled] * K[..., 0] / (1.0 + L)


def _analyze_batch(g: _GridData, Ak, Bk, Ck, Dk, measured, controlled, dt=None, crossings=False):
    """Margins, bandwidth and exact closed-loop stability of a batch of loops.

    Continuous controllers, or sampled ones (``dt``) on the ZOH-sampled plant at
    ``z = e^{jw dt}``, ``0 < w < pi / dt``. Margins by python-control's convention
    (:mod:`servo_design.margins`): ``pm`` the signed phase margin of the gain crossover with the
    smallest |PM| and ``wc`` that crossover, ``gm`` the signed gain margin with the smallest
    |GM_dB| and ``wpc`` its phase crossover, every crossing refined on the exact response.
    With ``crossings`` also returns the crossing lists (n1, n2 nested lists of
    :class:`margins.Crossing`).
    """
    from .. import margins as mgn
    n1, n2, n, _ = g.A.shape
    N = n1 * n2
    T = np.diag(g.scales)
    As = (np.linalg.inv(T) @ g.A @ T).reshape(N, n, n)
    Bs = (g.B / g.scales[:, None]).reshape(N, n, 1)
    Cm = _meas_rows(g, measured) @ T                              # (m, n): SI outputs from scaled states
    lam = np.linalg.eigvals(As)
    omega = _omega_grid(lam, dt)
    Ak, Bk, Ck, Dk = (M.reshape((N,) + M.shape[2:]) for M in (Ak, Bk, Ck, Dk))
    Ap, Bp = _pid.zoh_modal(As, Bs, dt) if dt else (As, Bs)
    fun = _loop_functions(Ap, Bp, Cm, Ak, Bk, Ck, Dk, controlled, dt)
    L, Tr = _grid_loop_response(Ap, Bp, Cm, Ak, Bk, Ck, Dk, controlled, omega, dt)
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        m, cr = mgn.margins_batch(omega, L, lambda q, w: fun(q, w)[0])
        b = an.margins_batch(omega, L)
        m["bw"] = an.bandwidth_batch(omega, Tr)
    # exact closed-loop poles
    nk = Ak.shape[-1]
    Dky, Bky = Dk[:, :, 1:], Bk[:, :, 1:]
    top = np.concatenate([Ap + Bp @ Dky @ Cm, Bp @ Ck], axis=-1)
    bot = np.concatenate([Bky @ Cm, Ak], axis=-1)
    Acl = np.concatenate([top, bot], axis=-2) if nk else top
    ev = np.linalg.eigvals(Acl)
    if dt:
        stable = np.all(np.abs(ev) < 1.0 + an.MARGINAL, axis=-1)
    else:
        stable = np.all(ev.real < an.MARGINAL * np.max(np.abs(ev), axis=-1, keepdims=True), axis=-1)
    out = {k: m[k] for k in ("pm", "gm", "gm_up", "gm_low", "dm", "wc", "wpc", "wc_low", "bw")}
    out.update(ms=b["ms"], dmargin=b["dmargin"], stable=stable)
    out = {k: v.reshape(n1, n2) for k, v in out.items()}
    if crossings:
        return out, [[cr[i * n2 + j] for j in range(n2)] for i in range(n1)]
    return out


def _step_batch(g: _GridData, A, B, C, D, measured, horizon, fast=None, controlled="x_p", band=0.02):
    """Unit-step figures (overshoot [fraction], settling time [s] into ``band`` of the step) of
    r -> ``controlled`` for controllers (leading axes (N,), inputs [r, measured...]) on the
    scaled plants of ``g``."""
    n1, n2, n, _ = g.A.shape
    N = n1 * n2
    T = np.diag(g.scales)
    As = (np.linalg.inv(T) @ g.A @ T).reshape(N, n, n)
    Bs = (g.B / g.scales[:, None]).reshape(N, n, 1)
    Cm = _meas_rows(g, measured) @ T
    nk = A.shape[-1]
    Dy = D[:, :, 1:]
    top = np.concatenate([As + Bs @ Dy @ Cm[None], Bs @ C], axis=-1)
    bot = np.concatenate([B[:, :, 1:] @ Cm[None], A], axis=-1)
    Acl = np.concatenate([top, bot], axis=-2) if nk else top
    Bref = np.concatenate([Bs[..., 0] * D[:, 0, :1], B[:, :, 0]], axis=-1)[..., None]
    Ccl = np.concatenate([_meas_rows(g, (controlled,)) @ T, np.zeros((1, nk))], axis=-1)
    h = np.asarray(horizon, float).reshape(N, 1)
    if fast is None:
        t = np.linspace(0.0, 1.0, 600)[None, :] * h
    else:
        # dense over the fast response, coarser over a slow integral tail
        f = np.minimum(np.asarray(fast, float).reshape(N, 1), h)
        t = np.concatenate([np.linspace(0.0, 1.0, 450)[None, :] * f,
                            f + np.linspace(0.0, 1.0, 151)[None, 1:] * (h - f)], axis=-1)
    with np.errstate(all="ignore"):
        y = an.step_batch(Acl, Bref, Ccl, t)[..., 0]
    return an.step_figures(t, y, band=band)


def _subgrid(g: _GridData, idx) -> _GridData:
    """The points ``idx`` (flat indices) of a grid as an (k, 1) grid."""
    import dataclasses
    n1, n2 = g.A.shape[:2]
    f = lambda M_: np.asarray(M_).reshape((n1 * n2,) + np.shape(M_)[2:])[idx][:, None]  # noqa: E731
    return dataclasses.replace(g, A=f(g.A), B=f(g.B), x0=f(g.x0), u0=f(g.u0), omega_h=f(g.omega_h))


def _stacked(grids) -> _GridData:
    """Grids of one shape (n1, n2) as one grid (k n1, n2): one batched analysis for all of them."""
    import dataclasses
    cat = lambda name: np.concatenate([getattr(h, name) for h in grids], axis=0)  # noqa: E731
    return dataclasses.replace(grids[0], A=cat("A"), B=cat("B"), x0=cat("x0"), u0=cat("u0"), omega_h=cat("omega_h"))


def robust_ok(robust, mats_d, meas, specs, idx) -> np.ndarray:
    """Per point of ``idx`` whether the sampled loops ``mats_d`` (delay included) keep the margin specs
    (stable, |PM|, |GM_dB|, Ms, no tolerance) on every perturbed grid of ``robust``: the verdict's
    robustness rule (:func:`servo_design.analysis.robust.robust_verdict`), one batched analysis per
    state count."""
    k = idx.size
    ok = np.ones(k, bool)
    pick = lambda M_: M_.reshape((M_.shape[0] * M_.shape[1],) + M_.shape[2:])[idx][:, None]  # noqa: E731
    for shape in dict.fromkeys(h.A.shape for h in robust):
        group = [h for h in robust if h.A.shape == shape]
        big = _stacked([_subgrid(h, idx) for h in group])
        rep_ = lambda M_: np.concatenate([pick(M_)] * len(group), axis=0)  # noqa: E731
        mm = _analyze_batch(big, *(rep_(M_) for M_ in mats_d), meas, meas.index(specs.controlled),
                            dt=specs.sample_time)
        good = (mm["stable"] & (np.abs(mm["pm"]) >= specs.phase_margin) & (np.abs(mm["gm"]) >= specs.gain_margin)
                & (mm["ms"] <= specs.sensitivity_peak))
        ok &= np.all(good.reshape(len(group), k), axis=0)
    return ok


def _check_candidate(g: _GridData, mats, mats_d, meas, specs, idx, step_horizon=None, fast=None,
                     settling_limit=None, settling_band=0.02, robust=()):
    """Exact check of one candidate design at the points ``idx``:
    (ok, okbw, full, pm, overshoot, okstep, bandwidth, shortfall).

    ``ok``: stable with |PM|, |GM_dB| and Ms met (no tolerance), continuous and sampled;
    ``okbw``: also the bandwidth (+10 %); ``full``: also, with ``step_horizon`` [s], the
    step overshoot (within STEP_OVERSHOOT_SHARE of the spec) and settling time (the spec, or
    ``settling_limit`` [s] per point without one) into ``settling_band`` of the step (the verdict's
    2 %, or less to leave room for the nonlinear plant). ``fast`` [s]: the span sampled densely.
    ``robust``: perturbed grids on which ``ok`` also needs the sampled margins (:func:`robust_ok`).
    ``okstep``: ``ok`` and the step specs met (the bandwidth perhaps not); ``bandwidth`` [rad/s] the
    lower of the continuous and sampled loops'; ``shortfall``: how far the candidate is from
    ``full``, the largest relative miss over the bandwidth, overshoot and settling targets
    above (0 where ``full``; inf where not ``ok``).
    """
    sub = _subgrid(g, idx)
    k = idx.size
    # an explicit leading size: a P controller's state matrices are empty, where -1 cannot be inferred
    pick = lambda M_: M_.reshape((M_.shape[0] * M_.shape[1],) + M_.shape[2:])[idx][:, None]  # noqa: E731
    ictl = meas.index(specs.controlled)
    ok = np.ones(k, bool)
    full = np.ones(k, bool)
    pm = np.full(k, np.inf)
    bw = np.full(k, np.inf)
    mats_d = with_computation_delay(*mats_d, specs.computation_delay)      # the sampled law as it runs
    for mm in (_analyze_batch(sub, *(pick(M_) for M_ in mats), meas, ictl),
               _analyze_batch(sub, *(pick(M_) for M_ in mats_d), meas, ictl, dt=specs.sample_time)):
        gm = np.abs(mm["gm"]).reshape(k)
        pm_k = np.abs(mm["pm"]).reshape(k)
        st = mm["stable"].reshape(k)
        ok &= st & (pm_k >= specs.phase_margin) & (gm >= specs.gain_margin) \
            & (mm["ms"].reshape(k) <= specs.sensitivity_peak)
        if specs.bandwidth is not None:
            full &= mm["bw"].reshape(k) >= 1.1 * 2 * np.pi * specs.bandwidth
        pm = np.minimum(pm, np.where(st, pm_k, -np.inf))
        bw = np.minimum(bw, mm["bw"].reshape(k))
    ok &= robust_ok(robust, mats_d, meas, specs, idx)
    full &= ok
    okbw = full.copy()
    ov = np.full(k, np.nan)
    step = np.zeros(k, bool)
    miss = np.zeros(k)
    if specs.bandwidth is not None:
        with np.errstate(divide="ignore", invalid="ignore"):
            miss = np.maximum(miss, np.nan_to_num(1.1 * 2 * np.pi * specs.bandwidth / bw - 1.0, nan=np.inf))
    if step_horizon is not None and np.any(ok):
        # the step of every candidate keeping the margins, with or without the bandwidth: where none
        # reaches the bandwidth, the closest to the specs ranks first (:func:`smoothing.closest_tiers`)
        fig = _step_batch(sub, *(M_.reshape((M_.shape[0] * M_.shape[1],) + M_.shape[2:])[idx] for M_ in mats), meas,
                          np.broadcast_to(step_horizon, (k,)), None if fast is None else np.broadcast_to(fast, (k,)),
                          controlled=specs.controlled, band=settling_band)
        ov = np.where(ok, fig["overshoot"], np.nan)
        step = ok.copy()
        with np.errstate(divide="ignore", invalid="ignore"):
            if specs.overshoot is not None:
                step &= fig["overshoot"] <= STEP_OVERSHOOT_SHARE * specs.overshoot
                miss = np.maximum(miss, np.nan_to_num(fig["overshoot"] / (STEP_OVERSHOOT_SHARE * specs.overshoot)
                                                      - 1.0, nan=np.inf))
            ts_max = specs.settling_time if specs.settling_time is not None else settling_limit
            if ts_max is not None:
                step &= fig["settling_time"] <= np.broadcast_to(ts_max, (k,))
                miss = np.maximum(miss, np.nan_to_num(fig["settling_time"] / np.broadcast_to(ts_max, (k,)) - 1.0,
                                                      nan=np.inf))
        full &= step
    elif step_horizon is None:
        step = ok.copy()
    miss = np.where(full, 0.0, np.where(ok, np.maximum(miss, 0.0), np.inf))
    return ok, okbw, full, pm, ov, step, bw, miss


def _sequential_pick(n_cand, evaluate, N):
    """Per point the first candidate (in order) that meets everything, evaluating each
    candidate only where no earlier one did; elsewhere, among those keeping the margins
    and the bandwidth, the least step overshoot (the first if unknown), else the best phase
    margin among those keeping the margins, else the best phase margin.

    ``evaluate(k, idx)`` returns ``(ok, okbw, full, pm, overshoot)`` (:func:`_check_candidate`)
    for candidate k at the points idx.
    """
    pick = np.full(N, -1)
    ok_t = np.zeros((n_cand, N), bool)
    bw_t = np.zeros((n_cand, N), bool)
    pm_t = np.full((n_cand, N), -np.inf)
    ov_t = np.full((n_cand, N), np.inf)
    for k in range(n_cand):
        idx = np.nonzero(pick < 0)[0]
        if idx.size == 0:
            break
        ok, okbw, full, pm, ov = evaluate(k, idx)[:5]
        ok_t[k, idx], bw_t[k, idx], pm_t[k, idx] = ok, okbw, pm
        ov_t[k, idx] = np.where(np.isfinite(ov), ov, 1e6 + k)       # unknown: keep the order
        pick[idx[full]] = k
    rest = pick < 0
    if np.any(rest):
        fb = np.where(np.any(bw_t, axis=0), np.argmin(np.where(bw_t, ov_t, np.inf), axis=0),
                      np.where(np.any(ok_t, axis=0), np.argmax(np.where(ok_t, pm_t, -np.inf), axis=0),
                               np.argmax(pm_t, axis=0)))
        pick[rest] = fb[rest]
    return pick


def _choose(n_cand, evaluate, shape, gains_of, neighbours=None):
    """Per point the candidate of a smooth schedule (:mod:`.smoothing`): every candidate checked
    at every point (``evaluate(k, idx)`` as for :func:`_sequential_pick`), then the best tier
    at each point, the fewest sign changes against the neighbours and the least change.

    ``neighbours`` (a one-point grid only): the chosen gains of the point's neighbours in the
    full grid (:meth:`MethodGrid.neighbour_gains`), so that the point's design is the grid's.
    """
    N = int(np.prod(shape))
    every = np.arange(N)
    masks = [evaluate(k, every) for k in range(n_cand)]
    t, fb = _sm.closest_tiers(*(np.stack([m_[q] for m_ in masks]) for q in (0, 2, 3, 7)))
    if neighbours is None:
        return _sm.smooth_pick(t, gains_of, shape, fallback=fb)
    if N != 1:
        raise ValueError(f"neighbours: given for a grid of {N} points: expected a single point")
    G = [gains_of(k) for k in range(n_cand)]
    cand = {g: np.array([float(np.ravel(Gk[g])[0]) for Gk in G]) for g in G[0]}
    return np.array([_sm.pick_point(t[:, 0], cand, list(neighbours), fb[:, 0])])


def _failures(m, specs, label=""):
    """Spec failure strings per point from batched margins (:func:`specs.margin_failures`:
    stable, |PM|, |GM_dB| and Ms; bandwidth and the lowest gain crossover), unrounded, no tolerance."""
    pre = f"{label}: " if label else ""
    out = {}
    n1, n2 = m["pm"].shape
    hz = lambda v: float(v) / (2 * np.pi)  # noqa: E731
    for i in range(n1):
        for j in range(n2):
            if not m["stable"][i, j]:
                out[(i, j)] = [f"{pre}closed loop unstable"]
                continue
            f = margin_failures(float(m["pm"][i, j]), float(m["gm"][i, j]), float(m["ms"][i, j]), specs, pre,
                                hz(m["wc"][i, j]), hz(m["wpc"][i, j]))
            bw = hz(m["bw"][i, j])
            if specs.bandwidth is not None and not (bw >= specs.bandwidth):
                f.append(f"{pre}bandwidth {shown(bw, '<', specs.bandwidth, 'Hz')}")
            low = hz(m["wc_low"][i, j])
            if specs.crossover is not None and not (low >= specs.crossover):
                f.append(f"{pre}crossover (lowest gain crossover) {shown(low, '<', specs.crossover, 'Hz')}")
            if f:
                out[(i, j)] = f
    return out
