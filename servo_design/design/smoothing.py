"""Smooth gain schedules: each grid point's candidate design chosen with its neighbours in view.

The grid designs (:func:`servo_design.design.schedule.design_grid`) try a short list of
candidates per point (PID integral-corner caps, LQ weights, pole-placement bandwidths).
Picking at each point the first candidate that meets the specs makes the schedule
zig-zag: neighbouring points settle on different candidates, and an interpolated
controller between them is neither. Here the pick is a small labelling problem:

* a candidate's *tier* at a point says how much of the check it passes (0 everything,
  1 the margins, 2 not even those; :func:`closest_tiers`), and within tiers 1 and 2 a
  fallback score ranks them (how far from the specs; the phase margin); the best tier
  and score available at a point are never given up for smoothness;
* among the candidates of that tier, the fewest gains whose sign differs from a
  neighbour's (a gain changes sign between neighbours only when every candidate of the
  tier requires it; gains below :data:`SIGN_FLOOR` of their largest |value| are ignored);
* then the smallest sum over neighbours and gains of ``|g - g_nb| / max|g|``;
* then the candidate order (the design's own preference).

:func:`pick_point` makes that choice for one point from its candidates and its
neighbours' chosen gains, so one point's design can be reproduced alone;
:func:`smooth_pick` solves the whole grid by continuation from the candidate that passes
at the most points, then sweeps of :func:`pick_point` until no pick changes (a fixed
point: every pick is what :func:`pick_point` gives with the final neighbours).
"""
from __future__ import annotations

import numpy as np

#: Gains below this fraction of their largest |value| take no part in sign comparisons.
SIGN_FLOOR = 1e-3
#: Sweeps of the grid before the smoothing gives up (it stops earlier at a fixed point).
MAX_SWEEPS = 50


def closest_tiers(ok, full, pm, shortfall) -> tuple[np.ndarray, np.ndarray]:
    """Tiers and fallback scores (n_cand, N) ranking the candidates by how close they come to the specs.

    Tier 0: everything met; tier 1: the margins met (with the robustness corners), ranked by
    ``shortfall``, the largest relative miss over bandwidth, overshoot and settling (a candidate
    1.2 times too slow to settle beats one overshooting 4 times the limit, whichever spec that
    is); tier 2: the margins missed, ranked by the largest phase margin. Lower ranks first.
    """
    ok, full = np.asarray(ok, bool), np.asarray(full, bool)
    tier = np.where(full, 0, np.where(ok, 1, 2))
    pm = np.where(np.isfinite(pm), pm, -1e6)
    score = np.where(tier == 0, 0.0, np.where(tier == 1, np.nan_to_num(shortfall, posinf=1e6), -pm))
    return tier, score


def grid_neighbours(shape) -> list[list[int]]:
    """Flat indices of the 4-neighbours of every point of a grid of ``shape`` (n1, n2)."""
    n1, n2 = shape
    out = []
    for i in range(n1):
        for j in range(n2):
            out.append([a * n2 + b for a, b in ((i - 1, j), (i + 1, j), (i, j - 1), (i, j + 1))
                        if 0 <= a < n1 and 0 <= b < n2])
    return out


def _sign(v, floor):
    return np.where(np.abs(v) < floor, 0.0, np.sign(v))


def point_costs(tier, cand_gains: dict, neighbour_gains, fallback=None) -> np.ndarray:
    """Lexicographic cost rows ``(tier, fallback, sign changes, distance, order)`` of each candidate
    at one point (``fallback``: the score of :func:`closest_tiers`, default 0).

    Parameters
    ----------
    tier : array_like (n_cand,)
        The candidates' tiers at the point.
    cand_gains : dict of str to array_like (n_cand,)
        Each gain of each candidate at the point (SI).
    neighbour_gains : sequence of dict of str to float
        The chosen gains of the point's neighbours (empty: no neighbours).

    Returns
    -------
    ndarray (n_cand, 4)
    """
    tier = np.asarray(tier, float)
    n = tier.size
    flips = np.zeros(n)
    dist = np.zeros(n)
    for name, v in cand_gains.items():
        v = np.asarray(v, float)
        nb = np.array([float(g[name]) for g in neighbour_gains if name in g], float)
        if nb.size == 0:
            continue
        # the scale is local (the point's candidates and its neighbours), so that the
        # choice at a point needs nothing but that point and its neighbours
        scale = float(np.max(np.abs(np.concatenate([v[np.isfinite(v)], nb[np.isfinite(nb)], [0.0]]))))
        if not scale > 0:
            continue
        s_v, s_nb = _sign(v, SIGN_FLOOR * scale), _sign(nb, SIGN_FLOOR * scale)
        flips += np.sum((s_v[:, None] * s_nb[None, :]) < 0, axis=1)
        d = np.abs(v[:, None] - nb[None, :]) / scale
        dist += np.sum(np.where(np.isfinite(d), d, 1e3), axis=1)
    fb = np.zeros(n) if fallback is None else np.asarray(fallback, float)
    return np.stack([tier, fb, flips, np.round(dist, 12), np.arange(n, dtype=float)], axis=1)


