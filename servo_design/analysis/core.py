"""Loop analysis: margins at every crossover, sensitivity, bandwidth, step metrics.

All margins are computed from the loop transfer function ``L(jw)`` broken at
the plant input (``L = -K_y P_y``, the negative-feedback convention
``S = 1 / (1 + L)``); a sampled loop is ``-K_y(z) G_y(z)`` with the ZOH-sampled
plant at ``z = e^{jw dt}``. Gain and phase margins follow python-control's
``stability_margins`` convention (:mod:`servo_design.margins`): every crossing on a
dense grid, refined on the exact response; the reported PM and GM are the signed
margins of the crossings with the smallest magnitude, each with its own frequency.
Unlike python-control, a phase crossover at w = 0 (an integrator in the loop; the
upstream bug python-control#784) is not counted. :func:`margins_batch` is the tuners'
fast screen on a grid (no refinement); :func:`sweep_margins` is an independent brute-force cross-check.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .. import margins as mgn

#: Relative tolerance on a closed-loop pole at the stability boundary: a pressure-level
#: mode of a zero-leakage critical-centre valve at rest is a pure, uncontrollable
#: integrator (pole at 0 to rounding) that no controller moves and that the reference
#: does not excite; it is accepted as (marginally) stable.
MARGINAL = 1e-9

#: Default number of frequencies of a single-loop analysis.
N_FREQ = 4000


@dataclass
class StepMetrics:
    """Unit-step metrics of the reference-to-output closed loop.

    Attributes
    ----------
    rise_time_s, settling_time_s : float
        10-90 % rise time and 2 % settling time [s] (``control.step_info``).
    overshoot_pct : float
        Overshoot [%] of the final value.
    steady_state_error : float
        ``1 - T(0)`` for a unit step [-].
    peak : float
        Peak value of the response [-].
    """

    rise_time_s: float
    overshoot_pct: float
    settling_time_s: float
    steady_state_error: float
    peak: float


@dataclass
class LoopAnalysis:
    """Stability margins and closed-loop figures of one loop.

    Attributes
    ----------
    gain_margin_db : float
        The gain margin with the smallest |GM_dB| over all phase crossovers at w > 0 [dB]:
        positive is a gain-increase margin, negative a gain-reduction margin (|L| > 1 at a
        -180 deg crossing, conditionally stable loop); inf without phase crossover.
    upper_gain_margin_db, lower_gain_margin_db : float
        Smallest gain increase [dB, >= 0] and gain reduction [dB, <= 0] to instability
        (inf / -inf if none).
    phase_margin_deg : float
        The phase margin ``180 + arg L(jw_c)`` wrapped to [-180, 180) [deg] of the gain
        crossover with the smallest |PM|, sign kept (negative: the crossing lies on the
        lead side of -1, robust to delay but not to phase lead); inf if |L| never crosses 1.
    crossover_hz : float
        Frequency of that gain crossover [Hz].
    phase_crossover_hz : float
        Phase crossover of :attr:`gain_margin_db` [Hz] (nan if none).
    delay_margin_s : float
        Smallest extra loop delay that destabilises: min over gain crossovers
        of PM / w_c, with PM + 360 deg for a crossing on the lead side [s].
    disk_margin : float
        Balanced (skew 0) disk margin alpha = 1 / max |S - T| / 2 [-].
    disk_gain_margin_db, disk_phase_margin_deg : float
        Gain [dB] and phase [deg] variations the disk margin guarantees together.
    ms, mt : float
        Peaks of |S| and |T| [-].
    bandwidth_hz : float
        Closed-loop -3 dB bandwidth of reference to controlled output [Hz].
    closed_loop_poles : ndarray
        Continuous [rad/s] or discrete (z-plane) poles.
    stable : bool
    step : StepMetrics or None
    gain_crossings, phase_crossings : list of tuple
        Every (frequency [Hz], phase margin [deg]) and (frequency [Hz], gain margin [dB]),
        by frequency.
    sample_time : float or None
        Set when the loop includes the sampled controller and its hold [s].
    """

    gain_margin_db: float
    upper_gain_margin_db: float
    lower_gain_margin_db: float
    phase_margin_deg: float
    crossover_hz: float
    phase_crossover_hz: float
    delay_margin_s: float
    disk_margin: float
    disk_gain_margin_db: float
    disk_phase_margin_deg: float
    ms: float
    mt: float
    bandwidth_hz: float
    closed_loop_poles: np.ndarray
    stable: bool
    step: StepMetrics | None = None
    gain_crossings: list = field(default_factory=list)
    phase_crossings: list = field(default_factory=list)
    sample_time: float | None = None

    def as_dict(self) -> dict:
        """Scalar figures as a flat dict (for CSV/JSON export)."""
        out = {k: float(getattr(self, k)) for k in (
            "gain_margin_db", "upper_gain_margin_db", "lower_gain_margin_db", "phase_margin_deg",
            "crossover_hz", "phase_crossover_hz", "delay_margin_s", "disk_margin", "disk_gain_margin_db",
            "disk_phase_margin_deg", "ms", "mt", "bandwidth_hz")}
        out["stable"] = bool(self.stable)
        if self.step is not None:
            out.update({f"step_{k}": float(v) for k, v in vars(self.step).items()})
        return out

    @property
    def crossings(self) -> list[dict]:
        """Every crossing as ``{type, frequency_hz, phase_margin_deg | gain_margin_db}``."""
        return ([mgn.Crossing("gain", f, p).as_dict() for f, p in self.gain_crossings]
                + [mgn.Crossing("phase", f, g).as_dict() for f, g in self.phase_crossings])


# ---------------------------------------------------------------------------
# frequency responses
# ---------------------------------------------------------------------------
def ss_response(A, B, C, D, omega, dt=None) -> np.ndarray:
    """Frequency response ``C (sI - A)^-1 B + D`` at ``s = jw`` (or ``z = e^{jw dt}``).

    Batched: ``A`` (..., n, n), ``B`` (..., n, m), ``C`` (..., p, n), ``D`` (..., p, m).

    Returns
    -------
    ndarray
        Complex, shape (..., n_w, p, m).
    """
    A, B, C, D = (np.asarray(M, float) for M in (A, B, C, D))
    omega = np.asarray(omega, float)
    s = np.exp(1j * omega * dt) if dt else 1j * omega
    n = A.shape[-1]
    lead = A.shape[:-2]
    if n == 0:
        return np.broadcast_to(D[..., None, :, :], lead + (omega.size,) + D.shape[-2:]).astype(complex)
    M = s[:, None, None] * np.eye(n) - A[..., None, :, :]
    X = np.linalg.solve(M, np.broadcast_to(B[..., None, :, :], M.shape[:-1] + (B.shape[-1],)))
    return C[..., None, :, :] @ X + D[..., None, :, :]


def zoh_response(omega, dt) -> np.ndarray:
    """Zero-order hold ``(1 - e^{-jw dt}) / (jw dt)`` [-]: the hold's gain and half-sample delay."""
    x = np.asarray(omega, float) * dt
    with np.errstate(invalid="ignore", divide="ignore"):
        h = (1.0 - np.exp(-1j * x)) / (1j * x)
    return np.where(x == 0, 1.0 + 0j, h)


