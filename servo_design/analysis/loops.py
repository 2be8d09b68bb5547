"""Loop analysis of a designed point: the loop and closed-loop state spaces, frequency
responses, root locus and step responses the report plots and the verdict reads.
"""
from __future__ import annotations

from typing import Any

import numpy as np

from ..config import MAX_STEP_HORIZON_S
from ..results import LoopData, num_or_none


def quiet_loop(lin, grid_design, ij, method, specs, horizon: float | None = None) -> LoopData | None:
    """:func:`prediction_loop` of a point without plots, or None (the run then uses the 0.3 s default horizon)."""
    try:
        return prediction_loop(lin, grid_design, ij, method, specs, horizon)
    except Exception:  # noqa: BLE001 - a detail point reports this failure; here it only costs the prediction
        return None


def crossing_dicts(crossings, i, j) -> list[dict]:
    """The crossings of point (i, j) as results.json dicts (empty when not computed)."""
    return [c.as_dict() for c in crossings[i][j]] if crossings is not None else []


def point_step_metrics(lin, ij, d, controlled: str = "x_p"):
    """Unit-step metrics of the continuous closed loop r -> controlled output (analysis.step_metrics)."""
    import control as ct
    from . import core as an
    n_ref, meas = controller_io(d, None)
    P = plant_for(lin, ij, meas)
    A, B, C, D = an.closed_loop(P, PlainSS(*_ctrl_mats(d.system)), n_ref)
    k = meas.index(controlled) if controlled in meas else 0
    import warnings as _w
    try:
        with np.errstate(all="ignore"), _w.catch_warnings():
            _w.simplefilter("ignore")
            return an.step_metrics(ct.ss(A, B[:, :1], C[k:k + 1], D[k:k + 1, :1]),
                                   bandwidth=d.analysis.bandwidth_hz * 2 * np.pi or None)
    except Exception:
        return None


def step_failures(st, specs, already: list[str]) -> list[str]:
    """Overshoot and settling-time checks the batched design layer does not make (unrounded
    values against the specs, no tolerance; the text shows digits enough to tell them apart)."""
    from ..design.specs import shown
    out = []
    if st is None:
        return out
    text = " ".join(already).lower()
    ov = num_or_none(st.overshoot_pct)
    if "overshoot" not in text and ov is not None and not (ov <= 100 * specs.overshoot):
        out.append(f"overshoot {shown(ov, '>', 100 * specs.overshoot, '%')}")
    ts = num_or_none(st.settling_time_s)
    if "settling" not in text and specs.settling_time is not None and not (ts is not None
                                                                           and ts <= specs.settling_time):
        out.append(f"settling time {shown(ts, '>', specs.settling_time, 's')}" if ts is not None else
                   f"settling time: the step does not settle in the 2 % band (limit {specs.settling_time:g} s)")
    return out


def design_at(grid_design, ij, method):
    """The per-point Design object at grid index ``ij``."""
    return grid_design.point(ij, method) if hasattr(grid_design, "point") else grid_design[ij]


#: (key, label, display unit, kind, factor SI -> display) of each spec row, in the report's order.
_SPEC_ROWS = (("phase_margin", "Phase margin", "deg", "min", 1.0),
              ("gain_margin", "Gain margin", "dB", "min", 1.0),
              ("bandwidth", "Closed-loop bandwidth", "Hz", "min", 1.0),
              ("crossover", "Gain crossover", "Hz", "min", 1.0),
              ("sensitivity_peak", "Sensitivity peak Ms", "", "max", 1.0),
              ("overshoot", "Step overshoot", "%", "max", 100.0),
              ("settling_time", "Settling time (2 %)", "s", "max", 1.0))


def spec_rows(specs) -> list[dict[str, Any]]:
    """Spec targets in display units (DesignSpecs: margins deg/dB, bandwidth Hz, overshoot fraction)."""
    return [{"key": key, "label": label, "target": factor * float(getattr(specs, key)), "unit": unit, "kind": kind}
            for key, label, unit, kind, factor in _SPEC_ROWS if getattr(specs, key, None) is not None]


