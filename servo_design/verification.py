"""Nonlinear verification: every configured scenario with every controller at every grid
point on the compiled simulator, the local designs' own step, and the warnings they raise.
"""
from __future__ import annotations

import time

import numpy as np

from .analysis.loops import design_at, quiet_loop, step_horizon
from .results import CONTROLLER_LABELS, LoopData, PointEntry, ScenarioTrace, VerificationRun, num_or_none, unique
from .sim.scenarios import REFERENCE_STEPS, jsonable, scenario_kwargs, scenario_for, scenario_label


#: Step size of the per-point nonlinear check of the local designs, as a fraction of the stroke.
LOCAL_STEP_FRACTION = 0.005


#: Skip the per-point nonlinear check when the first simulations predict more than this [s].
LOCAL_CHECK_BUDGET_S = 20.0


def verify_all(plant, lin, points, details, controllers, designs, scheduled, scenarios, specs_obj, sensor,
                warnings, prog) -> list[VerificationRun]:
    """Run every scenario with every controller at every grid point; keep full traces at the detail points.

    Verification does not depend on ``report.detail_points`` (which decides
    only what is plotted): a point without plots gets only its closed-loop
    step data (:func:`prediction_loop`) for the run's horizon and linear
    prediction, and keeps the run's metrics, not its trace.
    """
    by_index = {dp.index: dp for dp in details}
    runs: list[VerificationRun] = []
    for p in points:
        dp = by_index.get(p.index)
        for c in controllers:
            ctrl = scheduled.get(c)
            if ctrl is None:  # no schedule (reported above): verify the local design instead
                ctrl = design_at(designs[c], p.grid_index, c).controller
            loop = dp.loops.get(c) if dp is not None else quiet_loop(lin, designs[c], p.grid_index, c, specs_obj)
            for sc in scenarios:
                try:
                    tr = simulate_point(plant, ctrl, sc, p, loop, c, sensor=sensor, signal=specs_obj.controlled)
                    runs.append(VerificationRun(p.index, c, tr.scenario, tr.label, tr.metrics, tr.signal))
                    if dp is not None:
                        dp.traces.append(tr)
                except Exception as exc:
                    warnings.append(f"point {p.index} {c} {sc.get('type')}: nonlinear run failed "
                                    f"({type(exc).__name__}: {exc})")
                prog.advance()
    return runs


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
            out.append(f"cavitation: {lab}: a chamber pressure reached the vapour pressure in {len(cav)} of "
                       f"{len(runs)} verification runs (lowest {pmin / 1e5:.2f} bar gauge; points "
                       f"{short_list(unique([i for i, _ in cav]))})")
        sat = [(i, t, num_or_none(t.metrics.get("saturation_time_s")) or 0.0) for i, t in runs]
        sat = [x for x in sat if x[2] > 0]
        if sat:
            i, t, v = max(sat, key=lambda x: x[2])
            out.append(f"saturation: {lab}: valve command saturated in {len(sat)} of {len(runs)} verification runs "
                       f"(longest {v * 1e3:.0f} ms, point {i}, {t.label})")
        for key, text in (("end_stop_contact", "the piston reached an end stop"),
                          ("solver_failed", "the simulation failed and was truncated")):
            hit = [i for i, t in runs if t.metrics.get(key)]
            if hit:
                out.append(f"{key.split('_')[0].replace('end', 'end stop')}: {lab}: {text} in {len(hit)} of "
                           f"{len(runs)} verification runs (points {short_list(unique(hit))})")
    return out


def simulate_point(plant, controller, scenario: dict, p: PointEntry, loop: LoopData | None, method,
              sensor=None, signal: str = "x_p") -> ScenarioTrace:
    from .sim.closed_loop import simulate
    sc = scenario_for(scenario, p, plant, float(loop.step_t[-1]) if loop is not None else 0.3, signal)
    sens, seed = sensor if sensor is not None else (None, 0)
    r = simulate(plant, controller, sc, sensor=sens, seed=seed)
    return trace_from(r, scenario, p, loop, method)


def trace_from(r, scenario, p, loop, method) -> ScenarioTrace:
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
                warnings.append(f"point {p.index} {c}: local nonlinear step failed ({type(exc).__name__}: {exc})")
            done += 1
            prog.advance()
            el = time.perf_counter() - t0
            if done >= 3 and done < total and el / done * total > LOCAL_CHECK_BUDGET_S:
                warnings.append(f"local designs: nonlinear step checked at {done} of {total} point/controller "
                                f"pairs only (time budget {LOCAL_CHECK_BUDGET_S:.0f} s)")
                return


_LOCAL_KEYS = ("rise_time_s", "overshoot_pct", "settling_time_s", "steady_state_error", "cavitation",
               "saturation_time_s", "end_stop_contact", "solver_failed")
