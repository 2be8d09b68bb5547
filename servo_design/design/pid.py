"""P, PI and PID loops: a pidtune-like tuner, the hydraulic P rule, manual gains.

Controller (error e = r - y, parallel form with a first-order derivative filter):

    C(s) = Kp + Ki / s + Kd s / (Tf s + 1)

Tuning (like MATLAB ``pidtune``): for each candidate crossover w_c the
controller is fixed by two conditions at w_c, ``|L(jw_c)| = 1`` and
``arg L(jw_c) = -180 deg + PM_target``, with a fixed structure

    C(s) = K (1 + w_i / s) (1 + s / w_d) / (1 + s / (N w_d))        (PID)

in which the integral corner gives at most ``atan(1 / beta_i)`` of lag at w_c and
the lead (derivative) part supplies the rest. The tuner then keeps the
highest crossover whose complete loop (all crossovers) meets the phase margin,
gain margin and Ms. Candidates are grid frequencies, so the response there is
exact and the target phase margin is met to rounding.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import analysis as an
from ..controller import DiscreteController
from ..linearization import hydraulic_mode
from .models import LinearPoint, as_point
from .specs import Design, DesignSpecs, check_specs

KINDS = ("p", "pi", "pid")
#: Integral corner ratio w_c / w_i of the PID (lag at w_c = atan(1 / BETA_I)).
BETA_I = 5.0
#: Derivative filter ratio: filter pole at N times the derivative corner.
N_FILTER = 10.0


# ---------------------------------------------------------------------------
# structure at a crossover
# ---------------------------------------------------------------------------
def _lead_ratio(phi_d, n=N_FILTER):
    """beta = w_c / w_d giving a lead of ``phi_d`` [rad] from (1 + s/w_d)/(1 + s/(N w_d)) at w_c."""
    t = np.tan(phi_d)
    a = 1.0 - 1.0 / n
    disc = a * a - 4.0 * t * t / n
    with np.errstate(invalid="ignore", divide="ignore"):
        beta = np.where(t > 1e-12, (a - np.sqrt(np.maximum(disc, 0.0))) / (2.0 * t / n), 0.0)
    return np.where(disc >= 0, beta, np.nan)


#: Integral lag a PI/PID gives at the crossover when the plant has more phase than the target
#: needs (``structure_at(clamp=True)``): the pure integrator in effect, w_i = tan(89.9 deg) w_c
#: = 573 w_c (the proportional part, 1/573 of the integral's gain at w_c, does not lift the
#: loop at a lightly damped resonance above w_c).
MAX_INTEGRAL_LAG = np.radians(89.9)


def structure_at(kind, wc, phi_c, beta=None, clamp=False):
    """Corner frequencies (w_i, w_d) [rad/s] giving controller phase ``phi_c`` [rad] at ``wc``.

    Returns nan where the structure cannot give that phase; ``w_d = inf`` means no
    derivative, ``w_i = 0`` no integral. ``beta`` (optional): the integral corner is kept
    at or below ``wc / beta`` (its lag at most ``atan(1 / beta)``); a plant with more phase
    than the target needs then gets a larger phase margin instead of a larger Ki (less
    overshoot of the integrating loop).

    ``clamp``: a wanted lag beyond what the integral corner gives (phi_c below
    -:data:`MAX_INTEGRAL_LAG`, a type-0 plant such as u_v -> v_p or -> p_L, whose phase is
    near 0 below its resonance) is clamped to it: the controller is then nearly the pure
    integrator (the "integrating amplifier" of the thesis, 2.2.2.2) and the loop has more
    phase margin than the target instead of no candidate at all.
    """
    wc, phi_c = np.broadcast_arrays(np.asarray(wc, float), np.asarray(phi_c, float))
    if kind == "p":
        return np.zeros_like(wc), np.full_like(wc, np.inf)
    cap = -np.arctan(1.0 / beta) if beta is not None else -np.inf
    lim, clip = (MAX_INTEGRAL_LAG, MAX_INTEGRAL_LAG) if clamp else (np.radians(89.0), 1.55)
    if clamp:
        phi_c = np.maximum(phi_c, -MAX_INTEGRAL_LAG)
    if kind == "pi":
        ok = (phi_c <= 0) & (phi_c >= -lim)
        phi = np.maximum(phi_c, cap)
        wi = np.where(ok, wc * np.tan(-np.clip(phi, -clip, 0.0)), np.nan)
        return wi, np.full_like(wc, np.inf)
    lag = -np.arctan(1.0 / BETA_I)
    phi_i = np.maximum(np.minimum(phi_c, lag), cap)
    ok = phi_i >= -lim if clamp else phi_i > -lim
    wi = np.where(ok, wc * np.tan(-np.clip(phi_i, -clip, 0.0)), np.nan)
    lead = _lead_ratio(np.maximum(phi_c - phi_i, 0.0))
    wd = np.where(lead > 0, wc / np.where(lead > 0, lead, 1.0), np.inf)
    wd = np.where(np.isnan(lead), np.nan, wd)
    return wi, wd
def shape_response(wi, wd, s, n=N_FILTER):
    """Normalised ``(1 + w_i/s)(1 + s/w_d)/(1 + s/(N w_d))`` at complex ``s`` (broadcast)."""
    with np.errstate(invalid="ignore", divide="ignore"):
        lead = np.where(np.isinf(wd), 1.0 + 0j, (1 + s / wd) / (1 + s / (n * wd)))
    return (1 + wi / s) * lead


def parallel_gains(K, wi, wd, n=N_FILTER):
    """(Kp, Ki, Kd, Tf) of ``C = Kp + Ki/s + Kd s/(Tf s + 1)`` equal to ``K`` times the shape."""
    K, wi, wd = np.broadcast_arrays(*(np.asarray(v, float) for v in (K, wi, wd)))
    fin = np.isfinite(wd)
    wds = np.where(fin, wd, 1.0)
    Tf = np.where(fin, 1.0 / (n * wds), 0.0)
    Ki = K * wi
    Kp = np.where(fin, K * (1 + wi / wds) - Ki * Tf, K)
    Kd = np.where(fin, K / wds - Kp * Tf, 0.0)
    return Kp, Ki, Kd, Tf


def pid_response(gains, s):
    """``C(s)`` of parallel gains (dict or arrays broadcast with ``s``)."""
    Kp, Ki, Kd, Tf = (np.asarray(gains.get(k, 0.0), float) for k in ("Kp", "Ki", "Kd", "Tf"))
    with np.errstate(invalid="ignore", divide="ignore"):
        return Kp + Ki / s + Kd * s / (Tf * s + 1)


# ---------------------------------------------------------------------------
# batched tuner
# ---------------------------------------------------------------------------
def _feasible(m, specs, pm_tol=0.5, stable=None):
    # with the Nyquist test at hand the phase margin is the distance to -180 deg either way
    ok = True if stable is None else stable
    pm = m["pm"] if stable is None else m["pm_abs"]
    return ok & ((pm >= specs.phase_margin - pm_tol) & (m["gm_up"] >= specs.gain_margin)
                 & (m["gm_low"] <= -specs.gain_margin) & (m["ms"] <= specs.sensitivity_peak) & (m["n_gc"] > 0))


def _violation(m, specs):
    """Normalised worst shortfall of a candidate (0 when feasible)."""
    v = np.maximum(0, (specs.phase_margin - m.get("pm_abs", m["pm"])) / max(specs.phase_margin, 1))
    v = np.maximum(v, np.maximum(0, (specs.gain_margin - np.minimum(m["gm_up"], -m["gm_low"]))
                                 / max(specs.gain_margin, 1)))
    v = np.maximum(v, np.maximum(0, (m["ms"] - specs.sensitivity_peak) / specs.sensitivity_peak))
    return np.where(m["n_gc"] > 0, np.nan_to_num(v, nan=1e9, posinf=1e9), 1e9)


def _stable_candidates(swing, plant_poles, kind, wd, omega):
    """Nyquist test of every candidate (see :func:`analysis.unstable_poles`)."""
    n_pts, n_c = swing.shape
    extra = []
    if kind != "p":
        extra.append(np.zeros((n_pts, n_c)))                          # the integrator
    if kind == "pid":
        fin = np.isfinite(wd)
        extra.append(np.where(fin, -N_FILTER * np.where(fin, wd, 1.0), np.nan))  # filter pole (nan: none)
    pp = np.broadcast_to(plant_poles[:, None, :], (n_pts, n_c, plant_poles.shape[-1]))
    poles = np.concatenate([pp] + [e[..., None] for e in extra], axis=-1) if extra else pp
    return an.unstable_poles(swing, poles, omega) < 0.5


def _evaluate(omega, P, ph, specs, kind, cand, plant_poles, light=False, L_extra=None, w_filter_max=None,
              beta=None, s_ctrl=None, cont=None, clamp=False, robust=()):
    """Candidates ``cand`` (n_pts, n_c grid indices) as crossovers: gains, margins, feasibility.

    ``L_extra`` (n_pts, n_w): a fixed inner feedback path added to the loop broken at the
    plant input (pressure feedback, ``k H(s) P_pL``); the crossover conditions then hold
    for the outer loop ``P`` (inner loop closed), the margins for the loop at the valve.
    ``w_filter_max`` [rad/s]: derivative filter poles above it make a candidate inadmissible.
    ``s_ctrl`` (n_pts, n_w): where the controller is evaluated (``j w`` by default; for a
    Tustin controller ``j (2/T) tan(w T/2)``, with the hold in ``P``/``L_extra``: the sampled
    loop); ``cont = (P_c, L_extra_c)``: the continuous loop a candidate must meet the
    specs on as well. ``robust``: perturbed plants (:class:`RobustPlant`, on the same grid) the
    candidate, its gains fixed by the nominal crossover conditions, must meet the margin specs
    on as well (stable, |PM|, |GM_dB|, Ms): the robustness box of the verdict.
    """
    wc = np.take_along_axis(omega, cand, -1)
    sc = 1j * omega if s_ctrl is None else s_ctrl
    wcc = np.take_along_axis(sc, cand, -1).imag
    Pc = np.take_along_axis(P, cand, -1)
    target = np.asarray(getattr(specs, "phase_margin_target", specs.phase_margin), float)
    target = target.reshape(target.shape + (1,) * (cand.ndim - target.ndim)) if target.ndim else target
    phi_c = np.radians(-180.0 + target) - np.take_along_axis(ph, cand, -1)
    phi_c = np.mod(phi_c + np.pi, 2 * np.pi) - np.pi
    if kind == "p":
        phi_c = np.zeros_like(phi_c)
    wi, wd = structure_at(kind, wcc, phi_c, beta, clamp)
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        K = 1.0 / np.abs(Pc * shape_response(wi, wd, 1j * wcc))
        om = omega[:, None, :]

        def loop(Pm, Le, s_):
            L_ = K[..., None] * shape_response(wi[..., None], wd[..., None], s_[:, None, :]) * Pm[:, None, :]
            if Le is not None:
                # P is the outer plant P_x / (1 + L_pf): at the valve L = C P_x + L_pf
                L_ = L_ * (1.0 + Le[:, None, :]) + Le[:, None, :]
            return L_
        L = loop(P, L_extra, np.broadcast_to(sc, P.shape))
        m = an.margins_light(om, L) if light else an.margins_batch(om, L)
        if cont is not None:
            m2 = an.margins_light(om, loop(cont[0], cont[1], np.broadcast_to(1j * omega, P.shape)))
            m = dict(m)
            for k_ in ("pm", "pm_abs", "gm_up"):
                m[k_] = np.minimum(m[k_], m2[k_])
            m["ms"] = np.maximum(m["ms"], m2["ms"])
            m["gm_low"] = np.maximum(m["gm_low"], m2["gm_low"])
            m["n_gc"] = np.minimum(m["n_gc"], m2["n_gc"])
    bad = ~np.isfinite(K) | np.isnan(wi) | np.isnan(wd)
    if w_filter_max is not None:
        with np.errstate(over="ignore", invalid="ignore"):
            bad = bad | (np.isfinite(wd) & (N_FILTER * np.nan_to_num(wd, nan=0.0, posinf=0.0) > w_filter_max))
    stable = None if plant_poles is None else _stable_candidates(m["swing"], np.atleast_2d(plant_poles), kind,
                                                                   wd, om)
    feas = _feasible(m, specs, stable=stable) & ~bad
    viol = np.where(bad, 1e9, _violation(m, specs))
    if stable is not None:
        viol = np.where(stable, viol, 1e9)
    for rp in robust:
        # only the candidates still feasible are checked on the next plant (the others stay out)
        pt, cd = np.nonzero(feas)
        if pt.size == 0:
            break
        with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
            s_q = np.broadcast_to(sc, P.shape)[pt]
            L_q = K[pt, cd, None] * shape_response(wi[pt, cd, None], wd[pt, cd, None], s_q) * rp.P[pt]
            if rp.L_extra is not None:
                L_q = L_q * (1.0 + rp.L_extra[pt]) + rp.L_extra[pt]
            om_q = np.broadcast_to(omega, P.shape)[pt]
            m_q = an.margins_light(om_q, L_q)
        st_q = _stable_candidates(m_q["swing"][:, None], np.atleast_2d(rp.poles)[pt], kind,
                                  np.broadcast_to(wd, feas.shape)[pt, cd][:, None], om_q[:, None, :])[:, 0]
        ok_q = _feasible(m_q, specs, stable=st_q)
        feas[pt, cd] = ok_q
        viol[pt, cd] = np.maximum(viol[pt, cd], np.where(st_q, _violation(m_q, specs), 1e9))
    return {"wc": wc, "K": K, "wi": wi, "wd": wd, "m": m, "feas": feas, "viol": viol}


@dataclass(frozen=True)
class RobustPlant:
    """A perturbed plant as the grid tuner sees it, on the nominal plant's frequency grid.

    Attributes
    ----------
    P : ndarray (n_pts, n_w)
        Outer plant (inner pressure loop closed, hold and delay included), as ``P`` of
        :func:`tune_bisect`.
    L_extra : ndarray (n_pts, n_w) or None
        Its inner pressure loop at the valve, as ``L_extra``.
    poles : ndarray (n_pts, n)
        Its open-loop poles (without the inner loop), for the Nyquist test.
    """

    P: np.ndarray
    L_extra: np.ndarray | None
    poles: np.ndarray

    def rows(self, idx) -> "RobustPlant":
        """The same plant at the points ``idx`` (an index array or a mask)."""
        return RobustPlant(self.P[idx], None if self.L_extra is None else self.L_extra[idx], self.poles[idx])


def tune_bisect(omega, P, specs: DesignSpecs, kind="pid", plant_poles=None, iters=None, L_extra=None,
                w_filter_max=None, beta=None, s_ctrl=None, cont=None, clamp=False, robust=()):
    """Fast tuner for grids: bisection on the crossover index, one candidate per step.

    Assumes what holds for these loops: the crossovers meeting the specs form an
    interval starting at low frequency, so the highest one is found in log2(n_w) steps.
    Points where even the lowest crossover fails fall back to :func:`tune_batch` on 16
    candidates (least violation). Returns the dict of :func:`tune_batch`.
    ``L_extra`` and ``w_filter_max``: see :func:`_evaluate` (``plant_poles`` are then those
    of the plant without the inner loop). ``clamp``: see :func:`structure_at` (type-0 plants).
    ``robust``: perturbed plants (:class:`RobustPlant`) every admitted crossover must meet the
    margins on as well; the highest crossover is then the highest robust one.
    """
    robust = tuple(robust)
    kw = {"L_extra": L_extra, "w_filter_max": w_filter_max, "beta": beta, "s_ctrl": s_ctrl, "cont": cont,
          "clamp": clamp}
    P = np.atleast_2d(P)
    n_pts, n_w = P.shape
    omega = np.broadcast_to(np.asarray(omega, float), P.shape)
    ph = np.unwrap(np.angle(P), axis=-1)
    lo, ok_lo = _highest_feasible(omega, P, ph, specs, kind, plant_poles, kw, iters, log_scan=bool(robust))
    tspecs = specs
    if robust:
        lo, ok_lo, tspecs = _highest_robust(omega, P, ph, specs, kind, plant_poles, kw, robust, lo, ok_lo)
    kw["robust"] = robust
    ev = _evaluate(omega, P, ph, tspecs, kind, lo[:, None], plant_poles, **kw)
    Kp, Ki, Kd, Tf = parallel_gains(ev["K"][:, 0], ev["wi"][:, 0], ev["wd"][:, 0])
    res = {"Kp": Kp, "Ki": Ki, "Kd": Kd, "Tf": Tf, "wc": ev["wc"][:, 0], "feasible": ok_lo & ev["feas"][:, 0],
           "violation": ev["viol"][:, 0]}
    for k in ("pm", "dm", "gm", "gm_up", "gm_low", "wpc", "ms", "mt", "dmargin"):
        res[k] = ev["m"][k][:, 0]
    bad = ~res["feasible"]
    if np.any(bad):
        # nothing feasible: the least violation among 16 crossovers over the grid
        c16 = np.linspace(0, n_w - 1, 16).astype(int)
        plp = None if plant_poles is None else np.atleast_2d(plant_poles)[bad]
        ev2 = _evaluate(omega[bad], P[bad], ph[bad], specs, kind, np.broadcast_to(c16, (int(bad.sum()), 16)), plp,
                        L_extra=None if L_extra is None else L_extra[bad], w_filter_max=w_filter_max, beta=beta,
                        s_ctrl=None if s_ctrl is None else np.broadcast_to(s_ctrl, P.shape)[bad],
                        cont=None if cont is None else (cont[0][bad], None if cont[1] is None else cont[1][bad]),
                        clamp=clamp, robust=tuple(rp.rows(bad) for rp in robust))
        k = np.argmin(ev2["viol"], axis=-1)
        rows = np.arange(k.size)
        Kp2, Ki2, Kd2, Tf2 = parallel_gains(ev2["K"][rows, k], ev2["wi"][rows, k], ev2["wd"][rows, k])
        for key, v in (("Kp", Kp2), ("Ki", Ki2), ("Kd", Kd2), ("Tf", Tf2), ("wc", ev2["wc"][rows, k]),
                       ("violation", ev2["viol"][rows, k])):
            res[key][bad] = v
        for key in ("pm", "dm", "gm", "gm_up", "gm_low", "wpc", "ms", "mt", "dmargin"):
            res[key][bad] = ev2["m"][key][rows, k]
    return res


def _grid_index(omega, targets):
    """Per row the index of the first grid frequency at or above each target (n_pts, k)."""
    return np.minimum(np.sum(omega[:, None, :] < targets[..., None] * (1.0 - 1e-12), axis=-1), omega.shape[-1] - 1)


def _highest_feasible(omega, P, ph, specs, kind, plant_poles, kw, iters=None, log_scan=False):
    """Per point the highest crossover index meeting the specs on the nominal plant, and whether any does.

    ``log_scan``: the coarse scan is spaced evenly in log frequency, not in grid index (a grid with
    the robustness corners' resonance clusters has most of its points there)."""
    n_pts, n_w = P.shape
    rows = np.arange(n_pts)
    # coarse scan first (feasibility is not monotone at very low crossovers, where drift
    # poles and the integral corner interact), then bisection above the highest feasible
    if log_scan:
        scan = _grid_index(omega, np.geomspace(omega[:, 0], omega[:, -1], 12, axis=-1))
    else:
        scan = np.broadcast_to(np.linspace(0, n_w - 1, 12).astype(int), (n_pts, 12))
    f = _evaluate(omega, P, ph, specs, kind, scan, plant_poles, light=True, **kw)["feas"]
    k = np.where(np.any(f, axis=-1), scan.shape[1] - 1 - np.argmax(f[:, ::-1], axis=-1), 0)
    ok_lo = np.any(f, axis=-1)
    lo = scan[rows, k]
    hi = np.where(k + 1 < scan.shape[1], scan[rows, np.minimum(k + 1, scan.shape[1] - 1)], n_w - 1)
    for _ in range(iters or int(np.ceil(np.log2(max(n_w / 15, 2)))) + 1):
        mid = (lo + hi) // 2
        f = _evaluate(omega, P, ph, specs, kind, mid[:, None], plant_poles, light=True, **kw)["feas"][:, 0]
        lo = np.where(f, mid, lo)
        hi = np.where(f, hi, mid)
    return lo, ok_lo


#: Robust crossover search: candidates log-spaced from the nominal plant's highest admissible
#: crossover down by ROBUST_SPAN, ROBUST_CANDIDATES of them, screened every ROBUST_STRIDE-th first.
#: The robust ones form a narrow band (a factor of about 1.6 in the industrial example, wider than
#: a stride: 30**(4/39) = 1.4) that a coarse scan over the whole grid steps over; they lie below the
#: nominal highest, which is one of their conditions.
ROBUST_SPAN, ROBUST_CANDIDATES, ROBUST_STRIDE = 30.0, 40, 4


def _highest_robust(omega, P, ph, specs, kind, plant_poles, kw, robust, lo_nom, ok_nom):
    """Per point the highest crossover index meeting the specs on the nominal and every perturbed
    plant, over the phase-margin targets of :data:`ROBUST_PM_EXTRA`: ``(index, found, specs)`` with
    ``specs.phase_margin`` per point the target that gave it (the margin specs stay those of
    ``specs``; only the crossover condition aims higher)."""
    import dataclasses
    best, found, target = lo_nom.copy(), np.zeros(lo_nom.shape, bool), np.full(lo_nom.shape, specs.phase_margin)
    for extra in ROBUST_PM_EXTRA:
        t_ = min(specs.phase_margin + extra, 89.0)
        idx, ok = _robust_band(omega, P, ph, specs, dataclasses.replace(specs, phase_margin=t_), kind, plant_poles,
                               kw, robust, lo_nom, ok_nom)
        better = ok & (~found | (np.take_along_axis(omega, idx[:, None], -1)[:, 0]
                                 > np.take_along_axis(omega, best[:, None], -1)[:, 0]))
        best, target, found = np.where(better, idx, best), np.where(better, t_, target), found | ok
    return best, found, _PointTarget(specs, target)


#: Extra phase margin [deg] the crossover condition aims at in the robust search (the margin
#: specs themselves unchanged): a perturbed plant loses margin the nominal loop must have in hand.
ROBUST_PM_EXTRA = (0.0, 6.0, 12.0)


class _PointTarget:
    """Specs whose phase-margin target differs per point (broadcast against (n_pts, ...)); every
    other field is the wrapped specs'. The crossover condition reads ``phase_margin_target``."""

    def __init__(self, specs, target):
        self._specs, self.phase_margin_target = specs, np.asarray(target, float)

    def __getattr__(self, name):
        return getattr(self._specs, name)


def _robust_band(omega, P, ph, specs, tspecs, kind, plant_poles, kw, robust, lo_nom, ok_nom):
    """The highest robust crossover index with the crossover condition at ``tspecs.phase_margin``
    (coarse screen, then the candidates just above the highest coarse one that passes)."""
    n_pts, n_w = P.shape
    rows = np.arange(n_pts)
    targets = omega[rows, lo_nom][:, None] * np.geomspace(1.0 / ROBUST_SPAN, 1.0, ROBUST_CANDIDATES)[None, :]
    cand = _grid_index(omega, targets)

    def feasible(sel):
        f = _evaluate(omega, P, ph, _PointTarget(specs, np.full(n_pts, tspecs.phase_margin)), kind, sel,
                      plant_poles, light=True, robust=robust, **kw)["feas"]
        return f & ok_nom[:, None]
    coarse = np.arange(ROBUST_CANDIDATES - 1, -1, -ROBUST_STRIDE)[::-1]        # the top one included
    f = feasible(cand[:, coarse])
    any_c = np.any(f, axis=-1)
    top = coarse[np.where(any_c, coarse.size - 1 - np.argmax(f[:, ::-1], axis=-1), 0)]
    above = np.minimum(top[:, None] + np.arange(1, ROBUST_STRIDE)[None, :], ROBUST_CANDIDATES - 1)
    fa = feasible(np.take_along_axis(cand, above, axis=-1)) & any_c[:, None]
    best = np.where(np.any(fa, axis=-1), above[rows, above.shape[1] - 1 - np.argmax(fa[:, ::-1], axis=-1)], top)
    return cand[rows, best], any_c


def tune_batch(omega, P, specs: DesignSpecs, kind="pid", candidates=None, chunk=64, plant_poles=None):
    """Tune P/PI/PID for many plants at once.

    Parameters
    ----------
    omega : ndarray (n_w,)
        Frequency grid [rad/s]; candidate crossovers are grid points.
    P : ndarray complex (n_pts, n_w)
        Plant responses (controlled output per unit valve command).
    specs : DesignSpecs
    kind : str
    candidates : ndarray of int, optional
        Grid indices tried as crossover (default: every 4th index).
    plant_poles : ndarray (n_pts, n), optional
        Open-loop plant poles: enables the Nyquist stability test of each candidate.

    Returns
    -------
    dict of ndarray (n_pts,)
        ``Kp, Ki, Kd, Tf`` (SI), ``wc`` [rad/s], ``feasible`` (bool) and the margins of the
        chosen loop (keys of :func:`analysis.margins_batch`).
    """
    if kind not in KINDS:
        raise ValueError(f"kind = {kind!r}: expected one of {', '.join(KINDS)}")
    P = np.atleast_2d(P)
    n_pts = P.shape[0]
    omega = np.broadcast_to(np.asarray(omega, float), P.shape)
    n_w = omega.shape[-1]
    if specs.crossover is not None:
        candidates = np.argmin(np.abs(omega - 2 * np.pi * specs.crossover), axis=-1)[:, None]
    elif candidates is None:
        candidates = np.arange(0, n_w, 4)
    candidates = np.broadcast_to(np.atleast_1d(candidates), (n_pts, np.shape(candidates)[-1]))
    ph = np.unwrap(np.angle(P), axis=-1)
    result = {k: np.full(n_pts, np.nan) for k in ("Kp", "Ki", "Kd", "Tf", "wc", "violation")}
    result["feasible"] = np.zeros(n_pts, bool)
    keys = ("pm", "wc_m", "dm", "gm", "gm_up", "gm_low", "wpc", "ms", "mt", "dmargin", "bw")
    for k in keys:
        result[k] = np.full(n_pts, np.nan)
    rows = np.arange(n_pts)
    for c0 in range(0, candidates.shape[-1], chunk):
        cand = candidates[:, c0:c0 + chunk]
        wc = np.take_along_axis(omega, cand, -1)                 # (n_pts, n_c)
        Pc = np.take_along_axis(P, cand, -1)
        phi_c = np.radians(-180.0 + specs.phase_margin) - np.take_along_axis(ph, cand, -1)
        phi_c = np.mod(phi_c + np.pi, 2 * np.pi) - np.pi        # controller phase wanted at w_c
        if kind == "p":
            phi_c = np.zeros_like(phi_c)
        wi, wd = structure_at(kind, wc, phi_c)
        shape_c = shape_response(wi, wd, 1j * wc)
        with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
            K = 1.0 / np.abs(Pc * shape_c)
            om = omega[:, None, :]
            C = K[..., None] * shape_response(wi[..., None], wd[..., None], 1j * om)   # (n_pts, n_c, n_w)
            L = C * P[:, None, :]
            m = an.margins_batch(om, L)
            bw = an.bandwidth_batch(om, L / (1 + L))
        bad = ~np.isfinite(K) | np.isnan(wi) | np.isnan(wd)
        stable = None
        if plant_poles is not None:
            stable = _stable_candidates(m["swing"], np.atleast_2d(plant_poles), kind, wd, om)
        feas = _feasible(m, specs, stable=stable) & ~bad
        viol = np.where(bad, 1e9, _violation(m, specs))
        if stable is not None:
            viol = np.where(stable, viol, 1e9)
        if specs.bandwidth is not None:
            # the lowest crossover that reaches the bandwidth, among the feasible ones
            reach = feas & (bw >= 2 * np.pi * specs.bandwidth)
            score = np.where(reach, 1e12 - wc, np.where(feas, wc, -np.inf))
        else:
            score = np.where(feas, wc, -np.inf)
        best = np.argmax(score, axis=-1)
        best_score = score[rows, best]
        has = np.isfinite(best_score)
        least = np.argmin(viol, axis=-1)                          # none feasible: least violation
        pick = np.where(has, best, least)
        pv = viol[rows, pick]
        prev = result.get("score", np.full(n_pts, -np.inf))
        take = (has & (best_score > prev)) | (~has & ~result["feasible"] & ~(pv >= result["violation"]))
        if not np.any(take):
            continue
        r = np.nonzero(take)[0]
        g = pick[r]
        Kp, Ki, Kd, Tf = parallel_gains(K[r, g], wi[r, g], wd[r, g])
        for k, v in (("Kp", Kp), ("Ki", Ki), ("Kd", Kd), ("Tf", Tf), ("wc", wc[r, g]), ("violation", pv[r])):
            result[k][r] = v
        result["feasible"][r] = has[r]
        sc = prev.copy()
        sc[r] = np.where(has[r], best_score[r], -np.inf)
        result["score"] = sc
        for k in keys:
            src = {"wc_m": m["wc"], "bw": bw}.get(k, m.get(k))
            result[k][r] = src[r, g]
    return result


# ---------------------------------------------------------------------------
# realisation
# ---------------------------------------------------------------------------
def pid_matrices(Kp, Ki, Kd, Tf, kind="pid", b=1.0, c=1.0):
    """Continuous (A, B, C, D) with inputs [r, y], output u; gains in B and D (see module docstring).

    Two degrees of freedom (setpoint weighting, Astrom & Hagglund, *Advanced PID
    Control*, 2006, sec. 3.4): ``u = Kp (b r - y) + Ki int(r - y) + Kd s/(Tf s + 1) (c r - y)``.
    ``b = c = 1`` is the error-driven PID; ``c = 0`` puts the derivative on the
    measurement, ``b < 1`` softens the proportional kick (the overshoot of a
    type-2 loop). The loop (feedback) part does not depend on b and c.

    States: z1 with ``z1' = Ki (r - y)`` (so a scheduled Ki never scales a stored state) and,
    with a derivative, the filter state z2 with ``z2' = -z2/Tf + Kd/Tf^2 (c r - y)``;
    ``u = z1 - z2 + Kp (b r - y) + Kd/Tf (c r - y)``.
    """
    use_i = kind in ("pi", "pid")
    use_d = kind == "pid" and Kd != 0.0
    if use_d and not Tf > 0:
        raise ValueError(f"Tf = {Tf!r}: expected a derivative filter time constant > 0 s with Kd = {Kd:g}")
    A, Br, By, C = [], [], [], []
    if use_i:
        A.append([0.0, 0.0] if use_d else [0.0])
        Br.append(Ki)
        By.append(-Ki)
        C.append(1.0)
    if use_d:
        A.append([0.0, -1.0 / Tf] if use_i else [-1.0 / Tf])
        Br.append(c * Kd / Tf ** 2)
        By.append(-Kd / Tf ** 2)
        C.append(-1.0)
    kd = Kd / Tf if use_d else 0.0
    nz = len(By)
    A = np.array(A, float).reshape(nz, nz)
    B = np.hstack([np.array(Br, float).reshape(nz, 1), np.array(By, float).reshape(nz, 1)])
    C = np.array(C, float).reshape(1, nz)
    D = np.array([[b * Kp + c * kd, -(Kp + kd)]])
    return A, B, C, D


def setpoint_weight(t, y_base, y_p, overshoot_max, bs=np.linspace(0.0, 1.0, 21)):
    """Proportional setpoint weight b per loop: the fastest-settling one within the overshoot limit.

    The step response is linear in b: ``y = y_base + b y_p`` (``y_base`` for b = 0,
    ``y_p`` the response to the proportional reference path ``Kp r``). Among the
    b in ``bs`` whose overshoot is at most ``overshoot_max`` the shortest 2 %
    settling time wins (ties: the larger b); when none qualifies, the least overshoot.

    Parameters
    ----------
    t : ndarray (N, n_t) or (n_t,)
    y_base, y_p : ndarray (N, n_t)
    overshoot_max : float
        [fraction]

    Returns
    -------
    b : ndarray (N,)
    figures : dict of ndarray (N,)
        ``overshoot`` [fraction] and ``settling_time`` [s] at the chosen b.
    """
    y = y_base[:, None, :] + bs[None, :, None] * y_p[:, None, :]                # (N, n_b, n_t)
    f = an.step_figures(np.asarray(t)[..., None, :] if np.ndim(t) == 2 else t, y)
    ok = f["overshoot"] <= overshoot_max
    ts = np.where(ok, f["settling_time"], np.inf)
    # shortest settling (to 1e-3 s), then the largest b
    key = np.where(ok, -np.round(np.where(np.isfinite(ts), ts, 1e9), 3) * 1e3 + bs[None, :] * 1e-3, -np.inf)
    key = np.where(np.any(ok, axis=-1, keepdims=True), key, -f["overshoot"])
    k = np.argmax(key, axis=-1)
    rows = np.arange(y.shape[0])
    return bs[k], {"overshoot": f["overshoot"][rows, k], "settling_time": f["settling_time"][rows, k]}


def discretize(A, B, C, D, dt, method="tustin"):
    """(Ad, Bd, Cd, Dd) of a continuous system: ``"zoh"`` or ``"tustin"`` (bilinear).

    The Tustin realisation keeps ``Cd = C (I - A dt/2)^-1 `` and puts the gains in
    Bd/Dd, so gain-scheduled integrators stay bumpless.
    """
    A, B, C, D = (np.asarray(M, float) for M in (A, B, C, D))
    n = A.shape[-1]
    if n == 0:
        return A.copy(), B.copy(), C.copy(), D.copy()
    if method == "zoh":
        Ad, Bd = zoh_modal(A, B, dt)
        return Ad, Bd, C.copy(), D.copy()
    if method == "tustin":
        I = np.eye(n)
        Minv = np.linalg.inv(I - A * dt / 2)
        Ad = Minv @ (I + A * dt / 2)
        Bd = Minv @ B * dt
        Cd = C @ Minv
        Dd = D + C @ Minv @ B * (dt / 2)
        return Ad, Bd, Cd, Dd
    raise ValueError(f"discretization method = {method!r}: expected 'zoh' or 'tustin'")


def zoh_modal(A, B, dt):
    """Batched zero-order-hold sampling ``(e^{A dt}, int_0^dt e^{A t} dt B)``.

    Modal formula ``V diag(e^{l dt}) V^-1`` and ``V diag((e^{l dt} - 1)/l) V^-1 B``
    (limit dt at l = 0), about 20x faster than batched ``scipy.linalg.expm``;
    points whose eigenvector matrix is ill-conditioned (defective A, e.g. a double
    integrator) fall back to ``expm`` of the augmented matrix.
    """
    from scipy.linalg import expm
    A, B = np.asarray(A, float), np.asarray(B, float)
    n, m = A.shape[-1], B.shape[-1]
    lam, V = np.linalg.eig(A)
    ok = np.linalg.cond(V) < 1e8
    Vi = np.linalg.inv(np.where(ok[..., None, None], V, np.eye(n)))
    e = np.exp(lam * dt)
    with np.errstate(invalid="ignore", divide="ignore"):
        phi = np.where(np.abs(lam * dt) < 1e-8, dt * (1 + lam * dt / 2), (e - 1) / np.where(lam == 0, 1, lam))
    Ad = np.real((V * e[..., None, :]) @ Vi)
    Bd = np.real((V * phi[..., None, :]) @ (Vi @ B))
    if not np.all(ok):
        M = np.zeros(A.shape[:-2] + (n + m, n + m))
        M[..., :n, :n], M[..., :n, n:] = A * dt, B * dt
        bad = ~ok
        E = expm(M[bad])
        Ad[bad], Bd[bad] = E[..., :n, :n], E[..., :n, n:]
    return Ad, Bd


def _anti_windup(kind, Ki, Kp, nz, dt):
    """Back-calculation gain dt / Tt on the integrator (Tt = Ti = Kp / Ki, the textbook choice)."""
    if nz == 0 or kind == "p" or Ki == 0:
        return None
    aw = np.zeros(nz)
    Tt = abs(Kp / Ki) if Kp != 0 else 1.0 / abs(Ki)
    aw[0] = min(dt / max(Tt, dt), 1.0)
    return aw


# ---------------------------------------------------------------------------
# public API
# ---------------------------------------------------------------------------
def _plant_siso(plant, specs):
    """(LinearPoint or None, balanced StateSpace u_v -> controlled signal)."""
    import control as ct
    from scipy.linalg import matrix_balance
    if isinstance(plant, ct.StateSpace) and not hasattr(plant, "metrics"):
        if plant.noutputs != 1:
            idx = plant.output_labels.index(specs.controlled) if specs.controlled in plant.output_labels else 0
            plant = plant[idx, 0]
        if plant.ninputs != 1:
            plant = plant[:, plant.input_labels.index("u_v") if "u_v" in plant.input_labels else 0]
        A = np.asarray(plant.A, float)
        _, (sc, _) = matrix_balance(A, permute=False, separate=True)
        T, Ti = np.diag(sc), np.diag(1.0 / sc)
        return None, ct.ss(Ti @ A @ T, Ti @ plant.B, plant.C @ T, plant.D)
    pt = as_point(plant)
    return pt, scaled_ss(pt, (specs.controlled,))


def scaled_ss(pt: LinearPoint, signals):
    """StateSpace on scaled states (same input/output units as the SI model)."""
    import control as ct
    As, Bs, T = pt.scaled()
    C = pt.measurement(signals) @ T
    return ct.ss(As, Bs, C, np.zeros((len(signals), 1)))


def pid_design_from_gains(method, kind, gains, plant_ss, specs, pt=None, discretization="tustin",
                          extra_failed=(), info=None, step=True, k_ff=None, k_pl=None) -> Design:
    """Build, discretise and check a PID design from parallel gains.

    Parameters
    ----------
    plant_ss : StateSpace
        Plant from u_v to the controlled signal, and to p_L as a second output when ``k_pl`` is set.
    k_ff : float, optional
        Velocity feed-forward gain on ``r_dot`` [s/m] (input "r_dot").
    k_pl : float, optional
        Static load-pressure feedback ``u -= k_pl (p_L - p_L0)`` [1/Pa] (input "p_L").
    """
    import control as ct
    Kp, Ki, Kd, Tf = (float(gains.get(k, 0.0)) for k in ("Kp", "Ki", "Kd", "Tf"))
    A, B, C, D = pid_matrices(Kp, Ki, Kd, Tf, kind)
    inputs = ["r", specs.controlled]
    u_off = pt.u0 if pt is not None else 0.0
    n_ref = 1
    if k_ff is not None:
        B, D = np.insert(B, 1, 0.0, axis=1), np.insert(D, 1, k_ff, axis=1)
        inputs.insert(1, "r_dot")
        n_ref = 2
    if k_pl is not None:
        B, D = np.hstack([B, np.zeros((B.shape[0], 1))]), np.hstack([D, [[-k_pl]]])
        inputs.append("p_L")
        if pt is not None:
            u_off += k_pl * float((pt.measurement(("p_L",)) @ pt.x0)[0])
    inputs = tuple(inputs)
    sys_c = ct.ss(A, B, C, D, inputs=list(inputs), outputs=["u_v"], name=f"{method}")
    a = an.analyze_loop(plant_ss, sys_c, n_ref=n_ref, step=step)
    dt = specs.sample_time
    Ad, Bd, Cd, Dd = discretize(A, B, C, D, dt, discretization)
    a_d = an.analyze_loop(plant_ss, ct.ss(Ad, Bd, Cd, Dd, dt), n_ref=n_ref, dt=dt, step=step) if dt else None
    ctrl = DiscreteController(name=method, sample_time=dt, inputs=inputs, Ad=Ad, Bd=Bd, Cd=Cd, Dd=Dd,
                              u_limit=specs.valve_command_limit, u_offset=u_off,
                              Aw=_anti_windup(kind, Ki, Kp, A.shape[0], dt),
                              info={"method": method, "discretization": discretization})
    failed = list(extra_failed) + check_specs(a, specs)
    if a_d is not None:
        failed += check_specs(a_d, specs, label=f"sampled at {dt:g} s")
    g = {"Kp": Kp, "Ki": Ki, "Kd": Kd, "Tf": Tf}
    if k_ff is not None:
        g["K_ff"] = float(k_ff)
    if k_pl is not None:
        g["K_pL"] = float(k_pl)
    return Design(method=method, gains=g, system=sys_c,
                  controller=ctrl, analysis=a, meets_specs=not failed, failed_specs=failed,
                  analysis_discrete=a_d, info=dict(info or {}, kind=kind, inputs=inputs))


def pressure_feedback_gain(pt: LinearPoint) -> float:
    """Static load-pressure feedback gain [1/Pa] that best damps the plant's poles.

    Scans ``k p_s`` over 1e-3..30 and keeps the gain that maximises the smallest
    damping ratio of the complex poles of ``A - B k c_pL`` (the classic way to add
    the damping a zero-leakage critical-centre valve lacks, at the cost of stiffness).
    """
    As, Bs, T = pt.scaled()
    c = pt.measurement(("p_L",)) @ T
    ps = pt.scales[pt.states.index("p_A")]
    ks = np.logspace(-3, 1.5, 80) / ps
    ev = np.linalg.eigvals(As[None] - ks[:, None, None] * (Bs @ c)[None])
    cplx = np.abs(ev.imag) > 1e-9 * np.abs(ev)
    zeta = np.where(cplx, -ev.real / np.maximum(np.abs(ev), 1e-300), np.inf)
    stable = np.all(ev.real < 1e-9 * np.max(np.abs(ev), axis=-1, keepdims=True), axis=-1)
    score = np.where(stable, np.min(zeta, axis=-1), -np.inf)
    return float(ks[int(np.argmax(score))])


def pressure_feedback_batch(As, Bs, c, p_s, n=28, omega=None, specs=None, w_hp=None, delay=0.0, robust=()):
    """Batched (dynamic) p_L feedback gains [1/Pa]: the most damping the inner loop allows.

    ``delay`` [s]: loop delay the admission test includes (half a sample for a Tustin
    controller behind a zero-order hold).
    ``w_hp`` (N,) [rad/s]: dynamic pressure feedback ``k s/(s + w_hp) p_L`` (a high-pass,
    no static stiffness lost); None: static ``k p_L``.

    Scans ``k p_s`` over 1e-3..30 and keeps the gain that maximises the smallest damping
    ratio of the complex poles of ``A - B k c_pL`` (the classic way to add the damping a
    critical-centre valve lacks, at the cost of static stiffness, which the integral
    action restores). With ``omega`` and ``specs`` only gains whose inner loop
    ``k P_pL``, broken at the valve, keeps PM >= spec + 10 deg, GM >= spec + 3 dB and
    Ms <= 0.8 spec are admitted (the outer loop needs margin left); none: the smallest.
    With ``robust`` (perturbed plants ``(As_q, Bs_q, c_q)`` at the same points) the score is the
    least damping over the nominal and every perturbed plant, and a gain must be admitted on
    each of them.

    Parameters
    ----------
    As : ndarray (N, n, n), Bs : ndarray (N, n, 1)
        Scaled models.
    c : ndarray (1, n)
        Row giving p_L [Pa] from the scaled state.
    p_s : float
        Pressure scale [Pa].
    omega : ndarray (N, n_w), optional
    robust : sequence of (ndarray, ndarray, ndarray), optional
        Perturbed scaled models and their p_L rows, as ``As``, ``Bs``, ``c`` (their own state counts).
    """
    ks = np.logspace(-3, 1.5, n) / p_s
    score = np.min([_pf_score(A_, B_, c_, ks, omega, specs, w_hp, delay)
                    for A_, B_, c_ in ((As, Bs, c),) + tuple(robust)], axis=0)
    score[:, 0] = np.where(np.isfinite(score[:, 0]), score[:, 0], -1e300)    # fallback: the smallest
    return ks[np.argmax(score, axis=-1)]


def _pf_score(As, Bs, c, ks, omega, specs, w_hp, delay):
    """Damping score (N, n_k) of each pressure-feedback gain ``ks`` on one set of plants; -inf
    where the closed inner loop is unstable or (with ``omega`` and ``specs``) not admitted."""
    n = ks.size
    N_, nx = As.shape[0], As.shape[-1]
    if w_hp is None:
        M = As[:, None] - ks[None, :, None, None] * (Bs @ c)[:, None]
    else:
        # x' = A x - B k (c x - z), z' = w (c x - z)
        Ah = np.zeros((N_, n, nx + 1, nx + 1))
        Ah[..., :nx, :nx] = As[:, None] - ks[None, :, None, None] * (Bs @ c)[:, None]
        Ah[..., :nx, nx] = ks[None, :, None] * Bs[:, None, :, 0]
        Ah[..., nx, :nx] = w_hp[:, None, None] * c[0][None, None, :]
        Ah[..., nx, nx] = -w_hp[:, None]
        M = Ah
    if nx > 6:
        ev, score = _hydraulic_mode_score(M)
    else:
        ev = np.linalg.eigvals(M)
        cplx = np.abs(ev.imag) > 1e-9 * np.abs(ev)
        zeta = np.where(cplx, -ev.real / np.maximum(np.abs(ev), 1e-300), np.inf)
        stable = np.all(ev.real < 1e-9 * np.max(np.abs(ev), axis=-1, keepdims=True), axis=-1)
        score = np.where(stable, np.min(zeta, axis=-1), -np.inf)
    if omega is not None and specs is not None:
        lam, V = np.linalg.eig(As)
        VB = np.linalg.solve(V, Bs.astype(complex))[..., 0]
        X = np.einsum("pik,pwk->pwi", V, VB[:, None, :] / (1j * omega[..., None] - lam[:, None, :]))
        Ppl = X @ c[0]                                                         # (N, n_w)
        if w_hp is not None:
            Ppl = Ppl * (1j * omega) / (1j * omega + w_hp[:, None])
        Ppl = Ppl * np.exp(-1j * omega * delay)
        with np.errstate(all="ignore"):
            m = an.margins_light(np.broadcast_to(omega[:, None, :], (omega.shape[0], n, omega.shape[-1])),
                                 ks[None, :, None] * Ppl[:, None, :])
        ok = ((m["pm_abs"] >= specs.phase_margin) & (m["gm_up"] >= specs.gain_margin + 3.0)
              & (m["gm_low"] <= -specs.gain_margin - 3.0) & (m["ms"] <= 0.8 * specs.sensitivity_peak))
        score = np.where(ok, score, -np.inf)
    return score


def _hydraulic_mode_score(M):
    """Eigenvalues and the score of each pressure-feedback gain of an extended plant (n > 6).

    Score: the damping ratio of the hydraulic mode (the complex pair whose eigenvector the
    piston velocity, state 1, dominates), provided every other complex mode keeps at least half
    its damping without feedback. The six-state score (least damping of all complex poles) does
    not work there: the acoustic modes of distributed lines, damped by laminar friction alone
    (zeta ~ 0.01) and barely touched by the feedback, hold the minimum whatever the gain.
    """
    ev, V = np.linalg.eig(M)
    cplx = ev.imag > 1e-9 * np.abs(ev)
    zeta = -ev.real / np.maximum(np.abs(ev), 1e-300)
    stable = np.all(ev.real < 1e-9 * np.max(np.abs(ev), axis=-1, keepdims=True), axis=-1)
    ih = hydraulic_mode(ev, V)[0]
    z_h = np.take_along_axis(np.where(cplx, zeta, np.inf), ih[..., None], axis=-1)[..., 0]
    others = np.where(cplx, zeta, np.inf)
    np.put_along_axis(others, ih[..., None], np.inf, axis=-1)
    z_o = np.min(others, axis=-1)                                   # (N, n_k)
    keep = z_o >= 0.5 * np.minimum(z_o[:, :1], 1.0)
    return ev, np.where(stable & keep & np.isfinite(z_h), z_h, -np.inf)


def design_pid(plant_ss, specs: DesignSpecs = DesignSpecs(), kind: str = "pid", gains: dict | None = None,
               discretization: str = "tustin", step: bool = True, velocity_feedforward: bool = False,
               pressure_feedback=None) -> Design:
    """Tune (or check given) P / PI / PID gains for the loop of ``specs``.

    Parameters
    ----------
    plant_ss : StateSpace or LinearModel-like
        Plant from u_v to the controlled signal (a model is reduced to it).
    specs : DesignSpecs
    kind : {"pid", "pi", "p"}
    gains : dict, optional
        Manual parallel gains ``Kp, Ki, Kd, Tf`` [SI]: checked, not tuned.
    discretization : {"tustin", "zoh"}
    velocity_feedforward : bool
        Add ``K_ff r_dot`` with ``K_ff = 1 / K_v0`` (plant velocity gain, at omega_h / 100):
        the command that moves the piston at the reference speed without error.
    pressure_feedback : None, float or "auto"
        Static load-pressure feedback gain [1/Pa] (``"auto"``: :func:`pressure_feedback_gain`);
        the PID is then tuned on the plant with this inner loop closed. Needs a model
        (not a bare StateSpace).

    Returns
    -------
    Design
        ``failed_specs`` says which spec fails and why when the tuner cannot meet them.
        Direction-dependent gain for the area asymmetry is not expressible in the
        linear :class:`DiscreteController`; it is not offered here.
    """
    if kind not in KINDS:
        raise ValueError(f"kind = {kind!r}: expected one of {', '.join(KINDS)}")
    pt, P = _plant_siso(plant_ss, specs)
    k_pl = k_ff = None
    P_check = P
    if pressure_feedback is not None:
        if pt is None:
            raise ValueError("pressure_feedback: expected a linear model with pressure states, got a bare StateSpace")
        k_pl = pressure_feedback_gain(pt) if pressure_feedback == "auto" else float(pressure_feedback)
        P_check = scaled_ss(pt, (specs.controlled, "p_L"))
        import control as ct
        c_pl = np.asarray(P_check.C)[1:2]
        P = ct.ss(P_check.A - k_pl * (P_check.B @ c_pl),
                  P_check.B, np.asarray(P_check.C)[:1], np.zeros((1, 1)))
    if velocity_feedforward:
        wh = pt.omega_h if pt is not None and np.isfinite(pt.omega_h) else None
        if wh is None:
            raise ValueError("velocity_feedforward: expected a model with metrics omega_h")
        k_ff = 1.0 / velocity_gain(P_check[0, 0] if P_check.noutputs > 1 else P_check, wh)
    if gains is not None:
        unknown = set(gains) - {"Kp", "Ki", "Kd", "Tf"}
        if unknown:
            raise ValueError(f"gains: unknown keys {sorted(unknown)}: expected Kp, Ki, Kd, Tf")
        return pid_design_from_gains(f"{kind}-manual", kind, gains, P_check, specs, pt, discretization, step=step,
                                     k_ff=k_ff, k_pl=k_pl)
    omega = an.frequency_grid(np.linalg.eigvals(P.A), n=1200)
    Pjw = an.ss_response(P.A, P.B, P.C, P.D, omega)[:, 0, 0]
    r = tune_batch(omega, Pjw[None, :], specs, kind, candidates=np.arange(omega.size),
                   plant_poles=np.linalg.eigvals(P.A)[None, :])
    gains = {k: float(r[k][0]) for k in ("Kp", "Ki", "Kd", "Tf")}
    extra = []
    if not all(np.isfinite(v) for v in gains.values()):
        # the structure cannot give the phase the requested crossover needs: say so, tune freely
        extra.append(f"{kind.upper()} tuner: a {kind.upper()} controller cannot give phase margin "
                     f"{specs.phase_margin:g} deg at the requested crossover {specs.crossover:g} Hz "
                     f"(plant phase there {np.degrees(np.angle(Pjw[np.argmin(np.abs(omega - 2 * np.pi * specs.crossover))])):.0f} deg)"
                     if specs.crossover is not None else f"{kind.upper()} tuner: no admissible crossover")
        free = DesignSpecs(**{**vars(specs), "crossover": None})
        r = tune_batch(omega, Pjw[None, :], free, kind, candidates=np.arange(omega.size),
                       plant_poles=np.linalg.eigvals(P.A)[None, :])
        gains = {k: float(r[k][0]) for k in ("Kp", "Ki", "Kd", "Tf")}
    if not r["feasible"][0]:
        extra.append(f"{kind.upper()} tuner: no crossover meets phase margin {specs.phase_margin:g} deg, gain margin "
                     f"{specs.gain_margin:g} dB and Ms {specs.sensitivity_peak:g} together on this plant; "
                     f"best compromise at {r['wc'][0] / 2 / np.pi:.3g} Hz has PM {r['pm'][0]:.1f} deg, "
                     f"GM {min(r['gm_up'][0], -r['gm_low'][0]):.2f} dB, Ms {r['ms'][0]:.2f}")
    return pid_design_from_gains(kind, kind, gains, P_check, specs, pt, discretization, extra_failed=extra,
                                 info={"design_crossover_hz": float(r["wc"][0] / 2 / np.pi)}, step=step,
                                 k_ff=k_ff, k_pl=k_pl)


def velocity_gain(P, omega_h) -> float:
    """Velocity gain ``|jw P(jw)|`` of an integrating plant at ``w = omega_h / 100`` [units/s per unit u].

    Taken in the band of the classic model, above the slow pressure-level poles of a
    critical-centre valve at rest and below the hydraulic resonance.
    """
    w = 0.01 * omega_h
    return float(np.abs(1j * w * an.ss_response(P.A, P.B, P.C, P.D, [w])[0, 0, 0]))


def design_p_hydraulic_rule(plant_ss, omega_h: float, zeta_h: float, specs: DesignSpecs = DesignSpecs(),
                            step: bool = True) -> Design:
    """Classic position-loop P gain from the hydraulic natural frequency and damping.

    For ``x_p/u_v = K_v0 / (s (s^2/w_h^2 + 2 zeta_h s/w_h + 1))`` the loop gain
    ``K_v = Kp K_v0`` [1/s] has gain margin ``2 zeta_h w_h / K_v``. The rule takes
    ``K_v = 2 zeta_h w_h / 10^(GM/20)`` (the GM spec exactly; 6 dB gives
    ``K_v = zeta_h w_h``), and never more than ``w_h / 3`` (the usual bound when
    the damping estimate is poor).

    Parameters
    ----------
    omega_h : float
        [rad/s]
    zeta_h : float
        [-]
    """
    if not (omega_h > 0 and zeta_h > 0):
        raise ValueError(f"omega_h = {omega_h!r}, zeta_h = {zeta_h!r}: expected both > 0")
    pt, P = _plant_siso(plant_ss, specs)
    kv_loop = min(2 * zeta_h * omega_h / 10 ** (specs.gain_margin / 20), omega_h / 3)
    kv0 = velocity_gain(P, omega_h)
    return pid_design_from_gains("p-hydraulic-rule", "p", {"Kp": kv_loop / kv0}, P, specs, pt, step=step,
                                 info={"loop_velocity_gain": kv_loop, "plant_velocity_gain": kv0})