def plant_for(lin, ij, signals):
    """Scaled-state plant u_v -> measured signals (SI outputs) at grid index ``ij``."""
    i, j = ij
    tx = np.asarray(lin.scaling.x, float)
    A = lin.A[i, j] * tx[None, :] / tx[:, None]
    B = lin.B[i, j][:, :1] / tx[:, None]
    C = _output_rows(lin, signals) * tx[None, :]
    return PlainSS(A, B, C, np.zeros((C.shape[0], 1)))


def _output_rows(lin, signals):
    """Rows of C (SI) selecting ``signals``: states of the grid's models, or its non-state rows
    (p_L, F_L, p_S; for a grid without them, p_L = p_A - alpha p_B with alpha = A_B / A_A read
    from the piston equation, dv'/dp_B / dv'/dp_A = -A_B / A_A)."""
    A = np.asarray(lin.A)[0, 0]
    states = tuple(getattr(lin, "states", ("x_p", "v_p", "p_A", "p_B", "x_v", "v_v")))
    extra = dict(getattr(lin, "rows", None) or {})
    rows = []
    for s in signals:
        r = np.zeros(A.shape[0])
        if s in states:
            r[states.index(s)] = 1.0
        elif s in extra:
            r = np.asarray(extra[s], float).copy()
        elif s == "p_L":
            r[2], r[3] = 1.0, A[1, 3] / A[1, 2]
        else:
            raise ValueError(f"signal {s!r}: expected a state ({', '.join(states)}) or one of "
                             f"{', '.join(extra) or 'p_L'}")
        rows.append(r)
    return np.array(rows)


class PlainSS:
    """Plain (A, B, C, D) holder accepted by servo_design.analysis."""

    def __init__(self, A, B, C, D):
        self.A, self.B, self.C, self.D = (np.atleast_2d(np.asarray(M, float)) if np.size(M) else
                                          np.asarray(M, float) for M in (A, B, C, D))


def controller_io(d, specs) -> tuple[int, list[str]]:
    """(number of reference inputs, measured signal names) of a design's continuous controller."""
    sysk = d.system
    labels = list(getattr(sysk, "input_labels", []) or d.info.get("inputs", []) if hasattr(d, "info") else [])
    labels = list(d.info.get("inputs", labels)) if getattr(d, "info", None) else labels
    if labels and all(isinstance(x, str) for x in labels):
        refs = [x for x in labels if x in ("r", "r_dot")]
        meas = [x for x in labels if x not in ("r", "r_dot")]
        if meas and all(m in ("x_p", "v_p", "p_A", "p_B", "p_L", "x_v", "v_v", "F_L", "one") for m in meas):
            return len(refs), meas
    meas = list(getattr(specs, "measured", None) or ("x_p",))
    return int(np.shape(sysk.D)[-1]) - len(meas), meas


