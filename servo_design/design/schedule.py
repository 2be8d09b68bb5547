"""Design over the operating grid: :func:`design_grid`, :func:`design_point` and the grid PID tuner.

:func:`design_grid` designs at every point of a LinearGrid-like object in a
few batched numpy passes (modal frequency responses, the batched PID tuner,
``control.lqr`` per point on scaled states, batched margins and closed-loop
eigenvalues, continuous and sampled). :func:`schedule` turns one method's
local designs into a gain-scheduled :class:`DiscreteController` over
(x_p, p_L), interpolated multilinearly with nearest-value hold outside.
:func:`check_between_points` analyses that scheduled controller on plants of
a refined grid, which shows whether interpolating between the designs is safe.

The parts live in their own modules: :mod:`.griddata` (grid access), :mod:`.gridanalysis`
(batched responses and loop analysis, the check and choice of candidates), :mod:`.gridresult`
(:class:`MethodGrid`, :class:`GridDesign`, :func:`method_grid`), :mod:`.pidparts` (the PID's
pressure feedback), :mod:`.sfgrid` (the state-feedback grid designs) and :mod:`.gainschedule`
(:func:`schedule`, :func:`check_between_points`). Their names are imported here too, so this
module still offers every name it had. The PID tuner, its constants and the pressure-feedback
corner (HP_RATIO, :func:`hp_corner`) stay here: they are read from this module at call time
(setting ``INTEGRAL_CAPS``, ``POSITION_INTEGRAL_CAPS`` or ``HP_RATIO`` here changes the design;
a copy in another module would not follow).
"""
from __future__ import annotations

import numpy as np

from .. import analysis as an
from ..controller import with_computation_delay
from ..procs import map_forked
from . import pid as _pid
from . import statefeedback as _sf
from .griddata import _GridData, _for_loop, _grid_data, _meas_rows, _point, _trims
from .gridanalysis import (STEP_OVERSHOOT_SHARE, _analyze_batch, _check_candidate, _choose, _modal,
                           _modal_response, _omega_grid)
from .gridresult import GridDesign, method_grid
from .pidparts import PF_SPECS, _pad_pid, _pressure_signals, pressure_feedback_mats, pressure_row
from .sfgrid import _sf_grid
from .specs import DesignSpecs

# Names of this module before its split that its own code no longer uses, kept importable from
# here (servo_design.design.given, tests and scripts import them from this module).
from ..controller import DiscreteController, grid_weights  # noqa: F401
from .models import LinearPoint  # noqa: F401
from . import smoothing as _sm  # noqa: F401
from .specs import margin_failures, shown  # noqa: F401
from .griddata import _loop_measured, _output_rows  # noqa: F401
from .gridanalysis import (MAX_RESONANCES, N_BASE, N_RES, _failures, _grid_loop_response,  # noqa: F401
                           _loop_functions, _sequential_pick, _solve_response, _step_batch, _subgrid)
from .gridresult import TUNING_KNOBS, MethodGrid  # noqa: F401
from .sfgrid import (KALMAN_Q, KALMAN_R, LQ_INTEGRAL_SCALES, LQ_R_SCALES, SF_CANDIDATES,  # noqa: F401
                     _cancel_slow_zeros)
from .gainschedule import BetweenReport, _staircase, check_between_points, sampled_margins_on, schedule  # noqa: F401

METHODS = ("pid", "pi", "p", "lqi", "lqr", "state_feedback")


#: Corner of the dynamic pressure feedback high-pass as a fraction of omega_h: low enough
#: to pass the resonance with little phase shift, high enough to leave the static
#: stiffness alone (Merritt, Hydraulic Control Systems, 1967, sec. 9.6).
HP_RATIO = 0.5


#: Integral-corner caps w_c / w_i tried by the grid PI/PID tuner (besides none).
INTEGRAL_CAPS = (3.0, 6.0, 12.0, 25.0, 50.0, 100.0)
#: Weaker caps tried besides, for position loops only (see SETTLING_BAND_SHARE); a force or
#: velocity loop must track ramps and keeps the caps above.
POSITION_INTEGRAL_CAPS = (200.0, 400.0)
#: Share of the 2 % settling band the linear step of a PI/PID position loop may use: its slow
#: integral tail must settle into 1 % of the step within the settling spec. The rest is left
#: for Coulomb and Stribeck friction, which the linear model lacks: break-away delays the rise,
#: so the error-form integral (b = 1, the only schedulable form) charges more than in the linear
#: loop; the piston then stops beyond the target, held there by that charge (u = Kp e + z1 = 0),
#: and creeps back at the integral's pace, w_i = Ki / Kp, seconds for the weak integrals that keep
#: a type-2 loop's linear overshoot within the spec. The creep is outside the 2 % band unless the
#: linear tail leaves it room (the industrial example: 1.5-2.5 % with the tail at 1.6-2.9 %).
SETTLING_BAND_SHARE = 0.5


