"""Which grid points get detail pages (``report.detail_points``) and how points are labelled.

Detail points (per-point Bode, |S| and |T|, root locus and step figures): the config's
``detail_points`` is

- ``"corners"`` (the default): the grid corners, plus each controller's worst point, plus every
  failing point, by severity, up to ``report.detail_cap`` points (:data:`DETAIL_CAP`);
- ``"all"``: every grid point, whatever the cap (the workflow warns above :data:`MANY_DETAILS`);
- ``"centre"``, ``"none"``, an integer count, or a list of flat point indices, ``(i, j)`` index
  pairs or ``[x_p, load]`` coordinate pairs (nearest grid point): exactly those.

The *worst point* of a controller is :func:`servo_design.results.worst_point`: the failing point
with the most failed verdict categories, then the largest severity (how far the worst item is off
its spec, achieved / limit), then the smallest |phase margin|; with no failing point, the point of
smallest |phase margin|. Failing points beyond the corners and worst points are taken by the same
order (their worst controller counts).
"""
from __future__ import annotations


import numpy as np

from .results import PointEntry, severity_key, unique, worst_point
from .sim.scenarios import signal_at_rest


#: Default of ``report.detail_cap``: the most detail points the default choice gives.
DETAIL_CAP = 8
#: ``detail_points: all`` above this many points draws every one, with a warning.
MANY_DETAILS = 20


def corner_indices(nx: int, nl: int) -> list[int]:
    """Flat indices of the grid corners (fewer on a one-wide axis)."""
    return unique([0, nl - 1, (nx - 1) * nl, nx * nl - 1])


