"""Frequency-response estimates from test data (chirp or multisine logs), and the linear model's response.

Open loop (``u_v`` drives the plant): the H1 estimate ``H = S_uy / S_uu``
(Welch cross and auto spectra, ``scipy.signal.csd``/``welch``), with the
coherence ``|S_uy|^2 / (S_uu S_yy)``. Closed loop (``r``, ``u_v`` and ``y``
logged): the indirect estimate ``H = S_ry / S_ru``, which is not biased by
the feedback of the noise through the controller as H1 would be; its
coherence is the smaller of those of r -> y and r -> u_v. Either estimate
describes the plant at the amplitude of the test (reported with it): a
valve-cylinder plant is nonlinear, and a larger command sees a different
flow gain and friction.

The model response is the plant linearized (analytic Jacobians) at the
test's operating point, the state at its first samples, evaluated with
python-control; the Coulomb and Stribeck slope at rest is replaced by the
viscous coefficient, as :func:`servo_design.sim.closed_loop.linear_prediction`
does (a moving test sees no such damping).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .data import Experiment

#: Signals an FRF can be estimated for, with their SI unit per unit of u_v.
FRF_SIGNALS = {"x_p": "m", "v_p": "m/s", "p_L": "Pa", "p_A": "Pa", "p_B": "Pa"}
#: Points below this coherence are masked in the report and the comparison.
COHERENCE_MIN = 0.9


@dataclass
class FrfEstimate:
    """An estimated frequency response of ``signal`` per unit of ``u_v``."""

    signal: str
    unit: str
    f: np.ndarray               # [Hz]
    H: np.ndarray               # complex, [unit per unit u_v]
    coherence: np.ndarray       # [-]
    method: str                 # "H1" or "indirect"
    amplitude: float            # RMS of the valve command about its mean [-]
    peak: float                 # largest |u_v - mean| [-]
    model_H: np.ndarray | None = None

    @property
    def gain(self) -> np.ndarray:
        return np.abs(self.H)

    @property
    def phase_deg(self) -> np.ndarray:
        return np.degrees(np.unwrap(np.angle(self.H)))

    @property
    def model_phase_deg(self) -> np.ndarray:
        ph = np.unwrap(np.angle(self.model_H))
        # the model's branch closest to the estimate's at the first coherent point (the same response)
        k = int(np.argmax(self.coherence >= COHERENCE_MIN)) if np.any(self.coherence >= COHERENCE_MIN) else 0
        ph += 2 * np.pi * np.round((np.unwrap(np.angle(self.H))[k] - ph[k]) / (2 * np.pi))
        return np.degrees(ph)


def _signal(exp: Experiment, name: str, alpha: float) -> np.ndarray:
    s = exp.signals
    if name == "p_L":
        if "p_A" not in s or "p_B" not in s:
            raise ValueError(f"{exp.file}: --frf p_L needs the columns p_A and p_B, expected both measured")
        return s["p_A"] - alpha * s["p_B"]
    if name not in s:
        raise ValueError(f"{exp.file}: --frf {name}: no column {name} in the file, expected it measured")
    return s[name]


def estimate(exp: Experiment, signal: str, alpha: float, nperseg: int | None = None) -> FrfEstimate:
    """H1 (open loop) or indirect (closed loop with r logged) estimate of ``signal`` / ``u_v``.

    Non-uniform records are first interpolated onto their median interval.
    Welch segments: ``nperseg`` samples (default the largest power of two
    giving at least 8 half-overlapping Hann segments), linear detrend.
    """
    from scipy import signal as sg
    if exp.u_v is None:
        raise ValueError(f"{exp.file}: --frf needs the valve command u_v logged, expected a column u_v [-]")
    if signal not in FRF_SIGNALS:
        raise ValueError(f"--frf {signal}: expected one of {', '.join(FRF_SIGNALS)}")
    y = _signal(exp, signal, alpha)
    u, r, t = exp.u_v, exp.r, exp.t
    h = exp.sample_time
    if not exp.uniform:
        tu = np.arange(int(t[-1] / h) + 1) * h
        y, u = np.interp(tu, t, y), np.interp(tu, t, u)
        r = None if r is None else np.interp(tu, t, r)
    n = y.size
    if nperseg is None:
        nperseg = int(2 ** np.floor(np.log2(max(n / 4.5, 16))))
    nperseg = min(nperseg, n)
    kw = dict(fs=1.0 / h, window="hann", nperseg=nperseg, noverlap=nperseg // 2, detrend="linear")
    if r is not None and np.ptp(r) > 0:
        f, s_ry = sg.csd(r, y, **kw)
        _, s_ru = sg.csd(r, u, **kw)
        H = s_ry / s_ru
        _, c1 = sg.coherence(r, y, **kw)
        _, c2 = sg.coherence(r, u, **kw)
        coh, method = np.minimum(c1, c2), "indirect"
    else:
        f, s_uy = sg.csd(u, y, **kw)
        _, s_uu = sg.welch(u, **kw)
        H = s_uy / s_uu
        _, coh = sg.coherence(u, y, **kw)
        method = "H1"
    keep = f > 0
    du = u - np.mean(u)
    return FrfEstimate(signal, FRF_SIGNALS[signal], f[keep], H[keep], coh[keep], method,
                       float(np.sqrt(np.mean(du * du))), float(np.max(np.abs(du))))


def model_response(plant, x0: np.ndarray, u0: float, force: float, signal: str, f: np.ndarray) -> np.ndarray:
    """The linearized plant's response ``signal / u_v`` at ``f`` [Hz] (python-control ``StateSpace``)."""
    import control as ct

    from ..physics.friction import friction_stribeck_d
    from ..plant import C_S, F_C, F_S, SIGMA, V_E, plant_forces
    A, B = plant.jacobians(np.asarray(x0, float), np.array([u0, force]))
    th = plant.theta
    m = float(plant_forces(x0[0], x0[1], x0[2], x0[3], th)[3])
    slope = float(friction_stribeck_d(x0[1], th[SIGMA], th[F_C], th[F_S], th[C_S], th[V_E]))
    A = np.array(A, float)
    A[1, 1] += (slope - th[SIGMA]) / m
    sys = ct.ss(A, np.asarray(B, float)[:, [0]], plant.output_row(signal).reshape(1, -1), np.zeros((1, 1)))
    resp = sys.frequency_response(2 * np.pi * np.asarray(f, float))
    return np.asarray(resp.complex, complex).reshape(-1)


def within(est: FrfEstimate, f_max: float) -> np.ndarray:
    """Mask of the coherent points (coherence >= :data:`COHERENCE_MIN`) below ``f_max`` [Hz]."""
    return (est.coherence >= COHERENCE_MIN) & (est.f <= f_max)