def hp_corner(omega_h, lam, ratio=None) -> np.ndarray:
    """Default corner [rad/s] of the pressure-feedback high-pass per point (N,): ``ratio`` (default
    HP_RATIO) times omega_h, or times the fastest plant pole ``lam`` (N, n) where omega_h is not defined."""
    ratio = HP_RATIO if ratio is None else ratio
    wh = np.asarray(omega_h, float).reshape(-1)
    return np.where(np.isfinite(wh), ratio * wh, ratio * np.max(np.abs(lam), axis=-1))


def _scaled_plant(h: _GridData, signals):
    """Scaled (As (N, n, n), Bs (N, n, 1)) of a grid, on its own scales, and the rows (m, n) giving
    ``signals`` in SI from its scaled state (a perturbed plant may have another state count: a
    distributed line's segments follow the wave speed)."""
    n1, n2, n, _ = h.A.shape
    T = np.diag(h.scales)
    return ((np.linalg.inv(T) @ h.A @ T).reshape(n1 * n2, n, n), (h.B / h.scales[:, None]).reshape(n1 * n2, n, 1),
            _meas_rows(h, signals) @ T)


def _pid_grid(g: _GridData, specs, kind, discretization, pressure_feedback="auto", setpoint_weight="auto",
              derivative_weight=0.0, neighbours=None, robust=()):
    n1, n2, n, _ = g.A.shape
    N = n1 * n2
    T = np.diag(g.scales)
    As = (np.linalg.inv(T) @ g.A @ T).reshape(N, n, n)
    Bs = (g.B / g.scales[:, None]).reshape(N, n, 1)
    c = _meas_rows(g, (specs.controlled,)) @ T
    # dynamic pressure feedback damps the hydraulic resonance of a position, velocity or
    # load-cell force loop (a loop on p_L controls that pressure itself)
    psig = (_pressure_signals(specs.measured)
            if pressure_feedback is not None and specs.controlled != "p_L" else ())
    k_pl = np.zeros(N)
    lam0, V0, VB0 = _modal(As, Bs)
    pl_sig = ("p_L",) if _pressure_signals(specs.measured) and specs.controlled != "p_L" else ()
    # the perturbed plants farthest from the nominal omega_h first: they reject most candidates, and
    # each plant is checked only on the candidates the ones before it kept
    with np.errstate(invalid="ignore", divide="ignore"):
        far = [float(np.nan_to_num(np.nanmean(np.abs(np.log(h.omega_h / g.omega_h))), nan=0.0)) for h in robust]
    robust = [robust[k] for k in np.argsort(far, kind="stable")[::-1]]
    # independent tunings below (pressure-feedback multiples, candidates) in forked processes on a
    # large enough problem
    workers = design_workers() if N * (1 + len(robust)) >= PARALLEL_MIN_PLANTS else 1
    rob_ss = [_scaled_plant(h, (specs.controlled,) + pl_sig) for h in robust]
    rob_modal = [_modal(A_, B_) for A_, B_, _ in rob_ss]
    # the robustness corners' resonances lie off the nominal grid: tune on the union of the grids
    omega = np.sort(np.concatenate([_omega_grid(lam0)] + [_omega_grid(m_[0], with_base=False, n_res=ROBUST_N_RES)
                                                          for m_ in rob_modal], axis=-1), axis=-1)
    # tuned on the sampled loop (Tustin controller at the warped frequency, zero-order hold)
    # and checked on the continuous one too
    dt = specs.sample_time
    # the hold and the computation delay (whole samples), as the sampled law runs
    hold = an.zoh_response(omega, dt) * np.exp(-1j * omega * dt * specs.computation_delay)
    s_d = 1j * (2.0 / dt) * np.tan(np.minimum(omega, 0.999 * np.pi / dt) * dt / 2)
    P_c = np.einsum("i,pwi->pw", c[0], _modal_response(lam0, V0, VB0, 1j * omega))
    P = P_c * hold
    # the perturbed plants, sampled: (P, pressure path P_pl) per corner, and as the tuner sees them
    rob_P = [np.einsum("i,pwi->pw", r_[2][0], _modal_response(*m_, 1j * omega)) * hold
             for r_, m_ in zip(rob_ss, rob_modal)]
    rob_pl = [None] * len(rob_P)
    rob = [_pid.RobustPlant(P_q, None, m_[0]) for P_q, m_ in zip(rob_P, rob_modal)]
    L_extra = L_c = None
    w_hp = None
    if psig:
        # dynamic pressure feedback u -= k s/(s + w_hp) p_L, corner at HP_RATIO omega_h
        c_pl = _meas_rows(g, ("p_L",)) @ T
        p_s = g.scales[g.states.index("p_A")]
        w_hp = hp_corner(g.omega_h, lam0, ROBUST_HP_RATIO if robust else HP_RATIO)
        k_pl = (_pid.pressure_feedback_batch(As, Bs, c_pl, p_s, omega=omega, specs=PF_SPECS(specs), w_hp=w_hp,
                                             delay=(0.5 + specs.computation_delay) * dt,
                                             robust=[(A_, B_, c_[1:]) for A_, B_, c_ in rob_ss])
                if pressure_feedback == "auto" else np.full(N, float(pressure_feedback)))
        P_pl = np.einsum("i,pwi->pw", c_pl[0], _modal_response(lam0, V0, VB0, 1j * omega))
        rob_pl = [np.einsum("i,pwi->pw", r_[2][1], _modal_response(*m_, 1j * omega)) for r_, m_ in zip(rob_ss, rob_modal)]
    P_c0, P0 = P_c, P
    k_cur = k_pl

    def close_pressure_loop(k):
        """Outer plants with the pressure loop of gains ``k`` closed, and the loops themselves."""
        nonlocal P, P_c, L_c, L_extra, k_cur, rob
        k_cur = k
        L_c = k[:, None] * (1j * omega) / (1j * omega + w_hp[:, None]) * P_pl
        hp_d = k[:, None] * s_d / (s_d + w_hp[:, None]) * hold
        L_extra = hp_d * P_pl
        P_c, P = P_c0 / (1.0 + L_c), P0 / (1.0 + L_extra)
        rob = [_pid.RobustPlant(P_q / (1.0 + hp_d * pl_q), hp_d * pl_q, m_[0])
               for P_q, pl_q, m_ in zip(rob_P, rob_pl, rob_modal)]
    if psig:
        close_pressure_loop(k_pl)
    meas = (specs.controlled,) + psig
    cw = float(derivative_weight)
    nz_kind = {"p": 0, "pi": 1, "pid": 2}[kind]
    import dataclasses
    # aim 1 deg above the target: the analysis grid is denser than the tuner's
    tspecs = dataclasses.replace(specs, phase_margin=min(specs.phase_margin + 1.0, 90.0))

    def loop_mats(r):
        gains = {k: np.asarray(r[k], float) for k in ("Kp", "Ki", "Kd", "Tf")}
        mats = [_pad_pid(_pid.pid_matrices(*(gains[k][q] for k in ("Kp", "Ki", "Kd", "Tf")), kind, b=0.0, c=cw),
                         nz_kind) for q in range(N)]
        A, B, C, D = (np.array([M[k] for M in mats]) for k in range(4))        # (N, ...)
        if psig:
            A, B, C, D = pressure_feedback_mats(A, B, C, D, k_cur, w_hp, pressure_row(psig, g.alpha))
        return gains, (A, B, C, D)

    def tune(beta, target, idx):
        sub = lambda M_: None if M_ is None else np.broadcast_to(M_, P.shape)[idx]  # noqa: E731
        ts = dataclasses.replace(specs, phase_margin=min(target, 90.0))
        return _pid.tune_bisect(omega[idx], P[idx], ts, kind, plant_poles=lam0[idx], L_extra=sub(L_extra),
                                w_filter_max=0.3 * np.pi / specs.sample_time, beta=beta, s_ctrl=sub(s_d),
                                cont=(P_c[idx], sub(L_c)), clamp=specs.loop != "position",
                                robust=[rp.rows(idx) for rp in rob])

    def candidate(beta, full=True):
        everywhere = np.arange(N)
        r = tune(beta, tspecs.phase_margin, everywhere)
        gains, (A, B, C, D) = loop_mats(r)
        # the tuner screens on its grid; the exact (refined) margins decide. Where they fall
        # short of the spec plus DESIGN_MARGIN_DEG, aim higher by the shortfall and retune
        target = np.full(N, tspecs.phase_margin)
        for _ in range(RETUNE_ROUNDS):
            short = _pid_margin_shortfall(g, (A, B, C, D), meas, specs, kind)
            if not np.any(short > 0) or np.all(target[short > 0] >= 90.0):
                break
            idx = np.nonzero(short > 0)[0]
            target[idx] += short[idx]
            for t_ in np.unique(target[idx]):
                at = idx[target[idx] == t_]
                r2 = tune(beta, t_, at)
                for k_, v_ in r2.items():
                    if k_ in r and np.ndim(r[k_]):
                        r[k_] = np.asarray(r[k_]).copy()
                        r[k_][at] = v_
            gains, (A, B, C, D) = loop_mats(r)
        if not full:
            return _pid_margin_shortfall(g, (A, B, C, D), meas, specs, kind)
        Kp = gains["Kp"]
        wc = np.asarray(r["wc"], float)
        if setpoint_weight == "auto":
            # setpoint weight of the proportional path from the closed-loop steps (linear in b)
            horizon = np.maximum(12.0 / np.maximum(wc, 1e-6), 3.0 * (specs.settling_time or 0.0))
            t = np.linspace(0.0, 1.0, 600)[None, :] * horizon[:, None]
            Cm = _meas_rows(g, meas) @ T
            Dy = D[:, :, 1:]
            nk = A.shape[-1]
            top = np.concatenate([As + Bs @ Dy @ Cm[None], Bs @ C], axis=-1)
            bot = np.concatenate([B[:, :, 1:] @ Cm[None], A], axis=-1)
            Acl = np.concatenate([top, bot], axis=-2) if nk else top
            Bref = np.zeros((N, n + nk, 2))
            Bref[:, :n, 0] = (Bs[..., 0] * D[:, 0, :1])
            Bref[:, n:, 0] = B[:, :, 0]
            Bref[:, :n, 1] = Bs[..., 0] * Kp[:, None]
            Ccl = np.concatenate([c, np.zeros((1, nk))], axis=-1)
            with np.errstate(all="ignore"):
                y = an.step_batch(Acl, Bref, Ccl, t)
            bw, _ = _pid.setpoint_weight(t, y[..., 0], y[..., 1], STEP_OVERSHOOT_SHARE * specs.overshoot)
            bw = np.where(np.isfinite(bw), bw, 1.0)
        else:
            bw = np.full(N, float(setpoint_weight))
        D = D.copy()
        D[:, 0, 0] += bw * Kp
        shp = lambda M_: M_.reshape((n1, n2) + M_.shape[1:])  # noqa: E731
        M4 = tuple(shp(M_) for M_ in (A, B, C, D))
        fast = np.maximum(12.0 / np.maximum(wc, 1e-6), 3.0 * (specs.settling_time or 0.0))
        # long enough for the integral corner (5 time constants w_c / beta ... of 1 / w_i)
        wi = np.where(gains["Ki"] > 0, gains["Ki"] / np.maximum(np.abs(gains["Kp"]), 1e-300), np.inf)
        slow = np.where(np.isfinite(wi), 5.0 / np.maximum(wi, 1e-9), 0.0)
        return {"r": r, "gains": gains, "mats": M4, "mats_d": _pid.discretize(*M4, dt, "tustin"), "b": bw,
                "fast": fast, "horizon": np.minimum(np.maximum(fast, slow), 1e3),
                "ts_limit": 10.0 / np.maximum(wc, 1e-6)}

    # integral corner caps tried in this order: none (the target phase margin exactly), then
    # wc/3 ... wc/50; per point the first meeting margins, bandwidth and the step specs
    # (the strongest integral action that does), checked exactly, continuous and sampled
    if psig and pressure_feedback == "auto" and robust:
        # robust design: the gain of the most damping on the worst plant is a floor, not the best
        # choice for the whole loop; per point the multiple whose robust crossover is highest wins
        best_k, best_wc = k_pl.copy(), np.full(N, -np.inf)

        def robust_crossover(f_):
            close_pressure_loop(k_pl * f_)
            r_ = tune(None, tspecs.phase_margin, np.arange(N))
            return np.where(r_["feasible"], np.asarray(r_["wc"], float), -np.inf)
        # each worker closes its own loop
        for f_, wc_ in zip(ROBUST_PF_FACTORS, map_forked(robust_crossover, ROBUST_PF_FACTORS, workers)):
            better = wc_ > best_wc
            best_k, best_wc = np.where(better, k_pl * f_, best_k), np.where(better, wc_, best_wc)
        k_pl = best_k
        close_pressure_loop(k_pl)
    elif psig and pressure_feedback == "auto":
        # the pressure-feedback gain is admitted on the tuner's grid, which can step over a
        # narrow line resonance where it lifts |L| above 1; where the exact margins of the tuned
        # loop fall short, back the gain off (per point the least shortfall wins)
        best_k, best = k_pl.copy(), candidate(None, full=False)
        for r_ in range(1, PF_BACKOFF_ROUNDS + 1):
            if not np.any(best > 0):
                break
            k_try = np.where(best > 0, k_pl * PF_BACKOFF ** r_, best_k)
            close_pressure_loop(k_try)
            short = candidate(None, full=False)
            better = short < best
            best_k, best = np.where(better, k_try, best_k), np.where(better, short, best)
        k_pl = best_k
        close_pressure_loop(k_pl)
    position_i = kind != "p" and specs.loop == "position"
    betas = (None,) + (INTEGRAL_CAPS if kind != "p" else ()) + (POSITION_INTEGRAL_CAPS if position_i else ())
    band = 0.02 * (SETTLING_BAND_SHARE if position_i else 1.0)
    cands = {}

    def check(cd, idx):
        return _check_candidate(g, cd["mats"], cd["mats_d"], meas, specs, idx, cd["horizon"][idx],
                                fast=cd["fast"][idx], settling_limit=cd["ts_limit"][idx], settling_band=band,
                                robust=robust)
    everywhere = np.arange(N)
    checked = {}

    def tune_and_check(k):
        cd = candidate(betas[k])
        return cd, check(cd, everywhere)
    # every candidate is checked at every point (:func:`_choose`): independent work (spread over the
    # workers; the same computations, so the same numbers)
    for k, (cd, m_) in enumerate(map_forked(tune_and_check, range(len(betas)), workers)):
        cands[k], checked[k] = cd, m_

    def evaluate(k, idx):
        if k not in cands:
            cands[k] = candidate(betas[k])
        if k in checked and np.array_equal(idx, everywhere):
            return checked[k]
        return check(cands[k], idx)
    def gains_of(k):
        if k not in cands:
            cands[k] = candidate(betas[k])
        return {g_: np.asarray(cands[k]["gains"][g_], float).reshape(N) for g_ in ("Kp", "Ki", "Kd", "Tf")}
    pick = _choose(len(betas), evaluate, (n1, n2), gains_of, neighbours)
    for k in set(pick.tolist()):
        if k not in cands:
            cands[k] = candidate(betas[k])
    ks = sorted(cands)
    pos = np.searchsorted(ks, pick)

    def sel(arrs):
        st = np.stack([np.asarray(a_).reshape((N,) + np.shape(a_)[2:]) if np.shape(a_)[:2] == (n1, n2)
                       else np.asarray(a_) for a_ in arrs])
        return np.take_along_axis(st, pos.reshape((1, N) + (1,) * (st.ndim - 2)), 0)[0]
    gains = {k: sel([cands[q]["gains"][k] for q in ks]).reshape(n1, n2) for k in ("Kp", "Ki", "Kd", "Tf")}
    A, B, C, D = (sel([cands[q]["mats"][m_] for q in ks]).reshape((n1, n2) + cands[ks[0]]["mats"][m_].shape[2:])
                  for m_ in range(4))
    bw = sel([cands[q]["b"] for q in ks])
    wc = sel([np.asarray(cands[q]["r"]["wc"], float) for q in ks])
    gains["b"] = bw.reshape(n1, n2)
    gains["c"] = np.full((n1, n2), cw)
    caps = np.array([np.inf if bt is None else bt for bt in betas])
    gains["integral_cap"] = caps[pick].reshape(n1, n2)
    if psig:
        gains["K_pL"] = k_pl.reshape(n1, n2)
        gains["w_hp"] = w_hp.reshape(n1, n2)
    return meas, gains, (A, B, C, D), g.u0.copy(), {"design_crossover": wc.reshape(n1, n2)}


