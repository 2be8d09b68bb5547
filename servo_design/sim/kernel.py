"""Compiled sampled-data closed loop: controller, sensor and a Rosenbrock 2(3) integrator.

Everything here is numba ``njit`` code working on plain arrays. Plant and
controller parameters are always *arguments* (``theta``, the tabulated
controller matrices), never constants captured in closures, so the on-disk
cache (``cache=True``) can never hold stale parameter values.

The integrator is the modified Rosenbrock triple of MATLAB's ``ode23s``
(Shampine & Reichelt, "The MATLAB ODE Suite", SIAM J. Sci. Comput. 18(1),
1997, sec. 3.1): L-stable second-order solution, third-order error
estimate, one Jacobian and one LU factorization per step, FSAL. The plant is
autonomous between samples (held valve command and force), so the ``T``
(df/dt) terms vanish.
"""
from __future__ import annotations

import numpy as np
from numba import njit, types
from numba.core import cgutils
from numba.extending import intrinsic

from ..plant import (A_A, A_B, JAC_INDEX, K_V, N_THETA, SCALE0, W_V, environment_force, extended_rhs,
                     plant_derivatives, plant_jacobian_entries)
from .core_plant import N_AUX, core_jac, core_rhs
from .linalg import _lu, _lu6, _solve, _solve6

_JR = np.array([i for i, _ in JAC_INDEX], dtype=np.int64)
_JC = np.array([j for _, j in JAC_INDEX], dtype=np.int64)

#: Integrator status codes.
OK, MAX_STEPS, STEP_TOO_SMALL, NOT_FINITE = 0, 1, 2, 3
STATUS_TEXT = {OK: "ok", MAX_STEPS: "step limit reached", STEP_TOO_SMALL: "step size below minimum",
               NOT_FINITE: "non-finite state"}

_D = 1.0 / (2.0 + np.sqrt(2.0))
_E32 = 6.0 + np.sqrt(2.0)
N_SIGNALS = 12  # r, r_dot, x_p, v_p, p_A, p_B, p_L, x_v, v_v, F_L, p_L_f, one (controller.SIGNALS)
I_PL, I_PLF = 6, 10


@intrinsic
def _borrowed(typingctx, arr):
    """The array ``arr`` without its owner (meminfo): a view that takes no part in reference counting.

    numba counts references to every array passed to a compiled function or sliced from one, each
    an atomic (``lock``-prefixed) increment and decrement; the plant functions take ``theta`` and
    the integrator its work arrays at every call, which made these about an eighth of the run
    time. A borrowed view skips them (its null owner is tested and left alone). Only for arrays
    whose owner outlives every use of the view: the parameters of the running compiled function.
    """
    if not isinstance(arr, types.Array):
        return None

    def codegen(context, builder, sig, args):
        a = cgutils.create_struct_proxy(sig.args[0])(context, builder, value=args[0])
        a.meminfo = cgutils.get_null_value(a.meminfo.type)
        a.parent = cgutils.get_null_value(a.parent.type)
        return a._getvalue()
    return arr(arr), codegen


@njit(cache=True, error_model="numpy")
def rhs_into(x, u, f, th, out):
    """out = f(x, u) of the plant (u valve command, f external force); any number of states."""
    if th.shape[0] > N_THETA:
        extended_rhs(x, u, f, th, out)
        return
    d = plant_derivatives(x[0], x[1], x[2], x[3], x[4], x[5], u, f, th)
    out[0] = d[0]
    out[1] = d[1]
    out[2] = d[2]
    out[3] = d[3]
    out[4] = d[4]
    out[5] = d[5]