def frequency_grid(poles, n=N_FREQ, dt=None, n_res=48) -> np.ndarray:
    """Log grid around the poles [rad/s], with a dense cluster at each lightly damped pair.

    From 1e-6 to 1 times ``30 max|p|`` (limited to the Nyquist frequency pi / dt
    for a sampled loop); around every complex pole with damping < 0.5, ``n_res``
    more points over ``w_n exp(+-4 zeta)``, so the resonance peak (which sets the
    gain margin and Ms of a hydraulic loop) is resolved even for zeta ~ 0.005.
    """
    p = np.asarray(poles).reshape(-1)
    mag = np.abs(p)
    top = float(np.max(mag)) if mag.size and np.max(mag) > 0 else 1.0
    hi = 30.0 * top
    if dt:
        hi = min(hi, 0.999 * np.pi / dt)
    lo = hi * 1e-6
    extra = []
    for q in p[(p.imag > 0)]:
        wn = abs(q)
        zeta = -q.real / wn
        if zeta < 0.5 and lo < wn < hi:
            extra.append(wn * np.exp(np.linspace(-4, 4, n_res) * max(zeta, 1e-4)))
    base = np.logspace(np.log10(lo), np.log10(hi), n)
    return np.unique(np.concatenate([base] + extra))


# ---------------------------------------------------------------------------
# margins on a grid (batched)
# ---------------------------------------------------------------------------
def _interp_cross(a0, a1):
    """Fraction t in [0, 1] where a linear segment from a0 to a1 crosses zero."""
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.clip(a0 / (a0 - a1), 0.0, 1.0)