#: Design margin [deg] the PID tuner keeps above the phase-margin spec on the exact
#: (refined) margins; the verdict itself is strict (no tolerance).
DESIGN_MARGIN_DEG = 0.5
#: Rounds of retuning where the exact margins fall short of the spec plus that margin.
RETUNE_ROUNDS = 3
#: Robust design (a robustness box): high-pass corner of the pressure feedback as a fraction of
#: omega_h, and the multiples of the most-damping admitted gain tried per point (the one giving the
#: highest robust crossover is kept). Measured on the industrial example (robust crossover search,
#: every corner passing): corner 0.5 omega_h with the floor gain gave 1.0-1.3 Hz closed-loop
#: bandwidth, 0.25 omega_h with 2.25 times the gain 1.6-3.4 Hz, 0.125 omega_h 1.5-1.9 Hz.
ROBUST_HP_RATIO = 0.25
#: Points per lightly damped mode of each corner plant added to the tuner's frequency grid (the
#: nominal plant keeps N_RES): 16 keeps every bundled example's design robust at 0.7 times the time
#: of 24 (industrial example); 12 let one point of symmetric-high-response through that the exact
#: corner check then failed (no candidate there was robust).
ROBUST_N_RES = 16
ROBUST_PF_FACTORS = (1.0, 1.5, 2.25, 3.4)
#: Plants (grid points times the nominal and the robustness corners) from which the PID candidates
#: are tuned and checked in forked processes (:func:`design_workers`); below it the forks cost more
#: than they save.
PARALLEL_MIN_PLANTS = 32