@njit(cache=True, error_model="numpy", inline="always")
def _rhs_rows(V, rin, rout, u, f, th):
    """V[rout] = f(V[rin], u) (row form of :func:`rhs_into`, no array views for six states)."""
    if th.shape[0] > N_THETA:
        extended_rhs(V[rin], u, f, th, V[rout])
        return
    d = plant_derivatives(V[rin, 0], V[rin, 1], V[rin, 2], V[rin, 3], V[rin, 4], V[rin, 5], u, f, th)
    V[rout, 0] = d[0]
    V[rout, 1] = d[1]
    V[rout, 2] = d[2]
    V[rout, 3] = d[3]
    V[rout, 4] = d[4]
    V[rout, 5] = d[5]


@njit(cache=True, error_model="numpy", inline="always")
def _core_rows(V, rin, rout, u, f, th, aux, a):
    """V[rout] = f(V[rin], u) of the six-state plant, its terms kept in aux[a] (:mod:`.core_plant`)."""
    d = core_rhs(V[rin, 0], V[rin, 1], V[rin, 2], V[rin, 3], V[rin, 4], V[rin, 5], u, f, th, aux[a])
    V[rout, 0] = d[0]
    V[rout, 1] = d[1]
    V[rout, 2] = d[2]
    V[rout, 3] = d[3]
    V[rout, 4] = d[4]
    V[rout, 5] = d[5]


@njit(cache=True, error_model="numpy")
def jac_into(x, u, f, th, J):
    """J = df/dx of the plant: analytic entries (six states) or forward differences (extended).

    The integrator needs no exact Jacobian (the Rosenbrock formula is also a W-method, second
    order for any matrix), so an extended plant gets one-sided differences with steps of 1e-7
    of each state's scale: n + 1 right-hand sides instead of the 2 (n + 2) of
    :func:`servo_design.plant.extended_jacobian`, which linearization uses. (The integrator
    takes the same differences in groups of structurally independent columns,
    :func:`_jac_grouped`.)
    """
    if th.shape[0] > N_THETA:
        _jac_forward(x, u, f, th, J)
        return
    e = plant_jacobian_entries(x[0], x[1], x[2], x[3], x[4], x[5], u, f, th)
    J[:, :] = 0.0
    for k in range(18):          # the last two entries are df/du
        J[_JR[k], _JC[k]] = e[k]


@njit(cache=True, error_model="numpy")
def _jac_forward(x, u, f, th, J):
    """J = df/dx by forward differences (extended plants; see :func:`jac_into`)."""
    n = x.shape[0]
    f0 = np.empty(n)
    f1 = np.empty(n)
    xw = x.copy()
    extended_rhs(x, u, f, th, f0)
    for j in range(n):
        h = 1e-7 * th[SCALE0 + j]
        xw[j] = x[j] + h
        extended_rhs(xw, u, f, th, f1)
        xw[j] = x[j]
        for i in range(n):
            J[i, j] = (f1[i] - f0[i]) / h


@njit(cache=True, error_model="numpy")
def _jac_grouped(x, u, f, th, J, grp, cols):
    """J = df/dx by forward differences, one right-hand side per group of structurally
    independent columns (extended plants; the groups from :func:`jacobian_groups`).

    ``grp[j]`` is the group of column j; ``cols[g, i]`` the column of group g that row i depends
    on (-1: none). The steps are those of :func:`_jac_forward`: where the pattern holds, the
    same differences (up to rounding), from ``1 + n_groups`` right-hand sides instead of ``1 + n``.
    """
    f0 = np.empty(x.shape[0])
    extended_rhs(x, u, f, th, f0)
    _jac_grouped_at(x, f0, u, f, th, J, grp, cols, np.empty(x.shape[0]), x.copy())


@njit(cache=True, error_model="numpy", inline="always")
def _jac_grouped_at(x, f0, u, f, th, J, grp, cols, f1, xw):
    """:func:`_jac_grouped` given f0 = f(x, u, f) (the integrator's FSAL value) and work arrays
    f1 (n,) and xw (n,) = x."""
    n = x.shape[0]
    J[:, :] = 0.0
    for g in range(cols.shape[0]):
        for j in range(n):
            if grp[j] == g:
                xw[j] = x[j] + 1e-7 * th[SCALE0 + j]
        extended_rhs(xw, u, f, th, f1)
        for j in range(n):
            if grp[j] == g:
                xw[j] = x[j]
        for i in range(n):
            j = cols[g, i]
            if j >= 0:
                J[i, j] = (f1[i] - f0[i]) / (1e-7 * th[SCALE0 + j])


