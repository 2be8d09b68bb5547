"""Figures of the design report, drawn from a :class:`~servo_design.results.RunResult`.

Every figure function only reads result data (no simulation, no design, no
physics): the workflow evaluated every curve already. This module lists the
report's figures (:func:`figure_jobs`) and draws them (:func:`make_figures`);
the figures live in :mod:`.envelope` (grid maps, pass/fail, plant curves),
:mod:`.schedule`, :mod:`.freqcheck`, :mod:`.families` and :mod:`.detail`, on
the infrastructure of :mod:`.figure_base` (page size, figure reuse, PNG
writing), whose names this module re-exports.

Speed: besides the figure reuse and fixed layout of :mod:`.figure_base`, the
two workers get the figures of one function as one task (:func:`worker_tasks`),
so that each figure is built once. Text drawing (about a third of a figure's
time, in matplotlib's Agg text rendering) is what remains.
"""
from __future__ import annotations

from pathlib import Path

# the figures and helpers that lived here, re-exported: callers, tests and benchmarks import them from plots
from .envelope import (_DESIGN_COLS, _axes_info, _edges, _grid_values, _map,  # noqa: F401  (re-exported)
                       _verdict_value, fig_design_maps, fig_fluid_friction, fig_hydraulic_maps, fig_pass_fail,
                       fig_valve)
from .figure_base import (COLORS, CONTROLLER_LABELS, DPI, L_PER_MIN, PNG_COMPRESS, WIDTH,  # noqa: F401
                          XLABEL_GAP, YLABEL_GAP, _MOTOR_AXES, _REUSE, _SIGNAL_AXES, FigureRef, _adjust,
                          _clear_data, _figure, _fix_label_positions, _no_unused_ticklabel_boxes, _safe,
                          _save_png, _signal_axis, _tick_labels, clabel, log_minor_ticks)
from .freqcheck import (_FRF_MOTOR_UNITS, _FRF_UNITS, fig_frequency_check,  # noqa: F401  (re-exported)
                        frequency_check_points)
from .schedule import _constant, _gain_unit, constant_gains, fig_schedule, loop_signal  # noqa: F401


