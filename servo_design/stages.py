"""The design stages of a run over the operating grid: trim and linearize, design every
point, schedule, and the between-point check. The only code that knows the signatures of
:mod:`servo_design.linearization` and :mod:`servo_design.design`.
"""
from __future__ import annotations

from typing import Any

import numpy as np

from .analysis.loops import crossing_dicts, design_at, step_failures, point_step_metrics
from .results import DesignEntry, PointEntry, num_or_none


def point_entries(plant, lin, designs, controllers, load_axis) -> list[PointEntry]:
    ops = lin.ops
    met = lin.metrics
    nx, nl = np.shape(ops.x_p)[:2]
    out = []
    for i in range(nx):
        for j in range(nl):
            vc = {k: np.asarray(met[k])[i, j].tolist() for k in _VALVE_KEYS if k in met}
            p = PointEntry(index=i * nl + j, grid_index=(i, j), x_p=float(ops.x_p[i, j]), p_L=float(ops.p_L[i, j]),
                           p_A=float(ops.p_A[i, j]), p_B=float(ops.p_B[i, j]), x_v=float(ops.x_v[i, j]),
                           F_ext=float(ops.F_ext[i, j]),
                           natural_frequency_hz=float(np.asarray(met["omega_h"])[i, j]) / (2 * np.pi),
                           damping_ratio=float(np.asarray(met["zeta_h"])[i, j]),
                           poles=np.asarray(met["poles"])[i, j], valve_coefficients=vc)
            for c in controllers:
                p.designs[c] = design_entry(designs[c], (i, j), c)
            out.append(p)
    return out


_VALVE_KEYS = ("K_Qx_A", "K_Qp_A", "K_px_A", "K_Qx_B", "K_Qp_B", "K_px_B", "K_Qx_edges", "K_Qp_edges")


def gain_tables(points, c, lin) -> dict[str, np.ndarray]:
    nx, nl = np.shape(lin.ops.x_p)[:2]
    names = []
    for p in points:
        for k in p.designs[c].gains:
            if k not in names:
                names.append(k)
    tab = {k: np.full((nx, nl), np.nan) for k in names}
    for p in points:
        for k, v in p.designs[c].gains.items():
            tab[k][p.grid_index] = v
    return tab


def grid_axes(config) -> tuple[np.ndarray, str, np.ndarray]:
    """(positions [m], load axis "p_L" or "F_ext", loads [Pa or N]) of a config's operating grid."""
    positions = np.asarray(config.grid_positions, float)
    lp = getattr(config, "grid_load_pressures", None)
    lf = getattr(config, "grid_load_forces", None)
    if lp is None and lf is not None:
        return positions, "F_ext", np.asarray(lf, float)
    return positions, "p_L", np.asarray(lp if lp is not None else [0.0], float)


def controller_exports(designs, scheduled, controllers, specs) -> dict[str, dict[str, np.ndarray]]:
    """Per controller the arrays of controllers.npz (:func:`servo_design.outputs.controller_arrays`)."""
    from .outputs import controller_arrays
    return {c: controller_arrays(c, designs[c].mg, scheduled.get(c), specs.sample_time, specs.valve_command_limit)
            for c in controllers if hasattr(designs[c], "mg")}


def trim_and_linearize(plant, positions, loads, load_axis):
    """LinearGrid over positions x loads (servo_design.linearization)."""
    from .linearization import linearize_grid
    return linearize_grid(plant, positions, outputs=("x_p",), **_load_kw(loads, load_axis))


def _load_kw(loads, load_axis) -> dict:
    """The grid's second axis as linearize_grid takes it (load_pressures or load_forces)."""
    return {"load_pressures": loads} if load_axis == "p_L" else {"load_forces": loads}


def corner_grids(plant, positions, loads, load_axis, box) -> list:
    """The plants at the corners of the robustness box (analysis.robust), each trimmed and linearized
    at the grid's operating points: ``[(corner, LinearGrid), ...]`` (empty for an empty box)."""
    from .analysis import robust
    return robust.corner_grids(plant, positions, box, **_load_kw(loads, load_axis))