def jacobian_groups(x, u, f, th, probes=4, seed=0):
    """Column groups for :func:`_jac_grouped`: (grp (n,), cols (n_groups, n)) int64.

    The sparsity pattern of an extended plant's df/dx is taken as the union of the non-zero
    entries of forward-difference Jacobians at ``x`` and at ``probes`` states around it
    (random steps of 10 % of each state's scale, the valve command over its range), and the
    columns are grouped greedily so that no two columns of a group share a row. An entry the
    probes missed costs no accuracy (the integrator is a W-method, second order for any matrix).
    """
    x = np.asarray(x, float)
    n = x.shape[0]
    sc = np.asarray(th[SCALE0:SCALE0 + n], float)
    rng = np.random.default_rng(seed)
    J = np.zeros((n, n))
    pat = np.zeros((n, n), dtype=bool)
    for k in range(probes + 1):
        xk = x if k == 0 else x + 0.1 * sc * rng.standard_normal(n)
        uk = u if k == 0 else rng.uniform(-1.0, 1.0)
        _jac_forward(np.ascontiguousarray(xk), float(uk), float(f), th, J)
        pat |= (J != 0.0) | ~np.isfinite(J)
    grp = np.full(n, -1, dtype=np.int64)
    rows_of = []                       # rows already taken, per group
    for j in range(n):
        rows = pat[:, j]
        for g, taken in enumerate(rows_of):
            if not np.any(taken & rows):
                grp[j] = g
                taken |= rows
                break
        else:
            grp[j] = len(rows_of)
            rows_of.append(rows.copy())
    cols = np.full((len(rows_of), n), -1, dtype=np.int64)
    for j in range(n):
        cols[grp[j], pat[:, j]] = j
    return grp, cols


@njit(cache=True, error_model="numpy")
def new_workspace(n):
    """Work arrays of :func:`integrate_interval` for ``n`` states.

    (vectors (8, n), J, W (n, n), pivots, state, F (14,), aux (3, N_AUX)) with state = [age of J
    in accepted steps (-1: none), step size of the current factorization of W, 1 if that
    factorization is the structured one of :func:`_lu6` (in F), 0 if the pivoted :func:`_lu`,
    1 if the last step was rejected, the row of aux that holds the terms of f(x)]. aux: terms of
    the six-state plant's right-hand sides (:func:`.core_plant.core_rhs`): at x (row state[4]),
    at the last stage (the other of rows 0, 1), at the middle stage (row 2, not used).
    """
    return (np.zeros((8, n)), np.zeros((n, n)), np.zeros((n, n)), np.zeros(n, dtype=np.int64),
            np.array([-1.0, 0.0, 0.0, 0.0, 0.0]), np.zeros(14), np.zeros((3, N_AUX)))


