"""Grid access of the grid designs: the stacked models of a LinearGrid-like object.

:func:`_grid_data` reads a grid into :class:`_GridData` (SI matrices with leading grid
axes, scales, trims, the rows of non-state outputs), :func:`_for_loop` trims it to the
states the loop of a spec depends on, and :func:`_meas_rows` / :func:`_trims` give the
measurement rows and the trim values of signals on it.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .models import LinearPoint


@dataclass
class _GridData:
    A: np.ndarray           # (n1, n2, n, n) SI
    B: np.ndarray           # (n1, n2, n, 1)
    scales: np.ndarray      # (n,)
    x0: np.ndarray          # (n1, n2, n)
    u0: np.ndarray          # (n1, n2)
    states: tuple
    coords: tuple
    axis_names: tuple
    alpha: float
    omega_h: np.ndarray
    rows: dict = field(default_factory=dict)         # non-state outputs (F_L): SI rows (n,)
    row_scales: dict = field(default_factory=dict)   # and their scales [SI]
    row_trims: dict = field(default_factory=dict)    # and their values at the trims (n1, n2) [SI]


def _output_rows(grid, states, n):
    """Rows of the grid's signals that are neither states nor p_L (e.g. the load-cell force
    F_L): its ``rows`` (name -> (n,)) and its selected outputs (``outputs``, ``C``), with the
    scales of the outputs (``scaling.y``) and their trims (``y0``) where it has them."""
    base = {k: np.asarray(v, float).reshape(-1).copy() for k, v in dict(getattr(grid, "rows", None) or {}).items()
            if k not in states and k != "p_L" and np.size(v) == n}
    base_trims = {k: np.asarray(v, float) for k, v in dict(getattr(grid, "row_trims", None) or {}).items()
                  if k in base}
    outs = tuple(getattr(grid, "outputs", None) or ())
    C = getattr(grid, "C", None)
    if not outs or C is None:
        return base, {}, base_trims
    C = np.asarray(C, float)
    C = C.reshape((-1,) + C.shape[-2:])[0]
    if C.shape != (len(outs), n):
        return base, {}, base_trims
    sc = getattr(grid, "scaling", None)
    ys = getattr(sc, "y", None) if sc is not None and not isinstance(sc, dict) else None
    ys = np.asarray(ys, float).reshape(-1) if ys is not None and np.size(ys) == len(outs) else None
    # the outputs at the trims, when the grid has them (an output with an offset, such as
    # F_L = k_e (x_p - x_e) + c_e v_p, is not C x0)
    y0 = getattr(grid, "y0", None)
    y0 = np.asarray(y0, float) if y0 is not None and np.shape(y0)[-1:] == (len(outs),) else None
    rows, scales, trims = base, {}, base_trims
    for k, o in enumerate(outs):
        if o in states or o == "p_L":
            continue
        rows[o] = C[k].copy()
        if ys is not None and ys[k] > 0:
            scales[o] = float(ys[k])
        if y0 is not None:
            trims[o] = y0[..., k]
    return rows, scales, trims


def _grid_data(grid) -> _GridData:
    if isinstance(grid, _GridData):
        return grid
    A = np.asarray(grid.A, float)
    if A.ndim != 4:
        raise ValueError(f"grid.A of shape {A.shape}: expected (n_x, n_p, n, n)")
    n = A.shape[-1]
    B = np.asarray(grid.B, float)[..., :1]
    states = tuple(getattr(grid, "states", None) or getattr(grid, "state_names", None) or
                   ("x_p", "v_p", "p_A", "p_B", "x_v", "v_v"))
    sc = grid.scaling
    scales = np.asarray(getattr(sc, "x", None) if not isinstance(sc, dict) else sc.get("states"), float)
    ops = getattr(grid, "ops", None)
    x0 = np.asarray(ops.x if ops is not None else grid.x0, float)
    u0 = np.asarray(ops.u[..., 0] if ops is not None else np.zeros(A.shape[:2]), float)
    coords = tuple(getattr(grid, "coords", None) or (grid.positions, grid.load_pressures))
    axis_names = tuple(getattr(grid, "axis_names", ("x_p", "p_L")))
    alpha = float(-A[0, 0, 1, 3] / A[0, 0, 1, 2]) if n >= 4 else 1.0
    met = getattr(grid, "metrics", {}) or {}
    wh = np.asarray(met.get("omega_h", np.full(A.shape[:2], np.nan)), float)
    rows, row_scales, row_trims = _output_rows(grid, states, n)
    return _GridData(A, B, scales.reshape(n), x0, u0, states, coords, axis_names, alpha, wh, rows, row_scales,
                     row_trims)


def _point(g: _GridData, i, j) -> LinearPoint:
    return LinearPoint(A=g.A[i, j], B=g.B[i, j], states=g.states, scales=g.scales, x0=g.x0[i, j],
                       u0=float(g.u0[i, j]), alpha=g.alpha, omega_h=float(g.omega_h[i, j]), rows=g.rows,
                       row_scales=g.row_scales)


def _for_loop(g: _GridData, specs) -> _GridData:
    """The grid as the loop of ``specs`` sees it: without states nothing else depends on.

    A velocity or pressure loop leaves the position x_p free: its column of A is zero
    (no spring on the load) and it is not the controlled signal, so u_v -> controlled
    signal has no pole there. Keeping it would put an uncontrollable-by-the-loop pole at
    s = 0 into the loop analysis (the Nyquist count and the closed-loop eigenvalues
    would see a marginal integrator that the loop does not contain) and into state
    feedback (which would then regulate the position). A position loop, or a load with
    a spring (the force loop on an environment stiffness), keeps every state.
    """
    if specs.loop == "position":
        return g
    import dataclasses
    n = g.A.shape[-1]
    T = g.scales
    As = np.abs(g.A * T[None, :] / T[:, None])                       # scaled |A|, leading grid axes
    tol = 1e-9 * np.max(As, axis=(-2, -1), keepdims=True)
    col = np.all(np.abs(As) <= tol, axis=-2)                          # (n1, n2, n): column ~ 0 everywhere
    free = np.all(col, axis=(0, 1))
    ctl_row = np.abs(_meas_rows(g, (specs.controlled,))[0]) * T
    keep = ~free | (ctl_row > 1e-12 * np.max(ctl_row))
    if all(s_ in g.states for s_ in ("x_p", "v_p", "p_A")) and not free[g.states.index("x_p")]:
        # a force loop on a stiff environment sees micrometres: scale x_p by the travel whose
        # spring force equals the full hydraulic force (k_e dx_p = A_A p_s, from the force
        # balance row), so that the scaled model is balanced (pole placement and LQ weights
        # see the spring mode as well controllable as the pressures)
        ixp, iv, ipa = (g.states.index(s_) for s_ in ("x_p", "v_p", "p_A"))
        k = np.max(np.abs(g.A[..., iv, ixp]))
        f = np.max(np.abs(g.A[..., iv, ipa])) * g.scales[ipa]
        if k > 0 and f > 0:
            sc = g.scales.copy()
            sc[ixp] = min(sc[ixp], f / k)
            g = dataclasses.replace(g, scales=sc)
    if np.all(keep):
        return g
    ix = np.nonzero(keep)[0]
    return dataclasses.replace(g, A=g.A[..., ix[:, None], ix], B=g.B[..., ix, :], scales=g.scales[ix],
                               x0=g.x0[..., ix], states=tuple(g.states[k] for k in ix),
                               rows={k: v[ix] for k, v in g.rows.items()})


def _loop_measured(g: _GridData, measured):
    """The measured signals the loop model has (a signal of a dropped state is left out)."""
    out = []
    for m in measured:
        if m in g.states or m in g.rows or (m == "p_L" and "p_A" in g.states and "p_B" in g.states):
            out.append(m)
    return tuple(out)


def _trims(g: _GridData, signals):
    """The signals at the trim of every point (n1, n2, m) [SI]: C x0, or the grid's own
    output values where it has them (:attr:`_GridData.row_trims`)."""
    y = np.einsum("mi,abi->abm", _meas_rows(g, signals), g.x0)
    for k, s_ in enumerate(signals):
        if s_ in g.row_trims:
            y[..., k] = np.broadcast_to(g.row_trims[s_], y.shape[:-1])
    return y


def _meas_rows(g: _GridData, measured):
    pt = LinearPoint(A=g.A[0, 0], B=g.B[0, 0], states=g.states, scales=g.scales, alpha=g.alpha, rows=g.rows)
    return pt.measurement(measured)                              # SI rows (m, n)