def robustness_box(config) -> dict:
    """The config's robustness box (``design.robustness``): relative variation per key; empty: none."""
    return dict(getattr(config, "robustness", None) or {})


def config_corners(config, plant, positions, loads, load_axis) -> list:
    """:func:`corner_grids` of the config's robustness box (:func:`robustness_box`; empty: none)."""
    box = robustness_box(config)
    return corner_grids(plant, positions, loads, load_axis, box) if any(v > 0 for v in box.values()) else []


def design_points(lin, specs, method, given=None, corners=()):
    """Designs of ``method`` at every grid point, as an object with ``point(ij, method)``.

    ``given`` (:mod:`servo_design.design.given`): the user's controller named ``method``,
    analysed and checked on the grid like a designed one instead of being designed.
    ``corners`` (:func:`corner_grids`): the robustness box's plants, which a designed P/PI/PID
    keeps its margins on (:func:`servo_design.design.design_grid`, ``robust``).
    """
    if given is not None:
        from .design.given import given_grid
        return _GridDesignPoints(given_grid(lin, specs, given), method, lin, specs)
    try:
        from .design.schedule import design_grid
    except ImportError:
        return _PointwiseDesign(lin, specs, method)
    return _GridDesignPoints(design_grid(lin, specs, [method], robust=[g for _, g in corners] or None), method, lin,
                             specs)


def robustness_check(designs, plant, positions, loads, load_axis, box, controllers, corners=None) -> dict:
    """Every design's sampled loop at the corners of the robustness box (analysis.robust).

    Each corner plant is trimmed and linearized once at the grid's operating points (or taken from
    ``corners``, :func:`corner_grids`); every controller's fixed designs close their sampled loops on it. The failures of the worst
    corners join each point's verdict (``failed``); returns per controller the
    :class:`~servo_design.analysis.robust.RobustResult` (also kept as ``designs[c].robust``).
    """
    from .analysis import robust
    from .design.schedule import sampled_margins_on
    todo = [c for c in controllers if isinstance(designs.get(c), _GridDesignPoints)]
    if corners is None:
        corners = corner_grids(plant, positions, loads, load_axis, box) if todo else []
    corners = list(corners)
    if not corners or not todo:
        return {}
    per = {c: [] for c in todo}
    for _, lin_k in corners:
        for c in todo:
            per[c].append(sampled_margins_on(designs[c].gd, lin_k, c))
    out = {}
    for c in todo:
        res = robust.RobustResult(box=dict(box), corners=[k for k, _ in corners], margins=per[c],
                                  motor=plant.motor is not None)
        d = designs[c]
        for ij in list(d.mg.failed):          # a repeated check replaces the earlier one
            d.mg.failed[ij] = [f for f in d.mg.failed[ij] if not f.startswith(robust.PREFIX)]
            if not d.mg.failed[ij]:
                del d.mg.failed[ij]
        for ij, f in robust.robust_verdict(res, d.specs).items():
            d.mg.failed.setdefault(ij, []).extend(f)
        d.robust = res
        d._cache.clear()              # point views made before carry the old verdict
        out[c] = res
    return out


def schedule_design(grid_design, method, plant=None):
    if isinstance(grid_design, _PointwiseDesign):
        return grid_design.schedule()
    from .design.schedule import schedule
    gd = schedulable(grid_design.gd, grid_design.lin)
    return schedule(gd, method, filter_tau=schedule_filter(gd, method, plant))


def scheduled_controller(config, method: str, plant=None):
    """The scheduled controller of ``method`` as :func:`compute` designs it (``servo-design simulate``).

    The same path as the run: the grid of the config trimmed and linearized,
    ``method`` designed at every point, then scheduled. Returns a
    :class:`~servo_design.controller.DiscreteController`.
    """
    plant = plant if plant is not None else config.build_plant()
    positions, load_axis, loads = grid_axes(config)
    lin = trim_and_linearize(plant, positions, loads, load_axis)
    given = getattr(config, "given_controllers", {}).get(method)
    corners = config_corners(config, plant, positions, loads, load_axis) if given is None else []
    return schedule_design(design_points(lin, config.design_specs(), method, given, corners), method, plant)