def figure_jobs(result) -> list[tuple]:
    """(id, section, title, caption, point, function, args) of every report figure of ``result``."""
    jobs = [("summary_pass_fail", "summary", "Pass/fail over the envelope",
             "Each cell is a grid point; green: all specs met, red: at least one spec failed "
             "(the number counts the failed items: each spec of the linear and sampled loops, of every "
             "scenario on the nonlinear plant, every robustness corner item and every failing neighbouring "
             "midpoint of the schedule, as listed in the point's failures). The black frame marks the worst "
             "point (page 1: the most failed categories, then how far its worst item is off the spec, then "
             "the most items), not necessarily the largest number.",
             None,
             fig_pass_fail, ())]
    if result.curves is not None:
        jobs.append(("valve_curves", "system", "Valve characteristics",
                     f"Load flow Q_L = (Q_A - Q_B)/2 of the valve with lap {result.curves.lap * 100:g} % "
                     "(p_A, p_B split symmetrically around (p_s + p_T)/2).", None, fig_valve, ()))
        jobs.append(("fluid_friction", "system", "Bulk modulus and friction",
                     f"Effective bulk modulus ({result.curves.bulk_model} model) and the Stribeck friction curve.",
                     None, fig_fluid_friction, ()))
    jobs.append(("maps_hydraulic", "maps", "Hydraulic natural frequency and damping",
                 "f_h = omega_h / 2 pi and zeta_h of the linearized plant at each grid point.", None,
                 fig_hydraulic_maps, ()))
    if result.controllers:
        jobs.append(("maps_design", "maps", "Margins and bandwidth over the grid",
                     "Gain margin, phase margin and closed-loop bandwidth of each local design, the values the "
                     "verdict and the summary use: the worse of the continuous loop and the sampled loop (the "
                     "controller with its hold). Hatched cells (red crosses when the grid has one row) fail "
                     "that panel's spec, judged on the unrounded value.", None, fig_design_maps, ()))
    for c in result.controllers:
        if result.schedules.get(c):
            from ..results import is_tuning_knob
            const = {n: v for n, v in constant_gains(result.schedules[c]).items() if not is_tuning_knob(n)}
            fixed = ("; the same at every point: " + ", ".join(f"{n} = {v:.4g} {_gain_unit(n, result)}"
                                                               for n, v in const.items()) if const else "")
            fixed += "; the tuning knobs are in the table above"
            jobs.append((f"schedule_{_safe(c)}", "schedule", f"Gain schedule: {clabel(c)}",
                         f"Gains of the local {clabel(c)} designs over the grid; the scheduled controller "
                         f"interpolates them multilinearly and holds the nearest value outside{fixed}.", None,
                         fig_schedule, (c,)))
    if frequency_check_points(result):
        jobs.append(("frequency_check", "freqcheck", "Linear plant against the nonlinear plant",
                     "Lines: the linear plant from the valve command to the controlled signal at each detail "
                     "point (the linearization the design used); circles: the sinestream estimate on the "
                     "nonlinear plant (closed loop, one small sine of the valve command per frequency, "
                     "correlated at its frequency). Right: their ratio against the linear plant with the "
                     "controller's hold, the figure the check judges; the band is the flag limit, the dotted "
                     "lines 0.5 f_h of each point.", None, fig_frequency_check, ()))
    from .detail import fig_bode, fig_loci, fig_sensitivity, fig_steps
    from .families import fig_family_bode, fig_family_locus, fig_family_steps
    for c in result.controllers if result.loops else ():
        lab, n = clabel(c), sum(1 for p in result.points if c in (result.loops.get(p.index) or {}))
        where = "θ" if result.is_motor else "x_p"
        key = (f"Colour: {where} (colour bar); line style: the load (legend); thick red outline, drawn on top: a "
               f"point where {lab} fails the verdict (none when every point fails: the legend says so).")
        jobs.append((f"family_{_safe(c)}_bode", "families", f"Open-loop Bode at every grid point: {lab}",
                     f"The loop L broken at the valve command at all {n} grid points. {key}", None,
                     fig_family_bode, (c,)))
        jobs.append((f"family_{_safe(c)}_locus", "families", f"Root loci at every grid point: {lab}",
                     "Closed-loop poles as the loop gain is scaled by k (lines), the design k = 1 (markers: one "
                     "shape per load); left the full view, right the view around the dominant poles, with "
                     f"damping-ratio rays and natural-frequency circles [Hz]. {key.replace('line style', 'line style and marker')}",
                     None, fig_family_locus, (c,)))
        jobs.append((f"family_{_safe(c)}_steps", "families", f"Steps at every grid point: {lab}",
                     "Left: the linear unit step of the local design at each point. Right: the first step "
                     "scenario of the scheduled controller on the nonlinear plant at each point, as a fraction "
                     "of the step, from the step on. Red dashed: the overshoot limit; green: the settling time "
                     f"and the 2 % band after it. {key}", None, fig_family_steps, (c,)))
    for k, d in enumerate(result.details):
        if d.loops:
            jobs.append((f"point{d.index}_bode", "detail", f"Open-loop Bode, {d.label}",
                         "Loop broken at the valve command. Circles: every gain crossover with its phase margin "
                         "as a bar to -180 deg; squares: every phase crossover with its gain margin as a bar to "
                         "0 dB; the labels are the crossings listed above.", d.index, fig_bode, (k,)))
            jobs.append((f"point{d.index}_sensitivity", "detail", f"Sensitivity and closed loop, {d.label}",
                         "|S| (solid) and |T| (dashed) of the loop broken at the valve command, with Ms at the "
                         "peak of |S| (triangle); |T_ry| from the reference to the controlled signal (dotted) "
                         "with the -3 dB bandwidth (diamond), the numbers of the table.", d.index,
                         fig_sensitivity, (k,)))
            jobs.append((f"point{d.index}_loci", "detail", f"Root locus, {d.label}",
                         "Closed-loop poles as the loop gain is scaled by k (lines), open-loop poles (x) and "
                         "zeros (o), the design's closed-loop poles (dots), on damping-ratio rays and "
                         "natural-frequency circles [Hz]; left the full view, right the view around the "
                         "dominant closed-loop poles.", d.index, fig_loci, (k,)))
        if d.traces or d.loops:
            jobs.append((f"point{d.index}_step", "detail", f"Closed-loop response, {d.label}",
                         "Per scenario: the scheduled controller on the nonlinear plant (solid) against the linear "
                         "prediction of the local design at this point (dashed; for a load step the linear "
                         "response to the force step), every controller on one time window; red dashed: the "
                         "overshoot limit, green: the settling time and the 2 % band after it; middle: the "
                         "valve command; right: the chamber pressures (and the supply pressure when the power "
                         "unit is modelled).", d.index, fig_steps, (k,)))
    return jobs


