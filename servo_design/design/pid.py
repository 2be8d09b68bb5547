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

import numpy as np

from .. import analysis as an
from ..controller import DiscreteController
from ..linearization import hydraulic_mode
from .models import LinearPoint, as_point
from .specs import Design, DesignSpecs, check_specs
from .pidtune import (BETA_I, KINDS, MAX_INTEGRAL_LAG, N_FILTER, ROBUST_CANDIDATES, ROBUST_PM_EXTRA, ROBUST_SPAN,
                      ROBUST_STRIDE, RobustPlant, _evaluate, _feasible, _grid_index,
                      _highest_feasible, _highest_robust, _lead_ratio, _robust_band, _stable_candidates,
                      _violation, parallel_gains, pid_response, shape_response, structure_at, tune_batch,
                      tune_bisect)  # noqa: F401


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