def loop_data(lin, grid_design, ij, method, specs, plant) -> LoopData:
    """Bode, root-locus, pole-zero and step data of one local loop."""
    from . import core as an
    d = design_at(grid_design, ij, method)
    n_ref, meas = controller_io(d, specs)
    P = plant_for(lin, ij, meas)
    K = d.system
    a = d.analysis
    Ak, Bk, Ck, Dk = _ctrl_mats(K)
    L = _loop_ss(P, Ak, Bk[:, n_ref:], Ck, Dk[:, n_ref:])
    poles = np.linalg.eigvals(L.A) if L.A.size else np.zeros(0, complex)
    fast = max(np.max(np.abs(poles)) if poles.size else 1.0, 1.0)
    slow = np.min(np.abs(poles[np.abs(poles) > 1e-9])) if np.any(np.abs(poles) > 1e-9) else 1.0
    f = np.logspace(np.log10(max(min(slow, fast * 1e-3) / (2 * np.pi) * 0.1, 1e-2)),
                    np.log10(fast / (2 * np.pi) * 3), 500)
    resp = an.loop_response(P, K, 2 * np.pi * f, n_ref=n_ref)
    mag = 20 * np.log10(np.maximum(np.abs(resp), 1e-300))
    phase = np.unwrap(np.angle(resp)) * 180 / np.pi
    if phase[0] > 90.0:  # keep the conventional branch: start between -270 and +90 deg
        phase -= 360.0 * np.ceil((phase[0] - 90.0) / 360.0)
    gm_up = num_or_none(getattr(a, "upper_gain_margin_db", None))
    top = np.log10(3.0) + (gm_up / 20.0 if gm_up is not None and 0 < gm_up < 80 else 1.0)
    gains = np.concatenate([[0.0], np.logspace(-2, max(top, 0.5), 100)])
    roots = _root_locus(P, Ak, Bk, Ck, Dk, n_ref, gains)
    try:
        import control as ct
        zeros = np.asarray(ct.zeros(ct.ss(L.A, L.B, L.C, L.D)))
        zeros = zeros[np.isfinite(zeros)]
    except Exception:
        zeros = np.zeros(0, complex)
    cl_poles, t, y, yf = _closed_loop_steps(lin, ij, P, (Ak, Bk, Ck, Dk), n_ref, meas, a, specs)
    cl_db = _reference_response_db(P, (Ak, Bk, Ck, Dk), n_ref, meas, specs, 2 * np.pi * f)
    gm, pm = num_or_none(a.gain_margin_db), num_or_none(a.phase_margin_deg)
    wc, w180 = num_or_none(a.crossover_hz), num_or_none(getattr(a, "phase_crossover_hz", None))
    if w180 is None and gm is not None:
        w180 = _phase_crossover(f, mag, phase, gm)
    return LoopData(method, f, mag, phase, gm, pm, wc, w180 if gm is not None else None, gains, roots, poles,
                    zeros, cl_poles, t, y, yf, cl_db)


def _reference_response_db(P, K, n_ref, meas, specs, omega) -> np.ndarray:
    """|T_ry(jw)| [dB] of the first reference to the controlled signal (the bandwidth's closed loop)."""
    from . import core as an
    A, B, C, D = an.closed_loop(P, PlainSS(*K), n_ref)
    ctl = getattr(specs, "controlled", "x_p")
    k = meas.index(ctl) if ctl in meas else 0
    with np.errstate(all="ignore"):
        T = an.ss_response(A, B[:, :1], C[k:k + 1], D[k:k + 1, :1], omega)[:, 0, 0]
        return 20 * np.log10(np.maximum(np.abs(T), 1e-300))


def _closed_loop_steps(lin, ij, P, K, n_ref, meas, a, specs, horizon: float | None = None):
    """(closed-loop poles, t, unit reference step, unit F_ext step) of the controlled signal of a local loop,
    over ``horizon`` [s] (default :func:`step_horizon`; exact at the samples: the input is a step)."""
    from . import core as an
    A, B, C, D = an.closed_loop(P, PlainSS(*K), n_ref)
    h = step_horizon(a) if horizon is None else float(horizon)
    t = np.linspace(0.0, h, int(np.clip(400 * h / step_horizon(a), 400, 4000)))
    ctl = getattr(specs, "controlled", "x_p")
    k = meas.index(ctl) if ctl in meas else 0
    y = _step(A, B[:, :1], C[k:k + 1], D[k:k + 1, :1], t)
    # disturbance path: F_ext enters the plant only (scaled like the u_v column)
    i, j = ij
    bf = np.concatenate([lin.B[i, j][:, 1] / np.asarray(lin.scaling.x, float),
                         np.zeros(A.shape[0] - lin.B.shape[-2])])
    yf = _step(A, bf[:, None], C[k:k + 1], np.zeros((1, 1)), t)
    return np.linalg.eigvals(A), t, y, yf


def prediction_loop(lin, grid_design, ij, method, specs, horizon: float | None = None) -> LoopData:
    """The step part of :func:`loop_data` only (no Bode, root locus or zeros): what a verification run needs,
    its horizon and the linear prediction (over ``horizon`` [s] when given)."""
    d = design_at(grid_design, ij, method)
    n_ref, meas = controller_io(d, specs)
    P = plant_for(lin, ij, meas)
    cl_poles, t, y, yf = _closed_loop_steps(lin, ij, P, _ctrl_mats(d.system), n_ref, meas, d.analysis, specs,
                                            horizon)
    e = np.zeros(0)
    return LoopData(method, e, e, e, None, None, None, None, e, np.zeros((0, 0)), e, e, cl_poles, t, y, yf)


