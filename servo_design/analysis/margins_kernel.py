"""Compiled :func:`servo_design.analysis.core.margins_light`: the tuner's screening margins, one pass
over each response instead of a dozen whole-array temporaries.

The same definitions as the numpy version (``np.unwrap``'s correction, ``np.mod``'s sign rule, NaN
propagating into minima as ``np.min`` does); |L| in dB is computed only at crossings, so the two
agree to rounding (a few ulp), not bitwise; ``tests/test_analysis.py`` compares them on random
responses with NaN and infinite entries.
Imported on first use: numba compiles it once and caches it on disk.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

_DEG = 180.0 / math.pi
_TWO_PI = 2.0 * math.pi


@njit(cache=True, inline="always")
def _npmod(a, b):
    """np.mod for floats (result takes the divisor's sign)."""
    if b == 0.0 or math.isnan(a) or math.isnan(b) or math.isinf(a):
        return math.nan
    r = np.fmod(a, b)
    if r != 0.0:
        if (b < 0.0) != (r < 0.0):
            r += b
    else:
        r = math.copysign(0.0, b)
    return r


@njit(cache=True, inline="always")
def _cross(a0, a1):
    """np.clip(a0 / (a0 - a1), 0, 1) with numpy's NaN and division rules."""
    d = a0 - a1
    if d == 0.0:
        t = math.nan if a0 == 0.0 or math.isnan(a0) else math.copysign(math.inf, a0) * math.copysign(1.0, d)
    else:
        t = a0 / d
    if math.isnan(t):
        return t
    return min(max(t, 0.0), 1.0)


@njit(cache=True, inline="always")
def _nanmin(cur, v):
    """Running np.min: a NaN anywhere makes the result NaN."""
    if math.isnan(cur) or math.isnan(v):
        return math.nan
    return v if v < cur else cur


@njit(cache=True, inline="always")
def _nanmax(cur, v):
    if math.isnan(cur) or math.isnan(v):
        return math.nan
    return v if v > cur else cur


@njit(cache=True, inline="always")
def _unwrap_step(prev_raw, raw, corr):
    """One step of np.unwrap (period 2 pi, discont pi): the running correction after ``raw``."""
    dd = raw - prev_raw
    if abs(dd) < math.pi:
        # np.unwrap corrects nothing there; the common case, without the modulo
        return corr
    ddmod = _npmod(dd + math.pi, _TWO_PI) - math.pi
    if ddmod == -math.pi and dd > 0.0:
        ddmod = math.pi
    return corr + (ddmod - dd)


@njit(cache=True, inline="always")
def _db(z):
    return 20.0 * math.log10(max(abs(z), 1e-300))


@njit(cache=True)
def margins_light_rows(L, out):
    """Rows of ``L`` (k, n) complex; ``out`` (k, 7): pm, pm_abs, gm_up, gm_low, ms, n_gc, swing.

    |L| in dB is taken only where a crossing needs it (a gain crossover is where |L|^2 passes 1);
    the phases of L and of 1 + L are unwrapped at every point."""
    k, n = L.shape
    for r in range(k):
        pm = math.inf
        pm_abs = math.inf
        gm_up = math.inf
        gm_low = -math.inf
        n_gc = 0
        z0 = L[r, 0]
        raw_prev = math.atan2(z0.imag, z0.real)
        corr = 0.0
        ph_prev = raw_prev * _DEG
        m2_prev = z0.real * z0.real + z0.imag * z0.imag
        f0 = 1.0 + z0
        rawf_prev = math.atan2(f0.imag, f0.real)
        rawf_first = rawf_prev
        corr_f = 0.0
        min_f2 = f0.real * f0.real + f0.imag * f0.imag
        for i in range(1, n):
            z = L[r, i]
            raw = math.atan2(z.imag, z.real)
            corr = _unwrap_step(raw_prev, raw, corr)
            ph = (raw + corr) * _DEG
            raw_prev = raw
            m2 = z.real * z.real + z.imag * z.imag
            if (m2_prev > 1.0) != (m2 > 1.0):
                n_gc += 1
                t = _cross(_db(L[r, i - 1]), _db(z))
                v = _npmod(ph_prev + t * (ph - ph_prev) + 180.0, 360.0)
                if v > 180.0:
                    v = v - 360.0
                pm = _nanmin(pm, v)
                pm_abs = _nanmin(pm_abs, abs(v))
            q0 = (ph_prev + 180.0) / 360.0
            q1 = (ph + 180.0) / 360.0
            k0, k1 = math.floor(q0), math.floor(q1)
            if k0 != k1:
                level = max(k0, k1)
                tp = _cross(q0 - level, q1 - level)
                a0, a1 = _db(L[r, i - 1]), _db(z)
                g = -(a0 + tp * (a1 - a0))
                if g >= 0.0:
                    gm_up = _nanmin(gm_up, g)
                elif g < 0.0:
                    gm_low = _nanmax(gm_low, g)
            f = 1.0 + z
            rawf = math.atan2(f.imag, f.real)
            corr_f = _unwrap_step(rawf_prev, rawf, corr_f)
            rawf_prev = rawf
            min_f2 = _nanmin(min_f2, f.real * f.real + f.imag * f.imag)
            ph_prev, m2_prev = ph, m2
        out[r, 0] = pm
        out[r, 1] = pm_abs
        out[r, 2] = gm_up
        out[r, 3] = gm_low
        out[r, 4] = 1.0 / math.sqrt(min_f2)
        out[r, 5] = n_gc
        out[r, 6] = (rawf_prev + corr_f) - rawf_first


def margins_light(L) -> dict[str, np.ndarray]:
    """:func:`servo_design.analysis.core.margins_light` of responses ``L`` (..., n)."""
    L = np.asarray(L, complex)
    shape = L.shape[:-1]
    flat = np.ascontiguousarray(L.reshape(-1, L.shape[-1]))
    out = np.empty((flat.shape[0], 7))
    margins_light_rows(flat, out)
    names = ("pm", "pm_abs", "gm_up", "gm_low", "ms", "n_gc", "swing")
    res = {k: out[:, c].reshape(shape) for c, k in enumerate(names)}
    res["n_gc"] = res["n_gc"].astype(np.int64)
    return res