def design_workers() -> int:
    """Processes for the design's candidates: ``$SERVO_DESIGN_DESIGN_WORKERS``, else min(2, cores)."""
    import os
    env = os.environ.get("SERVO_DESIGN_DESIGN_WORKERS")
    return max(1, int(env)) if env else min(2, os.cpu_count() or 1)


#: Pressure-feedback back-off where the tuned loop's exact margins stay short: factor per
#: round and number of rounds.
PF_BACKOFF, PF_BACKOFF_ROUNDS = 0.75, 3
#: Shortfall [deg] counted for an unstable tuned loop (retuned that much higher).
UNSTABLE_SHORTFALL_DEG = 10.0


def _pid_margin_shortfall(g: _GridData, mats, meas, specs, kind) -> np.ndarray:
    """Per point, how far [deg] the exact |PM| (continuous and Tustin-sampled) falls short of
    ``specs.phase_margin + DESIGN_MARGIN_DEG`` (0 where met); 2 deg more where |GM_dB| or Ms
    fails (a lower crossover helps both); UNSTABLE_SHORTFALL_DEG for an unstable closed loop."""
    n1, n2 = g.A.shape[:2]
    shp = lambda M_: M_.reshape((n1, n2) + M_.shape[1:])  # noqa: E731
    A, B, C, D = (shp(M_) for M_ in mats)
    need = np.zeros((n1, n2))
    for mm in (_analyze_batch(g, A, B, C, D, meas, 0),
               _analyze_batch(g, *with_computation_delay(*_pid.discretize(A, B, C, D, specs.sample_time, "tustin"),
                                                         specs.computation_delay), meas, 0, dt=specs.sample_time)):
        pm_short = specs.phase_margin + DESIGN_MARGIN_DEG - np.abs(mm["pm"])
        other = (np.abs(mm["gm"]) < specs.gain_margin) | (mm["ms"] > specs.sensitivity_peak)
        need = np.maximum(need, np.where(mm["stable"], np.maximum(pm_short, 0.0) + 2.0 * other,
                                         UNSTABLE_SHORTFALL_DEG))
    return need.reshape(-1)