@njit(cache=True, error_model="numpy", inline="always")
def integrate_interval(x, t0, t1, u, f, th, rtol, atol, h, hmax, max_steps, stats, ws, f0_valid,
                       jac_max_age, grp, cols):
    """Advance ``x`` in place from t0 to t1 with the valve command ``u`` and force ``f`` held.

    Inlined (numba IR) into the sampled loop: as a call, passing its arguments and work arrays
    once per sample cost about 0.15 us, an eighth of the run.

    Parameters
    ----------
    x : ndarray (n,)
        State, overwritten with the state at t1 (or at the failure time).
    h : float
        Proposed first step [s] (carried over between intervals).
    hmax : float
        Largest step [s].
    max_steps : int
        Limit on the *total* attempted steps, counted in ``stats[0] + stats[1]``.
    stats : ndarray (3,) int64
        Accumulated (accepted steps, rejected steps, rhs evaluations).
    ws : tuple
        Workspace from :func:`new_workspace`; row 0 of ``ws[0]`` holds f(x) on return (FSAL).
    f0_valid : bool
        True if ``ws[0][0]`` already holds f(x, u, f) (skips one evaluation).
    jac_max_age : int
        Re-evaluate the Jacobian after this many accepted steps (1: every step,
        the ode23s scheme). Larger values use the formula as a W-method (second
        order for any matrix, Steihaug & Wolfbrandt 1979); the Jacobian is always
        refreshed after a rejected step and when ``ws[4][0] < 0``.
    grp, cols : ndarray int64
        Column groups of an extended plant's Jacobian (:func:`jacobian_groups`); ``cols`` with
        no rows: one difference per column.

    Returns
    -------
    status : int
        0 ok, else a failure code (:data:`STATUS_TEXT`).
    h : float
        Step proposal for the next interval [s].
    t : float
        Time reached [s].
    """
    n = x.shape[0]
    V, J, W, piv, st, F, aux = ws
    # the six-state plant: structured W (_lu6), Jacobian from the terms of f(x) (core_plant)
    core = n == 6 and th.shape[0] <= N_THETA
    # rows of V: F0, F1, F2, k1, k2, k3, y1, yn (2-D indexing: no array views in the hot loop)
    t = t0
    if not f0_valid:
        if core:
            for i in range(n):
                V[6, i] = x[i]
            _core_rows(V, 6, 0, u, f, th, aux, int(st[4]))
        else:
            rhs_into(x, u, f, th, V[0])
        stats[2] += 1
    hmin = 16.0 * 2.2e-16 * max(abs(t1), 1e-3)
    while t < t1:
        if stats[0] + stats[1] >= max_steps:
            return MAX_STEPS, h, t
        last = False
        if h >= hmax:
            h = hmax
        h_try = h
        if t + 1.05 * h >= t1:
            h = t1 - t
            last = True
        else:
            # equal steps to the sample instant: the same count as h, then a remainder, but no short
            # remainder step, and (same h) the factorization of W is kept between them
            m = np.ceil((t1 - t) / h - 0.05)
            h = (t1 - t) / m
        ok = True
        if st[0] < 0.0 or st[0] >= jac_max_age:
            if core:
                core_jac(x[0], x[1], x[2], x[3], x[4], x[5], f, th, aux[int(st[4])], J)
            elif cols.shape[0] == 0:
                jac_into(x, u, f, th, J)
            else:
                for i in range(n):          # (rows 1.. of V are free before the first stage)
                    V[6, i] = x[i]
                _jac_grouped_at(x, V[0], u, f, th, J, grp, cols, V[1], V[6])
            st[0] = 0.0
            st[1] = 0.0
        if abs(h - st[1]) > 1e-9 * h:    # (sample intervals differ by rounding: keep their LU)
            hd = h * _D
            for i in range(n):
                for j in range(n):
                    W[i, j] = -hd * J[i, j]
                W[i, i] += 1.0
            ok = False
            if core and _lu6(W, F):
                ok = True
                st[2] = 1.0
            else:
                ok = _lu(W, piv)
                st[2] = 0.0
            st[1] = h if ok else 0.0
        err = np.inf
        if ok:
            for i in range(n):
                V[3, i] = V[0, i]
            if st[2] == 1.0:
                _solve6(W, F, V, 3)
            else:
                _solve(W, piv, V, 3)
            for i in range(n):
                V[6, i] = x[i] + 0.5 * h * V[3, i]
            if core:
                _core_rows(V, 6, 1, u, f, th, aux, 2)
            else:
                _rhs_rows(V, 6, 1, u, f, th)
            for i in range(n):
                V[4, i] = V[1, i] - V[3, i]
            if st[2] == 1.0:
                _solve6(W, F, V, 4)
            else:
                _solve(W, piv, V, 4)
            for i in range(n):
                V[4, i] += V[3, i]
                V[7, i] = x[i] + h * V[4, i]
            if core:
                _core_rows(V, 7, 2, u, f, th, aux, 1 - int(st[4]))
            else:
                _rhs_rows(V, 7, 2, u, f, th)
            for i in range(n):
                V[5, i] = V[2, i] - _E32 * (V[4, i] - V[1, i]) - 2.0 * (V[3, i] - V[0, i])
            if st[2] == 1.0:
                _solve6(W, F, V, 5)
            else:
                _solve(W, piv, V, 5)
            stats[2] += 2
            err = 0.0
            for i in range(n):
                sc = atol[i] + rtol * max(abs(x[i]), abs(V[7, i]))
                e = abs(h / 6.0 * (V[3, i] - 2.0 * V[4, i] + V[5, i])) / sc
                if not (e <= err):     # also catches NaN
                    err = e if np.isfinite(e) else np.inf
        if err <= 1.0:
            stats[0] += 1
            t = t1 if last else t + h
            for i in range(n):
                x[i] = V[7, i]
                V[0, i] = V[2, i]
            st[0] += 1.0
            st[4] = 1.0 - st[4]          # the terms of the last stage are those of f(x) now
            # (0.8 / cbrt(err) >= 5 for err <= 0.16^3: the cube root only where it sets the factor)
            fac = 5.0 if err <= 0.004096 else min(5.0, 0.8 / np.cbrt(err))
            if st[3] != 0.0 and fac > 1.0:
                fac = 1.0
            st[3] = 0.0
            h = h * fac
            if last:
                # a step shortened to hit the sample instant says nothing against the longer proposal
                h = max(h, h_try)
        else:
            stats[1] += 1
            st[3] = 1.0
            if st[0] > 0.0:              # a rejected step gets a fresh Jacobian (one evaluated at this x,
                st[0] = -1.0             # age 0, is that already: x, u and f are those of its evaluation)
            fac = 0.2 if not err < 64.0 else max(0.2, 0.8 / np.cbrt(err))     # (0.8 / cbrt(64) = 0.2)
            h = h * fac
            if h < hmin:
                return (STEP_TOO_SMALL if np.isfinite(err) else NOT_FINITE), h, t
    return OK, h, t


