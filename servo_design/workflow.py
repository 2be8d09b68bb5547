"""One design run: config -> plant -> grid -> designs -> schedule -> verification -> outputs.

:func:`run` is what ``servo-design run`` calls: it computes a
:class:`~servo_design.results.RunResult` with :func:`compute` (a plain result
object holding everything the report shows, including the data of every
figure), then writes it with :func:`servo_design.outputs.write.write_outputs`
into a temporary sibling of the output folder that is swapped into place, so
that a failed run never leaves a partial folder and never destroys an earlier
good report.

This module only orchestrates. The stages live in their layers:
:mod:`servo_design.stages` (trim, linearize, design, schedule over the grid),
:mod:`servo_design.analysis.loops` (loop analysis of the detail points),
:mod:`servo_design.verification` (nonlinear runs), :mod:`servo_design.points`
(detail-point choice), :mod:`servo_design.results` (the result model) and
:mod:`servo_design.outputs` (writing).
"""
from __future__ import annotations

import datetime as _dt
import os
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from . import __version__
from .analysis.frequency_check import check_details
from .analysis.loops import loop_data, spec_rows
from .analysis.plant_figures import derived_figures, parameter_table, physics_curves
from .outputs.write import write_outputs
from .points import DETAIL_CAP, MANY_DETAILS, detail_reasons, point_label, refined_label, select_detail_points
from .progress import Progress, StageTimer
from .results import CONTROLLER_LABELS, DetailPoint, RunResult, dedupe
from .sim.scenarios import sensor_from_config
from .stages import (check_between, controller_exports, design_points, gain_tables, point_entries, refined_grid,
                     robustness_check, schedule_design, trim_and_linearize, grid_axes, config_corners, robustness_box)
from .verdict import CATEGORIES, STEP_TYPES, assemble
from .verification import local_checks, short_list, trace_warnings, verify_all, verify_midpoints


# =============================================================================
def run(config, out_dir: str | os.PathLike | None = None, formats: Sequence[str] = ("html", "pdf"),
        progress: bool = True) -> RunResult:
    """Run the whole design job and write its outputs.

    Parameters
    ----------
    config : RunConfig
        From :func:`servo_design.config.load_config`.
    out_dir : path, optional
        The output folder itself (default ``reports/<config.name>``). It is
        replaced only once the new run is complete.
    formats : sequence of {"html", "pdf"}
        Report formats; results.json, models, gains and figures are always written.
    progress : bool
        Show a rich progress bar and print the stage times at the end.

    Returns
    -------
    RunResult
    """
    formats = tuple(f.strip().lower() for f in formats)
    for f in formats:
        if f not in ("html", "pdf"):
            raise ValueError(f"formats: {f!r}: expected html and/or pdf")
    out = Path(out_dir) if out_dir is not None else Path("reports") / str(config.name)
    timer = StageTimer()
    from .outputs import check_target, output_lock
    with output_lock(out), Progress(progress) as prog:   # one writer, refused before any work
        check_target(out, option="output folder")
        result = compute(config, progress=prog, timer=timer)
        prog.stage("Writing outputs and report", total=1)
        write_outputs(result, out, formats=formats, timer=timer)
        prog.done()
    result.timings = dict(timer.times)
    if progress:
        print_timings(result.timings)
    return result


def print_timings(timings: dict[str, float]) -> None:
    """Print the stage times as a small table (rich)."""
    from rich.console import Console
    from rich.table import Table
    tab = Table(title="Stage times", show_edge=False)
    tab.add_column("stage")
    tab.add_column("time [s]", justify="right")
    for k, v in timings.items():
        tab.add_row(k, f"{v:.2f}")
    tab.add_row("total", f"{sum(timings.values()):.2f}")
    Console().print(tab)


