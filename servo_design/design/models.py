"""Linear models as the design layer reads them.

The design functions accept the linearization layer's ``LinearModel`` /
``LinearGrid`` (``servo_design.linearization``) duck-typed: anything with ``A``,
``B`` (inputs u_v[, F_ext]), optionally ``scaling``, ``metrics``, state names
and the trim. :func:`as_point` normalises one model to a :class:`LinearPoint`.

:func:`rest_model` / :func:`rest_grid` build such models directly from the
plant at rest (approximate trim, viscous friction only) for tests and for use
before the linearization layer is available.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

STATE_NAMES = ("x_p", "v_p", "p_A", "p_B", "x_v", "v_v")


@dataclass
class LinearPoint:
    """One linear plant, u_v input only, with its state scaling.

    Attributes
    ----------
    A : ndarray (n, n), B : ndarray (n, 1)
        SI model [states per STATE_UNITS; input u_v -].
    states : tuple of str
    scales : ndarray (n,)
        ``x_SI = scales * x_scaled``.
    x0 : ndarray (n,), u0 : float
        Operating point (trimmed valve command ``u0``).
    alpha : float
        Area ratio A_B / A_A (for p_L) [-].
    omega_h, zeta_h : float
        Hydraulic natural frequency [rad/s] and damping [-] (nan if unknown).
    rows : dict of str to ndarray (n,)
        Further measurable outputs that are not states (e.g. the load-cell force
        F_L = k_e (x_p - x_e) + c_e v_p): their SI rows of C.
    row_scales : dict of str to float
        Scale of each of :attr:`rows` [SI] (default: ``max |row_i| scales_i``).
    """

    A: np.ndarray
    B: np.ndarray
    states: tuple = STATE_NAMES
    scales: np.ndarray = None
    x0: np.ndarray = None
    u0: float = 0.0
    alpha: float = 1.0
    omega_h: float = float("nan")
    zeta_h: float = float("nan")
    info: dict = field(default_factory=dict)
    rows: dict = field(default_factory=dict)
    row_scales: dict = field(default_factory=dict)

    def __post_init__(self):
        n = self.A.shape[0]
        if self.scales is None:
            self.scales = np.ones(n)
        if self.x0 is None:
            self.x0 = np.zeros(n)

    def measurement(self, signals) -> np.ndarray:
        """Rows of C (SI) for the named signals (states, p_L = p_A - alpha p_B, or :attr:`rows`)."""
        n = self.A.shape[0]
        rows = []
        for s in signals:
            r = np.zeros(n)
            if s in self.states:
                r[self.states.index(s)] = 1.0
            elif s in self.rows:
                r = np.asarray(self.rows[s], float).reshape(n).copy()
            elif s == "p_L" and "p_A" in self.states and "p_B" in self.states:
                r[self.states.index("p_A")] = 1.0
                r[self.states.index("p_B")] = -self.alpha
            else:
                raise ValueError(f"measured signal {s!r}: expected a state of the model ({', '.join(self.states)})"
                                 f", p_L{''.join(', ' + k for k in self.rows)}")
            rows.append(r)
        return np.array(rows)

    def ss(self, signals=("x_p",)):
        """python-control StateSpace from u_v to the named signals (SI)."""
        import control as ct
        C = self.measurement(signals)
        return ct.ss(self.A, self.B, C, np.zeros((len(signals), 1)), states=list(self.states),
                     inputs=["u_v"], outputs=list(signals))

    def scaled(self):
        """(A_s, B_s, T) with ``x = T x_s``, T = diag(scales)."""
        T = np.diag(self.scales)
        Ti = np.diag(1.0 / self.scales)
        return Ti @ self.A @ T, Ti @ self.B, T


def _get(obj, *names, default=None):
    for n in names:
        if isinstance(obj, dict) and n in obj:
            return obj[n]
        if hasattr(obj, n):
            return getattr(obj, n)
    return default


def _scales_of(model, n):
    sc = _get(model, "scaling")
    if sc is None:
        return None
    if callable(getattr(sc, "states", None)):
        sc = sc.states()
    v = _get(sc, "states", "x", "state") if not isinstance(sc, np.ndarray) else sc
    if v is None and isinstance(sc, (list, tuple, np.ndarray)):
        v = sc
    if v is None:
        return None
    v = np.asarray(v, float).reshape(-1)
    if v.shape == (n, n):
        v = np.diag(v)
    return v if v.size == n else None


def default_scales(states, stroke=1.0, p_s=1.0, omega_v=1.0, v_max=1.0):
    """State scales: x_p by stroke, v_p by v_max, pressures by p_s, spool by 1, spool rate by omega_v."""
    table = {"x_p": stroke, "v_p": v_max, "p_A": p_s, "p_B": p_s, "p_L": p_s, "x_v": 1.0, "v_v": omega_v}
    return np.array([table.get(s, 1.0) for s in states])


def as_point(model) -> LinearPoint:
    """Normalise a linear model (LinearModel-like, StateSpace, or LinearPoint) to a :class:`LinearPoint`."""
    if isinstance(model, LinearPoint):
        return model
    A = np.asarray(_get(model, "A"), float)
    B = np.asarray(_get(model, "B"), float)
    if A.ndim != 2 or A.shape[0] != A.shape[1]:
        raise ValueError(f"linear model A of shape {A.shape}: expected a square matrix (one grid point)")
    n = A.shape[0]
    states = _get(model, "state_names", "state_labels", "states")
    if callable(states):
        states = None
    states = tuple(states) if states is not None and len(states) == n else STATE_NAMES[:n]
    inputs = _get(model, "input_names", "input_labels", "inputs")
    col = 0
    if inputs is not None and not callable(inputs) and "u_v" in list(inputs):
        col = list(inputs).index("u_v")
    B = B.reshape(n, -1)[:, col:col + 1]
    metrics = _get(model, "metrics", default={}) or {}
    scales = _scales_of(model, n)
    x0 = _get(model, "x0")
    u0 = _get(model, "u0", default=0.0)
    op = _get(model, "operating_point", "op")
    if op is not None:
        x0 = _get(op, "states", "x", default=x0)
        u0 = _get(op, "inputs", "u", default=u0)
    u0 = float(np.asarray(u0, float).reshape(-1)[0]) if u0 is not None else 0.0
    alpha = _get(metrics, "alpha", "area_ratio", default=_get(model, "alpha", "area_ratio", default=None))
    if alpha is None:
        # from the force balance row: dv'/dp_A = A_A / m, dv'/dp_B = -A_B / m
        alpha = -A[1, 3] / A[1, 2] if n >= 4 and A[1, 2] != 0 else 1.0
    p = LinearPoint(A=A, B=B, states=states, scales=scales, x0=None if x0 is None else np.asarray(x0, float),
                    u0=u0, alpha=float(alpha), omega_h=float(_get(metrics, "omega_h", default=np.nan)),
                    zeta_h=float(_get(metrics, "zeta_h", default=np.nan)))
    if scales is None:
        p.scales = default_scales(states, stroke=max(abs(p.x0[0]), 0.1) if "x_p" in states else 1.0,
                                  p_s=max(np.max(np.abs(p.x0)), 1e6), omega_v=max(np.max(np.abs(A)) ** 0.5, 1.0))
    return p


# ---------------------------------------------------------------------------
# models at rest straight from the plant (until / besides servo_design.linearization)
# ---------------------------------------------------------------------------
def rest_states(plant, x_p, p_L):
    """Approximate rest operating point (x, u) for piston positions and load pressures (broadcast)."""
    x_p, p_L = np.broadcast_arrays(np.asarray(x_p, float), np.asarray(p_L, float))
    from ..operating import rest_pressures
    p_A, p_B = rest_pressures(plant, p_L)
    z = np.zeros_like(x_p)
    x = np.stack([x_p, z, p_A, p_B, z, z], axis=-1)
    u = np.stack([z, plant.areas[0] * p_L], axis=-1)
    return x, u


def rest_jacobians(plant, x_p, p_L):
    """(A, B_uv, x0, omega_h, zeta_h) at rest with the viscous friction slope only (broadcast)."""
    x, u = rest_states(plant, x_p, p_L)
    A, B = plant.jacobians(x, u)
    A = A.copy()
    # the oil mass enters through d2/dpA = A_A / m_t: recover m_t from it
    m_t = plant.areas[0] / A[..., 1, 2]
    A[..., 1, 1] = -plant.friction.viscous / m_t
    wh = plant.natural_frequency(x)
    zh = plant.friction.viscous / (2 * m_t * wh) + 0 * wh
    return A, B[..., :1], x, wh, zh


@dataclass
class RestModel:
    """A LinearModel-like linear plant at rest (see module docstring)."""

    A: np.ndarray
    B: np.ndarray
    x0: np.ndarray
    scaling: dict
    metrics: dict
    u0: float = 0.0
    state_names: tuple = STATE_NAMES

    @property
    def C(self):
        return np.eye(6)[:1]

    @property
    def D(self):
        return np.zeros((1, 1))

    def ss(self, outputs=("x_p",)):
        return as_point(self).ss(outputs)


def _plant_scales(plant):
    wv = 2 * np.pi * plant.valve.natural_frequency
    v_max = plant.valve.rated_flow * np.sqrt(2) / plant.areas[0]    # ~ no-load speed at full opening
    return default_scales(STATE_NAMES, stroke=plant.cylinder.stroke, p_s=plant.supply.pressure, omega_v=wv,
                          v_max=v_max)


def rest_model(plant, x_p, p_L=0.0) -> RestModel:
    """LinearModel-like plant at rest at ``x_p`` [m] and load pressure ``p_L`` [Pa]."""
    A, B, x, wh, zh = rest_jacobians(plant, x_p, p_L)
    return RestModel(A=A, B=B, x0=x, scaling={"states": _plant_scales(plant)},
                     metrics={"omega_h": float(wh), "zeta_h": float(zh), "alpha": plant.area_ratio})


@dataclass
class RestGrid:
    """LinearGrid-like set of rest models over positions x load pressures."""

    positions: np.ndarray
    load_pressures: np.ndarray
    A: np.ndarray
    B: np.ndarray
    x0: np.ndarray
    scaling: dict
    metrics: dict
    state_names: tuple = STATE_NAMES

    @property
    def shape(self):
        return self.A.shape[:2]

    def model(self, i, j) -> RestModel:
        return RestModel(A=self.A[i, j], B=self.B[i, j], x0=self.x0[i, j], scaling=self.scaling,
                         metrics={k: float(v[i, j]) if np.ndim(v) else v for k, v in self.metrics.items()})

    def ss(self, i, j, outputs=("x_p",)):
        return self.model(i, j).ss(outputs)


def rest_grid(plant, positions, load_pressures) -> RestGrid:
    """:class:`RestGrid` over ``positions`` [m] x ``load_pressures`` [Pa] (one vectorised Jacobian call)."""
    xp, pl = np.meshgrid(np.asarray(positions, float), np.asarray(load_pressures, float), indexing="ij")
    A, B, x, wh, zh = rest_jacobians(plant, xp, pl)
    return RestGrid(positions=np.asarray(positions, float), load_pressures=np.asarray(load_pressures, float),
                    A=A, B=B, x0=x, scaling={"states": _plant_scales(plant)},
                    metrics={"omega_h": wh, "zeta_h": zh, "alpha": plant.area_ratio})


def grid_points(grid):
    """Iterate ``((i, j), LinearPoint)`` over a LinearGrid-like object."""
    A = np.asarray(grid.A)
    n1, n2 = A.shape[:2]
    for i in range(n1):
        for j in range(n2):
            yield (i, j), grid_point(grid, i, j)


def grid_point(grid, i, j) -> LinearPoint:
    """One grid point as a :class:`LinearPoint`."""
    if hasattr(grid, "model"):
        return as_point(grid.model(i, j))
    if hasattr(grid, "point"):
        return as_point(grid.point(i, j))
    return as_point(grid.ss(i, j))