def pick_point(tier, cand_gains: dict, neighbour_gains, fallback=None) -> int:
    """The candidate chosen at one point (see the module docstring): lexicographic minimum of
    :func:`point_costs`."""
    c = point_costs(tier, cand_gains, neighbour_gains, fallback)
    return int(np.lexsort(c.T[::-1])[0])


def smooth_pick(tier, gains_of, shape, order=None, fallback=None) -> np.ndarray:
    """Per point the chosen candidate, smooth over the grid.

    Parameters
    ----------
    tier : ndarray (n_cand, N)
        :func:`tiers` of every candidate at every point (flat over the grid ``shape``).
    gains_of : callable
        ``gains_of(k) -> dict of str to ndarray (N,)``: the gains of candidate k.
    shape : tuple
        (n1, n2) of the grid.
    order : sequence of int, optional
        Preference order of the candidates (default 0, 1, ...).
    fallback : ndarray (n_cand, N), optional
        the score of :func:`closest_tiers` of every candidate at every point.

    Returns
    -------
    ndarray (N,) of int
        Candidate index per point.
    """
    tier = np.asarray(tier)
    n_cand, N = tier.shape
    order = list(range(n_cand)) if order is None else list(order)
    t = tier[order]                                             # rows in preference order
    fb = np.zeros(t.shape) if fallback is None else np.asarray(fallback, float)[order]
    G = [gains_of(k) for k in order]
    names = list(G[0])
    cand = {g: np.stack([np.asarray(Gk[g], float).reshape(N) for Gk in G]) for g in names}   # (n_cand, N)
    best = np.min(t, axis=0)
    # continuation from a reference: the candidate that passes everything at the most points,
    # wherever it reaches its point's best tier; elsewhere the first of the best tier
    ref = int(np.argmax(np.sum(t == 0, axis=1)))
    pick = np.where(t[ref] == best, ref, np.argmax(t == best[None, :], axis=0))
    nbrs = grid_neighbours(shape)
    for _ in range(MAX_SWEEPS):
        changed = False
        for q in range(N):
            nb = [{g: cand[g][pick[p], p] for g in names} for p in nbrs[q]]
            k = pick_point(t[:, q], {g: cand[g][:, q] for g in names}, nb, fb[:, q])
            if k != pick[q]:
                pick[q], changed = k, True
        if not changed:
            break
    return np.asarray(order)[pick]


def _grid_gains(gains: dict):
    """(name, values (n1, n2), largest |value|) of each gain tabulated over the grid."""
    for name, v in gains.items():
        v = np.asarray(v, float)
        if v.ndim == 2:
            yield name, v, float(np.nanmax(np.abs(v))) if v.size else 0.0


def gain_jumps(gains: dict) -> dict:
    """Per gain the largest change between neighbouring grid points, relative to the gain's
    largest |value| on the grid (0 for a gain that is zero everywhere or a single point).

    Parameters
    ----------
    gains : dict of str to ndarray (n1, n2)
    """
    out = {}
    for name, v, top in _grid_gains(gains):
        steps = [np.abs(np.diff(v, axis=a)).ravel() for a in (0, 1) if v.shape[a] > 1]
        steps = np.concatenate(steps) if steps else np.zeros(0)
        out[name] = float(np.nanmax(steps) / top) if steps.size and top > 0 else 0.0
    return out


def sign_changes(gains: dict) -> dict:
    """Per gain the neighbouring pairs ``((i, j), (k, l))`` whose signs differ, ignoring values
    below :data:`SIGN_FLOOR` of the gain's largest |value| on the grid (empty lists: none)."""
    out = {}
    for name, v, top in _grid_gains(gains):
        s = _sign(v, SIGN_FLOOR * top)
        n1, n2 = v.shape
        out[name] = [((i, j), (a, b)) for i in range(n1) for j in range(n2)
                     for a, b in ((i + 1, j), (i, j + 1)) if a < n1 and b < n2 and s[i, j] * s[a, b] < 0]
    return out