#: Time constant of the p_L scheduling filter, in units of 1/omega_c (the slowest crossover over
#: the grid): the scheduling variable moves an order slower than the loop.
SCHEDULE_FILTER_CROSSOVERS = 10.0


def schedule_filter(gd, method, plant=None) -> float:
    """p_L filter time constant [s] of a loop scheduled over load (a p_L axis of 2 or more points); else 0.

    On the raw p_L the held trims step at the midpoints (design.schedule.schedule); with the
    filter they are interpolated. Every loop needs it: a motor's load step limit-cycles without
    it, and so does a cylinder's position loop between grid loads. The industrial example's
    scheduled PID, stepped 5 mm at its own load (p_L = 0, between the grid's -50 and 25 bar),
    kept a 1-4 mm, 30 Hz limit cycle on the raw p_L, as the swinging p_L crossed the -12.5 bar
    midpoint; filtered it settles (tests/test_loops_nonlinear.py). (An earlier choice kept the
    raw p_L for cylinder position loops for a lower LQI overshoot at grid points, where the
    verification ran; between them it was never checked.) ``plant`` is kept for callers.
    """
    if gd.axis_names[1] != "p_L" or len(gd.coords[1]) < 2:
        return 0.0
    wc = np.asarray(gd[method].margins.get("wc", np.nan), float)
    wc = wc[np.isfinite(wc) & (wc > 0)]
    return float(SCHEDULE_FILTER_CROSSOVERS / wc.min()) if wc.size else 0.0


def schedulable(gd, lin):
    """The GridDesign with a measurable second axis.

    A load-force grid is scheduled on the load pressure p_L (measurable from
    p_A, p_B): the trimmed p_L of each force column must be the same at every
    position (within 1 % of p_s) and increasing.
    """
    import dataclasses
    if gd.axis_names[1] != "F_ext":
        return gd
    pl = np.asarray(lin.ops.p_L, float)
    axis = pl.mean(axis=0)
    p_s = float(np.max(np.abs(lin.scaling.x[2])))
    if pl.shape[1] > 1 and not np.all(np.diff(axis) > 0):
        raise ValueError("load-force grid: the trimmed p_L is not increasing with F_ext; cannot schedule on p_L")
    if pl.shape[1] > 1 and np.max(np.abs(pl - axis)) > 0.01 * p_s:   # (one column: no p_L axis to schedule)
        raise ValueError("load-force grid: the trimmed p_L of a force column varies with x_p by more than 1 % "
                         "of p_s; cannot schedule on p_L")
    return dataclasses.replace(gd, axis_names=("x_p", "p_L"), coords=(np.asarray(gd.coords[0], float), axis))


def refined_grid(lin, grid_design, plant):
    """The LinearGrid refined to the midpoints between design points (on the schedule's axes x_p, p_L),
    or None for a design without a grid schedule. Grid point (i, j) sits at (2i, 2j)."""
    if isinstance(grid_design, _PointwiseDesign):
        return None
    gd = schedulable(grid_design.gd, lin)
    pos = refine(np.asarray(gd.coords[0], float))
    q = refine(np.asarray(gd.coords[1], float))
    return trim_and_linearize_kw(plant, pos, {"load_pressures": q})


def check_between(lin, grid_design, plant, method, controller=None, fine=None) -> dict[str, Any]:
    """Scheduled controller (``controller``, else built here) on the linear plants of the grid refined to
    the midpoints between design points (``fine``, else :func:`refined_grid`).

    Returns the summary of results.json's ``between_points`` with ``points``: per failing point of
    the refined grid its ``refined_index`` [a, b] and ``failures`` (texts).
    """
    if isinstance(grid_design, _PointwiseDesign):
        return {}
    from .design.schedule import check_between_points
    gd = schedulable(grid_design.gd, lin)
    fine = fine if fine is not None else refined_grid(lin, grid_design, plant)
    r = check_between_points(gd, fine, method, controller if controller is not None else
                             schedule_design(grid_design, method, plant))
    w = r.worst()
    n = int(np.prod(np.shape(fine.ops.x_p)[:2]))
    return {"ok": bool(r.safe), "n_points": n, "n_failed": len(r.failed),
            "worst": f"PM {w['pm']:.1f} deg, GM {w['gm']:.2f} dB, Ms {w['ms']:.2f}, {w['unstable']} unstable",
            "failures": r.lines()[:20],
            "points": [{"refined_index": [int(a), int(b)], "failures": list(fs)}
                       for (a, b), fs in sorted(r.failed.items())]}