def design_grid(grid, specs: DesignSpecs = DesignSpecs(), methods=("pid", "lqi", "state_feedback"),
                discretization=None, Q=None, R=None, pressure_feedback="auto", setpoint_weight=1.0,
                derivative_weight=1.0, reference_weight="auto", neighbours=None, robust=None) -> GridDesign:
    """Design every method at every grid point, analyse each loop (continuous and sampled).

    Parameters
    ----------
    grid : LinearGrid-like
        ``A`` (n1, n2, n, n), ``B`` (n1, n2, n, >=1), ``scaling``, operating points.
    specs : DesignSpecs
    methods : sequence of str
        From :data:`METHODS`.
    discretization : str, optional
        "tustin" or "zoh"; default Tustin for PID, ZOH for state feedback.
    pressure_feedback : "auto", float or None
        P/PI/PID of a position loop: static load-pressure feedback ``u -= K_pL p_L`` when
        ``specs.measured`` has p_L or p_A and p_B (``"auto"``: the gain that best damps
        the hydraulic mode, :func:`pid.pressure_feedback_batch`; None: none).
    setpoint_weight : "auto" or float
        Weight b of the reference in the proportional path (``"auto"``: per point the
        fastest-settling b in [0, 1] whose step overshoot is within half the spec).
        Default 1 (error feedback): a scheduled controller carries its trim offsets
        through the input "one", interpolated over the *measured* x_p; a term on the
        position relative to its trim, ``(1 - b) Kp (x_p - x_p0(x_p))``, then vanishes
        between grid points or (held per point) jumps, so only ``r - x_p`` is
        schedulable. Overshoot is kept down by the integral-corner caps instead.
    derivative_weight : float
        Weight c of the reference in the derivative path (default 1, same reason; 0 puts
        the derivative on the measurement for an unscheduled controller).
    neighbours : dict of str to list of dict, optional
        Per method, the chosen gains of the neighbours of a *one-point* grid in a larger grid
        (:meth:`MethodGrid.neighbour_gains`): the point's candidate is then chosen as the
        larger grid chooses it, so one point's design is reproduced alone
        (:func:`design_point`). Without it every grid is smoothed on its own
        (:mod:`servo_design.design.smoothing`).
    reference_weight : "auto", float or None
        LQI and pole placement: weight b in [0, 1] of the feed-forward ``K_xp r`` of the
        I-PD structure (0: the reference enters through the integrator only, so r -> x_p
        has the closed-loop poles and no zeros); None: the error form ``x_p - r`` (the
        reference also acts through K_xp: closed-loop zeros, overshoot). The loop and its
        margins are the same. ``"auto"``: I-PD (b = 0) for pole placement on a grid with a single
        position (its Bessel poles then give the Bessel step; the slow pressure-level pole is
        put on the nearby plant zero, :func:`_cancel_slow_zeros`), the error form for pole
        placement over several positions (bumpless scheduling, see below) and for LQI (whose slow integral pole
        the error form's zero cancels: I-PD makes its step far slower than the bandwidth). The I-PD position feedback is relative to the trim
        x_p0, which a schedule holds from the nearest grid point (:func:`schedule`): the
        command steps by ``(1 - b) K_xp dx_p0`` where x_p crosses a midpoint between grid
        positions.

    robust : sequence of LinearGrid-like, optional
        The plants of the robustness box's corners linearized at the same operating points
        (:mod:`servo_design.analysis.robust`). P/PI/PID: every crossover the tuner admits, and the
        pressure-feedback gain, must keep the margin specs on each of them as well (sampled
        loops), so the design is robust by construction instead of only checked afterwards.
        State feedback and LQI ignore it.

    Returns
    -------
    GridDesign
        Spec failures of a point are in ``design[method].failed`` and :meth:`GridDesign.report`,
        never raised.
    """
    g = grid if isinstance(grid, _GridData) else _for_loop(_grid_data(grid), specs)
    rob = tuple(h if isinstance(h, _GridData) else _for_loop(_grid_data(h), specs) for h in (robust or ()))
    for h in rob:
        if h.A.shape[:2] != g.A.shape[:2]:
            raise ValueError(f"robust grid of shape {h.A.shape[:2]}: expected the design grid's {g.A.shape[:2]}")
    out = {}
    for method in methods:
        if method not in METHODS:
            raise ValueError(f"method = {method!r}: expected one of {', '.join(METHODS)}")
        disc = discretization or ("tustin" if method in ("pid", "pi", "p") else "zoh")
        if method in ("pid", "pi", "p"):
            meas, gains, (A, B, C, D), u0, info = _pid_grid(g, specs, method, disc, pressure_feedback,
                                                            setpoint_weight, derivative_weight,
                                                            _neighbours_of(neighbours, method), rob)
        else:
            rw = _reference_weight(g, specs, method, reference_weight)
            meas, gains, (A, B, C, D), u0, info = _sf_grid(g, specs, method, disc, Q, R, rw,
                                                           _neighbours_of(neighbours, method))
        discrete = info.pop("discrete", None)
        out[method] = method_grid(g, specs, method, meas, gains, (A, B, C, D), u0,
                                  dict(info, discretization=disc if method in ("pid", "pi", "p")
                                       else "designed in discrete time"), disc, discrete)
    return GridDesign(specs=specs, coords=tuple(np.asarray(c, float) for c in g.coords),
                      axis_names=g.axis_names, methods=out, grid=grid)


