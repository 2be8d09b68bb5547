"""Nonlinear verification: every configured scenario with every controller at every grid
point on the compiled simulator, the local designs' own step, and the warnings they raise.
"""
from __future__ import annotations

import math
import time
from dataclasses import replace as dc_replace

import numpy as np

from .analysis.loops import design_at, quiet_loop, step_horizon
from .config import DEFAULT_SCENARIO_S, MAX_SIM_SAMPLES, MAX_STEP_HORIZON_S
from .results import (CONTROLLER_LABELS, LoopData, MidpointRun, PointEntry, ScenarioTrace, VerificationRun,
                      num_or_none, unique)
from .design.specs import LOAD_RECOVERY_BAND
from .verdict import STEP_TYPES, Failure, neighbours, required_horizon, run_failures, trace_checks
from .sim.scenarios import REFERENCE_STEPS, jsonable, scenario_kwargs, scenario_for, scenario_label


#: Step size of the per-point nonlinear check of the local designs, as a fraction of the stroke.
LOCAL_STEP_FRACTION = 0.005


#: Skip the per-point nonlinear check when the first simulations predict more than this [s].
LOCAL_CHECK_BUDGET_S = 20.0


def verify_all(plant, lin, points, loops, controllers, designs, scheduled, scenarios, specs_obj, sensor,
               warnings, prog, traces: dict[int, list[ScenarioTrace]] | None = None) -> list[VerificationRun]:
    """Run every scenario with every controller at every grid point.

    Verification does not depend on ``report.detail_points`` (which decides
    only what is plotted). ``loops`` (point index -> controller -> loop) gives
    the linear prediction where the loop was analysed; elsewhere it comes from
    :func:`prediction_loop`. Each run lasts :func:`run_horizon` after its event,
    the same for every controller at a point (the longest any of them needs, so
    that the report compares them on one time window), and is judged by
    :func:`servo_design.verdict.run_failures`. ``traces``, when given, receives
    every run's trace by point index (the caller keeps what it plots).
    """
    runs: list[VerificationRun] = []
    for p in points:
        own = loops.get(p.index, {})
        settling = [linear_settling(p, c) for c in controllers]
        lin_ts = None if any(v is None for v in settling) else max(settling, default=None)
        for c in controllers:
            ctrl = scheduled.get(c)
            if ctrl is None:  # no schedule (reported above): verify the local design instead
                ctrl = design_at(designs[c], p.grid_index, c).controller
            loop = own.get(c) or quiet_loop(lin, designs[c], p.grid_index, c, specs_obj)
            longest = max(run_horizon(specs_obj, lin_ts, sc) for sc in scenarios) if scenarios else 0.0
            if loop is not None and loop.step_t.size and loop.step_t[-1] < longest:
                # the linear prediction over the whole run (it would be held at its last value after)
                longer = quiet_loop(lin, designs[c], p.grid_index, c, specs_obj, horizon=longest)
                loop = loop if longer is None else dc_replace(loop, step_t=longer.step_t, step_y=longer.step_y,
                                                             force_step_y=longer.force_step_y)
            for sc, tr, fails, exc in judged_runs(plant, ctrl, scenarios, p, loop, c, lin_ts, specs_obj, sensor,
                                                  "nonlinear", prog):
                if exc is None:
                    runs.append(VerificationRun(p.index, c, tr.scenario, tr.label, tr.metrics, tr.signal,
                                                failures=[f.as_dict() for f in fails]))
                    if traces is not None:
                        traces.setdefault(p.index, []).append(tr)
                    continue
                text = (f"nonlinear {scenario_label(sc, plant.is_motor)}: the run failed "
                        f"({type(exc).__name__}: {exc})")
                warnings.append(f"The nonlinear {scenario_label(sc, plant.is_motor)} with {CONTROLLER_LABELS.get(c, c)} at "
                                f"point {p.index} failed ({type(exc).__name__}: {exc}); that run fails the "
                                f"verdict.")
                runs.append(VerificationRun(p.index, c, sc.get("type", "?"), scenario_label(sc, plant.is_motor),
                                            {"solver_failed": True}, specs_obj.controlled,
                                            failures=[Failure("nonlinear", text).as_dict()]))
    return runs