def margins_light(omega, L) -> dict[str, np.ndarray]:
    """The figures a tuner screens candidates with, at about half the cost of
    :func:`margins_batch`: ``pm`` (min over gain crossings), ``gm_up``, ``gm_low`` [dB],
    ``ms``, ``n_gc`` and ``swing`` (same definitions).

    Computed by the compiled :mod:`.margins_kernel` (3 times faster on the tuner's arrays); this
    numpy form is the reference it is tested against (:func:`margins_light_numpy`)."""
    from .margins_kernel import margins_light as compiled
    return compiled(L)


def margins_light_numpy(omega, L) -> dict[str, np.ndarray]:
    """:func:`margins_light` in numpy (the reference of the compiled kernel)."""
    L = np.asarray(L, complex)
    mag_db = 20.0 * np.log10(np.maximum(np.abs(L), 1e-300))
    ph = np.degrees(np.unwrap(np.angle(L), axis=-1))
    a0, a1 = mag_db[..., :-1], mag_db[..., 1:]
    gc = (a0 > 0) != (a1 > 0)
    t = _interp_cross(a0, a1)
    pm_all = np.mod(ph[..., :-1] + t * (ph[..., 1:] - ph[..., :-1]) + 180.0, 360.0)
    pm_all = np.where(pm_all > 180.0, pm_all - 360.0, pm_all)
    q = (ph + 180.0) / 360.0
    k0, k1 = np.floor(q[..., :-1]), np.floor(q[..., 1:])
    pc = k0 != k1
    level = np.maximum(k0, k1)
    tp = _interp_cross(q[..., :-1] - level, q[..., 1:] - level)
    gm_all = -(a0 + tp * (a1 - a0))
    one_l = 1.0 + L
    arg_f = np.unwrap(np.angle(one_l), axis=-1)
    return {"pm": np.min(np.where(gc, pm_all, np.inf), axis=-1),
            "pm_abs": np.min(np.where(gc, np.abs(pm_all), np.inf), axis=-1),
            "gm_up": np.min(np.where(pc & (gm_all >= 0), gm_all, np.inf), axis=-1),
            "gm_low": np.max(np.where(pc & (gm_all < 0), gm_all, -np.inf), axis=-1),
            "ms": 1.0 / np.min(np.abs(one_l), axis=-1), "n_gc": np.sum(gc, axis=-1),
            "swing": arg_f[..., -1] - arg_f[..., 0]}


