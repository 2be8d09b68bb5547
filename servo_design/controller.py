"""The sampled-data controller form shared by the design layer and the simulator.

Every design (PID, state feedback, LQI, fixed or gain-scheduled) is realised
as a :class:`DiscreteController`: a discrete state-space system run at
``sample_time`` with zero-order hold on its output,

    z[k+1] = Ad(s) z[k] + Bd(s) w[k] + Aw (sat(u[k]) - u[k])
    u[k]   = u_offset + Cd(s) z[k] + Dd(s) w[k]

where ``w = [signals named in inputs]`` (``r``, ``r_dot`` reference position
and velocity; measured plant signals ``x_p``, ``v_p``, ``p_A``, ``p_B``,
``p_L``, ``x_v``, ``v_v``; ``one``, the constant 1, which carries an offset
that varies over the schedule, such as the trimmed valve opening of each grid
point) and ``s`` the scheduling variables. Scheduled
matrices are tabulated on a grid and interpolated multilinearly, holding the
nearest value outside the grid. Gains that change with ``s`` act on the
*input* of an integrator (in ``Bd``), never on its state, so a changing Ki
does not kick the output.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .physics._jit import jitable

SIGNALS = ("r", "r_dot", "x_p", "v_p", "p_A", "p_B", "p_L", "x_v", "v_v", "F_L", "p_L_f", "one")


@dataclass(frozen=True)
class DiscreteController:
    """A (possibly gain-scheduled) discrete controller, see module docstring.

    Parameters
    ----------
    name : str
    sample_time : float
        [s]
    inputs : tuple of str
        Names (from :data:`SIGNALS`) of the entries of w.
    Ad, Bd, Cd, Dd : ndarray
        Shapes ``grid + (nz, nz)``, ``grid + (nz, nw)``, ``grid + (1, nz)``,
        ``grid + (1, nw)``; ``grid = ()`` for a fixed controller. ``nz`` may be 0.
    schedule : tuple of str
        Scheduling variables (signal names), one per grid axis.
    schedule_grid : tuple of ndarray
        Increasing coordinates of each grid axis [SI].
    u_limit : float
        Valve-command saturation |u| <= u_limit [-].
    u_offset : float
        Constant command added to the output (trimmed valve opening) [-].
    Aw : ndarray or None
        Anti-windup (back-calculation) gain, shape (nz,); None for none.
    schedule_tau : float
        Time constant of the first-order filter that makes the signal ``p_L_f`` from ``p_L``
        (a slow scheduling variable) [s]; 0: ``p_L_f`` is ``p_L``.
    z0 : ndarray or None
        Initial controller state, shape (nz,) (e.g. an observer started at the
        operating point); None for zeros.
    """

    name: str
    sample_time: float
    inputs: tuple
    Ad: np.ndarray
    Bd: np.ndarray
    Cd: np.ndarray
    Dd: np.ndarray
    schedule: tuple = ()
    schedule_grid: tuple = ()
    schedule_tau: float = 0.0
    u_limit: float = 1.0
    u_offset: float = 0.0
    Aw: np.ndarray | None = None
    z0: np.ndarray | None = None
    info: dict = field(default_factory=dict, compare=False)

    def __post_init__(self):
        if not self.sample_time > 0:
            raise ValueError(f"{self.name}: sample_time = {self.sample_time!r}: expected > 0 s")
        for s in self.inputs + self.schedule:
            if s not in SIGNALS:
                raise ValueError(f"{self.name}: unknown signal {s!r}: expected one of {', '.join(SIGNALS)}")
        if len(self.schedule) != len(self.schedule_grid):
            raise ValueError(f"{self.name}: {len(self.schedule)} scheduling variables but "
                             f"{len(self.schedule_grid)} grid axes")

    @property
    def n_states(self) -> int:
        return self.Ad.shape[-1]

    def matrices_at(self, sigma=()) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(Ad, Bd, Cd, Dd) at scheduling values ``sigma`` (multilinear, nearest hold outside)."""
        if not self.schedule:
            return self.Ad, self.Bd, self.Cd, self.Dd
        idx, wts = grid_weights(self.schedule_grid, np.asarray(sigma, float))
        out = []
        for M in (self.Ad, self.Bd, self.Cd, self.Dd):
            acc = np.zeros(M.shape[len(self.schedule):])
            for i, w in zip(idx, wts):
                acc = acc + w * M[i]
            out.append(acc)
        return tuple(out)