def judged_runs(plant, ctrl, scenarios, p: PointEntry, loop: LoopData | None, c: str, lin_ts: float | None,
                specs_obj, sensor, where: str, prog, trace_label: bool = True):
    """Each scenario with controller ``ctrl`` at point ``p`` on the nonlinear plant, judged.

    Every run lasts :func:`run_horizon` after its event and is judged by :func:`judge` with
    ``where`` leading its failure texts, under the trace's label (``trace_label``) or the
    scenario's own (:func:`scenario_label` of the plant). Yields ``(sc, trace, failures, None)``,
    or ``(sc, None, None, exc)`` when the run (or its judging) raised; advances ``prog`` once a
    scenario, after the caller has taken its item.
    """
    for sc in scenarios:
        h = run_horizon(specs_obj, lin_ts, sc)
        try:
            tr = simulate_point(plant, ctrl, with_horizon(sc, h, specs_obj.sample_time), p, loop, c,
                                sensor=sensor, signal=specs_obj.controlled, horizon=h,
                                recovery_band=specs_obj.load_step_recovery_band)
            label = tr.label if trace_label else scenario_label(sc, plant.is_motor)
            if sc.get("type") in STEP_TYPES and sc.get("size"):
                tr.metrics["step_size"] = abs(float(sc["size"]))    # the steady error's reference [SI]
            fails = judge(tr.metrics, sc, label, specs_obj, h, where, plant)
        except Exception as exc:
            yield sc, None, None, exc
        else:
            yield sc, tr, fails, None
        prog.advance()


def linear_settling(p: PointEntry, c: str) -> float | None:
    """The linear (continuous) step's settling time of controller ``c`` at grid point ``p`` [s], or None."""
    d = p.designs.get(c)
    return num_or_none((d.step or {}).get("settling_time_s")) if d is not None else None


def run_horizon(specs, linear_ts: float | None, sc: dict) -> float:
    """Time a scenario runs after its event [s] (:func:`servo_design.verdict.required_horizon`), within
    MAX_STEP_HORIZON_S and the MAX_SIM_SAMPLES of the controller's sample time."""
    t0 = float(sc.get("time", 0.0) or 0.0)
    cap = min(MAX_STEP_HORIZON_S, MAX_SIM_SAMPLES * specs.sample_time - t0)
    own = float(sc["duration"]) - t0 if "duration" in sc else None
    return required_horizon(specs, linear_ts, own, cap)


def with_horizon(sc: dict, h: float, sample_time: float | None = None) -> dict:
    """The scenario lengthened to last ``h`` after its event (a chirp keeps its duration: it sets the sweep).

    A step or load step without ``duration`` gets its length from ``h`` in
    :func:`servo_design.sim.scenarios.scenario_kwargs`; a sine, hold or end stop without one runs
    for ``h`` instead of the default DEFAULT_SCENARIO_S if that is longer, within MAX_SIM_SAMPLES
    samples of ``sample_time``. A ramp without one keeps DEFAULT_SCENARIO_S (the config warns when
    that cuts it short and asks for a duration).
    """
    typ = sc["type"]
    if typ == "chirp":
        return sc
    t0 = float(sc.get("time", 0.1 * h if typ == "load_step" else 0.0) or 0.0)
    if "duration" in sc:
        return dict(sc, duration=max(float(sc["duration"]), t0 + h))
    if typ in ("sine", "hold", "end_stop"):
        cap = MAX_SIM_SAMPLES * sample_time if sample_time else math.inf
        return dict(sc, duration=min(max(DEFAULT_SCENARIO_S, t0 + h), cap))
    return sc


def judge(metrics, sc, label, specs, horizon, where, plant) -> list[Failure]:
    """:func:`servo_design.verdict.run_failures` with the loop signal's display unit."""
    sig = specs.controlled
    from .sim.scenarios import SIGNAL_DISPLAY
    unit = SIGNAL_DISPLAY[sig][bool(plant.is_motor)] if sig in SIGNAL_DISPLAY else ("", 1.0)
    return run_failures(metrics, sc, label, specs, horizon, where, unit)


def sensor_floor(sensor, signal: str) -> float:
    """Smallest significant oscillation of ``signal`` [SI]: 3 x its noise std plus its resolution."""
    s = sensor[0] if isinstance(sensor, tuple) else sensor
    if s is None:
        return 0.0
    noise = float((getattr(s, "noise_std", None) or {}).get(signal, 0.0))
    quant = float((getattr(s, "quantization", None) or {}).get(signal, 0.0))
    return 3.0 * noise + quant