def margins_batch(omega, L) -> dict[str, np.ndarray]:
    """Stability margins of many loops from their responses on one frequency grid.

    Parameters
    ----------
    omega : ndarray, shape (n_w,)
        Increasing frequencies [rad/s].
    L : ndarray, complex, shape (..., n_w)
        Loop responses ``L(jw)`` (negative feedback).

    Returns
    -------
    dict of ndarray
        Shape ``L.shape[:-1]`` each: ``pm`` [deg], ``wc`` [rad/s], ``dm`` [s] (delay margin),
        ``gm``, ``gm_up``, ``gm_low`` [dB], ``wpc`` [rad/s], ``ms``, ``mt``, ``dmargin`` [-],
        ``n_gc``, ``n_pc`` (number of crossings); ``pm_abs`` [deg], the smallest
        ``|180 + arg L|`` over gain crossings (the phase margin when the loop is known stable:
        a crossing with phase lead above 0 deg is that far from -180 deg the other way).
    """
    L = np.asarray(L, complex)
    lw = np.log(np.broadcast_to(np.asarray(omega, float), L.shape))
    mag_db = 20.0 * np.log10(np.maximum(np.abs(L), 1e-300))
    ph = np.degrees(np.unwrap(np.angle(L), axis=-1))
    # gain crossings: sign change of |L|dB between neighbours
    a0, a1 = mag_db[..., :-1], mag_db[..., 1:]
    gc = (a0 > 0) != (a1 > 0)
    t = _interp_cross(a0, a1)
    ph_c = ph[..., :-1] + t * (ph[..., 1:] - ph[..., :-1])
    w_c = np.exp(lw[..., :-1] + t * (lw[..., 1:] - lw[..., :-1]))
    pm_all = np.mod(ph_c + 180.0, 360.0)
    pm_all = np.where(pm_all > 180.0, pm_all - 360.0, pm_all)
    pm_m = np.where(gc, pm_all, np.inf)
    i_pm = np.argmin(pm_m, axis=-1)
    pm = np.take_along_axis(pm_m, i_pm[..., None], -1)[..., 0]
    wc = np.where(np.isfinite(pm), np.take_along_axis(w_c, i_pm[..., None], -1)[..., 0], np.nan)
    dm_all = np.where(gc & (pm_all > 0), np.radians(pm_all) / w_c, np.inf)
    dm = np.where(np.any(gc & (pm_all <= 0), axis=-1), 0.0, np.min(dm_all, axis=-1))
    # phase crossings: the unwrapped phase passes -180 + k 360
    q = (ph + 180.0) / 360.0
    k0, k1 = np.floor(q[..., :-1]), np.floor(q[..., 1:])
    pc = k0 != k1
    level = np.maximum(k0, k1)                     # the crossed multiple
    b0, b1 = q[..., :-1] - level, q[..., 1:] - level
    tp = _interp_cross(b0, b1)
    gm_all = -(a0 + tp * (a1 - a0))
    w_p = np.exp(lw[..., :-1] + tp * (lw[..., 1:] - lw[..., :-1]))
    up = np.where(pc & (gm_all >= 0), gm_all, np.inf)
    low = np.where(pc & (gm_all < 0), gm_all, -np.inf)
    gm_abs = np.where(pc, np.abs(gm_all), np.inf)
    i_gm = np.argmin(gm_abs, axis=-1)
    gm_sel = np.take_along_axis(np.where(pc, gm_all, np.inf), i_gm[..., None], -1)[..., 0]
    wpc = np.where(np.isfinite(gm_sel), np.take_along_axis(w_p, i_gm[..., None], -1)[..., 0], np.nan)
    S = 1.0 / (1.0 + L)
    T = L * S
    # Nyquist: net phase swing of 1 + L over the grid (see unstable_poles)
    arg_f = np.unwrap(np.angle(1.0 + L), axis=-1)
    swing = arg_f[..., -1] - arg_f[..., 0]
    # distance to -180 deg in either direction (the phase margin of a loop known to be stable)
    pm_abs = np.min(np.where(gc, np.abs(pm_all), np.inf), axis=-1)
    return {"swing": swing, "pm": pm, "pm_abs": pm_abs, "wc": wc, "dm": dm, "gm": gm_sel, "gm_up": np.min(up, axis=-1),
            "gm_low": np.max(low, axis=-1), "wpc": wpc, "ms": np.max(np.abs(S), axis=-1),
            "mt": np.max(np.abs(T), axis=-1), "dmargin": 1.0 / np.max(np.abs(S - T) / 2.0, axis=-1),
            "n_gc": np.sum(gc, axis=-1), "n_pc": np.sum(pc, axis=-1)}