@njit(cache=True, error_model="numpy", inline="always")
def measure(x, r, rdot, alpha, gain, noise_k, quant, meas, th):
    """Sensor model: ``meas = quantize(gain * signal + noise)`` for the controller signals.

    The last signal, ``one``, is the constant 1 that carries scheduled offsets.
    """
    meas[0] = r
    meas[1] = rdot
    meas[2] = x[0]
    meas[3] = x[1]
    meas[4] = x[2]
    meas[5] = x[3]
    meas[6] = x[2] - alpha * x[3]
    meas[7] = x[4]
    meas[8] = x[5]
    meas[9] = environment_force(x[0], x[1], th)
    meas[10] = meas[6]            # p_L_f: the caller filters it (filter_scheduling)
    for i in range(2, N_SIGNALS - 2):
        v = gain[i] * meas[i] + noise_k[i]
        if quant[i] > 0.0:
            v = quant[i] * np.round(v / quant[i])
        meas[i] = v
    meas[N_SIGNALS - 1] = 1.0


@njit(cache=True, error_model="numpy")
def _axis_position(axes, a0, na, s):
    """Cell index and fraction of ``s`` on the increasing axis ``axes[a0:a0+na]``, clamped.

    Same rule as :func:`servo_design.controller.axis_position` (nearest-value hold
    outside), written as a scan: grids are short and this compiles much faster.
    """
    if s <= axes[a0]:
        return 0, 0.0
    if s >= axes[a0 + na - 1]:
        return na - 2, 1.0
    i = 0
    while axes[a0 + i + 1] < s:
        i += 1
    return i, (s - axes[a0 + i]) / (axes[a0 + i + 1] - axes[a0 + i])


