"""Nonlinear closed-loop simulation of the valve-cylinder plant with a sampled controller.

``simulate(plant, controller, scenario)`` runs the full nonlinear plant
(:class:`~servo_design.plant.HydraulicServoPlant`) under a
:class:`~servo_design.controller.DiscreteController` (fixed or gain-scheduled,
anti-windup, valve-command saturation, zero-order hold) with a sensor model,
for one of the named scenarios, and returns a :class:`SimulationResult` with
metrics and a linear comparison. Plotting: :func:`plot_simulation` (reads the
result only).

Methods: ``"rosenbrock"`` (default) is a compiled adaptive Rosenbrock 2(3)
(the ``ode23s`` scheme) with the analytic Jacobian, in numba; ``"bdf"``,
``"lsoda"`` and ``"radau"`` run SciPy's ``solve_ivp`` with the same Jacobian
over each sample interval (slow; reference solutions).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from ..controller import SIGNALS, DiscreteController
from ..plant import W_V as _W_V
from ..plant import HydraulicServoPlant
from . import kernel as _k
from .result import P_ATM, SimulationResult, compare_linear, compute_metrics, plot_simulation, step_metrics
from .scenarios import (SCENARIOS, EndStopScenario, LoadStepScenario, RampScenario, Scenario,
                            SineScenario, StepScenario, TrajectoryScenario, make_scenario)

__all__ = ["simulate", "rest_state", "linear_prediction", "Sensor", "SimulationResult", "compare_linear",
           "compute_metrics",
           "plot_simulation", "step_metrics", "make_scenario", "Scenario", "StepScenario",
           "EndStopScenario", "RampScenario", "SineScenario", "TrajectoryScenario", "LoadStepScenario",
           "SCENARIOS", "METHODS", "default_atol"]

METHODS = ("rosenbrock", "bdf", "lsoda", "radau")
_MEASURABLE = SIGNALS[2:]


@dataclass(frozen=True)
class Sensor:
    """Sensor model per measured signal: ``quantize(gain * signal + noise)``.

    Parameters
    ----------
    gain : dict
        Signal name -> gain [-] (default 1).
    noise_std : dict
        Signal name -> standard deviation of white noise, one draw per sample [SI unit of the signal].
    quantization : dict
        Signal name -> quantization step [SI unit of the signal] (0: none).
    """

    gain: dict = field(default_factory=dict)
    noise_std: dict = field(default_factory=dict)
    quantization: dict = field(default_factory=dict)

    def __post_init__(self):
        for what in ("gain", "noise_std", "quantization"):
            for name, v in getattr(self, what).items():
                if name not in _MEASURABLE:
                    raise ValueError(f"Sensor.{what}: unknown signal {name!r}: expected one of "
                                     f"{', '.join(_MEASURABLE)}")
                if not np.isfinite(v) or (what != "gain" and v < 0):
                    raise ValueError(f"Sensor.{what}[{name!r}] = {v!r}: expected a finite number"
                                     + ("" if what == "gain" else " >= 0"))

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(gain, noise_std, quantization) over the controller signals, in :data:`SIGNALS` order."""
        g, s, q = np.ones(len(SIGNALS)), np.zeros(len(SIGNALS)), np.zeros(len(SIGNALS))
        for arr, d in ((g, self.gain), (s, self.noise_std), (q, self.quantization)):
            for name, v in d.items():
                arr[SIGNALS.index(name)] = v
        return g, s, q


def default_atol(plant: HydraulicServoPlant, rtol: float) -> np.ndarray:
    """Absolute tolerances per state: ``rtol`` times small reference magnitudes.

    (1 mm, 1 cm/s, 1 bar, 1 bar, 1 % spool, 1 %/s x omega_v): the relative part
    ``rtol |x|`` dominates for pressures; the absolute part keeps position and
    spool accurate near zero.
    """
    core = np.array([1e-3, 1e-2, 1e5, 1e5, 1e-2, 1e-2 * plant.theta[_W_V]])
    if plant.is_motor:
        core[:2] = 1e-2, 1e-1          # 0.01 rad, 0.1 rad/s
    if plant.n_states == 6:
        return rtol * core
    # extension states: 1 bar for pressures, 1e-3 of the reference flow for line flows
    sc = np.asarray(plant.state_scales, float)[6:]
    ext = [1e-3 * s if name.startswith("q_") else 1e5 for name, s in zip(plant.state_names[6:], sc)]
    return rtol * np.concatenate([core, ext])