def unstable_poles(swing, open_loop_poles, omega) -> np.ndarray:
    """Number of right-half-plane closed-loop poles from the phase swing of ``1 + L``.

    Argument principle on ``F = 1 + L`` over the grid ``[w_0, w_1]``: every root r
    of F contributes ``arg(j w_1 - r) - arg(j w_0 - r)`` to the swing, about
    +pi/2 for a left-half-plane root inside the band and -pi/2 for a right-half-plane
    one. The open-loop poles (roots of the denominator) are known and their part
    is computed exactly; what remains counts the closed-loop poles. Closed-loop
    poles far below ``w_0`` are not seen (a well-designed loop has none).

    Parameters
    ----------
    swing : ndarray
        ``arg(1 + L(j w_1)) - arg(1 + L(j w_0))`` (unwrapped) [rad], shape (...).
    open_loop_poles : ndarray (..., n)
        All poles of L (plant and controller).
    omega : ndarray
        The grid [rad/s].

    Returns
    -------
    ndarray
        Estimated number of unstable closed-loop poles (real; ~0 for a stable loop).
    """
    p = np.asarray(open_loop_poles)
    omega = np.asarray(omega, float)
    w0, w1 = omega[..., :1], omega[..., -1:]
    present = np.isfinite(p)                                     # nan marks an absent pole
    p = np.where(present, p, -1.0)
    d = np.angle(1j * w1 - p) - np.angle(1j * w0 - p)
    d = np.where(present, d, 0.0)
    n = np.sum(present, axis=-1)
    lhp_roots = (np.asarray(swing) + np.sum(d, axis=-1)) / (np.pi / 2)
    return (n - lhp_roots) / 2


def bandwidth_batch(omega, T) -> np.ndarray:
    """First frequency where ``|T(jw)|`` falls 3 dB below its low-frequency value [rad/s] (nan if never)."""
    mag = np.abs(np.asarray(T))
    ref = mag[..., :1]
    below = mag < ref / np.sqrt(2.0)
    has = np.any(below, axis=-1)
    i = np.argmax(below, axis=-1)
    i0 = np.maximum(i - 1, 0)
    m0 = np.take_along_axis(mag, i0[..., None], -1)[..., 0]
    m1 = np.take_along_axis(mag, i[..., None], -1)[..., 0]
    lvl = ref[..., 0] / np.sqrt(2.0)
    t = np.clip(_interp_cross(m0 - lvl, m1 - lvl), 0, 1)
    lw = np.log(np.broadcast_to(np.asarray(omega, float), mag.shape))
    l0 = np.take_along_axis(lw, i0[..., None], -1)[..., 0]
    l1 = np.take_along_axis(lw, i[..., None], -1)[..., 0]
    w = np.exp(l0 + t * (l1 - l0))
    return np.where(has, w, np.nan)


def disk_margin_bounds(alpha):
    """Gain [dB] and phase [deg] variations guaranteed by a balanced disk margin ``alpha``.

    Real-axis intercepts of the disk: ``(1 -+ alpha/2) / (1 +- alpha/2)``; the phase
    bound is ``2 atan(alpha / 2)``, 90 deg once the disk reaches infinity (alpha >= 2).
    """
    alpha = np.asarray(alpha, float)
    with np.errstate(divide="ignore", invalid="ignore"):
        dgm = np.where(alpha < 2, 20 * np.log10((2 + alpha) / (2 - alpha)), np.inf)
        dpm = np.where(alpha < 2, np.degrees(2 * np.arctan(alpha / 2)), 90.0)
    return dgm, dpm


# ---------------------------------------------------------------------------
# one loop, complete
# ---------------------------------------------------------------------------
def closed_loop(plant, controller, n_ref=1):
    """Close ``u = K(s) [r; y]`` around ``y = P(s) u``.

    Parameters
    ----------
    plant : StateSpace-like with A, B (n, 1), C (m, n), D (m, 1)
        Plant from the valve command to the measured signals.
    controller : StateSpace-like with inputs ``[r (n_ref), y (m)]`` and one output u.
    n_ref : int
        Number of reference inputs leading the controller inputs.

    Returns
    -------
    tuple of ndarray
        (A, B, C, D) of the closed loop from r to [y; u].
    """
    Ap, Bp, Cp, Dp = (np.atleast_2d(np.asarray(M, float)) for M in (plant.A, plant.B, plant.C, plant.D))
    Ak, Bk, Ck, Dk = (np.asarray(M, float) for M in (controller.A, controller.B, controller.C, controller.D))
    Ak = Ak.reshape(Ak.shape[0] if Ak.size else 0, -1) if Ak.size else np.zeros((0, 0))
    nk = Ak.shape[0]
    Bk = Bk.reshape(nk, -1) if nk else np.zeros((0, Dk.shape[-1]))
    Ck = Ck.reshape(-1, nk) if nk else np.zeros((1, 0))
    Dk = Dk.reshape(1, -1)
    Bkr, Bky = Bk[:, :n_ref], Bk[:, n_ref:]
    Dkr, Dky = Dk[:, :n_ref], Dk[:, n_ref:]
    # u = Ck z + Dkr r + Dky (Cp x + Dp u)  ->  u = E (Ck z + Dkr r + Dky Cp x)
    E = np.linalg.inv(np.eye(1) - Dky @ Dp)
    Ux, Uz, Ur = E @ Dky @ Cp, E @ Ck, E @ Dkr
    n = Ap.shape[0]
    A = np.block([[Ap + Bp @ Ux, Bp @ Uz], [Bky @ (Cp + Dp @ Ux), Ak + Bky @ Dp @ Uz]])
    B = np.vstack([Bp @ Ur, Bkr + Bky @ Dp @ Ur])
    C = np.vstack([np.hstack([Cp + Dp @ Ux, Dp @ Uz]), np.hstack([Ux, Uz])])
    D = np.vstack([Dp @ Ur, Ur])
    return A, B, C, D.reshape(-1, n_ref) if n else D