@njit(cache=True, error_model="numpy")
def controller_step(meas, z, S, axes, axis_off, strides, sched_idx, in_idx, u_off, u_lim, aw, M):
    """One sample of the discrete controller; updates ``z`` in place.

    ``S`` (G, nz + 1, nz + nw) holds ``[[Ad, Bd], [Cd, Dd]]`` at every grid point
    (C order over the grid axes); ``M`` receives the interpolated matrix.

    Returns
    -------
    (u_cmd, u_sat) : (float, float)
    """
    d = sched_idx.shape[0]
    return _controller_step(meas, z, S, axes, axis_off, strides, sched_idx, in_idx, u_off, u_lim, aw, M,
                            np.zeros(d, dtype=np.int64), np.zeros(d), np.zeros(z.shape[0]))


@njit(cache=True, error_model="numpy", inline="always")
def _controller_step(meas, z, S, axes, axis_off, strides, sched_idx, in_idx, u_off, u_lim, aw, M, ipos, tpos,
                     zn):
    """:func:`controller_step` with its work arrays given (ipos, tpos (d,), zn (nz,)): no allocation."""
    nz = z.shape[0]
    nw = in_idx.shape[0]
    d = sched_idx.shape[0]
    nr, nc = M.shape
    if d == 0:
        for i in range(nr):
            for j in range(nc):
                M[i, j] = S[0, i, j]
    else:
        for j in range(d):
            ipos[j] = 0
            tpos[j] = 0.0
        for j in range(d):
            na = axis_off[j + 1] - axis_off[j]
            if na > 1:
                i, tt = _axis_position(axes, axis_off[j], na, meas[sched_idx[j]])
                ipos[j] = i
                tpos[j] = tt
        for i in range(nr):
            for j in range(nc):
                M[i, j] = 0.0
        for c in range(1 << d):
            wgt = 1.0
            flat = 0
            for j in range(d):
                if (c >> j) & 1:
                    wgt *= tpos[j]
                    flat += (ipos[j] + 1) * strides[j]
                else:
                    wgt *= 1.0 - tpos[j]
                    flat += ipos[j] * strides[j]
            if wgt != 0.0:
                for i in range(nr):
                    for j in range(nc):
                        M[i, j] += wgt * S[flat, i, j]
    u = u_off
    for j in range(nz):
        u += M[nz, j] * z[j]
    for j in range(nw):
        u += M[nz, nz + j] * meas[in_idx[j]]
    us = min(max(u, -u_lim), u_lim)
    if nz > 0:
        for i in range(nz):
            acc = aw[i] * (us - u)
            for j in range(nz):
                acc += M[i, j] * z[j]
            for j in range(nw):
                acc += M[i, nz + j] * meas[in_idx[j]]
            zn[i] = acc
        for i in range(nz):
            z[i] = zn[i]
    return u, us


@njit(cache=True, error_model="numpy", inline="always")
def filter_scheduling(meas, state, a, first):
    """p_L_f = first-order filtered measured p_L (coefficient ``a`` per sample); ``state`` (1,) persists."""
    if first:
        state[0] = meas[I_PL]
    else:
        state[0] += a * (meas[I_PL] - state[0])
    meas[I_PLF] = state[0]


