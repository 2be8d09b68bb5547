"""Which grid points get detail pages (``report.detail_points``) and how points are labelled.

Detail points (per-point Bode, root locus, pole-zero and step figures): the config's
``detail_points`` is ``"all"``, ``"corners"``, ``"centre"``, an integer count, or a list of
flat point indices or ``[x_p, load]`` coordinate pairs (nearest grid point). ``"all"`` means
every point when the grid holds at most :data:`MAX_DETAIL_ALL` points; otherwise the four
corners and the centre of the grid, plus the worst-case point.
"""
from __future__ import annotations


import numpy as np

from .results import PointEntry, unique
from .sim.scenarios import signal_at_rest


#: ``detail_points: all`` expands to every point up to this many grid points.
MAX_DETAIL_ALL = 6


def select_detail_points(spec, positions, loads, points: list[PointEntry] | None = None,
                         mode: str | None = None) -> tuple[list[int], str]:
    """Flat indices of the detail points and the rule used (see module docstring).

    ``spec`` is ``"all"``, ``"corners"``, ``"centre"``, ``"none"``, a count,
    or a list of flat indices, ``(i, j)`` integer grid-index pairs or
    ``(x_p, load)`` float coordinate pairs. ``mode`` is the config layer's
    ``detail_points_mode`` (its ``spec`` is then already a list of (i, j)).
    """
    nx, nl = len(positions), len(loads)
    n = nx * nl

    def flat(i, j):
        if not (0 <= int(i) < nx and 0 <= int(j) < nl):
            raise ValueError(f"report.detail_points: [{i}, {j}]: expected indices within the {nx} x {nl} grid")
        return int(i) * nl + int(j)

    def corners_centre():
        return unique([flat(0, 0), flat(0, nl - 1), flat(nx - 1, 0), flat(nx - 1, nl - 1),
                        flat(nx // 2, nl // 2)])

    worst = []
    if points:
        fails = [p for p in points if any(not d.meets_specs for d in p.designs.values())]
        if fails:
            pm = [(min((d.phase_margin_deg if d.phase_margin_deg is not None else -1e9)
                       for d in p.designs.values()), p.index) for p in fails]
            worst = [min(pm)[1]]
    if mode is not None:
        spec = {"all": "all", "none": "none"}.get(mode, spec)
    if spec is None or spec == "all":
        if n <= MAX_DETAIL_ALL:
            return list(range(n)), f"all {n} grid points"
        extra = [w for w in worst if w not in corners_centre()]
        return unique(corners_centre() + worst), (
            f"'all' would give {n} points (more than {MAX_DETAIL_ALL}); shown: the grid corners and centre"
            + (" and the worst-case point" if extra else ""))
    if spec == "none":
        return [], "none"
    if spec in ("corners", "centre", "center"):
        idx = [flat(nx // 2, nl // 2)] if spec != "corners" else corners_centre()[:4]
        return unique(idx), spec
    if isinstance(spec, int) and not isinstance(spec, bool):
        base = unique(corners_centre() + worst + list(range(n)))
        return sorted(base[:max(1, min(spec, n))]), f"{spec} points (corners, centre, worst case first)"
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
        label = "the grid corners" if mode == "corners" else "as configured"
        return unique(out), label
    raise ValueError(f"report.detail_points = {spec!r}: expected 'all', 'corners', 'centre', a count or a list")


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