def rest_state(plant: HydraulicServoPlant, x_p: float, force: float = 0.0, iterations: int = 30):
    """Trimmed rest state at position ``x_p`` [m] under the total external force ``force`` [N].

    The trim of :func:`servo_design.operating.trim` (rest rule, Newton on the
    plant). Where no equilibrium is found, the symmetric-valve guess
    ``p_B = (p_s + p_T - p_L) / (1 + alpha)``, ``p_A = p_L + alpha p_B`` with
    ``p_L = F / A_A`` is returned, flagged not converged.

    Returns
    -------
    x0 : ndarray (6,)
    u_v : float
        Valve command holding the spool at the trimmed ``x_v`` [-].
    converged : bool
    """
    from ..operating import rest_pressures, trim
    try:
        op = trim(plant, float(x_p), F_ext=float(force), max_iter=iterations)
    except (ValueError, ArithmeticError, np.linalg.LinAlgError):
        p_a, p_b = rest_pressures(plant, force / plant.areas[0])
        x = np.zeros(plant.n_states)
        x[:4] = x_p, 0.0, float(p_a), float(p_b)
        return x, 0.0, False
    x = np.asarray(op.x, float).reshape(plant.n_states).copy()
    return x, float(np.asarray(op.u, float).reshape(2)[0]), bool(np.all(op.converged))


_NO_AXES, _NO_OFF, _NO_IDX = np.zeros(0), np.zeros(1, np.int64), np.zeros(0, np.int64)
_NO_COLS = np.zeros((0, 0), np.int64)
_GROUPS: dict = {}


def _jacobian_groups(plant: HydraulicServoPlant, x0, force: float):
    """Column groups of an extended plant's Jacobian (kernel.jacobian_groups), kept per plant."""
    key = plant.theta.tobytes()
    if key not in _GROUPS:
        if len(_GROUPS) > 64:
            _GROUPS.clear()
        _GROUPS[key] = _k.jacobian_groups(x0, 0.0, force, plant.theta)
    return _GROUPS[key]


def _pack_controller(controller: DiscreteController):
    """Controller tables as the kernel expects them (see :func:`kernel.controller_step`)."""
    nz = controller.n_states
    nw = len(controller.inputs)
    grid = tuple(controller.Ad.shape[:-2])
    d = len(controller.schedule)
    if len(grid) != d:
        raise ValueError(f"{controller.name}: Ad has grid shape {grid} but {d} scheduling variables")
    for name, M, tail in (("Ad", controller.Ad, (nz, nz)), ("Bd", controller.Bd, (nz, nw)),
                          ("Cd", controller.Cd, (1, nz)), ("Dd", controller.Dd, (1, nw))):
        if np.shape(M) != grid + tail:
            raise ValueError(f"{controller.name}: {name} has shape {np.shape(M)}: expected {grid + tail}")
    for j, ax in enumerate(controller.schedule_grid):
        ax = np.asarray(ax, float)
        if ax.ndim != 1 or ax.size != grid[j] or np.any(np.diff(ax) <= 0):
            raise ValueError(f"{controller.name}: schedule_grid[{j}] must be increasing with {grid[j]} points")
    S = np.zeros(grid + (nz + 1, nz + nw))
    S[..., :nz, :nz] = controller.Ad
    S[..., :nz, nz:] = controller.Bd
    S[..., nz, :nz] = np.asarray(controller.Cd)[..., 0, :]
    S[..., nz, nz:] = np.asarray(controller.Dd)[..., 0, :]
    S = S.reshape((-1, nz + 1, nz + nw))          # (a fresh C-contiguous float array: a view of it)
    if d:
        axes = np.concatenate([np.asarray(a, float) for a in controller.schedule_grid])
        axis_off = np.concatenate([[0], np.cumsum(grid)]).astype(np.int64)
        strides = np.array([int(np.prod(grid[j + 1:])) for j in range(d)], dtype=np.int64)
        sched_idx = np.array([SIGNALS.index(s) for s in controller.schedule], dtype=np.int64)
    else:
        axes, axis_off, strides, sched_idx = _NO_AXES, _NO_OFF, _NO_IDX, _NO_IDX
    in_idx = np.array([SIGNALS.index(s) for s in controller.inputs], dtype=np.int64)
    aw = np.zeros(nz) if controller.Aw is None else np.asarray(controller.Aw, float).reshape(nz)
    return S, axes, axis_off, strides, sched_idx, in_idx, aw