@njit(cache=True, error_model="numpy")
def run_closed_loop(th, x0, t, r, rdot, fext, z0, S, axes, axis_off, strides, sched_idx, in_idx,
                    u_off, u_lim, aw, gain, noise, quant, rtol, atol, h0, max_steps, jac_max_age,
                    X, U_cmd, U_sat, stats, sched_a, grp, cols, ext):
    """Run the sampled loop over the sample instants ``t`` (N + 1 points).

    At each ``t[k]``: measure, run the controller, record; then integrate the
    plant to ``t[k+1]`` with the saturated command and ``fext[k]`` held (ZOH).
    ``noise`` has a row per sample, or one row for all. ``ext`` (4,) receives the
    extremes of the recorded trace (:func:`trace_extremes`).

    Returns
    -------
    (n_recorded, status, t_fail) : (int, int, float)
    """
    x = x0.copy()
    z = z0.copy()
    V, J, W, piv, st, F, aux = new_workspace(x.shape[0])
    return _sampled_loop(th, x, t, r, rdot, fext, z, S, axes, axis_off, strides, sched_idx, in_idx,
                         u_off, u_lim, aw, gain, noise, quant, rtol, atol, h0, max_steps, jac_max_age,
                         X, U_cmd, U_sat, stats, sched_a, grp, cols, ext, np.empty(N_SIGNALS), np.empty(S.shape[1:]),
                         np.zeros(sched_idx.shape[0], dtype=np.int64), np.zeros(sched_idx.shape[0]),
                         np.zeros(z.shape[0]), np.zeros(1), V, J, W, piv, st, F, aux)


@njit(cache=True, error_model="numpy")
def _sampled_loop(th, x, t, r, rdot, fext, z, S, axes, axis_off, strides, sched_idx, in_idx,
                  u_off, u_lim, aw, gain, noise, quant, rtol, atol, h0, max_steps, jac_max_age,
                  X, U_cmd, U_sat, stats, sched_a, grp, cols, ext, meas, M, ipos, tpos, zn, pf, V, J, W, piv, st, F,
                  aux):
    """The loop of :func:`run_closed_loop`, on borrowed views of its arrays (x, z and the work
    arrays, which it owns, included): every owner is a parameter, alive for the whole call."""
    th, x, t, r, rdot, fext, z = (_borrowed(th), _borrowed(x), _borrowed(t), _borrowed(r), _borrowed(rdot),
                                  _borrowed(fext), _borrowed(z))
    S, axes, axis_off, strides = _borrowed(S), _borrowed(axes), _borrowed(axis_off), _borrowed(strides)
    sched_idx, in_idx, aw, gain = _borrowed(sched_idx), _borrowed(in_idx), _borrowed(aw), _borrowed(gain)
    noise, quant, atol, X, U_cmd = _borrowed(noise), _borrowed(quant), _borrowed(atol), _borrowed(X), _borrowed(U_cmd)
    U_sat, stats, grp, cols, ext = _borrowed(U_sat), _borrowed(stats), _borrowed(grp), _borrowed(cols), _borrowed(ext)
    meas, M, ipos, tpos, zn, pf = (_borrowed(meas), _borrowed(M), _borrowed(ipos), _borrowed(tpos), _borrowed(zn),
                                   _borrowed(pf))
    ws = (_borrowed(V), _borrowed(J), _borrowed(W), _borrowed(piv), _borrowed(st), _borrowed(F), _borrowed(aux))
    n = t.shape[0]
    alpha = th[A_B] / th[A_A]
    h = h0
    u_prev = 0.0
    f_prev = 0.0
    f0_valid = False
    # the spool equation is the only one in u_v, linearly: d(dv_v/dt)/du_v = omega_v^2 K_v
    du_gain = th[W_V] * th[W_V] * th[K_V]
    for k in range(n):
        for i in range(x.shape[0]):
            X[k, i] = x[i]
        measure(x, r[k], rdot[k], alpha, gain, noise[k if noise.shape[0] > 1 else 0], quant, meas, th)
        filter_scheduling(meas, pf, sched_a, k == 0)
        uc, us = _controller_step(meas, z, S, axes, axis_off, strides, sched_idx, in_idx, u_off, u_lim, aw, M,
                                  ipos, tpos, zn)
        U_cmd[k] = uc
        U_sat[k] = us
        if k == n - 1:
            break
        if f0_valid and fext[k] == f_prev:
            ws[0][0, 5] += du_gain * (us - u_prev)    # FSAL value of the last step, moved to the new u
        else:
            f0_valid = False
            ws[4][0] = -1.0             # the Jacobian depends on the force (through the mass term)
        status, h, tr = integrate_interval(x, t[k], t[k + 1], us, fext[k], th, rtol, atol, h,
                                           t[k + 1] - t[k], max_steps, stats, ws, f0_valid, jac_max_age, grp, cols)
        f0_valid = True
        u_prev = us
        f_prev = fext[k]
        if status != 0:
            trace_extremes(X, U_cmd, k + 1, u_lim, ext)
            return k + 1, status, tr
        for i in range(x.shape[0]):
            if not np.isfinite(x[i]):
                trace_extremes(X, U_cmd, k + 1, u_lim, ext)
                return k + 1, NOT_FINITE, t[k + 1]
    trace_extremes(X, U_cmd, n, u_lim, ext)
    return n, 0, t[n - 1]


