"""Robustness of a fixed design: the nominal controllers on a perturbed plant.

Used by Monte-Carlo sweeps (``servo_design.sweep``): the design is made once on
the nominal config; every sample rebuilds only the plant, relinearizes the same
grid, and checks the *nominal* controllers on it: linear margins at every grid
point, and the nonlinear scenarios of the config with the scheduled controller
at the centre of the envelope.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np
from numba import njit


#: base log-grid points of a sample's margin evaluation (see :func:`_grid_margins`)
MC_FREQUENCIES = 1000


@dataclass
class NominalDesign:
    """Everything a sample needs from the nominal run (picklable)."""

    methods: list[str]
    local: dict[str, dict[tuple[int, int], dict]]  # method -> grid index -> controller arrays
    controllers: dict[str, Any]                     # method -> scheduled DiscreteController
    specs: Any
    shape: tuple[int, int]
    centre: tuple[int, int]


def _linear_grid(cfg, plant):
    from .stages import trim_and_linearize, grid_axes
    positions, axis, loads = grid_axes(cfg)
    return trim_and_linearize(plant, positions, loads, axis)


def nominal_design(cfg) -> NominalDesign:
    """Design every configured controller on the nominal plant and schedule it."""
    from .stages import config_corners, design_points, grid_axes, schedule_design
    from .analysis.loops import design_at
    plant = cfg.build_plant()
    lin = _linear_grid(cfg, plant)
    positions, axis, loads = grid_axes(cfg)
    corners = config_corners(cfg, plant, positions, loads, axis)        # designed as the run designs
    specs = cfg.design_specs()
    n_x, n_p = lin.A.shape[:2]
    local, ctrl, methods = {}, {}, []
    for m in cfg.controllers:
        try:
            gd = design_points(lin, specs, m, corners=corners)
            local[m] = {(i, j): _plain_design(design_at(gd, (i, j), m), specs) for i in range(n_x) for j in range(n_p)}
            ctrl[m] = dataclasses.replace(schedule_design(gd, m, plant), info={})
            methods.append(m)
        except ValueError:
            continue
    if not methods:
        raise ValueError("monte_carlo: no controller could be designed on the nominal plant")
    return NominalDesign(methods, local, ctrl, specs, (n_x, n_p), (n_x // 2, n_p // 2))


def _plain_design(d, specs) -> dict[str, Any]:
    """The controller of a Design as plain arrays (python-control systems do not pickle)."""
    from .analysis.loops import controller_io
    n_ref, meas = controller_io(d, specs)
    k = d.system
    return {"A": np.asarray(k.A, float), "B": np.asarray(k.B, float), "C": np.asarray(k.C, float),
            "D": np.asarray(k.D, float), "n_ref": n_ref, "measured": list(meas)}


def evaluate_fixed_design(cfg, nominal: NominalDesign) -> dict[str, Any]:
    """Row of metrics of the nominal design on the plant of ``cfg``.

    Columns per controller: ``<c>.phase_margin.worst`` [deg], ``<c>.gain_margin.worst``
    [dB] over the grid (linear, fixed controller), ``<c>.stable`` (all points),
    ``<c>.nl.<scenario>.<metric>.worst`` from the nonlinear runs, the ``.met``
    flags against the specs, and ``all_specs_met``.
    """
    from . import analysis as an
    from .analysis.loops import PlainSS, plant_for
    plant = cfg.build_plant()
    lin = _linear_grid(cfg, plant)
    lin._alpha = plant.area_ratio
    s = nominal.specs
    row: dict[str, Any] = {}
    all_met = True
    for m in nominal.methods:
        pms, gms, stable = _grid_margins(an, lin, nominal.local[m], PlainSS, plant_for)
        # signed margins (python-control's convention): the worst is the smallest magnitude
        pm, gm = min(pms, key=abs), min(gms, key=abs)
        row[f"{m}.phase_margin.worst"] = pm
        row[f"{m}.gain_margin.worst"] = gm
        row[f"{m}.stable"] = stable
        row[f"{m}.phase_margin.met"] = bool(stable and abs(pm) >= s.phase_margin)
        row[f"{m}.gain_margin.met"] = bool(stable and abs(gm) >= s.gain_margin)
        row.update(_nonlinear(cfg, plant, nominal, m, lin.ops))
        all_met &= all(v for k, v in row.items() if k.startswith(f"{m}.") and k.endswith(".met"))
    row["all_specs_met"] = bool(all_met)
    return row


def _grid_margins(an, lin, local, PlainSS, plant_for):
    """Worst-case margins of fixed local controllers on the plants of ``lin``.

    All loops are evaluated on one frequency grid (dense at every lightly
    damped pole pair), every crossing found there and refined on the exact
    response in one batch (:func:`margins.margins_batch`); per point the signed
    PM and GM of smallest magnitude. Stability comes from the closed-loop eigenvalues.
    """
    from . import margins as mgn
    loops, a_cl = [], []
    for ij, d in local.items():
        k = PlainSS(d["A"], d["B"], d["C"], d["D"])
        P = plant_for(lin, ij, d["measured"])
        loops.append((P, k, d["n_ref"]))
        a_cl.append(an.closed_loop(P, k, d["n_ref"])[0])
    stack = _LoopStack.of(loops)
    if stack is None:                 # loops of unequal structure: one at a time
        poles = [np.concatenate([np.linalg.eigvals(P.A), np.linalg.eigvals(A)]) for (P, _, _), A in zip(loops, a_cl)]
        evs = [np.linalg.eigvals(A) for A in a_cl]
    else:                             # one LAPACK call per stack (the same per-matrix routine)
        ev_p, ev_cl = np.linalg.eigvals(stack.PA), np.linalg.eigvals(np.array(a_cl))
        poles, evs = [np.concatenate([a, b]) for a, b in zip(ev_p, ev_cl)], list(ev_cl)
    stable = all(bool(np.all(ev.real < an.MARGINAL * max(1.0, float(np.max(np.abs(ev)))))) for ev in evs)
    # every crossing is refined on the exact response, so the grid only has to bracket them: 1000
    # log points (1.5 % apart) plus the dense cluster at every lightly damped pair give the same
    # margins as the 4000-point default to 1e-11 (benchmarks/sweep_scaling.py), at a quarter of its cost
    omega = an.frequency_grid(np.concatenate(poles), n=MC_FREQUENCIES)
    if stack is None:
        L = np.array([an.loop_response(P, k, omega, n_ref=n) for P, k, n in loops])

        def Lfun(q, w):
            out = np.empty(q.size, complex)
            for k_ in np.unique(q):
                at = q == k_
                P, k, n = loops[k_]
                out[at] = an.loop_response(P, k, w[at], n_ref=n)
            return out
    else:
        L, Lfun = stack.on_grid(an, omega), stack.at
    b, _ = mgn.margins_batch(omega, L, Lfun)
    return [float(x) for x in b["pm"]], [float(x) for x in b["gm"]], stable


@dataclass
class _LoopStack:
    """Loops ``L = -K_y P`` of equal structure, their matrices stacked over the loops.

    What :func:`analysis.loop_response` computes for one continuous loop, for all of them at
    once, through the Hessenberg form of each system (:class:`_Hessenberg`): the grid of a
    Monte-Carlo sample, one batched complex solve per frequency and loop before, cost more
    than all its other work together.
    """

    PA: np.ndarray   # (N, n, n)
    PB: np.ndarray   # (N, n, 1): the valve command column
    PC: np.ndarray   # (N, p, n)
    PD: np.ndarray   # (N, p, 1)
    KA: np.ndarray   # (N, nk, nk)
    KB: np.ndarray   # (N, nk, p): the measured inputs' columns
    KC: np.ndarray   # (N, 1, nk)
    KD: np.ndarray   # (N, 1, p)

    @classmethod
    def of(cls, loops) -> "_LoopStack | None":
        """The stack of ``loops`` [(plant, controller, n_ref)], or None if their shapes differ."""
        parts = []
        for P, k, n in loops:
            nk = int(np.shape(k.A)[0]) if np.size(k.A) else 0
            KD = np.asarray(k.D, float).reshape(1, -1)[:, n:]
            KB = np.asarray(k.B, float).reshape(nk, -1)[:, n:] if nk else np.zeros((0, KD.shape[1]))
            parts.append((np.asarray(P.A, float), np.asarray(P.B, float)[:, :1], np.asarray(P.C, float),
                          np.asarray(P.D, float)[:, :1], np.asarray(k.A, float).reshape(nk, nk), KB,
                          np.asarray(k.C, float).reshape(1, nk), KD))
        if not parts or any(tuple(M.shape for M in q) != tuple(M.shape for M in parts[0]) for q in parts):
            return None
        return cls(*(np.array(col) for col in zip(*parts)))

    def __post_init__(self):
        self._p = _Hessenberg.of(self.PA, self.PB, self.PC, self.PD)
        self._k = _Hessenberg.of(self.KA, self.KB, self.KC, self.KD)

    def on_grid(self, an, omega) -> np.ndarray:
        """L (N, n_w) on the frequencies ``omega`` [rad/s]."""
        omega = np.asarray(omega, float)
        N = self.PA.shape[0]
        return self.at(np.repeat(np.arange(N), omega.size), np.tile(omega, N)).reshape(N, omega.size)

    def at(self, q, w) -> np.ndarray:
        """L of loop ``q[k]`` at ``w[k]`` [rad/s] (1-D arrays of equal length), complex."""
        s = 1j * np.asarray(w, float)
        return -np.sum(self._k(q, s)[:, 0, :] * self._p(q, s)[:, :, 0], axis=-1)


@dataclass
class _Hessenberg:
    """``G_k(s) = C_k (s I - A_k)^-1 B_k + D_k`` of a stack of systems, zipped: system ``q[j]``
    at ``s[j]``.

    Each ``A = Q H Q^T`` with ``H`` upper Hessenberg (orthogonal, computed once), so
    ``G(s) = (C Q) (s I - H)^-1 (Q^T B) + D``, and ``s I - H`` is eliminated with the row
    interchanges of partial pivoting (only neighbouring rows can swap), vectorized over all
    points at once: O(n^2) per point (the method of SLICOT's TB05AD, which python-control
    uses for frequency responses), instead of one small LAPACK solve each. Backward stable as
    that solve; the two agree to rounding.
    """

    H: np.ndarray    # (N, n, n)
    QB: np.ndarray   # (N, n, m)
    CQ: np.ndarray   # (N, p, n)
    D: np.ndarray    # (N, p, m)

    @classmethod
    def of(cls, A, B, C, D) -> "_Hessenberg":
        from scipy.linalg import hessenberg
        if A.shape[-1] == 0:
            return cls(A, B, C, D)
        H, QB, CQ = np.empty_like(A), np.empty_like(B), np.empty_like(C)
        for k in range(A.shape[0]):
            H[k], Q = hessenberg(A[k], calc_q=True)
            QB[k], CQ[k] = Q.T @ B[k], C[k] @ Q
        return cls(H, QB, CQ, D)

    def __call__(self, q, s) -> np.ndarray:
        """(k, p, m) complex."""
        if self.H.shape[-1] == 0:
            return self.D[q].astype(complex)
        q = np.ascontiguousarray(q, dtype=np.int64)
        out = np.empty((q.size,) + self.D.shape[1:], complex)
        _hessenberg_response(self.H, self.QB, self.CQ, self.D, q, np.ascontiguousarray(s, complex), out)
        return out


@njit(cache=True)
def _hessenberg_response(H, QB, CQ, D, q, s, out):
    """out[k] = CQ[q_k] (s_k I - H[q_k])^-1 QB[q_k] + D[q_k] (see :class:`_Hessenberg`), compiled."""
    n = H.shape[1]
    m = QB.shape[2]
    p = CQ.shape[1]
    M = np.empty((n, n), np.complex128)
    x = np.empty((n, m), np.complex128)
    for k in range(q.size):
        g = q[k]
        for i in range(n):
            for j in range(n):
                M[i, j] = -H[g, i, j]
            M[i, i] += s[k]
            for c in range(m):
                x[i, c] = QB[g, i, c]
        for j in range(n - 1):
            if abs(M[j + 1, j]) > abs(M[j, j]):
                for c in range(j, n):
                    t = M[j, c]
                    M[j, c] = M[j + 1, c]
                    M[j + 1, c] = t
                for c in range(m):
                    t = x[j, c]
                    x[j, c] = x[j + 1, c]
                    x[j + 1, c] = t
            lj = M[j + 1, j] / M[j, j]
            for c in range(j + 1, n):
                M[j + 1, c] -= lj * M[j, c]
            for c in range(m):
                x[j + 1, c] -= lj * x[j, c]
        for i in range(n - 1, -1, -1):
            for c in range(m):
                acc = x[i, c]
                for j in range(i + 1, n):
                    acc -= M[i, j] * x[j, c]
                x[i, c] = acc / M[i, i]
        for r in range(p):
            for c in range(m):
                acc = D[g, r, c] + 0j
                for i in range(n):
                    acc += CQ[g, r, i] * x[i, c]
                out[k, r, c] = acc


def _nonlinear(cfg, plant, nominal, m, ops) -> dict[str, Any]:
    """Nonlinear scenarios at the centre point with the nominal scheduled controller.

    ``ops``: the sample's trimmed grid (its centre point is the run's start, not trimmed again).
    """
    from .sim.closed_loop import simulate
    from .sim.scenarios import REFERENCE_STEPS, scenario_for
    from .results import PointEntry
    i, j = nominal.centre
    f = {k: float(np.asarray(getattr(ops, k))[i, j]) for k in ("x_p", "p_L", "p_A", "p_B", "x_v", "F_ext")}
    x0 = np.asarray(ops.x, float)[i, j]
    p = PointEntry(0, (i, j), f["x_p"], f["p_L"], f["p_A"], f["p_B"], f["x_v"], f["F_ext"], 0.0, 0.0, np.zeros(0), {})
    out: dict[str, Any] = {}
    s = nominal.specs
    for sc in cfg.scenarios:
        if sc["type"] not in ("step", "load_step", *REFERENCE_STEPS):
            continue
        scen = scenario_for(sc, p, plant, signal=s.controlled)
        # a scenario that starts at rest at the point, under its load, starts from its trim (solved)
        f0 = plant.load.force + float(np.asarray(scen.force(np.zeros(1))).ravel()[0])
        at_rest = (abs(scen.start_position(plant.stroke) - f["x_p"]) <= 1e-12
                   and abs(f0 - f["F_ext"]) <= 1e-9 * max(1.0, abs(f["F_ext"])))
        r = simulate(plant, nominal.controllers[m], scen, x0=x0 if at_rest else None)
        met = r.metrics()
        base = f"{m}.nl.{sc['type']}"
        for k in ("overshoot_pct", "settling_time_s", "steady_state_error", "saturation_time_s"):
            v = met.get(k)
            if isinstance(v, (int, float, np.floating)) and not isinstance(v, bool):
                key = f"{base}.{k}.worst"
                if k == "settling_time_s" and np.isnan(v):
                    v = np.inf           # the trace did not settle: the worst there is (nan would not order)
                out[key] = max(float(v), out.get(key, -np.inf))
        # the lowest chamber pressure (cavitation margin) and supply pressure: the lowest is the worst
        lows = {"p_min": min((met[k] for k in ("p_A_min", "p_B_min") if met.get(k) is not None), default=None),
                "p_S_min": met.get("p_S_min")}
        for k, v in lows.items():
            if v is not None:
                key = f"{base}.{k}.worst"
                out[key] = min(float(v), out.get(key, np.inf))
        if sc["type"] != "load_step":
            ov = out.get(f"{base}.overshoot_pct.worst")
            out[f"{base}.overshoot.met"] = bool(ov is not None and np.isfinite(ov) and ov <= 100 * s.overshoot)
            if s.settling_time:
                ts = out.get(f"{base}.settling_time_s.worst")
                out[f"{base}.settling_time.met"] = bool(ts is not None and np.isfinite(ts) and ts <= s.settling_time)
        out[f"{base}.cavitation"] = bool(met.get("cavitation", False))
    return out