_PACKS: dict = {}


def _table_key(controller: DiscreteController) -> tuple:
    """Everything :func:`_pack_controller` reads, as a hashable value (array contents as bytes)."""
    arrays = (controller.Ad, controller.Bd, controller.Cd, controller.Dd, *controller.schedule_grid)
    key = [controller.inputs, controller.schedule, controller.name]
    for a in arrays:
        a = np.asarray(a)
        key += (a.dtype.str, a.shape, a.tobytes())
    key.append(None if controller.Aw is None else np.asarray(controller.Aw, float).tobytes())
    return tuple(key)


def _controller_pack(controller: DiscreteController):
    """:func:`_pack_controller` of ``controller``, kept per table contents.

    A design's controller is simulated over many scenarios and points (and a caller may build
    the same controller anew for each run); packing its tables costs about as much as the rest
    of the Python around a short run, while the key costs a few byte copies. Keyed on the
    contents, not on the object, so a controller whose arrays were changed in place is packed
    again. The packed arrays are only read by the kernels.
    """
    key = _table_key(controller)
    pack = _PACKS.get(key)
    if pack is None:
        pack = _pack_controller(controller)
        if len(_PACKS) >= 64:
            _PACKS.clear()
        _PACKS[key] = pack
    return pack


_IDEAL_SENSOR = Sensor().arrays()
_NO_NOISE = np.zeros((1, len(SIGNALS)))       # one row for every sample (the kernel only reads it)