def compute(config, progress: Progress | None = None, timer: StageTimer | None = None,
            plots: bool = True) -> RunResult:
    """Compute a :class:`RunResult` from a config without writing anything.

    ``plots=False`` (a sweep's variants) skips what only the report's figures need: the loop
    analysis of every grid point and the detail points (the verdict is the same).
    """
    prog = progress or Progress(False)
    timer = timer or StageTimer()
    # config-level findings (pipeline rule, sample time against bandwidth, ...) belong in the report too
    warnings: list[str] = [f"config: {w}" for w in (getattr(config, "warnings", None) or [])]

    prog.stage("Plant", total=1)
    with timer("plant"):
        plant = config.build_plant()
        curves = physics_curves(plant)
        parameters = resolved_parameters(config)
        table = parameter_table(plant)
        derived = derived_figures(plant)
    prog.done()

    positions, load_axis, loads = grid_axes(config)
    n = positions.size * loads.size

    prog.stage("Trim + linearize grid", total=n)
    with timer("trim + linearize"):
        lin = trim_and_linearize(plant, positions, loads, load_axis)
    prog.done()
    warnings += list(getattr(lin, "warnings", []) or [])
    warnings += _trim_warnings(lin)

    specs_obj = config.design_specs()
    spec_table = spec_rows(specs_obj)
    controllers = list(config.controllers)
    box = robustness_box(config)
    prog.stage("Robustness corners", total=1)
    with timer("robustness"):
        corners = config_corners(config, plant, positions, loads, load_axis)
    prog.done()
    prog.stage("Design controllers", total=len(controllers))
    designs = {}
    with timer("design"):
        for c in controllers:
            try:
                designs[c] = design_points(lin, specs_obj, c, getattr(config, "given_controllers", {}).get(c), corners)
            except Exception as exc:  # one failed method must not kill the run: report it
                warnings.append(f"The {CONTROLLER_LABELS.get(c, c)} design failed at every grid point ({type(exc).__name__}: {exc}); "
                                f"the report shows the other controllers only.")
            prog.advance()
    controllers = [c for c in controllers if c in designs]
    if not controllers:
        raise RuntimeError("no controller design succeeded: " + "; ".join(warnings))

    if corners:
        with timer("robustness"):
            robustness_check(designs, plant, positions, loads, load_axis, box, controllers, corners)

    points = point_entries(plant, lin, designs, controllers, load_axis)

    prog.stage("Schedule", total=len(controllers))
    schedules, scheduled, between = {}, {}, {}
    fine = None
    with timer("schedule"):
        for c in controllers:
            schedules[c] = gain_tables(points, c, lin)
            try:
                scheduled[c] = schedule_design(designs[c], c, plant)
            except Exception as exc:
                warnings.append(f"The {CONTROLLER_LABELS.get(c, c)} gain schedule could not be built ({type(exc).__name__}: {exc}); "
                                f"the nonlinear runs use each point's local design instead.")
            try:
                fine = fine if fine is not None else refined_grid(lin, designs[c], plant)
                between[c] = check_between(lin, designs[c], plant, c, scheduled.get(c), fine=fine)
                if between[c] and not between[c]["ok"]:
                    warnings.append(f"The {CONTROLLER_LABELS.get(c, c)} gain schedule fails the specs between the "
                                    f"grid points: at {between[c]['n_failed']} of {between[c]['n_points']} points "
                                    f"of the refined grid the interpolated controller falls short on the linear "
                                    f"plant there (worst {between[c]['worst']}). Add grid points where the plant "
                                    f"changes fastest, or accept the failure at the neighbouring grid points.")
            except Exception as exc:
                warnings.append(f"The {CONTROLLER_LABELS.get(c, c)} schedule could not be checked between the grid points "
                                f"({type(exc).__name__}: {exc}); the interpolated controller is unverified there.")
            prog.advance()

    scenarios = [dict(s) for s in (getattr(config, "scenarios", None) or [{"type": "step", "size": 0.01}])]
    prog.stage("Analyse loops", total=len(points) * len(controllers))
    loops: dict[int, dict[str, Any]] = {}
    with timer("loop analysis"):     # every grid point: the report draws them all as families
        for p in points if plots else ():
            for c in controllers:
                try:
                    loops.setdefault(p.index, {})[c] = loop_data(lin, designs[c], p.grid_index, c, specs_obj, plant)
                except Exception as exc:
                    warnings.append(f"The loop analysis of {CONTROLLER_LABELS.get(c, c)} at point {p.index} failed "
                                    f"({type(exc).__name__}: {exc}); its detail figures are missing.")
                prog.advance()

    sensor = sensor_from_config(getattr(config, "sensor", None))
    prog.stage("Nonlinear verification", total=len(points) * len(controllers) * len(scenarios))
    traces: dict[int, list] = {}
    with timer("nonlinear verification"):
        runs = verify_all(plant, lin, points, loops, controllers, designs, scheduled, scenarios, specs_obj,
                          sensor, warnings, prog, traces=traces if plots else None)

    n_mid = 0 if fine is None else int(np.prod(np.shape(fine.ops.x_p)[:2])) - n
    prog.stage("Nonlinear verification between grid points", total=n_mid * len(controllers) * len(scenarios))
    with timer("nonlinear verification between points"):
        mids = verify_midpoints(plant, fine, (positions.size, loads.size), controllers, scheduled, scenarios,
                                specs_obj, sensor, points, warnings, prog)

    prog.stage("Local designs, nonlinear step", total=len(points) * len(controllers))
    with timer("local nonlinear checks"):
        local_checks(plant, lin, designs, points, controllers, warnings, prog)

    assemble(points, controllers, runs, mids, between, (positions.size, loads.size),
             lambda ab: refined_label(fine, ab, plant))
    warnings += trace_warnings(runs)
    warnings += _spec_warnings(points, controllers)
    details, rule = (_detail_points(config, positions, loads, load_axis, points, controllers, loops, traces, plant,
                                    warnings) if plots else ([], "none (no report)"))
    # at the detail points, chosen on the verdict; after the verification the compiled simulator is
    # loaded, so this stage costs only its runs
    prog.stage("Linearization check (sinestream)", total=1)
    with timer("frequency check"):
        warnings += check_details(plant, lin, details, points, designs, controllers, specs_obj.controlled)
    prog.done()
    family = {k: {tr.controller: tr for tr in reversed(trs) if tr.scenario in STEP_TYPES}
              for k, trs in traces.items()}     # (reversed: the first step run of each controller wins)

    return RunResult(
        name=str(config.name), description=str(getattr(config, "description", "") or ""),
        config_sha256=str(getattr(config, "config_sha256", "")),
        created=_dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        versions=versions(), parameters=parameters, parameter_table=table, derived=derived,
        grid={"positions": positions, "loads": loads}, load_axis=load_axis, specs=spec_table,
        controllers=controllers, points=points, schedules=schedules, between_points=between,
        details=details, curves=curves, warnings=dedupe(warnings), timings=dict(timer.times),
        scenarios=scenarios, detail_rule=rule, unstated=_unstated(config), linear_grid=lin, runs=runs,
        midpoints=mids, controller_exports=controller_exports(designs, scheduled, controllers, specs_obj),
        loops=loops, family_steps=family)