def _phase_crossover(f, mag, phase, gm_db) -> float | None:
    """Frequency [Hz] of the -180 deg (mod 360) crossing whose gain margin -|L| is closest to ``gm_db``."""
    best = None
    for k0 in range(-3, 2):
        level = -180.0 + 360.0 * k0
        idx = np.nonzero(np.diff(np.sign(phase - level)) != 0)[0]
        for n in idx:
            t = (level - phase[n]) / (phase[n + 1] - phase[n])
            fc = float(np.exp(np.log(f[n]) + t * (np.log(f[n + 1]) - np.log(f[n]))))
            m = float(mag[n] + t * (mag[n + 1] - mag[n]))
            cand = (abs(-m - gm_db), fc)
            best = cand if best is None or cand < best else best
    return None if best is None else best[1]


def _ctrl_mats(K):
    Ak, Bk, Ck, Dk = (np.asarray(M, float) for M in (K.A, K.B, K.C, K.D))
    nk = Ak.shape[0] if Ak.size else 0
    nw = Dk.reshape(1, -1).shape[1]
    Ak = Ak.reshape(nk, nk) if nk else np.zeros((0, 0))
    Bk = Bk.reshape(nk, nw) if nk else np.zeros((0, nw))
    Ck = Ck.reshape(1, nk) if nk else np.zeros((1, 0))
    return Ak, Bk, Ck, Dk.reshape(1, nw)


def _loop_ss(P, Ak, Bky, Ck, Dky) -> PlainSS:
    """L = -K_y P as one state space (loop broken at the plant input)."""
    Ap, Bp, Cp, Dp = P.A, P.B, P.C, P.D
    n, nk = Ap.shape[0], Ak.shape[0]
    A = np.block([[Ap, np.zeros((n, nk))], [Bky @ Cp, Ak]])
    B = np.vstack([Bp, Bky @ Dp])
    C = -np.hstack([Dky @ Cp, Ck])
    D = -Dky @ Dp
    return PlainSS(A, B, C, D)


def step_horizon(a) -> float:
    st = getattr(a, "step", None)
    ts = num_or_none(getattr(st, "settling_time_s", None))
    tr = num_or_none(getattr(st, "rise_time_s", None))
    if ts:
        return min(max(1.5 * ts, 0.05), MAX_STEP_HORIZON_S)
    if tr:
        return min(max(10.0 * tr, 0.05), MAX_STEP_HORIZON_S)
    return 0.3


def _root_locus(P, Ak, Bk, Ck, Dk, n_ref, gains):
    """Closed-loop poles with the feedback part of the controller times ``k``, branches kept continuous."""
    from .core import closed_loop
    rows, prev = [], None
    for k in gains:
        Kk = PlainSS(Ak, np.hstack([Bk[:, :n_ref], k * Bk[:, n_ref:]]), Ck,
                 np.hstack([Dk[:, :n_ref], k * Dk[:, n_ref:]]))
        r = np.linalg.eigvals(closed_loop(P, Kk, n_ref)[0])
        if prev is not None:  # greedy matching to the previous gain
            order, used = [], set()
            for z in prev:
                dist = np.abs(r - z)
                if used:
                    dist[list(used)] = np.inf
                jx = int(np.argmin(dist))
                used.add(jx)
                order.append(jx)
            r = r[order]
        rows.append(r)
        prev = r
    return np.array(rows)


def _step(A, B, C, D, t):
    """Unit-step response on ``t``; an unstable loop overflows to inf/NaN quietly (the figure clips it)."""
    import warnings as _w
    from scipy.signal import lsim
    try:
        with np.errstate(all="ignore"), _w.catch_warnings():
            _w.simplefilter("ignore")
            _, y, _ = lsim((A, B, C, D), np.ones_like(t), t)
        return np.asarray(y, float).ravel()
    except Exception:
        return np.full(t.shape, np.nan)