def simulate(plant: HydraulicServoPlant, controller: DiscreteController, scenario: Scenario, *,
             x0=None, sensor: Sensor | None = None, method: str = "rosenbrock", rtol: float = 1e-3,
             atol=None, max_steps: int = 2_000_000, seed: int = 0, jac_max_age: int = 3) -> SimulationResult:
    """Simulate the nonlinear plant in closed loop with a sampled controller.

    Parameters
    ----------
    plant : HydraulicServoPlant
    controller : DiscreteController
        Run at its ``sample_time`` with ZOH output and ``|u| <= u_limit``.
    scenario : Scenario
        Reference and external force (added to ``plant.load.force``); see :func:`make_scenario`.
    x0 : array_like (6,), optional
        Initial state; default :func:`rest_state` at the scenario's start position.
    sensor : Sensor, optional
        Sensor model; default ideal.
    method : {"rosenbrock", "bdf", "lsoda", "radau"}
    rtol : float
        Relative tolerance [-].
    atol : float or array_like (6,), optional
        Absolute tolerances per state [SI]; default :func:`default_atol`.
    max_steps : int
        Limit on attempted integrator steps (the run stops, flagged, beyond it).
    seed : int
        Seed of the sensor noise (numpy ``default_rng``).
    jac_max_age : int
        ``"rosenbrock"`` only: accepted steps between Jacobian evaluations (1: every
        step, the ode23s scheme; larger: the same formula as a W-method, second order
        for any matrix; the Jacobian is refreshed after any rejected step and any
        change of the external force). Default 3: faster than 1 (the benchmark
        benchmarks/simulate_closed_loop.py prints both), and against tight references
        as accurate.

    Returns
    -------
    SimulationResult
        Sampled at the controller instants ``0, T_s, ..., duration`` (the duration
        is rounded up to whole samples; a force step acts from the first sample at
        or after its time, as the ZOH holds force and command over each interval). A failed
        run is truncated at the last good sample and flagged (``solver_failed``).
    """
    if method not in METHODS:
        raise ValueError(f"method = {method!r}: expected one of {', '.join(METHODS)}")
    if not (rtol > 0 and np.isfinite(rtol)):
        raise ValueError(f"rtol = {rtol!r}: expected a finite number > 0")
    if int(max_steps) < 1:
        raise ValueError(f"max_steps = {max_steps!r}: expected >= 1")
    th = plant.theta
    stroke = plant.stroke
    n_x = plant.n_states
    ts = controller.sample_time
    n_int = int(np.ceil(scenario.duration / ts - 1e-9))
    t = np.arange(n_int + 1) * ts
    r, rdot = scenario.reference(t, stroke)
    fext = plant.load.force + scenario.force(t)
    warnings = []
    if x0 is None:
        x_start = scenario.start_position(stroke)
        if not (0.0 <= x_start <= stroke):
            raise ValueError(f"scenario start = {x_start:g} m: expected within the stroke [0, {stroke:g}] m")
        x0, _, conv = rest_state(plant, x_start, float(fext[0]))
        if not conv:
            warnings.append("rest-state trim did not converge; starting from the symmetric-valve guess")
    x0 = np.array(x0, float).ravel()
    if x0.size != n_x or not all(map(math.isfinite, x0.tolist())):
        raise ValueError(f"x0 = {x0!r}: expected {n_x} finite values")
    if atol is None:
        atol = default_atol(plant, rtol)          # (a fresh array, positive for rtol > 0)
    else:
        atol = np.broadcast_to(np.asarray(atol, float), (n_x,)).copy()
        if not (atol > 0).all():
            raise ValueError(f"atol = {atol!r}: expected > 0 for every state")
    noise = _NO_NOISE
    if sensor is None:
        gain, std, quant = _IDEAL_SENSOR
    else:
        gain, std, quant = sensor.arrays()
        if (std > 0).any():     # noise pre-drawn per sample: reproducible whatever the integrator does
            noise = np.random.default_rng(seed).standard_normal((t.size, len(SIGNALS))) * std
    pack = _controller_pack(controller)
    z0 = (np.zeros(controller.n_states) if controller.z0 is None
          else np.asarray(controller.z0, float).reshape(controller.n_states).copy())
    X = np.empty((t.size, n_x))              # (the kernel writes every row it reports)
    U_cmd, U_sat = np.empty(t.size), np.empty(t.size)
    stats = np.zeros(3, dtype=np.int64)
    ext = np.zeros(4)
    t_wall = time.perf_counter()
    args = (th, x0, t, r, rdot, fext, z0, *pack[:6], float(controller.u_offset), float(controller.u_limit),
            pack[6], gain, noise, quant)
    tau = float(getattr(controller, "schedule_tau", 0.0) or 0.0)
    sched_a = ts / (tau + ts) if tau > 0 else 1.0
    if method == "rosenbrock":
        grp, cols = _jacobian_groups(plant, x0, float(fext[0])) if n_x > 6 else (_NO_IDX, _NO_COLS)
        n_rec, status, t_fail = _k.run_closed_loop(*args, float(rtol), atol, min(ts, 1e-5), int(max_steps),
                                                   int(jac_max_age), X, U_cmd, U_sat, stats, sched_a, grp, cols, ext)
        message = _k.STATUS_TEXT.get(int(status), str(status))
    else:
        n_rec, status, t_fail, message = _run_scipy(method, *args, float(rtol), atol, int(max_steps),
                                                    X, U_cmd, U_sat, stats, sched_a)
        _k.trace_extremes(X, U_cmd, n_rec, float(controller.u_limit), ext)
    wall = time.perf_counter() - t_wall
    failed = status != 0
    if failed:
        warnings.append(f"solver failed at t = {t_fail:.6g} s ({message}); result truncated "
                        f"at t = {t[n_rec - 1]:.6g} s")
    sl = slice(0, n_rec)
    info = {"method": method, "status": int(status), "message": message, "solver_failed": bool(failed),
            "n_steps": int(stats[0]), "n_rejected": int(stats[1]), "n_rhs": int(stats[2]),
            "wall_time_s": wall, "rtol": rtol, "atol": atol, "sample_time": ts, "duration": scenario.duration,
            "stroke": stroke, "u_limit": float(controller.u_limit),
            "vapour_pressure": plant.fluid.vapour_pressure,
            "cavitation_width": float(getattr(plant.fluid, "cavitation_width", 0.0)), "scenario": scenario.to_dict(),
            "controller": controller.name, "step_info": scenario.step_info(stroke), "x0": x0, "seed": seed,
            "signal": scenario.signal, "is_motor": plant.is_motor,
            "p_S_index": plant.index("p_S") if plant.power_unit.type != "ideal" else None}
    xr = X[sl]
    res = SimulationResult(t=t[sl], x=xr, u_cmd=U_cmd[sl], u=U_sat[sl], r=r[sl], r_dot=rdot[sl],
                           F_ext=fext[sl], warnings=warnings, info=info, theta=th)
    # the flags of the metrics, cheaply from the extremes the kernel kept (the full metrics are computed
    # on demand): ext = (min x_p, max x_p, min of p_A and p_B, samples with |u_cmd| beyond the limit)
    if not info["is_motor"]:
        if ext[0] < 0.0 or ext[1] > stroke:
            warnings.append("piston reached an end stop")
    # the plant stops an emptied chamber at the vapour pressure (bulk modulus collapsing over the cavitation
    # band above it), so "below the vapour pressure" never happens: entering the band is the flag
    if ext[2] + P_ATM < info["vapour_pressure"] + info["cavitation_width"]:
        warnings.append("a chamber pressure reached the vapour pressure (cavitation)")
    sat = ext[3] / (n_rec - 1) if n_rec > 1 else 0.0
    if sat > 0.5:
        warnings.append(f"valve command saturated {100 * sat:.0f} % of the time")
    return res