@njit(cache=True, error_model="numpy")
def trace_extremes(X, U_cmd, n_rec, u_lim, ext):
    """ext = (min x_p, max x_p, min of p_A and p_B, count of |u_cmd| > u_lim (1 + 1e-12)) over
    the first ``n_rec`` samples (the command of the last one, which nothing holds, not counted)."""
    ext[0] = np.inf
    ext[1] = -np.inf
    ext[2] = np.inf
    n_sat = 0
    lim = u_lim * (1.0 + 1e-12)
    for k in range(n_rec):
        ext[0] = min(ext[0], X[k, 0])
        ext[1] = max(ext[1], X[k, 0])
        ext[2] = min(ext[2], min(X[k, 2], X[k, 3]))
        if k < n_rec - 1 and abs(U_cmd[k]) > lim:
            n_sat += 1
    ext[3] = n_sat


# --- cache safety ---------------------------------------------------------------------------
# numba's on-disk cache is invalidated by changes to *this* file only, while the kernels inline
# the plant and physics functions from other files. A stale cache would silently simulate old
# physics, so every cache key here also carries a fingerprint of those sources.
def _source_fingerprint(paths) -> str:
    """SHA-256 over the contents of ``paths`` (sorted), hex."""
    import hashlib
    h = hashlib.sha256()
    for p in sorted(str(p) for p in paths):
        with open(p, "rb") as fh:
            h.update(p.encode() + b"\0" + fh.read())
    return h.hexdigest()


def _dependency_sources():
    from pathlib import Path
    pkg = Path(__file__).resolve().parents[1]
    return [pkg / "plant.py", pkg / "sim" / "core_plant.py", pkg / "sim" / "linalg.py",
            *sorted((pkg / "physics").glob("*.py"))]


def _key_caches_on_dependencies() -> str:
    fp = _source_fingerprint(_dependency_sources())
    from . import core_plant as _cp
    for fn in (_cp._root, _cp._modulus, _cp.core_rhs, _cp._slope, _cp._root_d, _cp.core_jac, _cp.evaluate,
               rhs_into, _rhs_rows, _core_rows, jac_into, _jac_forward, _jac_grouped, _jac_grouped_at, _lu, _solve,
               _lu6, _solve6, new_workspace, integrate_interval, measure,
               _axis_position, controller_step, _controller_step, filter_scheduling, run_closed_loop,
               _sampled_loop, trace_extremes):
        cache = getattr(fn, "_cache", None)
        try:
            orig = cache._index_key

            def keyed(sig, codegen, _orig=orig):
                return _orig(sig, codegen) + (fp,)
            keyed.__wrapped__ = orig
            cache._index_key = keyed
        except AttributeError:       # numba internals changed: give up caching rather than risk staleness
            if hasattr(cache, "disable"):
                cache.disable()
    return fp


DEPENDENCY_FINGERPRINT = _key_caches_on_dependencies()
