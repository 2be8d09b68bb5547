"""Frequency-response estimation from the nonlinear plant (sinestream, like MATLAB ``frestimate``).

At each frequency a small sinusoid is added to one input at an operating
point; the nonlinear plant is integrated (stiff solver with the analytic
Jacobian) until the transient has decayed, and gain and phase are fitted by
least squares on whole periods. The fit includes a constant and a linear
trend, because the piston position is an integrator (a sine started at
phase zero leaves a constant offset) and a moving operating point drifts at
``v_p``. The result is a python-control ``FrequencyResponseData``; compare it
with a linearization by :func:`compare_frequency_response`.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.integrate import solve_ivp

from . import plant as pm
from .linearization import LinearModel, OUTPUT_NAMES, Scaling, output_matrix
from .operating import OperatingPointResult

__all__ = ["estimate_frequency_response", "compare_frequency_response", "SinestreamInfo"]

@dataclass(frozen=True)
class SinestreamInfo:
    """Diagnostics of one estimate, per frequency.

    Attributes
    ----------
    settle_time, fit_time : ndarray
        [s] simulated before and during the fit.
    fit_residual : ndarray
        RMS of the least-squares residual over the RMS of the fitted sinusoid [-]
        (harmonics and unsettled transients show up here).
    n_rhs : ndarray of int
        Right-hand-side evaluations.
    """

    settle_time: np.ndarray
    fit_time: np.ndarray
    fit_residual: np.ndarray
    n_rhs: np.ndarray


def _settle_time(plant, op: OperatingPointResult, scaling: Scaling) -> float:
    """Five time constants of the slowest decaying observable mode of the hydraulics and valve.

    Uses the eigenvalues of the scaled full Jacobian at the operating point;
    modes slower than 1e-3 of the fastest are left out (the position
    integrator and, at rest, the nearly uncontrollable pressure-level mode).
    """
    A, _ = plant.jacobians(op.x, op.u)
    As = A * scaling.x[None, :] / scaling.x[:, None]
    re = -np.real(np.linalg.eigvals(As))
    re = re[re > 1e-3 * np.max(np.abs(re))]
    return 5.0 / np.min(re)


def _check_travel(plant, op, back, ahead, w):
    stroke = plant.cylinder.stroke
    lo, hi = float(op.x_p) + min(back, ahead), float(op.x_p) + max(back, ahead)
    margin = 0.02 * stroke
    if lo < margin or hi > stroke - margin:
        raise ValueError(
            f"estimate_frequency_response: at omega = {w:g} rad/s the moving point (v_p = {float(op.v_p):g} m/s) "
            f"travels over x_p = {lo:.4g} ... {hi:.4g} m: expected inside {margin:g} ... {stroke - margin:g} m "
            "(clear of the end stops); use a lower v_p, fewer periods or higher frequencies")


def estimate_frequency_response(plant, op: OperatingPointResult, omegas, *, amplitude: float | None = None,
                                input: str = "u_v", output: str = "x_p", periods: int = 3,
                                settle_periods: int = 2, settle_time: float | None = None,
                                samples_per_period: int = 64, rtol: float = 1e-7, method: str = "BDF",
                                return_info: bool = False):
    """Sinestream estimate of ``output / input`` of the nonlinear plant at ``op``.

    Parameters
    ----------
    plant : HydraulicServoPlant
    op : OperatingPointResult
        One operating point (from :func:`servo_design.operating.trim`).
    omegas : array_like
        Frequencies [rad/s].
    amplitude : float, optional
        Sine amplitude in the input's unit: [-] for ``u_v`` (default 0.002,
        0.2 % of the spool stroke), [N] for ``F_ext`` (default 1 % of A_A p_s).
    input : {"u_v", "F_ext"}
    output : str
        One of x_p, v_p, p_A, p_B, p_L, x_v, v_v.
    periods : int
        Whole periods used for the fit.
    settle_periods : int
        Periods simulated before the fit, at least; the settling time is also
        at least ``settle_time`` (default: five time constants of the slowest
        well-damped mode, see :func:`_settle_time`).
    samples_per_period : int
        Samples per period in the fit.
    rtol : float
        Relative tolerance of the integrator; absolute tolerances are
        ``rtol`` times the state scales times the amplitude.
    method : str
        scipy ``solve_ivp`` method ("BDF", "Radau" or "LSODA"; stiff).
    return_info : bool
        Also return :class:`SinestreamInfo`.

    Returns
    -------
    control.FrequencyResponseData
        Complex response with named input and output (and the info if asked).
    """
    import control as ct
    if not isinstance(op, OperatingPointResult) or op.shape != ():
        raise ValueError("op: expected one OperatingPointResult point (shape ()) from operating.trim")
    if input not in pm.INPUTS:
        raise ValueError(f"input = {input!r}: expected one of {', '.join(pm.INPUTS)}")
    if output not in OUTPUT_NAMES:
        raise ValueError(f"output = {output!r}: expected one of {', '.join(OUTPUT_NAMES)}")
    omegas = np.atleast_1d(np.asarray(omegas, float))
    if np.any(omegas <= 0):
        raise ValueError(f"omegas: expected positive frequencies [rad/s], got min {omegas.min():g}")
    if periods < 1 or settle_periods < 0:
        raise ValueError(f"periods = {periods}, settle_periods = {settle_periods}: expected >= 1 and >= 0")
    scaling = Scaling.from_plant(plant, (output,))
    i_in = pm.INPUTS.index(input)
    if amplitude is None:
        amplitude = 2e-3 if input == "u_v" else 1e-2 * scaling.u[1]
    c_out = output_matrix(plant, (output,))[0]
    x0, u0 = op.x.astype(float), op.u.astype(float)
    t_settle_min = _settle_time(plant, op, scaling) if settle_time is None else float(settle_time)
    # tolerances in state units: the response is about `amplitude` times the scales
    atol = rtol * scaling.x * max(amplitude / scaling.u[i_in], 1e-6)

    # the simulator's compiled plant kernels: one copy, and their disk cache is keyed on the
    # plant and physics sources (numba alone would watch only the file that defines them)
    from .sim.kernel import jac_into, rhs_into
    th = np.ascontiguousarray(plant.theta, dtype=float)
    resp = np.zeros(omegas.size, complex)
    info = {k: np.zeros(omegas.size) for k in ("settle_time", "fit_time", "fit_residual", "n_rhs")}
    for k, w in enumerate(omegas):
        T = 2 * np.pi / w
        t_fit0 = T * max(settle_periods, np.ceil(t_settle_min / T))
        t_end = t_fit0 + periods * T

        def u_of(t):
            u = u0.copy()
            u[i_in] += amplitude * np.sin(w * t)
            return u

        def f(t, dx):
            u = u_of(t)
            out = np.empty(x0.size)
            rhs_into(x0 + dx, u[0], u[1], th, out)
            return out

        def jac(t, dx):
            u = u_of(t)
            J = np.empty((x0.size, x0.size))
            jac_into(x0 + dx, u[0], u[1], th, J)
            return J

        t_eval = t_fit0 + np.arange(periods * samples_per_period + 1) * (T / samples_per_period)
        # a moving point passes through op.x_p in the middle of the fit window (the trim
        # pressures and opening do not depend on x_p, so only the position is shifted)
        t_mid = 0.5 * (t_fit0 + t_end)
        dx0 = np.zeros(x0.size)
        dx0[0] = -op.v_p * t_mid
        _check_travel(plant, op, dx0[0], op.v_p * (t_end - t_mid), w)
        sol = solve_ivp(f, (0.0, t_end), dx0, method=method, jac=jac,
                        t_eval=t_eval, rtol=rtol, atol=atol, max_step=T / 16)
        if not sol.success:
            raise ValueError(f"estimate_frequency_response: integration failed at omega = {w:g} rad/s: "
                             f"{sol.message}")
        y = c_out @ sol.y                                # deviation of the output from its trim value
        t = sol.t[:-1]                                   # whole periods: drop the duplicated end point
        y = y[:-1]
        tt = t - t_fit0
        M = np.column_stack([np.sin(w * t), np.cos(w * t), np.ones_like(t), tt / (periods * T)])
        coef, *_ = np.linalg.lstsq(M, y, rcond=None)
        resp[k] = (coef[0] + 1j * coef[1]) / amplitude
        fit = M[:, :2] @ coef[:2]
        res = y - M @ coef
        info["settle_time"][k], info["fit_time"][k] = t_fit0, periods * T
        info["fit_residual"][k] = np.sqrt(np.mean(res ** 2)) / max(np.sqrt(np.mean(fit ** 2)), 1e-300)
        info["n_rhs"][k] = sol.nfev
    frd = ct.frd(resp, omegas, inputs=input, outputs=output, name=f"frest_{output}_{input}")
    if return_info:
        return frd, SinestreamInfo(**{k: np.asarray(v) for k, v in info.items()})
    return frd


def compare_frequency_response(lin_model, frd, band=None) -> dict:
    """Largest deviation of a linear model from an estimated response over a band.

    Parameters
    ----------
    lin_model : LinearModel
        Must have the FRD's input and output among its signals.
    frd : control.FrequencyResponseData
        SISO estimate (e.g. from :func:`estimate_frequency_response`).
    band : (float, float), optional
        [rad/s]; default all frequencies of ``frd``.

    Returns
    -------
    dict
        ``max_db`` [dB] and ``max_deg`` [deg] (absolute largest deviations),
        ``omega_db``, ``omega_deg`` where they occur [rad/s], ``n`` points compared,
        ``db`` and ``deg`` arrays of the signed deviation (estimate minus model).
    """
    if not isinstance(lin_model, LinearModel):
        raise ValueError(f"lin_model = {type(lin_model).__name__}: expected a LinearModel")
    w = np.asarray(frd.omega, float)
    g_est = np.asarray(frd.complex).reshape(-1)
    if g_est.size != w.size:
        raise ValueError("frd: expected a SISO FrequencyResponseData")
    sel = np.ones(w.size, bool) if band is None else (w >= band[0]) & (w <= band[1])
    if not np.any(sel):
        raise ValueError(f"band = {band!r}: no frequency of the estimate ({w.min():g} ... {w.max():g} rad/s) inside")
    w, g_est = w[sel], g_est[sel]
    g_lin = lin_model.response(w, input=frd.input_labels[0], output=frd.output_labels[0])
    db = 20 * np.log10(np.abs(g_est) / np.abs(g_lin))
    deg = np.degrees(np.angle(g_est / g_lin))
    i, j = int(np.argmax(np.abs(db))), int(np.argmax(np.abs(deg)))
    return {"max_db": float(abs(db[i])), "max_deg": float(abs(deg[j])), "omega_db": float(w[i]),
            "omega_deg": float(w[j]), "n": int(w.size), "db": db, "deg": deg}