def linear_prediction(plant: HydraulicServoPlant, controller: DiscreteController, scenario: Scenario, *,
                      x0=None, friction: str = "viscous"):
    """The linear prediction of a scenario: sampled-data loop of the plant linearized at the start.

    The plant is linearized (analytic Jacobians) at the trimmed rest state at the
    scenario's start (or at ``x0``), discretized exactly with a zero-order hold
    at the controller's sample time, and closed with the controller frozen at
    the scheduling values of that point; no saturation, ideal sensor. This is
    what a linear design predicts, to be compared with :func:`simulate` by
    :func:`compare_linear`.

    Parameters
    ----------
    friction : {"viscous", "tangent"}
        ``"viscous"`` replaces the friction slope at rest (the smoothed Coulomb
        and Stribeck terms give ``(F_c0 + F_s0) / v_e``, a huge damping no real
        motion sees) by the viscous coefficient; ``"tangent"`` keeps the Jacobian.

    Returns
    -------
    t : ndarray (n,)
        Sample instants [s].
    x : ndarray (n, 6)
        Predicted states (absolute, not deviations).
    u : ndarray (n,)
        Predicted valve command [-].
    """
    from scipy.linalg import expm

    from ..physics.friction import friction_stribeck_d
    from ..plant import plant_forces
    if friction not in ("viscous", "tangent"):
        raise ValueError(f"friction = {friction!r}: expected 'viscous' or 'tangent'")
    stroke, ts, n = plant.stroke, controller.sample_time, plant.n_states
    t = np.arange(int(np.ceil(scenario.duration / ts - 1e-9)) + 1) * ts
    r, rdot = scenario.reference(t, stroke)
    fext = plant.load.force + scenario.force(t)
    if x0 is None:
        x0, u0, _ = rest_state(plant, scenario.start_position(stroke), float(fext[0]))
    else:
        x0 = np.asarray(x0, float).reshape(n)
        u0 = x0[4] / plant.valve.gain
    A, B = plant.jacobians(x0, np.array([u0, fext[0]]))
    if friction == "viscous":
        from ..plant import C_S, F_C, F_S, SIGMA, V_E
        th = plant.theta          # the friction the plant uses (a motor's torques sit in the same slots)
        m = float(plant_forces(x0[0], x0[1], x0[2], x0[3], th)[3])
        slope = float(friction_stribeck_d(x0[1], th[SIGMA], th[F_C], th[F_S], th[C_S], th[V_E]))
        A[1, 1] += (slope - th[SIGMA]) / m
    E = np.zeros((n + 2, n + 2))
    E[:n, :n], E[:n, n:] = A * ts, B * ts
    E = expm(E)
    Ad, Bd = E[:n, :n], E[:n, n:]
    alpha = plant.area_ratio

    def signals(x, k):
        f_l = float(plant.outputs(x)["F_L"])
        p_l = x[2] - alpha * x[3]
        return np.array([r[k], rdot[k], x[0], x[1], x[2], x[3], p_l, x[4], x[5], f_l, p_l, 1.0])
    sig0 = signals(x0, 0)
    cAd, cBd, cCd, cDd = controller.matrices_at([sig0[SIGNALS.index(s)] for s in controller.schedule])
    idx = [SIGNALS.index(s) for s in controller.inputs]
    X = np.zeros((t.size, n))
    U = np.zeros(t.size)
    x, z = x0.copy(), np.zeros(controller.n_states)
    for k in range(t.size):
        X[k] = x
        w = signals(x, k)[idx]
        U[k] = controller.u_offset + float((cCd @ z + cDd @ w)[0])
        z = cAd @ z + cBd @ w
        x = x0 + Ad @ (x - x0) + Bd @ np.array([U[k] - u0, fext[k] - fext[0]])
    return t, X, U