def grid_weights(axes, sigma):
    """Corner indices and weights of multilinear interpolation on a grid.

    Values outside an axis are clamped to its ends (nearest-value hold).

    Returns
    -------
    list of tuple, list of float
    """
    corners = [((), 1.0)]
    for ax, s in zip(axes, sigma):
        ax = np.asarray(ax, float)
        if ax.size == 1:
            corners = [(c + (0,), w) for c, w in corners]
            continue
        i, t = axis_position(ax, float(s))
        corners = [(c + (i,), w * (1 - t)) for c, w in corners] + [(c + (i + 1,), w * t) for c, w in corners]
    return [c for c, _ in corners], [w for _, w in corners]


@jitable
def axis_position(ax, s):
    """Cell index ``i`` and fraction ``t`` in [0, 1] of ``s`` on an increasing axis, clamped."""
    n = ax.shape[0]
    if s <= ax[0]:
        return 0, 0.0
    if s >= ax[n - 1]:
        return n - 2, 1.0
    i = np.searchsorted(ax, s) - 1
    return i, (s - ax[i]) / (ax[i + 1] - ax[i])


def open_loop(sample_time: float, u_limit: float = 1.0) -> DiscreteController:
    """The open-loop "controller": ``u_v[k] = r[k]``, no states, no feedback.

    With a scenario whose reference is the valve command itself
    (:class:`servo_design.sim.scenarios.SampledScenario` with ``signal="u_v"``),
    :func:`servo_design.sim.closed_loop.simulate` then applies a given command
    time series to the plant, sampled at ``sample_time`` [s] and held (ZOH),
    saturated at ``|u_v| <= u_limit`` like any controller's output.
    """
    return DiscreteController("open_loop", float(sample_time), ("r",), Ad=np.zeros((0, 0)), Bd=np.zeros((0, 1)),
                              Cd=np.zeros((1, 0)), Dd=np.ones((1, 1)), u_limit=float(u_limit),
                              info={"open_loop": True})


def with_computation_delay(Ad, Bd, Cd, Dd, delay: int):
    """A sampled controller whose output reaches the valve ``delay`` samples late, as one realisation.

    A PLC or servo drive computes ``u_c[n] = Cd z[n] + Dd w[n]`` from the samples of step n
    and writes it at the next tick: ``u[n] = u_c[n - delay]``. The delay becomes ``delay``
    extra states appended after ``z`` (a shift register ``q``):

        z[n+1]  = Ad z[n] + Bd w[n]
        q1[n+1] = Cd z[n] + Dd w[n],   q(k+1)[n+1] = qk[n]
        u[n]    = q_delay[n]

    so the result has no direct feedthrough. Works on leading (grid) axes; ``delay = 0``
    returns the matrices unchanged. Offsets added to ``u`` outside (``u_offset``, the
    trimmed valve opening) are constants and are not delayed.

    Parameters
    ----------
    Ad, Bd, Cd, Dd : ndarray
        Shapes ``(..., nz, nz)``, ``(..., nz, nw)``, ``(..., 1, nz)``, ``(..., 1, nw)``.
    delay : int
        Computation delay [samples], >= 0.

    Returns
    -------
    tuple of ndarray
        ``(Ad, Bd, Cd, Dd)`` with ``nz + delay`` states.
    """
    d = int(delay)
    if d != delay or d < 0:
        raise ValueError(f"computation delay = {delay!r}: expected a whole number of samples >= 0")
    if d == 0:
        return Ad, Bd, Cd, Dd
    Ad, Bd, Cd, Dd = (np.asarray(M, float) for M in (Ad, Bd, Cd, Dd))
    lead, nz, nw = Ad.shape[:-2], Ad.shape[-1], Bd.shape[-1]
    n = nz + d
    A = np.zeros(lead + (n, n))
    A[..., :nz, :nz] = Ad
    A[..., nz, :nz] = Cd[..., 0, :]
    for k in range(1, d):
        A[..., nz + k, nz + k - 1] = 1.0
    B = np.zeros(lead + (n, nw))
    B[..., :nz, :] = Bd
    B[..., nz, :] = Dd[..., 0, :]
    C = np.zeros(lead + (1, n))
    C[..., 0, n - 1] = 1.0
    return A, B, C, np.zeros(lead + (1, nw))