def loop_response(plant, controller, omega, n_ref=1, dt=None, hold=True) -> np.ndarray:
    """``L(jw) = -K_y(jw) P(jw)`` at the plant input.

    With ``dt`` the controller is discrete (evaluated at ``e^{jw dt}``). ``hold=True``: the
    plant is continuous and the zero-order hold's response is applied (the hybrid loop);
    ``hold=False``: ``plant`` is the ZOH-sampled plant, evaluated at ``e^{jw dt}`` too (the
    sampled loop ``-K_y(z) G_y(z)``, exact at the sampling instants).
    """
    P = ss_response(plant.A, plant.B, plant.C, plant.D, omega, dt=None if hold else dt)[..., :, 0]  # (n_w, m)
    Kd = ss_response(controller.A, np.asarray(controller.B)[:, n_ref:] if np.size(controller.A) else
                     np.zeros((0, np.shape(controller.D)[-1] - n_ref)),
                     controller.C, np.asarray(controller.D)[:, n_ref:], omega, dt=dt)[..., 0, :]
    L = -np.sum(Kd * P, axis=-1)
    if dt and hold:
        L = L * zoh_response(omega, dt)
    return L


def analyze_loop(plant, controller, n_ref=1, controlled=0, dt=None, step=True, omega=None,
                 plant_d=None) -> LoopAnalysis:
    """Margins, sensitivities, bandwidth, poles and step metrics of one loop.

    Parameters
    ----------
    plant : StateSpace
        Continuous plant from u_v to the measured signals (controlled one at row ``controlled``).
    controller : StateSpace
        Controller, inputs ``[r..., y...]``, output u_v; discrete when ``dt`` is given.
    n_ref : int
        Number of reference inputs.
    controlled : int
        Row of the controlled signal among the plant outputs.
    dt : float or None
        Sample time [s] of a discrete controller: margins then include its hold,
        poles and step come from the ZOH-sampled plant.
    step : bool
        Compute step metrics (``control.step_info``).
    omega : ndarray, optional
        Search grid [rad/s]; default :func:`frequency_grid`.
    plant_d : StateSpace, optional
        ZOH-sampled plant (computed when needed and not given).
    """
    import control as ct
    poles_ol = np.concatenate([np.linalg.eigvals(np.atleast_2d(plant.A)),
                               np.linalg.eigvals(controller.A) if np.size(controller.A) else []])
    if dt:
        poles_ol = np.linalg.eigvals(np.atleast_2d(plant.A))
    # the closed-loop poles widen the grid too (|S| and |T| settle beyond them)
    Acl_c = closed_loop(plant, controller, n_ref)[0] if not dt else None
    if Acl_c is not None:
        poles_ol = np.concatenate([poles_ol, np.linalg.eigvals(Acl_c)])
    if omega is None:
        omega = frequency_grid(poles_ol, dt=dt)

    pd = None
    if dt:
        pd = plant_d if plant_d is not None else ct.sample_system(ct.ss(plant.A, plant.B, plant.C, plant.D), dt,
                                                                  method="zoh")

    def Lfun(w):
        # the sampled loop is -K_y(z) G_y(z) with the ZOH-sampled plant, at z = e^{jw dt}
        return loop_response(pd if dt else plant, controller, w, n_ref=n_ref, dt=dt, hold=False)

    L = Lfun(omega)
    b = margins_batch(omega, L)
    mm, cr = mgn.margins_batch(omega, L[None, :], lambda q, w: Lfun(w))
    sel = {k: float(v[0]) for k, v in mm.items()}
    gcs = [(2 * np.pi * c.frequency_hz, c.margin) for c in cr[0] if c.type == "gain"]
    pcs = [(2 * np.pi * c.frequency_hz, c.margin) for c in cr[0] if c.type == "phase"]
    # closed loop r -> y_controlled
    if dt:
        A, B, C, D = closed_loop(pd, controller, n_ref)
        cl = ct.ss(A, B[:, :1], C[controlled:controlled + 1], D[controlled:controlled + 1, :1], dt)
        poles = np.linalg.eigvals(A)
        stable = bool(np.all(np.abs(poles) < 1.0 + MARGINAL))
    else:
        A, B, C, D = closed_loop(plant, controller, n_ref)
        cl = ct.ss(A, B[:, :1], C[controlled:controlled + 1], D[controlled:controlled + 1, :1])
        poles = np.linalg.eigvals(A)
        stable = bool(np.all(poles.real < MARGINAL * np.max(np.abs(poles))))
    T_ry = ss_response(cl.A, cl.B, cl.C, cl.D, omega, dt=dt)[:, 0, 0]
    bw = float(bandwidth_batch(omega, T_ry))
    dgm, dpm = disk_margin_bounds(b["dmargin"])
    st = step_metrics(cl, bw) if (step and stable) else None
    return LoopAnalysis(
        gain_margin_db=sel["gm"], upper_gain_margin_db=sel["gm_up"], lower_gain_margin_db=sel["gm_low"],
        phase_margin_deg=sel["pm"], crossover_hz=sel["wc"] / (2 * np.pi),
        phase_crossover_hz=sel["wpc"] / (2 * np.pi), delay_margin_s=sel["dm"],
        disk_margin=float(b["dmargin"]), disk_gain_margin_db=float(dgm), disk_phase_margin_deg=float(dpm),
        ms=float(b["ms"]), mt=float(b["mt"]), bandwidth_hz=bw / (2 * np.pi), closed_loop_poles=poles,
        stable=stable, step=st,
        gain_crossings=[(w / (2 * np.pi), p) for w, p in gcs],
        phase_crossings=[(w / (2 * np.pi), g) for w, g in pcs], sample_time=dt)