def _reference_weight(g: _GridData, specs, method, rw):
    """The I-PD weight b of LQI / pole placement on grid ``g`` ("auto" resolved), or None (error form)."""
    if isinstance(rw, str):
        if rw != "auto":
            raise ValueError(f"reference_weight = {rw!r}: expected 'auto', a float in [0, 1] or None")
        # I-PD only where a schedule cannot step: with several grid positions the held
        # trim x_p0 changes at the midpoints and K_xp (x_p - x_p0) would jump there;
        # likewise any controlled signal whose trim varies over the grid (p_L of a
        # pressure loop); a velocity loop at rest has v_p0 = 0 at every point
        y0 = _trims(g, (specs.controlled,))[..., 0]
        s_c = _sf._signal_scale(_point(g, 0, 0), specs.controlled)
        constant_trim = bool(np.ptp(y0) <= 1e-9 * s_c)
        single_position = np.asarray(g.coords[0]).size == 1
        ipd = single_position if specs.loop == "position" else constant_trim
        return 0.0 if (method == "state_feedback" and ipd) else None
    if rw is not None and rw != 0 and specs.controlled not in g.states:
        raise ValueError(f"reference_weight = {rw!r}: the feed-forward b K r of the I-PD form needs the "
                         f"controlled signal as a state; {specs.controlled!r} of the {specs.loop} loop is "
                         "not one: expected 0, None or 'auto'")
    return rw