def _run_scipy(method, th, x0, t, r, rdot, fext, z0, S, axes, axis_off, strides, sched_idx, in_idx,
               u_off, u_lim, aw, gain, noise, quant, rtol, atol, max_steps, X, U_cmd, U_sat, stats, sched_a=1.0):
    """Reference loop: the same compiled controller and sensor, SciPy ``solve_ivp`` per interval."""
    from scipy.integrate import solve_ivp
    scipy_method = {"bdf": "BDF", "lsoda": "LSODA", "radau": "Radau"}[method]
    x, z = x0.copy(), z0.copy()
    alpha = th[_k.A_B] / th[_k.A_A]
    meas = np.empty(len(SIGNALS))
    pf = np.zeros(1)
    M = np.empty(S.shape[1:])
    n = t.size
    for k in range(n):
        X[k] = x
        _k.measure(x, r[k], rdot[k], alpha, gain, noise[k if noise.shape[0] > 1 else 0], quant, meas, th)
        _k.filter_scheduling(meas, pf, sched_a, k == 0)
        uc, us = _k.controller_step(meas, z, S, axes, axis_off, strides, sched_idx, in_idx, u_off, u_lim, aw, M)
        U_cmd[k], U_sat[k] = uc, us
        if k == n - 1:
            break
        f = fext[k]

        def fun(_t, y, us=us, f=f):
            out = np.empty(x.size)
            _k.rhs_into(y, us, f, th, out)
            return out

        def jac(_t, y, us=us, f=f):
            J = np.empty((x.size, x.size))
            _k.jac_into(y, us, f, th, J)
            return J

        sol = solve_ivp(fun, (t[k], t[k + 1]), x, method=scipy_method, jac=jac, rtol=rtol, atol=atol)
        stats[0] += sol.t.size - 1
        stats[2] += sol.nfev
        if not sol.success or not np.all(np.isfinite(sol.y[:, -1])):
            return k + 1, 1, float(sol.t[-1]), sol.message
        x = sol.y[:, -1].copy()
        if stats[0] >= max_steps:
            return k + 1, _k.MAX_STEPS, t[k + 1], _k.STATUS_TEXT[_k.MAX_STEPS]
    return n, 0, t[-1], "ok"