def step_metrics(cl, bandwidth=None) -> StepMetrics:
    """Unit-step metrics of a stable SISO closed loop (``control.step_info``, 2 % settling).

    The horizon is 40 / bandwidth [rad/s] when given (slow drift poles that the
    reference barely excites would otherwise stretch it), else 10 / slowest pole.
    """
    import control as ct
    dc = float(np.real(ct.dcgain(cl)))
    if bandwidth is not None and np.isfinite(bandwidth) and bandwidth > 0:
        tf = 40.0 / bandwidth
    else:
        ev = np.linalg.eigvals(cl.A) if cl.nstates else np.array([-1.0])
        slow = np.min(np.abs(np.log(np.abs(ev) + 1e-300))) / cl.dt if cl.isdtime() else np.min(np.abs(ev))
        tf = 10.0 / max(slow, 1e-9)
    tf = min(max(tf, 1e-3), 1e3)
    if cl.isdtime():
        n = int(min(tf / cl.dt, 20000))
        resp = ct.step_response(cl, T=np.arange(n) * cl.dt)
    else:
        resp = ct.step_response(cl, T=np.linspace(0, tf, 4001))
    info = ct.step_info(resp.outputs.squeeze(), T=resp.time, SettlingTimeThreshold=0.02)
    return StepMetrics(rise_time_s=float(info["RiseTime"]), overshoot_pct=float(info["Overshoot"]),
                       settling_time_s=float(info["SettlingTime"]), steady_state_error=1.0 - dc,
                       peak=float(info["Peak"]))


