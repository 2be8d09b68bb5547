"""Design over the operating grid, gain schedules, and their check between grid points.

:func:`design_grid` designs at every point of a LinearGrid-like object in a
few batched numpy passes (modal frequency responses, the batched PID tuner,
``control.lqr`` per point on scaled states, batched margins and closed-loop
eigenvalues, continuous and sampled). :func:`schedule` turns one method's
local designs into a gain-scheduled :class:`DiscreteController` over
(x_p, p_L), interpolated multilinearly with nearest-value hold outside.
:func:`check_between_points` analyses that scheduled controller on plants of
a refined grid, which shows whether interpolating between the designs is safe.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field

import numpy as np

from .. import analysis as an
from ..controller import DiscreteController, grid_weights, with_computation_delay
from . import pid as _pid
from . import statefeedback as _sf
from .models import LinearPoint
from . import smoothing as _sm
from .specs import DesignSpecs, margin_failures, shown

METHODS = ("pid", "pi", "p", "lqi", "lqr", "state_feedback")
#: Frequencies of the batched analysis: log base grid + dense points per lightly damped pair.
N_BASE, N_RES = 120, 24
MAX_RESONANCES = 12


# ---------------------------------------------------------------------------
# grid access
# ---------------------------------------------------------------------------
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


# ---------------------------------------------------------------------------
# batched responses
# ---------------------------------------------------------------------------
def _omega_grid(poles, dt=None):
    """Per-point frequency grids (n_pts, N_BASE + 2 N_RES), see :func:`analysis.frequency_grid`."""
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
        cl = wn[:, None] * np.exp(np.linspace(-4, 4, N_RES)[None, :] * np.maximum(z, 1e-4)[:, None])
        res.append(np.where(ok[:, None], cl, base[:, :N_RES]))
    return np.sort(np.concatenate([base] + res, axis=-1), axis=-1)


def _modal(A, B):
    """Eigenvalues and modal factors (V, V^-1 B) of a batch of (A, B)."""
    lam, V = np.linalg.eig(A)
    VB = np.linalg.solve(V, B.astype(complex))[..., 0]
    return lam, V, VB


def _modal_response(lam, V, VB, s):
    """State response ``(sI - A)^-1 B`` at s (n_pts, n_w): shape (n_pts, n_w, n)."""
    return np.einsum("pik,pwk->pwi", V, VB[:, None, :] / (s[..., None] - lam[:, None, :]))


# ---------------------------------------------------------------------------
# results
# ---------------------------------------------------------------------------
@dataclass
class MethodGrid:
    """One method's designs at every grid point.

    Attributes
    ----------
    gains : dict of str to ndarray (n1, n2)
        SI gains.
    A, B, C, D : ndarray
        Continuous controllers, leading axes (n1, n2); inputs ``inputs``.
    Ad, Bd, Cd, Dd : ndarray
        The sampled controllers.
    u_offset : ndarray (n1, n2)
        ``u0 - Dd w0``: the command offset of the sampled controller in the deviation form
        ``z[k+1] = Ad z + Bd (w - w0)``, ``u = u0 + Cd z + Dd (w - w0)`` [-].
    w0 : ndarray (n1, n2, nw)
        The inputs at the trim (r = x_p0, measured signals) [SI].
    Bd_one : ndarray (n1, n2, nz)
        ``-Bd w0``: the state-equation offset (zero for PI with static pressure feedback; an
        observer or a derivative on the measurement has one). A local controller started
        at z0 = 0 needs it as the column of the constant input "one"
        (:meth:`MethodGrid.local_controller`).
    margins, margins_discrete : dict of ndarray (n1, n2)
        ``pm, gm, gm_up, gm_low, ms, dm, wc, wpc, wc_low, bw, dmargin, stable`` (frequencies in
        rad/s; ``pm``, ``gm`` signed, python-control's convention, see :mod:`servo_design.margins`).
        The sampled loop is ``-K_y(z) G_y(z)`` with the ZOH-sampled plant.
    crossings, crossings_discrete : list of list of list of margins.Crossing
        Every gain and phase crossover per point ``[i][j]``, continuous and sampled loop.
    failed : dict of (i, j) to list of str
    gain_jumps : dict of str to float
        Per gain (tuning knobs such as ``b`` or ``R_scale`` left out, :data:`TUNING_KNOBS`) the
        largest change between neighbouring grid points relative to that gain's largest
        |value| on the grid (:func:`smoothing.gain_jumps`) [-].
    """

    method: str
    inputs: tuple
    gains: dict
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    Ad: np.ndarray
    Bd: np.ndarray
    Cd: np.ndarray
    Dd: np.ndarray
    u_offset: np.ndarray
    margins: dict
    margins_discrete: dict
    failed: dict
    info: dict = field(default_factory=dict)
    w0: np.ndarray = None
    Bd_one: np.ndarray = None
    crossings: list = None
    crossings_discrete: list = None
    gain_jumps: dict = field(default_factory=dict)

    @property
    def meets_specs(self) -> np.ndarray:
        shape = self.u_offset.shape
        ok = np.ones(shape, bool)
        for ij in self.failed:
            ok[ij] = False
        return ok

    def anti_windup(self, sample_time) -> np.ndarray | None:
        """Back-calculation gains on the integrator state (None without one)."""
        if self.info.get("anti_windup") is not None:       # a given law's own (design.given)
            return np.asarray(self.info["anti_windup"], float)
        if self.method not in ("pi", "pid", "lqi", "state_feedback") or not self.Ad.shape[-1]:
            return None
        aw = np.zeros(self.Ad.shape[-1])
        # on the integrator: the first state of a PID, the last of the design's own states
        # (the computation-delay states follow them, :func:`with_computation_delay`)
        own = self.Ad.shape[-1] - int(self.info.get("computation_delay", 0))
        aw[0 if self.method in ("pi", "pid") else own - 1] = min(1.0, sample_time * 10.0)
        return aw

    def neighbour_gains(self, i, j) -> list[dict]:
        """The gains of the grid neighbours of point (i, j), as :func:`design_point` takes them."""
        n1, n2 = self.u_offset.shape
        return [{k: float(v[a, b]) for k, v in self.gains.items()}
                for a, b in ((i - 1, j), (i + 1, j), (i, j - 1), (i, j + 1)) if 0 <= a < n1 and 0 <= b < n2]

    def one_columns(self):
        """(Bd, Dd) with the trim offsets appended as the column of the constant input "one"."""
        b1 = self.Bd_one if self.Bd_one is not None else np.zeros(self.Bd.shape[:-1])
        Bd = np.concatenate([self.Bd, b1[..., None]], axis=-1)
        Dd = np.concatenate([self.Dd, np.asarray(self.u_offset, float)[..., None, None]
                             * np.ones(self.Dd.shape[:-2] + (1, 1))], axis=-1)
        return Bd, Dd

    def local_controller(self, i, j, sample_time, u_limit=1.0) -> DiscreteController:
        """The sampled local controller of point (i, j), exact from z0 = 0 at its trim.

        Its offsets enter through the constant input "one" (the state-equation offset of
        an observer or derivative filter included), unlike ``u_offset`` alone.
        """
        Bd, Dd = self.one_columns()
        return DiscreteController(name=f"{self.method}-local", sample_time=sample_time,
                                  inputs=tuple(self.inputs) + ("one",), Ad=self.Ad[i, j], Bd=Bd[i, j],
                                  Cd=self.Cd[i, j], Dd=Dd[i, j], u_limit=u_limit, u_offset=0.0,
                                  Aw=self.anti_windup(sample_time), info={"method": self.method, "point": (i, j)})


@dataclass
class GridDesign:
    """Designs of several methods over a grid, with their spec check."""

    specs: DesignSpecs
    coords: tuple
    axis_names: tuple
    methods: dict
    grid: object = None

    def __getitem__(self, method) -> MethodGrid:
        if method not in self.methods:
            raise ValueError(f"method = {method!r}: expected one of {', '.join(self.methods)}")
        return self.methods[method]

    def controller_ss(self, method: str, i: int, j: int) -> "ct.StateSpace":
        """The sampled controller of ``method`` at grid point (i, j) as a python-control ``StateSpace``.

        Deviation form: inputs ``w - w0`` named as :attr:`MethodGrid.inputs` (``r``, then the
        measured signals, SI), output ``u_v - u0`` [-], sample time ``specs.sample_time``:
        ``z[k+1] = Ad z + Bd (w - w0)``, ``u_v = u0 + Cd z + Dd (w - w0)``. With ``G`` the plant
        from ``u_v`` to the measured signals (ZOH-discretized), ``-K[:, 1:] * G`` is the loop
        broken at the valve input, for ``ct.margin`` and ``ct.stability_margins``.
        """
        import control as ct
        mg = self[method]
        n1, n2 = mg.Ad.shape[:2]
        if not (-n1 <= i < n1 and -n2 <= j < n2):
            raise ValueError(f"grid index ({i}, {j}): expected within shape {(n1, n2)}")
        nz = mg.Ad.shape[-1]
        sys = ct.ss(mg.Ad[i, j], mg.Bd[i, j], mg.Cd[i, j], mg.Dd[i, j], self.specs.sample_time,
                    inputs=list(mg.inputs), outputs=["u_v"], states=[f"z{k}" for k in range(nz)],
                    name=f"{method}_{i % n1}_{j % n2}")
        from ..linearization import signal_unit
        sys.signal_units = {s: signal_unit(s) for s in list(mg.inputs) + ["u_v"]}
        return sys

    def report(self, method=None) -> list[str]:
        """Every spec failure, one line per point and spec, plus the worst case per method."""
        lines = []
        for name, mg in self.methods.items():
            if method is not None and name != method:
                continue
            for (i, j), fails in sorted(mg.failed.items()):
                where = f"{self.axis_names[0]}={self.coords[0][i]:.4g}, {self.axis_names[1]}={self.coords[1][j]:.4g}"
                lines += [f"{name} at {where}: {f}" for f in fails]
            w = self.worst_case(name)
            lines.append(f"{name}: {int(np.sum(~mg.meets_specs))} of {mg.meets_specs.size} points fail; worst "
                         f"PM {w['pm']:.1f} deg, GM {w['gm']:.2f} dB, Ms {w['ms']:.2f}")
        return lines

    def worst_case(self, method) -> dict:
        """Worst margins over the grid (continuous loop; smallest |PM|, |GM_dB|, signed) and where."""
        m = self[method].margins
        pm, gm = m["pm"], m["gm"]
        i_pm, i_gm, i_ms = (np.unravel_index(np.nanargmin(v), v.shape) for v in (np.abs(pm), np.abs(gm), -m["ms"]))
        return {"pm": float(m["pm"][i_pm]), "pm_at": i_pm, "gm": float(gm[i_gm]), "gm_at": i_gm,
                "ms": float(m["ms"][i_ms]), "ms_at": i_ms}

    # --- export -----------------------------------------------------------------
    def gains_table(self, method) -> list[dict]:
        mg = self[method]
        rows = []
        for i, a in enumerate(self.coords[0]):
            for j, b in enumerate(self.coords[1]):
                r = {self.axis_names[0]: float(a), self.axis_names[1]: float(b)}
                r.update({k: float(v[i, j]) for k, v in mg.gains.items()})
                r.update({f"{k}": float(v[i, j]) for k, v in mg.margins.items()})
                r["meets_specs"] = bool(mg.meets_specs[i, j])
                rows.append(r)
        return rows

    def to_csv(self, path, method) -> None:
        """Gains and margins of every point, one row each (CSV)."""
        import csv
        rows = self.gains_table(method)
        with open(path, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(rows[0]))
            w.writeheader()
            w.writerows(rows)

    def to_json(self, path, method=None) -> None:
        """Gains, margins, failures and the grid (JSON)."""
        out = {"axes": {n: np.asarray(c).tolist() for n, c in zip(self.axis_names, self.coords)},
               "specs": {k: v for k, v in vars(self.specs).items()}, "methods": {}}
        for name, mg in self.methods.items():
            if method is not None and name != method:
                continue
            out["methods"][name] = {
                "inputs": list(mg.inputs), "gains": {k: v.tolist() for k, v in mg.gains.items()},
                "margins": {k: np.where(np.isfinite(v), v, np.nan).tolist() if v.dtype != bool else v.tolist()
                            for k, v in mg.margins.items()},
                "failed": {f"{i},{j}": v for (i, j), v in mg.failed.items()},
                "sample_time": self.specs.sample_time}
        with open(path, "w") as f:
            json.dump(out, f, indent=1, default=lambda o: None if o is None else str(o))

    def to_mat(self, path) -> None:
        """All methods' continuous and sampled controller arrays and the grid (MATLAB .mat)."""
        from scipy.io import savemat
        d = {"axis_names": np.array(self.axis_names, dtype=object), "sample_time": self.specs.sample_time}
        for n, c in zip(("grid_1", "grid_2"), self.coords):
            d[n] = np.asarray(c)
        for name, mg in self.methods.items():
            for k in ("A", "B", "C", "D", "Ad", "Bd", "Cd", "Dd", "u_offset"):
                d[f"{name}_{k}"] = getattr(mg, k)
            d[f"{name}_inputs"] = np.array(mg.inputs, dtype=object)
            for k, v in mg.gains.items():
                d[f"{name}_gain_{k}"] = v
        savemat(path, d)


# ---------------------------------------------------------------------------
# batched loop analysis
# ---------------------------------------------------------------------------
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


def _check_candidate(g: _GridData, mats, mats_d, meas, specs, idx, step_horizon=None, fast=None,
                     settling_limit=None, settling_band=0.02):
    """Exact check of one candidate design at the points ``idx``: (ok, okbw, full, pm, overshoot).

    ``ok``: stable with |PM|, |GM_dB| and Ms met (no tolerance), continuous and sampled;
    ``okbw``: also the bandwidth (+10 %); ``full``: also, with ``step_horizon`` [s], the
    step overshoot (within STEP_OVERSHOOT_SHARE of the spec) and settling time (the spec, or
    ``settling_limit`` [s] per point without one) into ``settling_band`` of the step (the verdict's
    2 %, or less to leave room for the nonlinear plant). ``fast`` [s]: the span sampled densely.
    """
    sub = _subgrid(g, idx)
    k = idx.size
    # an explicit leading size: a P controller's state matrices are empty, where -1 cannot be inferred
    pick = lambda M_: M_.reshape((M_.shape[0] * M_.shape[1],) + M_.shape[2:])[idx][:, None]  # noqa: E731
    ictl = meas.index(specs.controlled)
    ok = np.ones(k, bool)
    full = np.ones(k, bool)
    pm = np.full(k, np.inf)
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
    full &= ok
    okbw = full.copy()
    ov = np.full(k, np.nan)
    if step_horizon is not None and np.any(okbw):
        fig = _step_batch(sub, *(M_.reshape((M_.shape[0] * M_.shape[1],) + M_.shape[2:])[idx] for M_ in mats), meas,
                          np.broadcast_to(step_horizon, (k,)), None if fast is None else np.broadcast_to(fast, (k,)),
                          controlled=specs.controlled, band=settling_band)
        ov = fig["overshoot"]
        if specs.overshoot is not None:
            full &= ov <= STEP_OVERSHOOT_SHARE * specs.overshoot
        ts_max = specs.settling_time if specs.settling_time is not None else settling_limit
        if ts_max is not None:
            full &= fig["settling_time"] <= np.broadcast_to(ts_max, (k,))
    return ok, okbw, full, pm, ov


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
        ok, okbw, full, pm, ov = evaluate(k, idx)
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
    t = _sm.tiers(*(np.stack([m_[q] for m_ in masks]) for q in range(3)))
    fb = _sm.fallback_score(t, np.stack([m_[4] for m_ in masks]), np.stack([m_[3] for m_ in masks]))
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


# ---------------------------------------------------------------------------
# per-method designs
# ---------------------------------------------------------------------------
#: Corner of the dynamic pressure feedback high-pass as a fraction of omega_h: low enough
#: to pass the resonance with little phase shift, high enough to leave the static
#: stiffness alone (Merritt, Hydraulic Control Systems, 1967, sec. 9.6).
HP_RATIO = 0.5


def PF_SPECS(specs):
    """Inner pressure-loop admission: its own loop at the valve keeps the phase-margin spec
    (that crossover, near omega_h, stays one of the whole loop's), GM 3 dB below the spec
    and Ms 25 % above it (the outer position loop adds to both at lower frequency)."""
    import dataclasses
    return dataclasses.replace(specs, phase_margin=specs.phase_margin + 1.0,
                               gain_margin=max(specs.gain_margin - 3.0, 0.0),
                               sensitivity_peak=specs.sensitivity_peak / 0.8)


#: Share of the overshoot spec the linear step may use when the setpoint weight is chosen
#: (the rest is left for the nonlinear plant: friction, valve flow nonlinearity).
STEP_OVERSHOOT_SHARE = 0.8
#: Integral-corner caps w_c / w_i tried by the grid PI/PID tuner (besides none).
INTEGRAL_CAPS = (3.0, 6.0, 12.0, 25.0, 50.0, 100.0)
#: Weaker caps tried besides, for position loops only (see SETTLING_BAND_SHARE); a force or
#: velocity loop must track ramps and keeps the caps above.
POSITION_INTEGRAL_CAPS = (200.0, 400.0)
#: Share of the 2 % settling band the linear step of a PI/PID position loop may use: its slow
#: integral tail must settle into 1 % of the step within the settling spec. The rest is left
#: for Coulomb and Stribeck friction, which the linear model lacks: break-away delays the rise,
#: so the error-form integral (b = 1, the only schedulable form) charges more than in the linear
#: loop; the piston then stops beyond the target, held there by that charge (u = Kp e + z1 = 0),
#: and creeps back at the integral's pace, w_i = Ki / Kp, seconds for the weak integrals that keep
#: a type-2 loop's linear overshoot within the spec. The creep is outside the 2 % band unless the
#: linear tail leaves it room (the industrial example: 1.5-2.5 % with the tail at 1.6-2.9 %).
SETTLING_BAND_SHARE = 0.5


def _pressure_signals(measured):
    """Pressure signals a PID can feed back: p_L, or p_A with p_B (empty if not measured)."""
    if "p_L" in measured:
        return ("p_L",)
    if "p_A" in measured and "p_B" in measured:
        return ("p_A", "p_B")
    return ()


def hp_corner(omega_h, lam) -> np.ndarray:
    """Default corner [rad/s] of the pressure-feedback high-pass per point (N,): HP_RATIO omega_h,
    or HP_RATIO times the fastest plant pole ``lam`` (N, n) where omega_h is not defined."""
    wh = np.asarray(omega_h, float).reshape(-1)
    return np.where(np.isfinite(wh), HP_RATIO * wh, HP_RATIO * np.max(np.abs(lam), axis=-1))


def pressure_row(psig, alpha) -> np.ndarray:
    """Weights giving p_L from the pressure inputs ``psig``: p_L itself, or p_A - alpha p_B."""
    return np.array([1.0]) if tuple(psig) == ("p_L",) else np.array([1.0, -alpha])


def pressure_feedback_mats(A, B, C, D, k, w_hp, row):
    """PID matrices (N, ...) with the dynamic pressure feedback ``u -= k s/(s + w_hp) p_L`` appended.

    The high-pass state z' = w_hp (p_L - z) and u -= k (p_L - z), with p_L = ``row`` times the
    pressure inputs (appended after the PID's inputs); ``k``, ``w_hp`` (N,) [1/Pa], [rad/s].
    """
    N, nz0 = A.shape[0], A.shape[-1]
    k, w_hp = np.broadcast_to(np.asarray(k, float), (N,)), np.broadcast_to(np.asarray(w_hp, float), (N,))
    A2 = np.zeros((N, nz0 + 1, nz0 + 1))
    A2[:, :nz0, :nz0] = A
    A2[:, nz0, nz0] = -w_hp
    B2 = np.zeros((N, nz0 + 1, B.shape[-1] + row.size))
    B2[:, :nz0, :B.shape[-1]] = B
    B2[:, nz0, B.shape[-1]:] = w_hp[:, None] * row[None, :]
    C2 = np.concatenate([C, k[:, None, None]], axis=-1)
    D2 = np.concatenate([D, -k[:, None, None] * row[None, None, :]], axis=-1)
    return A2, B2, C2, D2


def _pid_grid(g: _GridData, specs, kind, discretization, pressure_feedback="auto", setpoint_weight="auto",
              derivative_weight=0.0, neighbours=None):
    n1, n2, n, _ = g.A.shape
    N = n1 * n2
    T = np.diag(g.scales)
    As = (np.linalg.inv(T) @ g.A @ T).reshape(N, n, n)
    Bs = (g.B / g.scales[:, None]).reshape(N, n, 1)
    c = _meas_rows(g, (specs.controlled,)) @ T
    # dynamic pressure feedback damps the hydraulic resonance of a position, velocity or
    # load-cell force loop (a loop on p_L controls that pressure itself)
    psig = (_pressure_signals(specs.measured)
            if pressure_feedback is not None and specs.controlled != "p_L" else ())
    k_pl = np.zeros(N)
    lam0, V0, VB0 = _modal(As, Bs)
    omega = _omega_grid(lam0)
    # tuned on the sampled loop (Tustin controller at the warped frequency, zero-order hold)
    # and checked on the continuous one too
    dt = specs.sample_time
    # the hold and the computation delay (whole samples), as the sampled law runs
    hold = an.zoh_response(omega, dt) * np.exp(-1j * omega * dt * specs.computation_delay)
    s_d = 1j * (2.0 / dt) * np.tan(np.minimum(omega, 0.999 * np.pi / dt) * dt / 2)
    P_c = np.einsum("i,pwi->pw", c[0], _modal_response(lam0, V0, VB0, 1j * omega))
    P = P_c * hold
    L_extra = L_c = None
    w_hp = None
    if psig:
        # dynamic pressure feedback u -= k s/(s + w_hp) p_L, corner at HP_RATIO omega_h
        c_pl = _meas_rows(g, ("p_L",)) @ T
        p_s = g.scales[g.states.index("p_A")]
        w_hp = hp_corner(g.omega_h, lam0)
        k_pl = (_pid.pressure_feedback_batch(As, Bs, c_pl, p_s, omega=omega, specs=PF_SPECS(specs), w_hp=w_hp,
                                             delay=(0.5 + specs.computation_delay) * dt)
                if pressure_feedback == "auto" else np.full(N, float(pressure_feedback)))
        P_pl = np.einsum("i,pwi->pw", c_pl[0], _modal_response(lam0, V0, VB0, 1j * omega))
    P_c0, P0 = P_c, P
    k_cur = k_pl

    def close_pressure_loop(k):
        """Outer plants with the pressure loop of gains ``k`` closed, and the loops themselves."""
        nonlocal P, P_c, L_c, L_extra, k_cur
        k_cur = k
        L_c = k[:, None] * (1j * omega) / (1j * omega + w_hp[:, None]) * P_pl
        L_extra = k[:, None] * s_d / (s_d + w_hp[:, None]) * P_pl * hold
        P_c, P = P_c0 / (1.0 + L_c), P0 / (1.0 + L_extra)
    if psig:
        close_pressure_loop(k_pl)
    meas = (specs.controlled,) + psig
    cw = float(derivative_weight)
    nz_kind = {"p": 0, "pi": 1, "pid": 2}[kind]
    import dataclasses
    # aim 1 deg above the target: the analysis grid is denser than the tuner's
    tspecs = dataclasses.replace(specs, phase_margin=min(specs.phase_margin + 1.0, 90.0))

    def loop_mats(r):
        gains = {k: np.asarray(r[k], float) for k in ("Kp", "Ki", "Kd", "Tf")}
        mats = [_pad_pid(_pid.pid_matrices(*(gains[k][q] for k in ("Kp", "Ki", "Kd", "Tf")), kind, b=0.0, c=cw),
                         nz_kind) for q in range(N)]
        A, B, C, D = (np.array([M[k] for M in mats]) for k in range(4))        # (N, ...)
        if psig:
            A, B, C, D = pressure_feedback_mats(A, B, C, D, k_cur, w_hp, pressure_row(psig, g.alpha))
        return gains, (A, B, C, D)

    def tune(beta, target, idx):
        sub = lambda M_: None if M_ is None else np.broadcast_to(M_, P.shape)[idx]  # noqa: E731
        ts = dataclasses.replace(specs, phase_margin=min(target, 90.0))
        return _pid.tune_bisect(omega[idx], P[idx], ts, kind, plant_poles=lam0[idx], L_extra=sub(L_extra),
                                w_filter_max=0.3 * np.pi / specs.sample_time, beta=beta, s_ctrl=sub(s_d),
                                cont=(P_c[idx], sub(L_c)), clamp=specs.loop != "position")

    def candidate(beta, full=True):
        everywhere = np.arange(N)
        r = tune(beta, tspecs.phase_margin, everywhere)
        gains, (A, B, C, D) = loop_mats(r)
        # the tuner screens on its grid; the exact (refined) margins decide. Where they fall
        # short of the spec plus DESIGN_MARGIN_DEG, aim higher by the shortfall and retune
        target = np.full(N, tspecs.phase_margin)
        for _ in range(RETUNE_ROUNDS):
            short = _pid_margin_shortfall(g, (A, B, C, D), meas, specs, kind)
            if not np.any(short > 0) or np.all(target[short > 0] >= 90.0):
                break
            idx = np.nonzero(short > 0)[0]
            target[idx] += short[idx]
            for t_ in np.unique(target[idx]):
                at = idx[target[idx] == t_]
                r2 = tune(beta, t_, at)
                for k_, v_ in r2.items():
                    if k_ in r and np.ndim(r[k_]):
                        r[k_] = np.asarray(r[k_]).copy()
                        r[k_][at] = v_
            gains, (A, B, C, D) = loop_mats(r)
        if not full:
            return _pid_margin_shortfall(g, (A, B, C, D), meas, specs, kind)
        Kp = gains["Kp"]
        wc = np.asarray(r["wc"], float)
        if setpoint_weight == "auto":
            # setpoint weight of the proportional path from the closed-loop steps (linear in b)
            horizon = np.maximum(12.0 / np.maximum(wc, 1e-6), 3.0 * (specs.settling_time or 0.0))
            t = np.linspace(0.0, 1.0, 600)[None, :] * horizon[:, None]
            Cm = _meas_rows(g, meas) @ T
            Dy = D[:, :, 1:]
            nk = A.shape[-1]
            top = np.concatenate([As + Bs @ Dy @ Cm[None], Bs @ C], axis=-1)
            bot = np.concatenate([B[:, :, 1:] @ Cm[None], A], axis=-1)
            Acl = np.concatenate([top, bot], axis=-2) if nk else top
            Bref = np.zeros((N, n + nk, 2))
            Bref[:, :n, 0] = (Bs[..., 0] * D[:, 0, :1])
            Bref[:, n:, 0] = B[:, :, 0]
            Bref[:, :n, 1] = Bs[..., 0] * Kp[:, None]
            Ccl = np.concatenate([c, np.zeros((1, nk))], axis=-1)
            with np.errstate(all="ignore"):
                y = an.step_batch(Acl, Bref, Ccl, t)
            bw, _ = _pid.setpoint_weight(t, y[..., 0], y[..., 1], STEP_OVERSHOOT_SHARE * specs.overshoot)
            bw = np.where(np.isfinite(bw), bw, 1.0)
        else:
            bw = np.full(N, float(setpoint_weight))
        D = D.copy()
        D[:, 0, 0] += bw * Kp
        shp = lambda M_: M_.reshape((n1, n2) + M_.shape[1:])  # noqa: E731
        M4 = tuple(shp(M_) for M_ in (A, B, C, D))
        fast = np.maximum(12.0 / np.maximum(wc, 1e-6), 3.0 * (specs.settling_time or 0.0))
        # long enough for the integral corner (5 time constants w_c / beta ... of 1 / w_i)
        wi = np.where(gains["Ki"] > 0, gains["Ki"] / np.maximum(np.abs(gains["Kp"]), 1e-300), np.inf)
        slow = np.where(np.isfinite(wi), 5.0 / np.maximum(wi, 1e-9), 0.0)
        return {"r": r, "gains": gains, "mats": M4, "mats_d": _pid.discretize(*M4, dt, "tustin"), "b": bw,
                "fast": fast, "horizon": np.minimum(np.maximum(fast, slow), 1e3),
                "ts_limit": 10.0 / np.maximum(wc, 1e-6)}

    # integral corner caps tried in this order: none (the target phase margin exactly), then
    # wc/3 ... wc/50; per point the first meeting margins, bandwidth and the step specs
    # (the strongest integral action that does), checked exactly, continuous and sampled
    if psig and pressure_feedback == "auto":
        # the pressure-feedback gain is admitted on the tuner's grid, which can step over a
        # narrow line resonance where it lifts |L| above 1; where the exact margins of the tuned
        # loop fall short, back the gain off (per point the least shortfall wins)
        best_k, best = k_pl.copy(), candidate(None, full=False)
        for r_ in range(1, PF_BACKOFF_ROUNDS + 1):
            if not np.any(best > 0):
                break
            k_try = np.where(best > 0, k_pl * PF_BACKOFF ** r_, best_k)
            close_pressure_loop(k_try)
            short = candidate(None, full=False)
            better = short < best
            best_k, best = np.where(better, k_try, best_k), np.where(better, short, best)
        k_pl = best_k
        close_pressure_loop(k_pl)
    position_i = kind != "p" and specs.loop == "position"
    betas = (None,) + (INTEGRAL_CAPS if kind != "p" else ()) + (POSITION_INTEGRAL_CAPS if position_i else ())
    band = 0.02 * (SETTLING_BAND_SHARE if position_i else 1.0)
    cands = {}

    def evaluate(k, idx):
        if k not in cands:
            cands[k] = candidate(betas[k])
        cd = cands[k]
        return _check_candidate(g, cd["mats"], cd["mats_d"], meas, specs, idx, cd["horizon"][idx],
                                fast=cd["fast"][idx], settling_limit=cd["ts_limit"][idx], settling_band=band)
    def gains_of(k):
        if k not in cands:
            cands[k] = candidate(betas[k])
        return {g_: np.asarray(cands[k]["gains"][g_], float).reshape(N) for g_ in ("Kp", "Ki", "Kd", "Tf")}
    pick = _choose(len(betas), evaluate, (n1, n2), gains_of, neighbours)
    for k in set(pick.tolist()):
        if k not in cands:
            cands[k] = candidate(betas[k])
    ks = sorted(cands)
    pos = np.searchsorted(ks, pick)

    def sel(arrs):
        st = np.stack([np.asarray(a_).reshape((N,) + np.shape(a_)[2:]) if np.shape(a_)[:2] == (n1, n2)
                       else np.asarray(a_) for a_ in arrs])
        return np.take_along_axis(st, pos.reshape((1, N) + (1,) * (st.ndim - 2)), 0)[0]
    gains = {k: sel([cands[q]["gains"][k] for q in ks]).reshape(n1, n2) for k in ("Kp", "Ki", "Kd", "Tf")}
    A, B, C, D = (sel([cands[q]["mats"][m_] for q in ks]).reshape((n1, n2) + cands[ks[0]]["mats"][m_].shape[2:])
                  for m_ in range(4))
    bw = sel([cands[q]["b"] for q in ks])
    wc = sel([np.asarray(cands[q]["r"]["wc"], float) for q in ks])
    gains["b"] = bw.reshape(n1, n2)
    gains["c"] = np.full((n1, n2), cw)
    caps = np.array([np.inf if bt is None else bt for bt in betas])
    gains["integral_cap"] = caps[pick].reshape(n1, n2)
    if psig:
        gains["K_pL"] = k_pl.reshape(n1, n2)
        gains["w_hp"] = w_hp.reshape(n1, n2)
    return meas, gains, (A, B, C, D), g.u0.copy(), {"design_crossover": wc.reshape(n1, n2)}


#: Design margin [deg] the PID tuner keeps above the phase-margin spec on the exact
#: (refined) margins; the verdict itself is strict (no tolerance).
DESIGN_MARGIN_DEG = 0.5
#: Rounds of retuning where the exact margins fall short of the spec plus that margin.
RETUNE_ROUNDS = 3
#: Pressure-feedback back-off where the tuned loop's exact margins stay short: factor per
#: round and number of rounds.
PF_BACKOFF, PF_BACKOFF_ROUNDS = 0.75, 3
#: Shortfall [deg] counted for an unstable tuned loop (retuned that much higher).
UNSTABLE_SHORTFALL_DEG = 10.0


def _pid_margin_shortfall(g: _GridData, mats, meas, specs, kind) -> np.ndarray:
    """Per point, how far [deg] the exact |PM| (continuous and Tustin-sampled) falls short of
    ``specs.phase_margin + DESIGN_MARGIN_DEG`` (0 where met); 2 deg more where |GM_dB| or Ms
    fails (a lower crossover helps both); UNSTABLE_SHORTFALL_DEG for an unstable closed loop."""
    n1, n2 = g.A.shape[:2]
    shp = lambda M_: M_.reshape((n1, n2) + M_.shape[1:])  # noqa: E731
    A, B, C, D = (shp(M_) for M_ in mats)
    need = np.zeros((n1, n2))
    for mm in (_analyze_batch(g, A, B, C, D, meas, 0),
               _analyze_batch(g, *with_computation_delay(*_pid.discretize(A, B, C, D, specs.sample_time, "tustin"),
                                                         specs.computation_delay), meas, 0, dt=specs.sample_time)):
        pm_short = specs.phase_margin + DESIGN_MARGIN_DEG - np.abs(mm["pm"])
        other = (np.abs(mm["gm"]) < specs.gain_margin) | (mm["ms"] > specs.sensitivity_peak)
        need = np.maximum(need, np.where(mm["stable"], np.maximum(pm_short, 0.0) + 2.0 * other,
                                         UNSTABLE_SHORTFALL_DEG))
    return need.reshape(-1)


def _pad_pid(M, nz):
    A, B, C, D = M
    k = A.shape[0]
    if k == nz:
        return M
    A2 = np.zeros((nz, nz))
    A2[:k, :k] = A
    A2[k:, k:] = -np.eye(nz - k) * 1.0          # inert, decoupled, stable state
    B2 = np.zeros((nz, B.shape[1]))
    B2[:k] = B
    C2 = np.zeros((1, nz))
    C2[:, :k] = C
    return A2, B2, C2, D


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


def design_grid(grid, specs: DesignSpecs = DesignSpecs(), methods=("pid", "lqi", "state_feedback"),
                discretization=None, Q=None, R=None, pressure_feedback="auto", setpoint_weight=1.0,
                derivative_weight=1.0, reference_weight="auto", neighbours=None) -> GridDesign:
    """Design every method at every grid point, analyse each loop (continuous and sampled).

    Parameters
    ----------
    grid : LinearGrid-like
        ``A`` (n1, n2, n, n), ``B`` (n1, n2, n, >=1), ``scaling``, operating points.
    specs : DesignSpecs
    methods : sequence of str
        From :data:`METHODS`.
    discretization : str, optional
        "tustin" or "zoh"; default Tustin for PID, ZOH for state feedback.
    pressure_feedback : "auto", float or None
        P/PI/PID of a position loop: static load-pressure feedback ``u -= K_pL p_L`` when
        ``specs.measured`` has p_L or p_A and p_B (``"auto"``: the gain that best damps
        the hydraulic mode, :func:`pid.pressure_feedback_batch`; None: none).
    setpoint_weight : "auto" or float
        Weight b of the reference in the proportional path (``"auto"``: per point the
        fastest-settling b in [0, 1] whose step overshoot is within half the spec).
        Default 1 (error feedback): a scheduled controller carries its trim offsets
        through the input "one", interpolated over the *measured* x_p; a term on the
        position relative to its trim, ``(1 - b) Kp (x_p - x_p0(x_p))``, then vanishes
        between grid points or (held per point) jumps, so only ``r - x_p`` is
        schedulable. Overshoot is kept down by the integral-corner caps instead.
    derivative_weight : float
        Weight c of the reference in the derivative path (default 1, same reason; 0 puts
        the derivative on the measurement for an unscheduled controller).
    neighbours : dict of str to list of dict, optional
        Per method, the chosen gains of the neighbours of a *one-point* grid in a larger grid
        (:meth:`MethodGrid.neighbour_gains`): the point's candidate is then chosen as the
        larger grid chooses it, so one point's design is reproduced alone
        (:func:`design_point`). Without it every grid is smoothed on its own
        (:mod:`servo_design.design.smoothing`).
    reference_weight : "auto", float or None
        LQI and pole placement: weight b in [0, 1] of the feed-forward ``K_xp r`` of the
        I-PD structure (0: the reference enters through the integrator only, so r -> x_p
        has the closed-loop poles and no zeros); None: the error form ``x_p - r`` (the
        reference also acts through K_xp: closed-loop zeros, overshoot). The loop and its
        margins are the same. ``"auto"``: I-PD (b = 0) for pole placement on a grid with a single
        position (its Bessel poles then give the Bessel step; the slow pressure-level pole is
        put on the nearby plant zero, :func:`_cancel_slow_zeros`), the error form for pole
        placement over several positions (bumpless scheduling, see below) and for LQI (whose slow integral pole
        the error form's zero cancels: I-PD makes its step far slower than the bandwidth). The I-PD position feedback is relative to the trim
        x_p0, which a schedule holds from the nearest grid point (:func:`schedule`): the
        command steps by ``(1 - b) K_xp dx_p0`` where x_p crosses a midpoint between grid
        positions.

    Returns
    -------
    GridDesign
        Spec failures of a point are in ``design[method].failed`` and :meth:`GridDesign.report`,
        never raised.
    """
    g = grid if isinstance(grid, _GridData) else _for_loop(_grid_data(grid), specs)
    out = {}
    for method in methods:
        if method not in METHODS:
            raise ValueError(f"method = {method!r}: expected one of {', '.join(METHODS)}")
        disc = discretization or ("tustin" if method in ("pid", "pi", "p") else "zoh")
        if method in ("pid", "pi", "p"):
            meas, gains, (A, B, C, D), u0, info = _pid_grid(g, specs, method, disc, pressure_feedback,
                                                            setpoint_weight, derivative_weight,
                                                            _neighbours_of(neighbours, method))
        else:
            rw = _reference_weight(g, specs, method, reference_weight)
            meas, gains, (A, B, C, D), u0, info = _sf_grid(g, specs, method, disc, Q, R, rw,
                                                           _neighbours_of(neighbours, method))
        discrete = info.pop("discrete", None)
        out[method] = method_grid(g, specs, method, meas, gains, (A, B, C, D), u0,
                                  dict(info, discretization=disc if method in ("pid", "pi", "p")
                                       else "designed in discrete time"), disc, discrete)
    return GridDesign(specs=specs, coords=tuple(np.asarray(c, float) for c in g.coords),
                      axis_names=g.axis_names, methods=out, grid=grid)


def method_grid(g: _GridData, specs, method, meas, gains, mats, u0, info, disc, discrete=None) -> MethodGrid:
    """A :class:`MethodGrid` from continuous controllers ``mats`` (A, B, C, D over the grid, inputs
    ``["r", *meas]``): sampled (``disc``, or the given ``discrete`` matrices of a design made in
    discrete time), analysed continuous and sampled, and checked against the specs.

    The one path from a controller's matrices to its verdict, shared by the tuned designs and
    the user-given ones (:mod:`servo_design.design.given`).
    """
    A, B, C, D = mats
    ctl = meas.index(specs.controlled)
    if discrete is not None:
        Ad, Bd, Cd, Dd = discrete           # designed in discrete time (A..D: its Tustin inverse)
    else:
        Ad, Bd, Cd, Dd = _pid.discretize(A, B, C, D, specs.sample_time, disc)
    # the sampled law as it runs: the computation delay as states after the controller's own
    # (a given law that already holds some of it, as an export does, gets only what is missing)
    inside = int(info.get("delay_inside", 0))
    Ad, Bd, Cd, Dd = with_computation_delay(Ad, Bd, Cd, Dd, max(0, int(specs.computation_delay) - inside))
    m, cr = _analyze_batch(g, A, B, C, D, meas, ctl, crossings=True)
    md, cr_d = _analyze_batch(g, Ad, Bd, Cd, Dd, meas, ctl, dt=specs.sample_time, crossings=True)
    failed = _failures(m, specs)
    for ij, f in _failures(md, specs, label=f"sampled at {specs.sample_time:g} s").items():
        failed.setdefault(ij, []).extend(f)
    # deviation form: inputs w enter as w - w0 (w0: the trim), so z0 = 0 is the trim at every point
    # (the reference's trim is that of the controlled signal)
    w0 = np.concatenate([_trims(g, (specs.controlled,)), _trims(g, meas)], axis=-1)
    u_off = u0 - np.einsum("abj,abj->ab", Dd[..., 0, :], w0)
    b_one = -np.einsum("abkj,abj->abk", Bd, w0)
    return MethodGrid(method=method, inputs=("r",) + tuple(meas), gains=gains, A=A, B=B, C=C, D=D,
                      Ad=Ad, Bd=Bd, Cd=Cd, Dd=Dd, u_offset=u_off, margins=m, margins_discrete=md,
                      failed=failed, info=dict(info, computation_delay=max(int(specs.computation_delay), inside)), w0=w0, Bd_one=b_one, crossings=cr, crossings_discrete=cr_d,
                      gain_jumps=_sm.gain_jumps({k: v for k, v in gains.items() if k not in TUNING_KNOBS}))


#: Entries of ``MethodGrid.gains`` that are tuning knobs, not gains: no jump is reported for them.
TUNING_KNOBS = ("b", "c", "integral_cap", "w_hp", "Q_integral_scale", "R_scale", "bandwidth_scale",
                "hydraulic_damping")


def _reference_weight(g: _GridData, specs, method, rw):
    """The I-PD weight b of LQI / pole placement on grid ``g`` ("auto" resolved), or None (error form)."""
    if isinstance(rw, str):
        if rw != "auto":
            raise ValueError(f"reference_weight = {rw!r}: expected 'auto', a float in [0, 1] or None")
        # I-PD only where a schedule cannot step: with several grid positions the held
        # trim x_p0 changes at the midpoints and K_xp (x_p - x_p0) would jump there;
        # likewise any controlled signal whose trim varies over the grid (p_L of a
        # pressure loop); a velocity loop at rest has v_p0 = 0 at every point
        y0 = _trims(g, (specs.controlled,))[..., 0]
        s_c = _sf._signal_scale(_point(g, 0, 0), specs.controlled)
        constant_trim = bool(np.ptp(y0) <= 1e-9 * s_c)
        single_position = np.asarray(g.coords[0]).size == 1
        ipd = single_position if specs.loop == "position" else constant_trim
        return 0.0 if (method == "state_feedback" and ipd) else None
    if rw is not None and rw != 0 and specs.controlled not in g.states:
        raise ValueError(f"reference_weight = {rw!r}: the feed-forward b K r of the I-PD form needs the "
                         f"controlled signal as a state; {specs.controlled!r} of the {specs.loop} loop is "
                         "not one: expected 0, None or 'auto'")
    return rw


def _neighbours_of(neighbours, method):
    if neighbours is None:
        return None
    if not isinstance(neighbours, dict):
        raise ValueError(f"neighbours = {type(neighbours).__name__}: expected a dict of method -> list of "
                         "gain dicts")
    nb = neighbours.get(method)
    return None if nb is None else list(nb)


def design_point(grid, i: int, j: int, specs: DesignSpecs = DesignSpecs(), method: str = "pid",
                 neighbours=(), **kwargs) -> MethodGrid:
    """The design of one grid point alone, as :func:`design_grid` makes it on the whole grid.

    Parameters
    ----------
    grid : LinearGrid-like
        The grid the point belongs to: the point's plant is ``(i, j)``; the grid decides only
        what :func:`design_grid` decides from the whole grid (the "auto" reference form).
    neighbours : sequence of dict
        The chosen gains of the point's neighbours (:meth:`MethodGrid.neighbour_gains` of the
        grid design); empty: a point without neighbours.
    **kwargs
        As for :func:`design_grid` (``reference_weight``, ``pressure_feedback``, ...).

    Returns
    -------
    MethodGrid
        A one-point (1, 1) grid design of ``method``.
    """
    import dataclasses
    g = _for_loop(_grid_data(grid), specs)
    n1, n2 = g.A.shape[:2]
    if not (0 <= i < n1 and 0 <= j < n2):
        raise ValueError(f"grid index ({i}, {j}): expected within shape {(n1, n2)}")
    if method not in ("pid", "pi", "p"):
        kwargs["reference_weight"] = _reference_weight(g, specs, method, kwargs.get("reference_weight", "auto"))
    one = lambda M_: np.asarray(M_)[i:i + 1, j:j + 1]  # noqa: E731
    sub = dataclasses.replace(g, A=one(g.A), B=one(g.B), x0=one(g.x0), u0=one(g.u0), omega_h=one(g.omega_h),
                              coords=(np.asarray(g.coords[0])[i:i + 1], np.asarray(g.coords[1])[j:j + 1]),
                              row_trims={k: (one(v) if np.ndim(v) == 2 else v) for k, v in g.row_trims.items()})
    return design_grid(sub, specs, [method], neighbours={method: list(neighbours)}, **kwargs)[method]


def schedule(grid_design: GridDesign, method: str, filter_tau: float = 0.0) -> DiscreteController:
    """Gain-scheduled sampled controller of one method over the grid axes.

    ``filter_tau > 0`` [s] schedules a p_L axis on ``p_L_f``, p_L through a first-order filter
    of that time constant (a slow scheduling variable), with the trims of the measured
    signals interpolated along it like the gains (no staircase). Without it, a loop whose
    feedback includes pressures and that is scheduled on the raw p_L sees the held trims
    step wherever p_L crosses a midpoint; a velocity or force loop that lets p_L swing (a
    load-torque step on a motor) turns those steps into a relay and a growing limit cycle.

    The local sampled controllers are tabulated as they are; the controller
    interpolates them multilinearly in (x_p, second axis) and holds the nearest
    value outside (:class:`DiscreteController`). Gains act on integrator inputs
    (Bd, Dd), so a changing gain never rescales a stored integral.
    The trim enters through the constant input ``one``: the trimmed valve opening is
    interpolated like the gains, the trims of the measured signals are held from the
    nearest grid point (the schedule nodes are the grid points and both sides of each
    midpoint), so z0 = 0 is the trim at every grid point and the loop keeps its feedback
    of the scheduling signals between them. The controller is then exactly the local
    design at each grid point.

    A law on a signal relative to its trim steps where the held trim changes: the I-PD
    pole placement (``design_grid(reference_weight=b)``; "auto" uses it only on a grid
    with one position) feeds back ``K_xp (x_p - x_p0)``, so its command steps by
    ``(1 - b) K_xp dx_p0`` where x_p crosses a midpoint between grid positions (on a long
    move that saturates the valve); the error-form designs (PID, LQI, ``reference_weight=None``)
    act on ``r - x_p`` and do not.
    """
    mg = grid_design[method]
    axes = grid_design.axis_names
    for a in axes:
        if a not in ("x_p", "p_L", "v_p"):
            raise ValueError(f"schedule: grid axis {a!r}: expected x_p, p_L or v_p (a measured signal)")
    specs = grid_design.specs
    aw = mg.anti_windup(specs.sample_time)
    coords = tuple(np.asarray(c, float) for c in grid_design.coords)
    base = DiscreteController(name=method, sample_time=specs.sample_time, inputs=tuple(mg.inputs), Ad=mg.Ad,
                              Bd=mg.Bd, Cd=mg.Cd, Dd=mg.Dd, schedule=tuple(axes), schedule_grid=coords)
    w0 = mg.w0 if mg.w0 is not None else np.zeros(mg.Dd.shape[:-2] + (mg.Dd.shape[-1],))
    u0 = np.asarray(mg.u_offset, float) + np.einsum("abj,abj->ab", mg.Dd[..., 0, :], w0)
    # the trim enters through the constant input "one": u0 (the trimmed valve opening) is
    # interpolated with the gains, the signal trims w0 are those of the nearest grid point
    # (held up to the midpoints). Interpolating w0 too would cancel the feedback of every
    # signal the schedule is measured on: u = k (p_L - p_L0(p_L)) = 0 between points.
    filtered = [filter_tau > 0 and a == "p_L" for a in axes]
    nodes, near = zip(*((c.copy(), np.arange(c.size)) if f else _staircase(c) for c, f in zip(coords, filtered)))
    n_a, n_b = nodes[0].size, nodes[1].size
    nz, nw = mg.Bd.shape[-2:]
    Ad = np.zeros((n_a, n_b, nz, nz))
    Bd = np.zeros((n_a, n_b, nz, nw + 1))
    Cd = np.zeros((n_a, n_b, 1, nz))
    Dd = np.zeros((n_a, n_b, 1, nw + 1))
    for a_, sa in enumerate(nodes[0]):
        for b_, sb in enumerate(nodes[1]):
            A_, B_, C_, D_ = base.matrices_at((sa, sb))
            idx, wts = grid_weights(coords, (sa, sb))
            u0_ = sum(w * u0[i] for i, w in zip(idx, wts))
            wn = w0[near[0][a_], near[1][b_]]
            Ad[a_, b_], Cd[a_, b_] = A_, C_
            Bd[a_, b_, :, :nw], Dd[a_, b_, :, :nw] = B_, D_
            Bd[a_, b_, :, nw] = -B_ @ wn
            Dd[a_, b_, 0, nw] = u0_ - (D_ @ wn).item()
    return DiscreteController(name=f"{method}-scheduled", sample_time=specs.sample_time,
                              inputs=tuple(mg.inputs) + ("one",), Ad=Ad, Bd=Bd, Cd=Cd, Dd=Dd,
                              schedule=tuple("p_L_f" if f else a for a, f in zip(axes, filtered)),
                              schedule_grid=tuple(nodes), schedule_tau=float(filter_tau) if any(filtered) else 0.0,
                              u_limit=specs.valve_command_limit, u_offset=0.0, Aw=aw,
                              info={"u_offset_grid": mg.u_offset, "method": method, "design_grid": coords})


def _staircase(c, rel=1e-6):
    """Schedule nodes: the grid points and both sides of every midpoint, with the index of
    the nearest grid point of each node (for held trims; gains stay multilinear)."""
    c = np.asarray(c, float)
    if c.size < 2:
        return c.copy(), np.zeros(c.size, int)
    out, near = [c[0]], [0]
    for k in range(c.size - 1):
        m, e = 0.5 * (c[k] + c[k + 1]), rel * (c[k + 1] - c[k])
        out += [m - e, m + e, c[k + 1]]
        near += [k, k + 1, k + 1]
    return np.array(out), np.array(near)


@dataclass
class BetweenReport:
    """Scheduled controller on the plants of a refined grid."""

    coords: tuple
    axis_names: tuple
    margins: dict
    failed: dict

    @property
    def safe(self) -> bool:
        return not self.failed

    def lines(self) -> list[str]:
        out = []
        for (i, j), fs in sorted(self.failed.items()):
            where = f"{self.axis_names[0]}={self.coords[0][i]:.4g}, {self.axis_names[1]}={self.coords[1][j]:.4g}"
            out += [f"between grid points at {where}: {f}" for f in fs]
        return out

    def worst(self) -> dict:
        m = self.margins
        pm = np.where(m["stable"], m["pm"], -np.inf).ravel()
        gm = m["gm"].ravel()
        return {"pm": float(pm[np.nanargmin(np.abs(pm))]), "gm": float(gm[np.nanargmin(np.abs(gm))]),
                "ms": float(np.nanmax(m["ms"])), "unstable": int(np.sum(~m["stable"]))}


def sampled_margins_on(grid_design: GridDesign, grid, method: str, crossings: bool = False):
    """Batched margins of ``method``'s sampled designs, unchanged, on the plants of another grid of
    the same shape (perturbed plants at the same operating points: the robustness corners,
    :mod:`servo_design.analysis.robust`). Keys as :attr:`MethodGrid.margins_discrete`; with
    ``crossings`` also the crossing lists (as :attr:`MethodGrid.crossings_discrete`)."""
    mg = grid_design[method]
    g = _for_loop(_grid_data(grid), grid_design.specs)
    if g.A.shape[:2] != mg.Ad.shape[:2]:
        raise ValueError(f"grid of shape {g.A.shape[:2]}: expected the design grid's {mg.Ad.shape[:2]}")
    meas = tuple(mg.inputs[1:])
    return _analyze_batch(g, mg.Ad, mg.Bd, mg.Cd, mg.Dd, meas, meas.index(grid_design.specs.controlled),
                          dt=grid_design.specs.sample_time, crossings=crossings)


def check_between_points(grid_design: GridDesign, refined_grid, method: str, controller=None) -> BetweenReport:
    """Analyse the scheduled sampled controller on every plant of ``refined_grid``.

    Parameters
    ----------
    grid_design : GridDesign
    refined_grid : LinearGrid-like
        Plants between (and at) the design points, same axes.
    method : str
    controller : DiscreteController, optional
        The scheduled controller to check (default :func:`schedule` of ``method``).
    """
    ctrl = controller if controller is not None else schedule(grid_design, method)
    g = _for_loop(_grid_data(refined_grid), grid_design.specs)
    n1, n2 = g.A.shape[:2]
    mats = [ctrl.matrices_at((a, b)) for a in g.coords[0] for b in g.coords[1]]
    Ad, Bd, Cd, Dd = (np.array([M[k] for M in mats]).reshape((n1, n2) + mats[0][k].shape) for k in range(4))
    meas = tuple(ctrl.inputs[1:])
    if meas and meas[-1] == "one":      # the constant offset input plays no part in the loop
        meas = meas[:-1]
        Bd, Dd = Bd[..., :-1], Dd[..., :-1]
    spec = grid_design.specs
    m = _analyze_batch(g, Ad, Bd, Cd, Dd, meas, meas.index(spec.controlled), dt=ctrl.sample_time)
    failed = _failures(m, spec, label=f"scheduled {method} sampled at {ctrl.sample_time:g} s")
    return BetweenReport(coords=tuple(np.asarray(c, float) for c in g.coords), axis_names=g.axis_names,
                         margins=m, failed=failed)