def verify_midpoints(plant, fine, grid_shape, controllers, scheduled, scenarios, specs_obj, sensor, points,
                     warnings, prog) -> list[MidpointRun]:
    """The scheduled controllers on the nonlinear plant at the refined grid's new points (midpoints).

    ``fine``: the grid refined to the midpoints (:func:`servo_design.stages.refined_grid`);
    grid point ``(i, j)`` sits at ``(2i, 2j)``. Every scenario runs as at the grid points, for the
    longest horizon of the neighbouring grid points; each failure is a "schedule" failure of
    every neighbour (:func:`servo_design.verdict.neighbours`).
    """
    from .points import refined_label, refined_point
    if fine is None:
        return []
    out: list[MidpointRun] = []
    ops = fine.ops
    n1, n2 = np.shape(ops.x_p)[:2]
    by_ij = {p.grid_index: p for p in points}
    mids = [(a, b) for a in range(n1) for b in range(n2) if a % 2 or b % 2]
    for a, b in mids:
        nb = neighbours((a, b), grid_shape)
        q = refined_point(fine, (a, b))
        where = refined_label(fine, (a, b), plant)
        for c in controllers:
            ctrl = scheduled.get(c)
            if ctrl is None:
                continue
            ts = [linear_settling(by_ij[ij], c) for ij in nb if ij in by_ij]
            lin_ts = None if any(v is None for v in ts) or not ts else max(ts)
            for sc, tr, fails, exc in judged_runs(plant, ctrl, scenarios, q, None, c, lin_ts, specs_obj, sensor,
                                                  f"schedule: nonlinear at {where},", prog, trace_label=False):
                label = scenario_label(sc, plant.is_motor)
                if exc is not None:
                    fails = [Failure("schedule", f"schedule: nonlinear at {where}, {label}: the run failed "
                                                 f"({type(exc).__name__}: {exc})")]
                metrics = tr.metrics if exc is None else {"solver_failed": True}
                out.append(MidpointRun((a, b), [by_ij[ij].index for ij in nb if ij in by_ij], q.x_p, q.p_L,
                                       q.F_ext, c, sc.get("type", "?"), label, metrics,
                                       [f.as_dict() for f in fails]))
    return out


def short_list(idx, n=12):
    s = ", ".join(str(i) for i in idx[:n])
    return s + (", ..." if len(idx) > n else "")


def trace_warnings(verification: list[VerificationRun]) -> list[str]:
    """Cavitation, saturation, end-stop and solver warnings of the verification runs, one line per controller."""
    out = []
    by_c: dict[str, list] = {}
    for tr in verification:
        by_c.setdefault(tr.controller, []).append((tr.point, tr))
    for c, runs in by_c.items():
        lab = CONTROLLER_LABELS.get(c, c)
        cav = [(i, t) for i, t in runs if t.metrics.get("cavitation")]
        if cav:
            pmin = min(min(num_or_none(t.metrics.get("p_A_min")) or 0.0, num_or_none(t.metrics.get("p_B_min")) or 0.0)
                       for _, t in cav)
            out.append(f"Cavitation with {lab}: a chamber pressure fell to the vapour pressure in {len(cav)} of "
                       f"{len(runs)} nonlinear verification runs (lowest {pmin / 1e5:.2f} bar gauge; points "
                       f"{short_list(unique([i for i, _ in cav]))}). The oil would outgas there: reduce the load "
                       f"or the commanded speed at those points, or raise the tank or supply pressure.")
        sat = [(i, t, num_or_none(t.metrics.get("saturation_time_s")) or 0.0) for i, t in runs]
        sat = [x for x in sat if x[2] > 0]
        if sat:
            i, t, v = max(sat, key=lambda x: x[2])
            out.append(f"Valve saturation with {lab}: the valve command reached its limit in {len(sat)} of "
                       f"{len(runs)} nonlinear verification runs (longest {v * 1e3:.0f} ms, point {i}, {t.label}). "
                       f"Brief saturation in a large step is normal; a long one means the step asks for more flow "
                       f"than the valve delivers.")
        for key, text, advice in (
                ("end_stop_contact", "the piston reached an end stop",
                 "Keep the scenarios' travel inside the stroke (only an end_stop scenario should touch it)."),
                ("solver_failed", "the simulation failed and was truncated",
                 "Those runs fail the verdict; a failing solver usually means a diverging loop or a stiff "
                 "corner of the model at those points.")):
            hit = [i for i, t in runs if t.metrics.get(key)]
            if hit:
                what = "End-stop contact" if key == "end_stop_contact" else "Solver failure"
                out.append(f"{what} with {lab}: {text} in {len(hit)} of {len(runs)} nonlinear verification runs "
                           f"(points {short_list(unique(hit))}). {advice}")
    return out