def sweep_margins(L_sys, omega) -> dict[str, float]:
    """Independent brute-force margins: python-control's frequency response on a dense
    grid, crossings taken at the nearest sample (no interpolation, no refinement).

    Use it with a grid fine enough for the tolerance wanted (e.g. 2e5 points).

    Returns
    -------
    dict
        ``pm`` [deg], ``wc`` [rad/s], ``gm`` [dB] (closest to 0 dB), ``wpc`` [rad/s].
    """
    resp = L_sys.frequency_response(omega)
    mag = np.asarray(resp.magnitude).reshape(-1)
    ph = np.degrees(np.unwrap(np.asarray(resp.phase).reshape(-1)))
    out = {"pm": np.inf, "wc": np.nan, "gm": np.inf, "wpc": np.nan}
    i_gc = np.nonzero((mag[:-1] > 1) != (mag[1:] > 1))[0]
    for i in i_gc:
        j = i if abs(np.log(mag[i])) < abs(np.log(mag[i + 1])) else i + 1
        pm = (ph[j] + 180.0) % 360.0
        pm = pm - 360 if pm > 180 else pm
        if pm < out["pm"]:
            out.update(pm=pm, wc=omega[j])
    q = (ph + 180.0) / 360.0
    for i in np.nonzero(np.floor(q[:-1]) != np.floor(q[1:]))[0]:
        lvl = max(np.floor(q[i]), np.floor(q[i + 1]))
        j = i if abs(q[i] - lvl) < abs(q[i + 1] - lvl) else i + 1
        gm = -20 * np.log10(mag[j])
        if abs(gm) < abs(out["gm"]):
            out.update(gm=gm, wpc=omega[j])
    return out


def step_batch(A, B, C, t) -> np.ndarray:
    """Unit-step responses of a batch of stable SISO loops, modal closed form.

    ``y(t) = C V diag((e^{l t} - 1) / l) V^-1 B`` (D = 0), exact at every ``t``.

    Parameters
    ----------
    A : ndarray (N, n, n), B : ndarray (N, n, k), C : ndarray (N, 1, n) or (1, n)
    t : ndarray (N, n_t) or (n_t,)
        Times [s].

    Returns
    -------
    ndarray (N, n_t, k)
        One response per column of ``B``.
    """
    A = np.asarray(A, float)
    lam, V = np.linalg.eig(A)
    VB = np.linalg.solve(V, np.asarray(B, float).astype(complex))          # (N, n, k)
    C = np.broadcast_to(np.asarray(C, float).reshape(-1, 1, A.shape[-1]), (A.shape[0], 1, A.shape[-1]))
    CV = np.einsum("pi,pij->pj", C[:, 0, :], V)
    t = np.broadcast_to(np.asarray(t, float), (A.shape[0], np.shape(t)[-1]))
    lt = lam[:, None, :] * t[..., None]                                     # (N, n_t, n)
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        phi = np.where(np.abs(lt) < 1e-9, t[..., None] * (1 + lt / 2),
                       np.expm1(lt) / np.where(lam == 0, 1, lam)[:, None, :])
    W = CV[:, :, None] * VB                                                  # (N, n, k)
    return np.real(phi @ W)


def step_figures(t, y, final=1.0, band=0.02) -> dict[str, np.ndarray]:
    """Overshoot [fraction] and 2 % settling time [s] of step responses ``y`` (..., n_t) on ``t``.

    Settling time is the last time ``|y - final| > band |final|`` (inf when the
    response is still outside the band at the end of ``t``).
    """
    y = np.asarray(y, float)
    t = np.broadcast_to(np.asarray(t, float), y.shape)
    over = np.max(y, axis=-1) / final - 1.0
    out = np.abs(y - final) > band * abs(final)
    last = y.shape[-1] - 1 - np.argmax(out[..., ::-1], axis=-1)
    ts = np.where(np.any(out, axis=-1), np.take_along_axis(t, np.minimum(last + 1, y.shape[-1] - 1)[..., None],
                                                            -1)[..., 0], 0.0)
    ts = np.where(out[..., -1], np.inf, ts)
    return {"overshoot": np.maximum(over, 0.0), "settling_time": ts}
