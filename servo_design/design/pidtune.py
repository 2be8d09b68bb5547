"""The batched P/PI/PID tuner of the grid design: the controller structure at a crossover
and the search for the highest crossover meeting the specs (on the nominal plant and, for a robust
design, on every perturbed plant of the robustness box), :func:`tune_bisect` and :func:`tune_batch`.

See :mod:`servo_design.design.pid` for the controller and the tuning rule.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import analysis as an
from .specs import DesignSpecs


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
              beta=None, s_ctrl=None, cont=None, clamp=False, robust=(), target=None):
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
    on as well (stable, |PM|, |GM_dB|, Ms): the robustness box of the verdict. ``target`` [deg]
    (scalar or per point): the phase margin the crossover condition aims at (default the spec's;
    the margin specs a candidate must meet stay those of ``specs``).
    """
    wc = np.take_along_axis(omega, cand, -1)
    sc = 1j * omega if s_ctrl is None else s_ctrl
    wcc = np.take_along_axis(sc, cand, -1).imag
    Pc = np.take_along_axis(P, cand, -1)
    target = np.asarray(specs.phase_margin if target is None else target, float)
    target = target.reshape(target.shape + (1,) * (cand.ndim - target.ndim)) if target.ndim else target
    phi_c = np.radians(-180.0 + target) - np.take_along_axis(ph, cand, -1)
    phi_c = np.mod(phi_c + np.pi, 2 * np.pi) - np.pi
    if kind == "p":
        phi_c = np.zeros_like(phi_c)
    wi, wd = structure_at(kind, wcc, phi_c, beta, clamp)
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        K = 1.0 / np.abs(Pc * shape_response(wi, wd, 1j * wcc))
        om = omega[:, None, :]

        def controller(s_):
            return K[..., None] * shape_response(wi[..., None], wd[..., None], s_[:, None, :])

        def loop(Pm, Le, C_):
            L_ = C_ * Pm[:, None, :]
            if Le is not None:
                # P is the outer plant P_x / (1 + L_pf): at the valve L = C P_x + L_pf
                L_ = L_ * (1.0 + Le[:, None, :]) + Le[:, None, :]
            return L_
        # the controller's response, once: the nominal loop and every perturbed plant's use it
        C = controller(np.broadcast_to(sc, P.shape))
        L = loop(P, L_extra, C)
        m = an.margins_light(om, L) if light else an.margins_batch(om, L)
        if cont is not None:
            m2 = an.margins_light(om, loop(cont[0], cont[1], controller(np.broadcast_to(1j * omega, P.shape))))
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
            L_q = C[pt, cd] * rp.P[pt]
            if rp.L_extra is not None:
                L_q = L_q * (1.0 + rp.L_extra[pt]) + rp.L_extra[pt]
            # Ms first (a minimum of |1 + L|, the cheapest test and the one perturbed plants fail most)
            ms_q = 1.0 / np.min(np.abs(1.0 + L_q), axis=-1)
        high = ~(ms_q <= specs.sensitivity_peak)
        if np.any(high):
            feas[pt[high], cd[high]] = False
            viol[pt[high], cd[high]] = np.maximum(viol[pt[high], cd[high]],
                                                  np.nan_to_num((ms_q[high] - specs.sensitivity_peak)
                                                                / specs.sensitivity_peak, nan=1e9, posinf=1e9))
            pt, cd, L_q = pt[~high], cd[~high], L_q[~high]
            if pt.size == 0:
                break
        with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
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
    target = None
    if robust:
        lo, ok_lo, target = _highest_robust(omega, P, ph, specs, kind, plant_poles, kw, robust, lo, ok_lo)
    kw["robust"] = robust
    ev = _evaluate(omega, P, ph, specs, kind, lo[:, None], plant_poles, target=target, **kw)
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
        kw_bad = _rows_kw({k_: v_ for k_, v_ in kw.items() if k_ != "robust"}, bad, P.shape)
        ev2 = _evaluate(omega[bad], P[bad], ph[bad], specs, kind, np.broadcast_to(c16, (int(bad.sum()), 16)), plp,
                        robust=tuple(rp.rows(bad) for rp in robust), **kw_bad)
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
    plant, over the phase-margin targets of :data:`ROBUST_PM_EXTRA`: ``(index, found, target)`` with
    ``target`` [deg] per point the crossover condition's target that gave it (the margin specs stay
    those of ``specs``; only the crossover condition aims higher)."""
    best, found, target = lo_nom.copy(), np.zeros(lo_nom.shape, bool), np.full(lo_nom.shape, specs.phase_margin)
    for extra in ROBUST_PM_EXTRA:
        t_ = min(specs.phase_margin + extra, 89.0)
        idx, ok = _robust_band(omega, P, ph, specs, t_, kind, plant_poles, kw, robust, lo_nom, ok_nom)
        better = ok & (~found | (np.take_along_axis(omega, idx[:, None], -1)[:, 0]
                                 > np.take_along_axis(omega, best[:, None], -1)[:, 0]))
        best, target, found = np.where(better, idx, best), np.where(better, t_, target), found | ok
    return best, found, target


#: Extra phase margin [deg] the crossover condition aims at in the robust search (the margin
#: specs themselves unchanged): a perturbed plant loses margin the nominal loop must have in hand.
ROBUST_PM_EXTRA = (0.0, 6.0, 12.0)


def _robust_band(omega, P, ph, specs, target, kind, plant_poles, kw, robust, lo_nom, ok_nom):
    """The highest robust crossover index with the crossover condition at ``target`` [deg]
    (coarse screen, then the candidates just above the highest coarse one that passes)."""
    n_pts, n_w = P.shape
    rows = np.arange(n_pts)
    targets = omega[rows, lo_nom][:, None] * np.geomspace(1.0 / ROBUST_SPAN, 1.0, ROBUST_CANDIDATES)[None, :]
    cand = _grid_index(omega, targets)

    def feasible(sel):
        f = _evaluate(omega, P, ph, specs, kind, sel, plant_poles, light=True, robust=robust, target=target,
                      **kw)["feas"]
        return f & ok_nom[:, None]
    coarse = np.arange(ROBUST_CANDIDATES - 1, -1, -ROBUST_STRIDE)[::-1]        # the top one included
    f = feasible(cand[:, coarse])
    any_c = np.any(f, axis=-1)
    top = coarse[np.where(any_c, coarse.size - 1 - np.argmax(f[:, ::-1], axis=-1), 0)]
    miss = np.nonzero(~any_c)[0]
    if miss.size:
        # nothing robust on the coarse screen: the robust crossovers can be a band narrower than a
        # stride (the pressure loop's crossing near omega_h decides at a corner); every candidate there
        f_all = _evaluate(omega[miss], P[miss], ph[miss], specs, kind, cand[miss],
                          None if plant_poles is None else np.atleast_2d(plant_poles)[miss], light=True,
                          robust=tuple(rp.rows(miss) for rp in robust), target=target,
                          **_rows_kw(kw, miss, P.shape))["feas"] & ok_nom[miss, None]
        hit = np.any(f_all, axis=-1)
        top[miss] = np.where(hit, ROBUST_CANDIDATES - 1 - np.argmax(f_all[:, ::-1], axis=-1), top[miss])
        any_c[miss] = hit
    above = np.minimum(top[:, None] + np.arange(1, ROBUST_STRIDE)[None, :], ROBUST_CANDIDATES - 1)
    fa = feasible(np.take_along_axis(cand, above, axis=-1)) & any_c[:, None]
    best = np.where(np.any(fa, axis=-1), above[rows, above.shape[1] - 1 - np.argmax(fa[:, ::-1], axis=-1)], top)
    return cand[rows, best], any_c


def _rows_kw(kw, rows, shape):
    """The tuner's keyword arrays (:func:`_evaluate`) at the points ``rows`` of plants of ``shape``."""
    out = dict(kw)
    for k in ("L_extra", "s_ctrl"):
        if out.get(k) is not None:
            out[k] = np.broadcast_to(out[k], shape)[rows]
    if out.get("cont") is not None:
        out["cont"] = (out["cont"][0][rows], None if out["cont"][1] is None else out["cont"][1][rows])
    return out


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