def refine(v: np.ndarray) -> np.ndarray:
    if v.size < 2:
        return v
    return np.sort(np.concatenate([v, (v[1:] + v[:-1]) / 2]))


def trim_and_linearize_kw(plant, positions, kw):
    from .linearization import linearize_grid
    return linearize_grid(plant, positions, outputs=("x_p",), **kw)


class _GridDesignPoints:
    """Per-point view of the design layer's batched GridDesign (one method)."""

    def __init__(self, gd, method, lin, specs):
        self.gd, self.method, self.lin, self.specs = gd, method, lin, specs
        self.mg = gd[method]
        self.robust = None            # analysis.robust.RobustResult, set by robustness_check
        self._cache: dict = {}

    def point(self, ij, method=None):
        ij = tuple(int(v) for v in ij)
        if ij not in self._cache:
            self._cache[ij] = _PointDesign(self, ij)
        return self._cache[ij]


class _Ops:
    """Attribute bag (analysis figures of a point)."""

    def __init__(self, **kw):
        self.__dict__.update(kw)


class _PointDesign:
    """Design-like object (gains, system, controller, analysis, meets_specs, failed_specs) at one point."""

    def __init__(self, owner: _GridDesignPoints, ij):
        import control as ct
        from .controller import DiscreteController
        mg, specs, (i, j) = owner.mg, owner.specs, ij
        self.method = owner.method
        self.gains = {k: float(v[i, j]) for k, v in mg.gains.items()}
        self.info = {"inputs": list(mg.inputs)}
        self.system = ct.ss(mg.A[i, j], mg.B[i, j], mg.C[i, j], mg.D[i, j], inputs=list(mg.inputs),
                            outputs=["u_v"])
        aw = None
        if self.method in ("pi", "pid", "lqi", "state_feedback") and mg.Ad.shape[-1]:
            aw = np.zeros(mg.Ad.shape[-1])
            aw[0 if self.method in ("pi", "pid") else -1] = min(1.0, specs.sample_time * 10.0)
        if hasattr(mg, "local_controller"):
            # exact from z0 = 0 at the point's trim: observer and filter offsets enter through "one"
            self.controller = mg.local_controller(i, j, specs.sample_time, specs.valve_command_limit)
        else:
            self.controller = DiscreteController(f"{self.method}-local", specs.sample_time, tuple(mg.inputs),
                                                 mg.Ad[i, j], mg.Bd[i, j], mg.Cd[i, j], mg.Dd[i, j],
                                                 u_limit=specs.valve_command_limit,
                                                 u_offset=float(mg.u_offset[i, j]), Aw=aw)
        m = {k: np.asarray(v)[i, j] for k, v in mg.margins.items()}
        self.analysis = _Ops(gain_margin_db=float(m["gm"]), upper_gain_margin_db=float(m["gm_up"]),
                             phase_margin_deg=float(m["pm"]), crossover_hz=float(m["wc"]) / (2 * np.pi),
                             phase_crossover_hz=float(m["wpc"]) / (2 * np.pi),
                             bandwidth_hz=float(m["bw"]) / (2 * np.pi), ms=float(m["ms"]),
                             disk_margin=float(m["dmargin"]), stable=bool(m["stable"]), step=None,
                             crossings=crossing_dicts(mg.crossings, i, j))
        md = {k: np.asarray(v)[i, j] for k, v in (mg.margins_discrete or {}).items()}
        self.sampled = None if not md else {
            "gain_margin_db": float(md["gm"]), "phase_margin_deg": float(md["pm"]),
            "crossover_hz": float(md["wc"]) / (2 * np.pi), "phase_crossover_hz": float(md["wpc"]) / (2 * np.pi),
            "bandwidth_hz": float(md["bw"]) / (2 * np.pi), "sensitivity_peak": float(md["ms"]),
            "disk_margin": float(md["dmargin"]), "stable": bool(md["stable"]),
            "computation_delay": int(getattr(specs, "computation_delay", 0)),
            "crossings": crossing_dicts(mg.crossings_discrete, i, j)}
        self.robustness = owner.robust.worst(i, j) if owner.robust is not None else None
        self.failed_specs = list(mg.failed.get((i, j), []))
        if self.analysis.stable:
            self.analysis.step = point_step_metrics(owner.lin, ij, self, getattr(specs, "controlled", "x_p"))
            self.failed_specs += step_failures(self.analysis.step, specs, self.failed_specs)
        self.meets_specs = not self.failed_specs


