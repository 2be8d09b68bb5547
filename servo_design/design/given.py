"""Controllers the user gives instead of letting the tool design them.

A given PID (constant gains, or tables over x_p and p_L) or a given state-space law (the
arrays of a run's ``controllers.npz`` export, or plain ``A, B, C, D, dt, inputs``) becomes the
same :class:`~servo_design.design.schedule.GridDesign` a tuned design is: its matrices go
through :func:`servo_design.design.schedule.method_grid`, so the margins, the verdict, the
schedule, the export and the nonlinear verification treat it exactly like a designed one.

The PID law is that of the designed PID (:func:`servo_design.design.pid.pid_matrices`, Tustin
sampled), with the same gain names, defaults and signs, error ``e = r - y``::

    u_v = u0 + Kp (b r - y) + Ki int(r - y) + Kd s/(Tf s + 1) (c r - y) - K_pL s/(s + w_hp) p_L

(deviations from the trim of each grid point; ``K_pL > 0`` damps the hydraulic mode).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..controller import grid_weights
from . import pid as _pid
from .schedule import (GridDesign, _for_loop, _grid_data, _pad_pid, _pressure_signals, _trims, hp_corner,
                       method_grid, pressure_feedback_mats, pressure_row)
from .specs import DesignSpecs
from .statefeedback import tustin_inverse

#: The gain keys of a given PID, as the designed PID's ``MethodGrid.gains`` names them.
PID_GAINS = ("Kp", "Ki", "Kd", "Tf", "b", "c", "integral_cap", "K_pL", "w_hp")
#: Their defaults (w_hp: HP_RATIO omega_h of each point, as the design; Kp has none).
PID_DEFAULTS = {"Ki": 0.0, "Kd": 0.0, "Tf": 0.0, "b": 1.0, "c": 1.0, "integral_cap": np.inf, "K_pL": 0.0}
#: Axes a PID table may span, in this order.
TABLE_AXES = ("x_p", "p_L")


@dataclass(frozen=True)
class GivenPID:
    """A PID with given gains [SI, valve command u_v in fractions of full opening].

    Attributes
    ----------
    name : str
    gains : dict of str to float
        Constant gains (keys of :data:`PID_GAINS`).
    axes : dict of str to ndarray
        Table axes (``x_p`` [m] and/or ``p_L`` [Pa], increasing), in :data:`TABLE_AXES` order.
    tables : dict of str to ndarray
        Gain -> values on the axes (shape ``tuple(len(a) for a in axes.values())``); interpolated
        multilinearly, held at the nearest value outside.
    """

    name: str
    gains: dict
    axes: dict = field(default_factory=dict)
    tables: dict = field(default_factory=dict)

    def at(self, where: dict) -> dict:
        """Gains at an operating point ``where = {"x_p": ..., "p_L": ...}`` (SI); w_hp only if given."""
        out = {k: v for k, v in PID_DEFAULTS.items()}
        out.update(self.gains)
        if self.tables:
            axes = [np.asarray(a, float) for a in self.axes.values()]
            idx, wts = grid_weights(axes, [where[a] for a in self.axes])
            for k, tab in self.tables.items():
                out[k] = float(sum(w * np.asarray(tab, float)[i] for i, w in zip(idx, wts)))
        return out


@dataclass(frozen=True)
class GivenStateSpace:
    """A sampled linear law ``z[n+1] = Ad z + Bd w``, ``u_v = u0 + Cd z + Dd w``, ``w = [r - r0; y - y0]``.

    Arrays are one law (``Ad`` (nk, nk), ...) for every grid point, or one per point with leading
    axes (n1, n2) of the grid. ``A .. D``: the continuous law it came from (None: the Tustin
    inverse of the sampled one is analysed as the continuous loop). ``anti_windup`` (nk,): its
    back-calculation gains (None: none). ``delay_inside``: samples of computation delay the law
    already holds (an export's ``c_computation_delay``); ``design.computation_delay`` adds only
    what is missing.
    """

    name: str
    inputs: tuple
    dt: float
    Ad: np.ndarray
    Bd: np.ndarray
    Cd: np.ndarray
    Dd: np.ndarray
    A: np.ndarray | None = None
    B: np.ndarray | None = None
    C: np.ndarray | None = None
    D: np.ndarray | None = None
    anti_windup: np.ndarray | None = None
    source: str = ""
    delay_inside: int = 0


def given_grid(grid, specs: DesignSpecs, given) -> "GridDesign":
    """The :class:`~servo_design.design.schedule.GridDesign` of one given controller on ``grid``.

    Parameters
    ----------
    grid : LinearGrid-like
        As for :func:`~servo_design.design.schedule.design_grid`.
    specs : DesignSpecs
    given : GivenPID or GivenStateSpace

    Returns
    -------
    GridDesign
        One method, keyed ``given.name``; its spec failures as for a designed one.
    """
    g = _for_loop(_grid_data(grid), specs)
    if isinstance(given, GivenPID):
        mg = _pid_method(g, specs, given)
    elif isinstance(given, GivenStateSpace):
        mg = _ss_method(g, specs, given)
    else:
        raise TypeError(f"given = {type(given).__name__}: expected GivenPID or GivenStateSpace")
    return GridDesign(specs=specs, coords=tuple(np.asarray(c, float) for c in g.coords),
                          axis_names=g.axis_names, methods={given.name: mg}, grid=grid)


def _pid_method(g, specs, given: GivenPID):
    n1, n2, n, _ = g.A.shape
    N = n1 * n2
    trims = {a: _trims(g, (a,))[..., 0].reshape(N) for a in given.axes}
    pts = [given.at({a: float(v[q]) for a, v in trims.items()}) for q in range(N)]
    gains = {k: np.array([p[k] for p in pts], float) for k in PID_GAINS if k != "w_hp"}
    for q, p in enumerate(pts):
        if p["Kd"] != 0.0 and not p["Tf"] > 0.0:
            raise ValueError(f"{given.name}: Tf = {p['Tf']!r} at grid point {np.unravel_index(q, (n1, n2))}: "
                             f"expected a derivative filter time constant > 0 s with Kd = {p['Kd']:g}")
    # realised as the designed PID is (integrator, then derivative filter or an inert padding
    # state), so a table of designed gains is the designed controller; a plain P loop (Ki = Kd = 0
    # everywhere) has no states (no integrator pole at 0 that nothing drives)
    kind = "pid" if np.any(gains["Kd"] != 0) or np.any(gains["Ki"] != 0) else "p"
    nz = {"p": 0, "pid": 2}[kind]
    mats = [_pad_pid(_pid.pid_matrices(*(gains[k][q] for k in ("Kp", "Ki", "Kd", "Tf")), kind,
                                           b=gains["b"][q], c=gains["c"][q]), nz) for q in range(N)]
    A, B, C, D = (np.array([M[k] for M in mats]) for k in range(4))
    meas = (specs.controlled,)
    if np.any(gains["K_pL"] != 0):
        psig = _pressure_signals(specs.measured)
        if not psig:
            raise ValueError(f"{given.name}: K_pL needs p_L, or p_A and p_B, among design.measured "
                             f"({', '.join(specs.measured)})")
        T = np.diag(g.scales)
        lam = np.linalg.eigvals((np.linalg.inv(T) @ g.A @ T).reshape(N, n, n))
        w_hp = np.array([p["w_hp"] if "w_hp" in p else np.nan for p in pts], float)
        w_hp = np.where(np.isfinite(w_hp), w_hp, hp_corner(g.omega_h, lam))
        A, B, C, D = pressure_feedback_mats(A, B, C, D, gains["K_pL"], w_hp, pressure_row(psig, g.alpha))
        meas += psig
        gains["w_hp"] = w_hp
    shp = lambda M_: M_.reshape((n1, n2) + M_.shape[1:])  # noqa: E731
    tab = {k: v.reshape(n1, n2) for k, v in gains.items()}
    return method_grid(g, specs, kind, meas, tab, tuple(shp(M_) for M_ in (A, B, C, D)), g.u0.copy(),
                           {"given": given.name, "discretization": "tustin"}, "tustin")


def _ss_method(g, specs, given: GivenStateSpace):
    n1, n2 = g.A.shape[:2]
    if not np.isclose(given.dt, specs.sample_time, rtol=1e-12, atol=0.0):
        raise ValueError(f"{given.name}: sample time {given.dt:g} s: expected design.sample_time = "
                         f"{specs.sample_time:g} s")
    meas = tuple(given.inputs[1:])

    def full(M_, nd):
        M_ = np.asarray(M_, float)
        return np.broadcast_to(M_, (n1, n2) + M_.shape[-nd:]).copy() if M_.ndim == nd else M_
    Ad, Bd, Cd, Dd = (full(M_, 2) for M_ in (given.Ad, given.Bd, given.Cd, given.Dd))
    if given.A is not None:
        A, B, C, D = (full(M_, 2) for M_ in (given.A, given.B, given.C, given.D))
    else:
        A, B, C, D = tustin_inverse(Ad, Bd, Cd, Dd, given.dt)
    info = {"given": given.name, "discretization": "given (sampled)", "source": given.source,
            "delay_inside": int(given.delay_inside)}
    if given.anti_windup is not None:
        info["anti_windup"] = np.asarray(given.anti_windup, float)
    return method_grid(g, specs, "state_space", meas, {}, (A, B, C, D), g.u0.copy(), info, "tustin",
                           (Ad, Bd, Cd, Dd))