_JOB_RESULT = None


def _draw(job, figdir) -> FigureRef:
    fid, section, title, caption, point, fn, args = job
    res = _JOB_RESULT
    if section == "detail":                # (detail jobs carry the detail point's position, not the point)
        args = tuple(res.details[a] for a in args)
    fig = fn(res, *args)
    name = f"{fid}.png"
    _save_png(fig, Path(figdir) / name)
    return FigureRef(fid, section, title, f"figures/{name}", caption, point)


def _draw_indices(task):
    indices, figdir = task
    return [(i, _draw(_JOBS[i], figdir)) for i in indices]


def worker_tasks(jobs) -> list[list[int]]:
    """Job indices grouped into worker tasks: all figures drawn by the same function form one task
    (so that one worker draws them, creating that figure's axes and ticks once, :func:`_figure`),
    the largest tasks first, so that the two workers finish at about the same time."""
    groups: dict = {}
    for i, job in enumerate(jobs):
        groups.setdefault(job[5], []).append(i)
    return sorted(groups.values(), key=len, reverse=True)


_JOBS: list = []


def make_figures(result, figdir: Path, workers: int | None = None) -> list[FigureRef]:
    """Draw every report figure of ``result`` into ``figdir``; return their references in report order.

    ``workers`` > 1 draws in forked processes (matplotlib's Agg rendering is
    the slow part and is CPU bound); default: ``$SERVO_DESIGN_FIGURE_WORKERS``,
    else 2 when there are more than 6 figures. Drawing is serial when the
    process cannot fork safely (not a fork platform, a daemonic worker, or
    other threads running).
    """
    global _JOB_RESULT, _JOBS
    import os
    figdir = Path(figdir)
    jobs = figure_jobs(result)
    from ..procs import can_fork
    env = os.environ.get("SERVO_DESIGN_FIGURE_WORKERS")
    if workers is None:
        workers = int(env) if env else (min(2, os.cpu_count() or 1) if len(jobs) > 6 else 1)
    _JOB_RESULT, _JOBS = result, jobs
    try:
        if workers > 1 and can_fork():
            from concurrent.futures.process import BrokenProcessPool

            from ..procs import worker_pool
            try:
                # workers die with this process: a kill -9 while drawing leaves none behind
                with worker_pool(workers, "fork") as ex:
                    drawn = dict(r for rs in ex.map(_draw_indices, [(t, str(figdir)) for t in worker_tasks(jobs)])
                                 for r in rs)
                    return [drawn[i] for i in range(len(jobs))]
            except (BrokenProcessPool, OSError):
                pass  # e.g. no resources for a child: draw serially below
        return [_draw(j, figdir) for j in jobs]
    finally:
        _JOB_RESULT, _JOBS = None, []