def design_entry(grid_design, ij, method) -> DesignEntry:
    d = design_at(grid_design, ij, method)
    a = d.analysis
    st = getattr(a, "step", None)
    step = {"rise_time_s": num_or_none(getattr(st, "rise_time_s", None)),
            "overshoot_pct": num_or_none(getattr(st, "overshoot_pct", None)),
            "settling_time_s": num_or_none(getattr(st, "settling_time_s", None))}
    sm = getattr(d, "sampled", None)
    if sm is not None:
        sm = {k: (bool(v) if k == "stable" else v if k == "crossings" else int(v) if k == "computation_delay"
                  else num_or_none(v)) for k, v in sm.items()}
    return DesignEntry(controller=method, gains={k: float(v) for k, v in d.gains.items()},
                       gain_margin_db=num_or_none(a.gain_margin_db), phase_margin_deg=num_or_none(a.phase_margin_deg),
                       crossover_hz=num_or_none(a.crossover_hz), bandwidth_hz=num_or_none(a.bandwidth_hz),
                       sensitivity_peak=num_or_none(getattr(a, "ms", None)),
                       disk_margin=num_or_none(getattr(a, "disk_margin", None)),
                       robustness=_robust_json(getattr(d, "robustness", None)), step=step,
                       meets_specs=bool(d.meets_specs), failed_specs=list(d.failed_specs), sampled=sm,
                       crossings=list(getattr(a, "crossings", None) or []))


def _robust_json(w):
    """The worst corners (RobustResult.worst) with non-finite figures as None."""
    if w is None:
        return None
    return {k: (num_or_none(v) if isinstance(v, float) else v) for k, v in w.items()}


class _PointwiseDesign:
    """One design per grid point with the per-point design functions; schedule by stacking."""

    def __init__(self, lin, specs, method):
        from . import design as dz
        nx, nl = lin.shape
        if method in ("pid", "pi", "p") and hasattr(dz, "design_pid"):
            fn = lambda m: dz.pid.design_pid(m, specs, kind=method)  # noqa: E731   (the undeprecated one)
        else:
            raise ValueError(f"controller {method!r}: no design function available in servo_design.design")
        self.lin, self.specs, self.method = lin, specs, method
        self.points = {(i, j): fn(lin.model(i, j)) for i in range(nx) for j in range(nl)}

    def point(self, ij, method):
        return self.points[tuple(ij)]

    def schedule(self):
        """Multilinear interpolation of the stacked local controller matrices over (x_p, p_L)."""
        from .controller import DiscreteController
        nx, nl = self.lin.shape
        c0 = self.points[(0, 0)].controller
        mats = [np.array([[getattr(self.points[(i, j)].controller, m) for j in range(nl)] for i in range(nx)])
                for m in ("Ad", "Bd", "Cd", "Dd")]
        axis = np.asarray(self.lin.ops.p_L[0, :], float)
        if nl > 1 and np.all(np.diff(axis) > 0):
            sched, grid = ("x_p", "p_L"), (np.asarray(self.lin.positions, float), axis)
        else:
            sched, grid = ("x_p",), (np.asarray(self.lin.positions, float),)
            mats = [M[:, 0] for M in mats]
        return DiscreteController(f"{self.method}_scheduled", c0.sample_time, c0.inputs, *mats, schedule=sched,
                                  schedule_grid=grid, u_limit=c0.u_limit, u_offset=c0.u_offset, Aw=c0.Aw)