def simulate_point(plant, controller, scenario: dict, p: PointEntry, loop: LoopData | None, method,
                   sensor=None, signal: str = "x_p", horizon: float | None = None,
                   recovery_band: float = LOAD_RECOVERY_BAND) -> ScenarioTrace:
    """One nonlinear run of a config scenario at point ``p``, ``horizon`` [s] after its event
    (default: the linear prediction's length, else 0.3 s), with :func:`servo_design.verdict.trace_checks`
    (``recovery_band``: of a load step, a fraction of its peak deviation)."""
    from .sim.closed_loop import simulate
    h = horizon if horizon is not None else (float(loop.step_t[-1]) if loop is not None else 0.3)
    sc = scenario_for(scenario, p, plant, h, signal)
    sens, seed = sensor if sensor is not None else (None, 0)
    r = simulate(plant, controller, sc, sensor=sens, seed=seed)
    return trace_from(r, scenario, p, loop, method, floor=sensor_floor(sens, signal), recovery_band=recovery_band)


def trace_from(r, scenario, p, loop, method, floor: float = 0.0,
               recovery_band: float = LOAD_RECOVERY_BAND) -> ScenarioTrace:
    t = np.asarray(r.t)
    x = np.asarray(r.x)
    lin = None
    info = getattr(r, "info", None) or {}
    sig = info.get("signal", "x_p")
    y = np.asarray(r.signal(sig)) if hasattr(r, "signal") else x[:, 0]
    step = info.get("step_info")
    if loop is not None and scenario.get("type") in ("step", *REFERENCE_STEPS) and step is not None:
        t_step, r0, r1 = step
        lin = r0 + (r1 - r0) * np.interp(t - t_step, loop.step_t, loop.step_y, left=0.0, right=loop.step_y[-1])
    elif loop is not None and scenario.get("type") == "load_step" and loop.force_step_y is not None:
        sc_ = r.info.get("scenario", {}) if getattr(r, "info", None) else {}
        t_step, df = float(sc_.get("t_step", 0.0)), float(scenario.get("force", 0.0))
        lin = y[0] + df * np.interp(t - t_step, loop.step_t, loop.force_step_y, left=0.0,
                                    right=loop.force_step_y[-1])
    m = {k: jsonable(v) for k, v in r.metrics().items()}
    size = (step[2] - step[1]) if step is not None else None
    m.update(trace_checks(t, y, np.asarray(r.r), getattr(r, "F_ext", None), step_size=size,
                          load_step=scenario.get("type") == "load_step", floor=floor, recovery_band=recovery_band))
    if step is not None or scenario.get("type") == "load_step":
        t_ev = float(step[0]) if step is not None else float(info.get("scenario", {}).get("t_step", 0.0))
        m["horizon_s"] = float(t[-1] - t_ev)
    if lin is not None:
        key = "max_deviation_from_linear_m" if sig == "x_p" else "max_deviation_from_linear"
        m[key] = float(np.max(np.abs(y - lin)))
    i_ps = info.get("p_S_index")
    return ScenarioTrace(method, scenario.get("type", "?"), scenario_label(scenario, info.get("is_motor", False)),
                         t, x[:, 0],
                         np.asarray(r.r), lin, x[:, 2], x[:, 3], np.asarray(r.u), m, signal=sig, y=y,
                         p_S=None if i_ps is None else x[:, int(i_ps)].copy())


def local_checks(plant, lin, designs, points, controllers, warnings, prog):
    """Small nonlinear step of each local design at its own point, within a time budget."""
    from .sim.closed_loop import make_scenario, simulate
    t0 = time.perf_counter()
    total = len(points) * len(controllers)
    done = 0
    size = LOCAL_STEP_FRACTION * float(plant.cylinder.stroke)
    for p in points:
        for c in controllers:
            d = design_at(designs[c], p.grid_index, c)
            sc = {"type": "step", "size": size if p.grid_index[0] < lin.shape[0] - 1 else -size}
            try:
                kw = scenario_kwargs(sc, p, plant, horizon=step_horizon(d.analysis))
                r = simulate(plant, d.controller, make_scenario("step", **kw))
                m = r.metrics()
                p.designs[c].nonlinear = {k: jsonable(m[k]) for k in _LOCAL_KEYS if k in m}
            except Exception as exc:
                warnings.append(f"The nonlinear step of the local {CONTROLLER_LABELS.get(c, c)} design at point {p.index} "
                                f"failed ({type(exc).__name__}: {exc}); it has no local nonlinear figures.")
            done += 1
            prog.advance()
            el = time.perf_counter() - t0
            if done >= 3 and done < total and el / done * total > LOCAL_CHECK_BUDGET_S:
                warnings.append(f"The local designs' own nonlinear step was checked for {done} of {total} point "
                                f"and controller pairs only: the rest would exceed its time budget of "
                                f"{LOCAL_CHECK_BUDGET_S:.0f} s. The verdict's nonlinear runs are complete.")
                return


_LOCAL_KEYS = ("rise_time_s", "overshoot_pct", "settling_time_s", "steady_state_error", "cavitation",
               "saturation_time_s", "end_stop_contact", "solver_failed")