def _neighbours_of(neighbours, method):
    if neighbours is None:
        return None
    if not isinstance(neighbours, dict):
        raise ValueError(f"neighbours = {type(neighbours).__name__}: expected a dict of method -> list of "
                         "gain dicts")
    nb = neighbours.get(method)
    return None if nb is None else list(nb)


def design_point(grid, i: int, j: int, specs: DesignSpecs = DesignSpecs(), method: str = "pid",
                 neighbours=(), **kwargs) -> MethodGrid:
    """The design of one grid point alone, as :func:`design_grid` makes it on the whole grid.

    Parameters
    ----------
    grid : LinearGrid-like
        The grid the point belongs to: the point's plant is ``(i, j)``; the grid decides only
        what :func:`design_grid` decides from the whole grid (the "auto" reference form).
    neighbours : sequence of dict
        The chosen gains of the point's neighbours (:meth:`MethodGrid.neighbour_gains` of the
        grid design); empty: a point without neighbours.
    **kwargs
        As for :func:`design_grid` (``reference_weight``, ``pressure_feedback``, ...).

    Returns
    -------
    MethodGrid
        A one-point (1, 1) grid design of ``method``.
    """
    import dataclasses
    g = _for_loop(_grid_data(grid), specs)
    n1, n2 = g.A.shape[:2]
    if not (0 <= i < n1 and 0 <= j < n2):
        raise ValueError(f"grid index ({i}, {j}): expected within shape {(n1, n2)}")
    if method not in ("pid", "pi", "p"):
        kwargs["reference_weight"] = _reference_weight(g, specs, method, kwargs.get("reference_weight", "auto"))
    one = lambda M_: np.asarray(M_)[i:i + 1, j:j + 1]  # noqa: E731

    def point_of(h):
        return dataclasses.replace(h, A=one(h.A), B=one(h.B), x0=one(h.x0), u0=one(h.u0), omega_h=one(h.omega_h),
                                   coords=(np.asarray(h.coords[0])[i:i + 1], np.asarray(h.coords[1])[j:j + 1]),
                                   row_trims={k: (one(v) if np.ndim(v) == 2 else v) for k, v in h.row_trims.items()})
    if kwargs.get("robust"):
        kwargs["robust"] = [point_of(_for_loop(_grid_data(h), specs)) for h in kwargs["robust"]]
    return design_grid(point_of(g), specs, [method], neighbours={method: list(neighbours)}, **kwargs)[method]
