"""Stability margins at every crossing, by python-control's ``stability_margins`` convention.

For a loop ``L`` (negative feedback, ``S = 1 / (1 + L)``):

- a **gain crossover** is a frequency ``w > 0`` with ``|L(jw)| = 1``; its phase margin is
  ``180 deg + arg L`` wrapped to [-180, 180) deg, i.e. ``mod(arg L, 360) - 180``, as
  ``control.stability_margins`` computes it. A negative value on a stable loop is a
  crossing on the lead side of -1 (robust to delay, not to phase lead);
- a **phase crossover** is a frequency ``w > 0`` where ``L`` crosses the negative real
  axis; its gain margin is ``-20 log10 |L|`` [dB]: positive is the gain increase that
  destabilises, negative the gain reduction (a conditionally stable loop);
- the **reported** phase margin is the crossing with the smallest ``|PM|`` (sign kept),
  the reported gain margin the one with the smallest ``|GM_dB|`` (sign kept), each with
  its own crossing's frequency (python-control's selection with ``returnall=False``).

Differences from ``control.stability_margins``: a phase crossover at ``w = 0`` (an
integrator: upstream bug python-control#784) is never counted, and the search
covers the given frequency grid only (for a sampled loop ``0 < w < pi / dt``, as
python-control). Crossings are found on a grid (sign changes of ``|L| - 1`` and of
``Im L``) and refined on the exact response (regula falsi), batched over many loops.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

#: Most refinement steps per crossing (Illinois on log w; typically under ten).
REFINE_STEPS = 40


def phase_margin_deg(L) -> np.ndarray:
    """``180 + arg L`` wrapped to [-180, 180) [deg] (``mod(arg L, 360) - 180``)."""
    return np.mod(np.angle(np.asarray(L, complex), deg=True), 360.0) - 180.0


def gain_margin_db(L) -> np.ndarray:
    """``-20 log10 |L|`` [dB]: the gain change that puts ``L`` on -1 at a phase crossover."""
    with np.errstate(divide="ignore"):
        return -20.0 * np.log10(np.abs(np.asarray(L, complex)))


@dataclass
class Crossing:
    """One gain or phase crossover of a loop.

    Attributes
    ----------
    type : str
        ``"gain"`` (|L| = 1) or ``"phase"`` (L on the negative real axis).
    frequency_hz : float
    margin : float
        Phase margin [deg] of a gain crossover, gain margin [dB] of a phase crossover.
    """

    type: str
    frequency_hz: float
    margin: float

    def as_dict(self) -> dict:
        """``{type, frequency_hz, phase_margin_deg | gain_margin_db}`` (results.json)."""
        key = "phase_margin_deg" if self.type == "gain" else "gain_margin_db"
        return {"type": self.type, "frequency_hz": float(self.frequency_hz), key: float(self.margin)}


def _bisect(fun: Callable, idx: np.ndarray, w0: np.ndarray, w1: np.ndarray, steps: int = REFINE_STEPS):
    """Roots of the real functions ``fun(idx, w)`` bracketed by ``[w0, w1]``, on log w.

    Illinois (modified regula falsi): it keeps a bracket like bisection and converges
    superlinearly; stops when every bracket is below 1e-12 in log w, or after ``steps``.
    """
    a, b = np.log(w0), np.log(w1)
    fa, fb = fun(idx, w0), fun(idx, w1)
    for _ in range(steps):
        with np.errstate(invalid="ignore", divide="ignore"):
            c = (a * fb - b * fa) / (fb - fa)
        bad = ~np.isfinite(c) | (c <= np.minimum(a, b)) | (c >= np.maximum(a, b))
        c = np.where(bad, 0.5 * (a + b), c)
        fc = fun(idx, np.exp(c))
        flip = np.sign(fc) != np.sign(fb)
        a, fa = np.where(flip, b, a), np.where(flip, fb, 0.5 * fa)
        b, fb = c, fc
        if np.all((np.abs(b - a) < 1e-12) | (fb == 0)):
            break
    return np.exp(b)


def _segments(mask):
    """(loop, grid index) of every True in a (N, n_w - 1) mask, loop-major and by frequency."""
    p, i = np.nonzero(mask)
    return p, i


def loop_crossings(omega, L, Lfun: Callable) -> list[list[Crossing]]:
    """Every gain and phase crossover of a batch of loops, refined on the exact response.

    Parameters
    ----------
    omega : ndarray, shape (n_w,) or (N, n_w)
        Increasing frequencies [rad/s], all > 0.
    L : ndarray, complex, shape (N, n_w)
        Loop responses on ``omega``.
    Lfun : callable
        ``Lfun(idx, w) -> complex ndarray``: the exact responses of loops ``idx`` at the
        frequencies ``w`` [rad/s] (1-D arrays of equal length).

    Returns
    -------
    list of list of Crossing
        Per loop, the gain crossovers then the phase crossovers, each by frequency.
    """
    L = np.asarray(L, complex)
    N = L.shape[0]
    w = np.broadcast_to(np.asarray(omega, float), L.shape)
    out: list[list[Crossing]] = [[] for _ in range(N)]
    above = np.abs(L) > 1.0
    p, i = _segments(above[:, :-1] != above[:, 1:])
    lo, hi = w[p, i], w[p, i + 1]
    pk, (wl, wm, wr) = _hidden_peaks(w, L, Lfun)
    if pk.size:       # a resonance peak just above 0 dB between grid points: two crossings around it
        p, lo, hi = np.concatenate([p, pk, pk]), np.concatenate([lo, wl, wm]), np.concatenate([hi, wm, wr])
    if p.size:
        wc = _bisect(lambda q, x: np.log(np.abs(Lfun(q, x))), p, lo, hi)
        pm = phase_margin_deg(Lfun(p, wc))
        for k in np.lexsort((wc, p)):
            out[p[k]].append(Crossing("gain", float(wc[k] / (2 * np.pi)), float(pm[k])))
    im = np.sign(L.imag)
    p, i = _segments((im[:, :-1] != im[:, 1:]) & ((L.real[:, :-1] < 0) | (L.real[:, 1:] < 0)))
    if p.size:
        wp = _bisect(lambda q, x: Lfun(q, x).imag, p, w[p, i], w[p, i + 1])
        Lp = Lfun(p, wp)
        gm = gain_margin_db(Lp)
        for k in np.nonzero(Lp.real < 0)[0]:
            out[p[k]].append(Crossing("phase", float(wp[k] / (2 * np.pi)), float(gm[k])))
    return out


#: A grid maximum of |L| this close below 1 (in dB) is refined: a lightly damped peak can rise above
#: 0 dB between two grid points and hide two gain crossovers.
PEAK_WINDOW_DB = 3.0


def _hidden_peaks(w, L, Lfun: Callable):
    """Grid maxima of |L| below 1 (within PEAK_WINDOW_DB) whose refined peak exceeds 1.

    Returns the loop index of each and ``(w_left, w_peak, w_right)``: brackets of the two
    crossings. The peak is refined by golden-section search on log w between the grid
    neighbours of the maximum (the response is unimodal there for a peak the grid resolves
    to within a few points).
    """
    a = np.abs(L)
    mid = (a[:, 1:-1] >= a[:, :-2]) & (a[:, 1:-1] >= a[:, 2:]) & (a[:, 1:-1] < 1.0) \
        & (a[:, 1:-1] > 10 ** (-PEAK_WINDOW_DB / 20))
    p, i = np.nonzero(mid)
    empty = np.zeros(0, int), (np.zeros(0),) * 3
    if not p.size:
        return empty
    i = i + 1
    x0, x1 = np.log(w[p, i - 1]), np.log(w[p, i + 1])
    g = (np.sqrt(5.0) - 1.0) / 2.0
    c, d = x1 - g * (x1 - x0), x0 + g * (x1 - x0)
    fc, fd = np.abs(Lfun(p, np.exp(c))), np.abs(Lfun(p, np.exp(d)))
    for _ in range(REFINE_STEPS):
        left = fc > fd
        x1, x0 = np.where(left, d, x1), np.where(left, x0, c)
        c_new, d_new = x1 - g * (x1 - x0), x0 + g * (x1 - x0)
        f_new = np.abs(Lfun(p, np.exp(np.where(left, c_new, d_new))))
        fd, fc = np.where(left, fc, f_new), np.where(left, f_new, fd)
        c, d = c_new, d_new
    xm = 0.5 * (x0 + x1)
    up = np.abs(Lfun(p, np.exp(xm))) > 1.0
    if not np.any(up):
        return empty
    return p[up], (w[p, i - 1][up], np.exp(xm)[up], w[p, i + 1][up])


def select(crossings: list[Crossing]) -> dict[str, float]:
    """The reported margins of one loop from its crossings.

    Returns
    -------
    dict
        ``pm`` [deg] (smallest |PM|, signed; inf without gain crossover), ``wc`` [rad/s] (its
        crossing; nan), ``gm`` [dB] (smallest |GM_dB|, signed; inf), ``wpc`` [rad/s] (nan),
        ``gm_up`` (smallest GM >= 0; inf), ``gm_low`` (largest GM < 0; -inf) [dB], ``dm`` [s]
        (delay margin: the least lag that reaches -180 deg at a gain crossover, ``PM``
        or ``PM + 360`` for a crossing on the lead side, over its frequency; inf), ``wc_low``
        [rad/s] (the lowest gain crossover; nan), ``n_gc``, ``n_pc``.
    """
    gcs = [c for c in crossings if c.type == "gain"]
    pcs = [c for c in crossings if c.type == "phase"]
    out = {"pm": np.inf, "wc": np.nan, "gm": np.inf, "wpc": np.nan, "n_gc": len(gcs), "n_pc": len(pcs)}
    if gcs:
        c = min(gcs, key=lambda c_: abs(c_.margin))
        out.update(pm=c.margin, wc=2 * np.pi * c.frequency_hz)
    if pcs:
        c = min(pcs, key=lambda c_: abs(c_.margin))
        out.update(gm=c.margin, wpc=2 * np.pi * c.frequency_hz)
    gms = [c.margin for c in pcs]
    out["gm_up"] = min((g for g in gms if g >= 0), default=np.inf)
    out["gm_low"] = max((g for g in gms if g < 0), default=-np.inf)
    out["dm"] = min((np.radians(c.margin if c.margin > 0 else c.margin + 360.0) / (2 * np.pi * c.frequency_hz)
                     for c in gcs), default=np.inf)
    out["wc_low"] = 2 * np.pi * gcs[0].frequency_hz if gcs else np.nan
    return out


def margins_batch(omega, L, Lfun: Callable) -> tuple[dict[str, np.ndarray], list[list[Crossing]]]:
    """Reported margins (:func:`select`) and crossing lists of a batch of loops.

    Parameters are those of :func:`loop_crossings`.

    Returns
    -------
    margins : dict of ndarray (N,)
        The keys of :func:`select`.
    crossings : list of list of Crossing
    """
    cr = loop_crossings(omega, L, Lfun)
    rows = [select(c) for c in cr]
    keys = ("pm", "wc", "gm", "wpc", "gm_up", "gm_low", "dm", "wc_low", "n_gc", "n_pc")
    return {k: np.array([r[k] for r in rows], float) for k in keys}, cr