def select_detail_points(spec, positions, loads, points: list[PointEntry] | None = None,
                         mode: str | None = None, cap: int = DETAIL_CAP,
                         controllers: list[str] | None = None) -> tuple[list[int], str]:
    """Flat indices of the detail points (ascending for a rule, in order for a list) and the rule used.

    ``spec`` is ``"all"``, ``"corners"``, ``"centre"``, ``"none"``, a count,
    or a list of flat indices, ``(i, j)`` integer grid-index pairs or
    ``(x_p, load)`` float coordinate pairs. ``mode`` is the config layer's
    ``detail_points_mode`` (its ``spec`` is then already a list of (i, j)).
    ``points`` carry the verdict (``meets_specs``, ``failures``) the default
    choice ranks by; ``cap`` bounds that choice (module docstring).
    """
    nx, nl = len(positions), len(loads)
    n = nx * nl

    def flat(i, j):
        if not (0 <= int(i) < nx and 0 <= int(j) < nl):
            raise ValueError(f"report.detail_points: [{i}, {j}]: expected indices within the {nx} x {nl} grid")
        return int(i) * nl + int(j)

    if mode is not None:
        spec = {"all": "all", "none": "none", "corners": "corners"}.get(mode, spec)
    if spec == "all":
        return list(range(n)), f"all {n} grid points (detail_points: all)"
    if spec == "none":
        return [], "none"
    if spec in ("centre", "center"):
        return [flat(nx // 2, nl // 2)], "the grid centre"
    if spec is None or spec == "corners":
        return severity_choice(points or [], nx, nl, cap, controllers)
    if isinstance(spec, int) and not isinstance(spec, bool):
        base = unique([flat(nx // 2, nl // 2)] + ranked(points or [], nx, nl, controllers)[0] + list(range(n)))
        return sorted(base[:max(1, min(spec, n))]), f"{spec} points (centre, worst and failing points first)"
    if isinstance(spec, (list, tuple)):
        out = []
        for item in spec:
            if isinstance(item, (list, tuple)) and len(item) == 2:
                if all(isinstance(v, (int, np.integer)) and not isinstance(v, bool) for v in item):
                    out.append(flat(*item))
                else:
                    i = int(np.argmin(np.abs(np.asarray(positions) - float(item[0]))))
                    j = int(np.argmin(np.abs(np.asarray(loads) - float(item[1]))))
                    out.append(flat(i, j))
            else:
                k = int(item)
                if not 0 <= k < n:
                    raise ValueError(f"report.detail_points: index {k}: expected 0 ... {n - 1}")
                out.append(k)
        return unique(out), "as configured (detail_points: a list)"
    raise ValueError(f"report.detail_points = {spec!r}: expected 'all', 'corners', 'centre', a count or a list")


def ranked(points: list[PointEntry], nx: int, nl: int,
           controllers: list[str] | None = None) -> tuple[list[int], list[int]]:
    """(each controller's worst point, then the corners, then the other failing points by severity;
    the failing points by severity) as flat indices. A point's severity is its worst controller's."""
    ctrls = controllers if controllers is not None else unique([c for p in points for c in p.designs])
    worst = unique([w for w in (worst_point([(p, p.designs[c]) for p in points if c in p.designs])
                                for c in ctrls) if w is not None])
    failing = [p.index for p in sorted((p for p in points if any(not d.meets_specs for d in p.designs.values())),
                                       key=lambda p: (min(severity_key(d) for d in p.designs.values()), p.index))]
    return unique(worst + corner_indices(nx, nl) + failing), failing


def severity_choice(points: list[PointEntry], nx: int, nl: int, cap: int,
                    controllers: list[str] | None = None) -> tuple[list[int], str]:
    """The default choice: the first ``cap`` of :func:`ranked` (ascending), and the rule in words
    (naming the failing points the cap left out)."""
    order, failing = ranked(points, nx, nl, controllers)
    chosen = order[:max(int(cap), 0)]
    left = [k for k in failing if k not in chosen]
    rule = (f"the grid corners, each controller's worst point and every failing point, at most "
            f"{cap} (report.detail_cap)")
    if left:
        rule += (f"; {len(left)} failing point{'s' if len(left) > 1 else ''} beyond the cap not shown: "
                 + ", ".join(f"#{k}" for k in left[:12]) + (", ..." if len(left) > 12 else "")
                 + " (raise report.detail_cap or set detail_points: all)")
    return sorted(chosen), rule


def detail_reasons(indices: list[int], points: list[PointEntry], controllers: list[str], nx: int, nl: int,
                   labels: dict[str, str] | None = None) -> dict[int, str]:
    """Why each detail point is shown: corner, worst point of a controller, failing (which controllers)."""
    labels = labels or {}
    corners = set(corner_indices(nx, nl))
    worst = {c: worst_point([(p, p.designs[c]) for p in points if c in p.designs]) for c in controllers}
    out = {}
    for k in indices:
        why = ["grid corner"] if k in corners else []
        why += [f"worst point of {labels.get(c, c)}" for c in controllers if worst[c] == k]
        p = points[k]
        fails = [f"{labels.get(c, c)} ({', '.join(p.designs[c].failed_categories)})" for c in controllers
                 if c in p.designs and not p.designs[c].meets_specs]
        if fails:
            why.append("fails: " + "; ".join(fails))
        out[k] = ", ".join(why) or "as configured"
    return out


def refined_point(fine, ab: tuple[int, int]) -> PointEntry:
    """The operating point of refined-grid index ``ab`` as a (design-less) :class:`PointEntry`
    (``fine``: :func:`servo_design.stages.refined_grid`; index -1, not a grid point)."""
    a, b = ab
    ops = fine.ops
    return PointEntry(index=-1, grid_index=(a, b), x_p=float(ops.x_p[a, b]), p_L=float(ops.p_L[a, b]),
                      p_A=float(ops.p_A[a, b]), p_B=float(ops.p_B[a, b]), x_v=float(ops.x_v[a, b]),
                      F_ext=float(ops.F_ext[a, b]), natural_frequency_hz=float("nan"), damping_ratio=float("nan"),
                      poles=np.zeros(0), valve_coefficients={})


def refined_label(fine, ab: tuple[int, int], plant=None) -> str:
    """Label of refined-grid index ``ab`` in the verdict's texts: :func:`point_label` of its
    operating point without the ``#index: `` ("x_p = 150.0 mm, p_L = -12.5 bar")."""
    if fine is None:
        return f"refined point {tuple(ab)}"
    return point_label(refined_point(fine, ab), "p_L", plant).split(": ", 1)[-1]


def point_label(p: PointEntry, load_axis: str, plant=None) -> str:
    """Human label of a point in engineering units (``plant`` a motor: load torque; with an
    environment spring: the force on it at rest, F_L)."""
    if plant is not None and plant.is_motor:
        load = f"p_L = {p.p_L / 1e5:.1f} bar" if load_axis == "p_L" else f"load torque {p.F_ext:.3g} N·m"
        return f"#{p.index}: {load}"
    load = f"p_L = {p.p_L / 1e5:.1f} bar" if load_axis == "p_L" else f"F = {p.F_ext / 1e3:.2f} kN"
    if plant is not None and plant.environment.stiffness > 0:
        load += f", F_L = {signal_at_rest(plant, p, 'F_L') / 1e3:.2f} kN"
    return f"#{p.index}: x_p = {p.x_p * 1e3:.1f} mm, {load}"
