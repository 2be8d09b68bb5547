"""Gain schedules of a grid design and their check between grid points.

:func:`schedule` turns one method's local designs into a gain-scheduled
:class:`DiscreteController` over (x_p, p_L), interpolated multilinearly with
nearest-value hold outside. :func:`check_between_points` analyses that scheduled
controller on plants of a refined grid, which shows whether interpolating between the
designs is safe; :func:`sampled_margins_on` analyses the sampled designs on the plants of
another grid of the same shape.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..controller import DiscreteController, grid_weights
from .griddata import _for_loop, _grid_data
from .gridanalysis import _analyze_batch, _failures
from .gridresult import GridDesign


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