def versions() -> dict[str, str]:
    import control
    import scipy
    return {"servo-design": __version__, "control": control.__version__, "numpy": np.__version__,
            "scipy": scipy.__version__}


def _unstated(config) -> list[dict[str, Any]]:
    """The values the config file did not state (defaults, oil and preset values), for the report."""
    f = getattr(config, "unstated", None)
    return f() if callable(f) else []


def resolved_parameters(config) -> dict[str, Any]:
    f = getattr(config, "resolved_parameters", None)
    return f() if callable(f) else {}


# =============================================================================
# Physics curves and parameter table (system section)
# =============================================================================


# =============================================================================
# Detail points
# =============================================================================
def _detail_points(config, positions, loads, load_axis, points, controllers, loops, traces, plant, warnings):
    """(detail points with their loops, traces and reasons, the rule in words), chosen on the verdict."""
    idx, rule = select_detail_points(getattr(config, "detail_points", "corners"), positions, loads, points,
                                     mode=getattr(config, "detail_points_mode", None),
                                     cap=getattr(config, "detail_cap", DETAIL_CAP), controllers=controllers)
    if len(idx) > MANY_DETAILS:
        warnings.append(f"With report.detail_points: all the report has {len(idx)} detail points (more than "
                        f"{MANY_DETAILS}): it is long and slow to write. The family figures show every point "
                        "already; the default (corners) picks the corners, the worst and the failing points.")
    reasons = detail_reasons(idx, points, controllers, positions.size, loads.size, CONTROLLER_LABELS)
    details = []
    for k in idx:
        p = points[k]
        details.append(DetailPoint(p.index, p.grid_index, point_label(p, load_axis, plant),
                                   loops=dict(loops.get(k, {})), traces=list(traces.get(k, [])), reason=reasons[k]))
    return details, rule + f" (plots only; the nonlinear verification runs at all {len(points)} grid points)"


# =============================================================================
# Warnings
# =============================================================================
def _trim_warnings(lin) -> list[str]:
    """Grid points whose trim did not converge (their linear models are suspect)."""
    ops = getattr(lin, "ops", None)
    conv = np.asarray(getattr(ops, "converged", True), bool)
    if conv.all():
        return []
    bad = [int(i) * conv.shape[1] + int(j) for i, j in zip(*np.nonzero(~conv))] if conv.ndim == 2 else []
    res = np.asarray(getattr(ops, "residual", np.nan), float)
    worst = float(np.nanmax(res)) if res.size else float("nan")
    return [f"The trim did not converge at {int(np.sum(~conv))} grid points ({short_list(bad)}; largest scaled "
            f"residual {worst:.3g}): their linear models and designs rest on an inexact operating point. Check "
            f"that the load there can be held at the supply pressure."]


#: What a failure category means, in a sentence.
_CATEGORY_TEXT = {"linear": "its specs on the continuous linear loop", "sampled": "its specs on the sampled loop "
                  "(controller with hold)", "nonlinear": "its specs in the nonlinear runs",
                  "robustness": "the robustness check (perturbed plants)",
                  "schedule": "the schedule check between grid points"}


def _spec_warnings(points, controllers) -> list[str]:
    """Per controller and failure category: how many points fail it, and which."""
    out = []
    for c in controllers:
        lab = CONTROLLER_LABELS.get(c, c)
        for cat in CATEGORIES:
            fails = [p for p in points if c in p.designs
                     and any(f["category"] == cat for f in p.designs[c].failures)]
            if fails:
                texts = [f["text"] for p in fails for f in p.designs[c].failures if f["category"] == cat]
                out.append(f"{lab} fails {_CATEGORY_TEXT.get(cat, cat)} at {len(fails)} of {len(points)} grid "
                           f"points ({short_list([p.index for p in fails])}), e.g. {texts[0]}. The summary "
                           f"gives the worst value, results.json every item (failed_specs).")
    return out


# =============================================================================
# Grid-point entries and gain tables
# =============================================================================


# =============================================================================
# Adapter to the layers below (the only code that knows their signatures)
# =============================================================================


# =============================================================================
# Output writing (atomic)
# =============================================================================


# =============================================================================
# Per-point design loop (used only while servo_design.design has no design_grid)
# =============================================================================


# =============================================================================
# results.json schema (a validator for the subset of JSON Schema it uses)
# =============================================================================


