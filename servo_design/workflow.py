"""One design run: config -> plant -> grid -> designs -> schedule -> verification -> outputs.

:func:`run` is what ``servo-design run`` calls. It computes a :class:`RunResult`
(a plain result object holding everything the report shows, including the
data of every figure), then writes all outputs into a temporary sibling of the
output folder and renames it into place, so that a failed run never leaves a
partial folder and never destroys an earlier good report.

The layers below are reached through the small adapter section
(``_trim_and_linearize``, ``_design``, ``_schedule``, ``_simulate``): they are
the only places that know the call signatures of ``linearize``, ``design``
and ``simulate``.

Detail points (per-point Bode, root locus, pole-zero and step figures): the
config's ``detail_points`` is ``"all"``, ``"corners"``, ``"centre"``, an
integer count, or a list of flat point indices or ``[x_p, load]`` coordinate
pairs (nearest grid point). ``"all"`` means every point when the grid holds
at most :data:`MAX_DETAIL_ALL` points; otherwise the four corners and the
centre of the grid, plus the worst-case point, so that the example run stays
under a minute.
"""
from __future__ import annotations

import csv
import datetime as _dt
import json
import math
import os
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from . import __version__
from .physics import friction as _friction
from .physics import valve as _valve
from .physics.smooth import clip_unit

SCHEMA_VERSION = "1.0"

#: ``detail_points: all`` expands to every point up to this many grid points.
MAX_DETAIL_ALL = 6

#: Step size of the per-point nonlinear check of the local designs, as a fraction of the stroke.
LOCAL_STEP_FRACTION = 0.005

#: Skip the per-point nonlinear check when the first simulations predict more than this [s].
LOCAL_CHECK_BUDGET_S = 20.0

#: Longest step-response horizon of the figures and the nonlinear step runs [s] (declared with the
#: other limits in :mod:`servo_design.config`, which checks scenario lengths against it).
from .config import MAX_STEP_HORIZON_S  # noqa: E402

CONTROLLER_LABELS = {"pid": "PID", "pi": "PI", "p": "P", "lqi": "LQI", "lqr": "LQR",
                     "state_feedback": "State feedback"}


# =============================================================================
# Result objects
# =============================================================================
@dataclass
class DesignEntry:
    """One controller at one operating point: gains, linear analysis, nonlinear check.

    Frequencies in [Hz], margins in [dB] and [deg], times in [s], overshoot [%].
    ``None`` marks a value that does not exist (e.g. an infinite gain margin).
    """

    controller: str
    gains: dict[str, float]
    gain_margin_db: float | None
    phase_margin_deg: float | None
    crossover_hz: float | None
    bandwidth_hz: float | None
    step: dict[str, float | None]
    meets_specs: bool
    failed_specs: list[str]
    nonlinear: dict[str, Any] | None = None
    sampled: dict[str, float | None] | None = None
    crossings: list[dict[str, Any]] = field(default_factory=list)

    @property
    def failed_keys(self) -> list[str]:
        """Spec keys (phase_margin, gain_margin, bandwidth, ...) of :attr:`failed_specs`."""
        return failed_keys(self.failed_specs)


@dataclass
class PointEntry:
    """One grid point: operating point, hydraulic metrics and the designs there (SI units)."""

    index: int
    grid_index: tuple[int, int]
    x_p: float
    p_L: float
    p_A: float
    p_B: float
    x_v: float
    F_ext: float
    natural_frequency_hz: float
    damping_ratio: float
    poles: np.ndarray
    valve_coefficients: dict[str, float]
    designs: dict[str, DesignEntry] = field(default_factory=dict)


@dataclass
class LoopData:
    """Figure data of one controller's loop at one detail point.

    ``freq_hz``, ``mag_db``, ``phase_deg``: open-loop frequency response (loop
    broken at the valve command). ``rl_gains``/``rl_roots``: root locus of
    ``k L(s)`` for gain multipliers ``k`` (``k = 1`` is the design).
    ``step_t``/``step_y``: linear closed-loop unit-step response [s, -].
    """

    controller: str
    freq_hz: np.ndarray
    mag_db: np.ndarray
    phase_deg: np.ndarray
    gain_margin_db: float | None
    phase_margin_deg: float | None
    crossover_hz: float | None
    phase_crossover_hz: float | None
    rl_gains: np.ndarray
    rl_roots: np.ndarray
    ol_poles: np.ndarray
    ol_zeros: np.ndarray
    cl_poles: np.ndarray
    step_t: np.ndarray
    step_y: np.ndarray
    force_step_y: np.ndarray | None = None   # x_p response [m] to a unit step of F_ext [N]


@dataclass
class ScenarioTrace:
    """A nonlinear verification run of the scheduled controller at a detail point.

    ``x_p_linear``: the linear closed-loop prediction of the same scenario
    (None where the scenario has no linear counterpart, e.g. a load step).
    """

    controller: str
    scenario: str
    label: str
    t: np.ndarray
    x_p: np.ndarray
    reference: np.ndarray | None
    x_p_linear: np.ndarray | None
    p_A: np.ndarray
    p_B: np.ndarray
    u: np.ndarray
    metrics: dict[str, Any]
    signal: str = "x_p"                      # the controlled signal of ``y``, ``reference``, ``y_linear``
    y: np.ndarray | None = None              # its trace (x_p for position loops) [SI]
    p_S: np.ndarray | None = None            # supply pressure, when it is a state (power unit) [Pa]


@dataclass
class DetailPoint:
    """Everything the per-point report section draws."""

    index: int
    grid_index: tuple[int, int]
    label: str
    loops: dict[str, LoopData] = field(default_factory=dict)
    traces: list[ScenarioTrace] = field(default_factory=list)


@dataclass
class VerificationRun:
    """The metrics of one nonlinear verification run (any grid point; traces are kept at detail points only)."""

    point: int
    controller: str
    scenario: str
    label: str
    metrics: dict[str, Any]
    signal: str = "x_p"


@dataclass
class Curves:
    """Physics curves for the system section, evaluated once in the workflow (SI units)."""

    valve_pq_p_L: np.ndarray          # load pressure axis [Pa]
    valve_pq_levels: np.ndarray       # spool openings x_v [-]
    valve_pq_Q_L: np.ndarray          # (levels, n) load flow [m^3/s]
    valve_qx_x_v: np.ndarray          # spool axis [-]
    valve_qx_levels: np.ndarray       # load pressures [Pa]
    valve_qx_Q_L: np.ndarray          # (levels, n) [m^3/s]
    bulk_p: np.ndarray                # [Pa]
    bulk_E: np.ndarray                # [Pa]
    bulk_model: str
    stribeck_v: np.ndarray            # [m/s]
    stribeck_F: np.ndarray            # [N] ([N m] for a motor)
    lap: float
    rotary: bool = False              # a motor: stribeck_v in rad/s, stribeck_F in N m


@dataclass
class RunResult:
    """The complete, plotted-from result of one run (see docs/results.md)."""

    name: str
    description: str
    config_sha256: str
    created: str
    versions: dict[str, str]
    parameters: dict[str, Any]
    parameter_table: list[dict[str, Any]]
    derived: dict[str, Any]
    grid: dict[str, Any]
    load_axis: str                      # "p_L" or "F_ext"
    specs: list[dict[str, Any]]         # rows: key, label, target, unit, kind ("min"/"max")
    controllers: list[str]
    points: list[PointEntry]
    schedules: dict[str, dict[str, np.ndarray]]
    between_points: dict[str, dict[str, Any]]
    details: list[DetailPoint]
    curves: Curves | None
    warnings: list[str]
    timings: dict[str, float]
    scenarios: list[dict[str, Any]]
    detail_rule: str = ""
    linear_grid: Any = field(default=None, repr=False)
    controller_exports: dict[str, dict[str, np.ndarray]] = field(default_factory=dict, repr=False)
    runs: list[VerificationRun] = field(default_factory=list)   # every verification run, all grid points

    @property
    def verification_runs(self) -> list[VerificationRun]:
        """Every nonlinear verification run: :attr:`runs`, or those of the detail traces if none were recorded."""
        if self.runs:
            return self.runs
        return [VerificationRun(d.index, t.controller, t.scenario, t.label, t.metrics, getattr(t, "signal", "x_p"))
                for d in self.details for t in d.traces]

    @property
    def shape(self) -> tuple[int, int]:
        """(n_positions, n_loads) of the grid."""
        return len(self.grid["positions"]), len(self.grid["loads"])

    @property
    def is_motor(self) -> bool:
        """True if the actuator is a hydraulic motor (angles, speeds and torques in the report)."""
        return bool((self.derived or {}).get("is_motor"))

    @property
    def all_specs_met(self) -> bool:
        """True if every controller meets every spec at every grid point."""
        return bool(self.points) and all(d.meets_specs for p in self.points for d in p.designs.values())

    def summary(self) -> list[dict[str, Any]]:
        """Per controller: worst value of every spec over the envelope, pass counts, worst point."""
        rows = []
        for c in self.controllers:
            entries = [(p, p.designs[c]) for p in self.points if c in p.designs]
            n_pass = sum(d.meets_specs for _, d in entries)
            specs = []
            for s in self.specs:
                vals = [(_achieved(d, s["key"]), p.index) for p, d in entries]
                vals = [(v, i) for v, i in vals if v is not None]
                if not vals:
                    specs.append({**s, "worst": None, "worst_index": None, "met": False})
                    continue
                # margins are signed (python-control's convention): the worst is the smallest magnitude
                mag = (lambda vi: abs(vi[0])) if s["key"] in ("phase_margin", "gain_margin") else None
                v, i = (min if s["kind"] == "min" else max)(vals, key=mag)
                # "met" follows the verdict (the same strict rule), not a re-comparison
                met = len(vals) == len(entries) and not any(
                    s["key"] in d.failed_keys or "stability" in d.failed_keys for _, d in entries)
                specs.append({**s, "worst": v, "worst_index": i, "met": met})
            worst = _worst_point(entries)
            rows.append({"controller": c, "label": CONTROLLER_LABELS.get(c, c), "n_points": len(entries),
                         "n_pass": n_pass, "specs": specs, "worst_index": worst})
        return rows

    def to_json(self) -> dict[str, Any]:
        """The results.json document (not yet sanitized of NaN/inf; see :func:`sanitize`)."""
        pos = [float(v) for v in self.grid["positions"]]
        grid = {"positions": pos, "shape": list(self.shape),
                "load_axis": self.load_axis,
                "load_pressures": None if self.load_axis != "p_L" else [float(v) for v in self.grid["loads"]],
                "load_forces": None if self.load_axis != "F_ext" else [float(v) for v in self.grid["loads"]]}
        return {
            "schema_version": SCHEMA_VERSION,
            "name": self.name,
            "description": self.description,
            "provenance": {"config_sha256": self.config_sha256, "created": self.created, "versions": self.versions},
            "parameters": self.parameters,
            "derived": self.derived,
            "grid": grid,
            "specs": [{k: s[k] for k in ("key", "label", "target", "unit", "kind")} for s in self.specs],
            "controllers": list(self.controllers),
            "all_specs_met": self.all_specs_met,
            "operating_points": [_point_json(p) for p in self.points],
            "summary": [{"controller": r["controller"], "n_points": r["n_points"], "n_pass": r["n_pass"],
                         "worst_index": r["worst_index"],
                         "specs": [{"key": s["key"], "worst": s["worst"], "worst_index": s["worst_index"],
                                    "met": s["met"]} for s in r["specs"]]} for r in self.summary()],
            "between_points": self.between_points,
            "verification": [{"point": v.point, "controller": v.controller, "scenario": v.scenario,
                              "metrics": v.metrics} for v in self.verification_runs],
            "detail_points": [d.index for d in self.details],
            "warnings": list(self.warnings),
        }


def _achieved(d: DesignEntry, key: str):
    """Achieved value of a spec; margins and bandwidth are the worse of the continuous and sampled loop."""
    sm = d.sampled or {}
    if key == "phase_margin":
        return _worse_margin(d.phase_margin_deg, sm.get("phase_margin_deg"))
    if key == "gain_margin":
        gm = math.inf if d.gain_margin_db is None and d.phase_margin_deg is not None else d.gain_margin_db
        return _worse_margin(gm, sm.get("gain_margin_db"))
    if key == "bandwidth":
        return _worse_min(d.bandwidth_hz, sm.get("bandwidth_hz"))
    if key == "crossover":
        return _worse_min(d.crossover_hz, sm.get("crossover_hz"))
    if key == "overshoot":
        return d.step.get("overshoot_pct")
    if key == "settling_time":
        return d.step.get("settling_time_s")
    if key == "rise_time":
        return d.step.get("rise_time_s")
    return None


def _worse_margin(a, b):
    """The margin of smaller magnitude, sign kept (None if neither exists)."""
    vals = [v for v in (a, b) if v is not None]
    return min(vals, key=abs) if vals else None


def _worse_min(a, b):
    vals = [v for v in (a, b) if v is not None]
    return min(vals) if vals else None


def _worst_point(entries) -> int | None:
    """Index of the point with the smallest phase margin among the failing ones (else overall)."""
    if not entries:
        return None
    failing = [(p, d) for p, d in entries if not d.meets_specs] or entries
    key = [(-(len(d.failed_specs)), abs(d.phase_margin_deg) if d.phase_margin_deg is not None else -1e9, p.index)
           for p, d in failing]
    return min(key)[2]


def _point_json(p: PointEntry) -> dict[str, Any]:
    return {"index": p.index, "grid_index": list(p.grid_index), "x_p": p.x_p, "p_L": p.p_L, "p_A": p.p_A,
            "p_B": p.p_B, "x_v": p.x_v, "F_ext": p.F_ext, "natural_frequency_hz": p.natural_frequency_hz,
            "damping_ratio": p.damping_ratio,
            "poles": [[float(z.real), float(z.imag)] for z in np.asarray(p.poles).ravel()],
            "valve_coefficients": dict(p.valve_coefficients),
            "designs": {c: {"gains": d.gains, "gain_margin_db": d.gain_margin_db,
                            "phase_margin_deg": d.phase_margin_deg, "crossover_hz": d.crossover_hz,
                            "crossings": d.crossings,
                            "bandwidth_hz": d.bandwidth_hz, "step": d.step, "sampled": d.sampled,
                            "nonlinear": d.nonlinear,
                            "meets_specs": d.meets_specs, "failed_specs": list(d.failed_specs)}
                        for c, d in p.designs.items()}}


def sanitize(obj: Any, warnings: list[str] | None = None, path: str = "") -> Any:
    """Plain-JSON copy of ``obj``: numpy to Python, NaN/inf to None (with a warning per path)."""
    if isinstance(obj, dict):
        return {str(k): sanitize(v, warnings, f"{path}.{k}" if path else str(k)) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [sanitize(v, warnings, f"{path}[{i}]") for i, v in enumerate(obj)]
    if isinstance(obj, np.ndarray):
        return sanitize(obj.tolist(), warnings, path)
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        v = float(obj)
        if not math.isfinite(v):
            if warnings is not None:
                warnings.append(f"results.json: {path} = {v} written as null")
            return None
        return v
    if isinstance(obj, complex):
        return [sanitize(obj.real, warnings, path), sanitize(obj.imag, warnings, path)]
    if obj is None or isinstance(obj, str):
        return obj
    return str(obj)


def _num(v) -> float | None:
    """Finite float or None."""
    if v is None:
        return None
    try:
        f = float(v)
    except (TypeError, ValueError):
        return None
    return f if math.isfinite(f) else None


# =============================================================================
# Progress
# =============================================================================
class _Progress:
    """rich progress bar over stages and points; silent when disabled."""

    def __init__(self, enabled: bool):
        self.enabled = enabled
        self._p = None
        self._stage = None

    def __enter__(self):
        if self.enabled:
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
            self._p = Progress(TextColumn("{task.description:<32}"), BarColumn(), MofNCompleteColumn(),
                               TimeElapsedColumn(), transient=False)
            self._p.__enter__()
        return self

    def __exit__(self, *exc):
        if self._p is not None:
            self._p.__exit__(*exc)

    def stage(self, name: str, total: int | None = None):
        if self._p is None:
            return
        if self._stage is not None:
            self._p.update(self._stage, completed=self._p.tasks[-1].total or 1)
        self._stage = self._p.add_task(name, total=total or 1)

    def advance(self, n: int = 1):
        if self._p is not None and self._stage is not None:
            self._p.advance(self._stage, n)

    def done(self):
        if self._p is not None and self._stage is not None:
            t = self._p.tasks[-1]
            self._p.update(self._stage, completed=t.total)


class _Timer:
    def __init__(self):
        self.times: dict[str, float] = {}

    @contextmanager
    def __call__(self, name: str):
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.times[name] = self.times.get(name, 0.0) + time.perf_counter() - t0


# =============================================================================
# Public entry points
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
    timer = _Timer()
    from .outputs import check_target, output_lock
    with output_lock(out), _Progress(progress) as prog:   # one writer, refused before any work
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


def compute(config, progress: _Progress | None = None, timer: _Timer | None = None) -> RunResult:
    """Compute a :class:`RunResult` from a config without writing anything."""
    prog = progress or _Progress(False)
    timer = timer or _Timer()
    # config-level findings (pipeline rule, sample time against bandwidth, ...) belong in the report too
    warnings: list[str] = [f"config: {w}" for w in (getattr(config, "warnings", None) or [])]

    prog.stage("Plant", total=1)
    with timer("plant"):
        plant = config.build_plant()
        curves = physics_curves(plant)
        parameters = _resolved_parameters(config)
        table = parameter_table(plant)
        derived = _derived(plant)
    prog.done()

    positions, load_axis, loads = grid_axes(config)
    n = positions.size * loads.size

    prog.stage("Trim + linearize grid", total=n)
    with timer("trim + linearize"):
        lin = _trim_and_linearize(plant, positions, loads, load_axis)
    prog.done()
    warnings += list(getattr(lin, "warnings", []) or [])
    warnings += _trim_warnings(lin)

    specs_obj = config.design_specs()
    spec_rows = _spec_rows(specs_obj)
    controllers = list(config.controllers)
    prog.stage("Design controllers", total=len(controllers))
    designs = {}
    with timer("design"):
        for c in controllers:
            try:
                designs[c] = _design(lin, specs_obj, c)
            except Exception as exc:  # one failed method must not kill the run: report it
                warnings.append(f"design {c}: failed everywhere ({type(exc).__name__}: {exc})")
            prog.advance()
    controllers = [c for c in controllers if c in designs]
    if not controllers:
        raise RuntimeError("no controller design succeeded: " + "; ".join(warnings))

    points = _point_entries(plant, lin, designs, controllers, load_axis)

    prog.stage("Schedule", total=len(controllers))
    schedules, scheduled, between = {}, {}, {}
    with timer("schedule"):
        for c in controllers:
            schedules[c] = _gain_tables(points, c, lin)
            try:
                scheduled[c] = _schedule(designs[c], c, plant)
            except Exception as exc:
                warnings.append(f"schedule {c}: could not build the gain schedule ({type(exc).__name__}: {exc})")
            try:
                between[c] = _check_between(lin, designs[c], plant, c, scheduled.get(c))
                if between[c] and not between[c]["ok"]:
                    warnings.append(f"schedule {CONTROLLER_LABELS.get(c, c)}: interpolation fails specs at "
                                    f"{between[c]['n_failed']} of {between[c]['n_points']} points of the refined "
                                    f"grid (worst {between[c]['worst']})")
            except Exception as exc:
                warnings.append(f"schedule {c}: between-point check failed ({type(exc).__name__}: {exc})")
            prog.advance()

    scenarios = [dict(s) for s in (getattr(config, "scenarios", None) or [{"type": "step", "size": 0.01}])]
    detail_idx, rule = select_detail_points(getattr(config, "detail_points", "all"), positions, loads, points,
                                            mode=getattr(config, "detail_points_mode", None))
    rule += f" (plots only; the nonlinear verification runs at all {len(points)} grid points)"

    prog.stage("Analyse detail points", total=len(detail_idx) * len(controllers))
    details = []
    with timer("detail analysis"):
        for k in detail_idx:
            p = points[k]
            dp = DetailPoint(p.index, p.grid_index, point_label(p, load_axis, plant))
            for c in controllers:
                try:
                    dp.loops[c] = _loop_data(lin, designs[c], p.grid_index, c, specs_obj, plant)
                except Exception as exc:
                    warnings.append(f"point {p.index} {c}: loop analysis failed ({type(exc).__name__}: {exc})")
                prog.advance()
            details.append(dp)

    sensor = sensor_from_config(getattr(config, "sensor", None))
    prog.stage("Nonlinear verification", total=len(points) * len(controllers) * len(scenarios))
    with timer("nonlinear verification"):
        runs = _verify_all(plant, lin, points, details, controllers, designs, scheduled, scenarios, specs_obj,
                           sensor, warnings, prog)

    prog.stage("Local designs, nonlinear step", total=len(points) * len(controllers))
    with timer("local nonlinear checks"):
        _local_checks(plant, lin, designs, points, controllers, warnings, prog)

    warnings += _trace_warnings(runs)
    warnings += _spec_warnings(points, controllers)

    return RunResult(
        name=str(config.name), description=str(getattr(config, "description", "") or ""),
        config_sha256=str(getattr(config, "config_sha256", "")),
        created=_dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        versions=_versions(), parameters=parameters, parameter_table=table, derived=derived,
        grid={"positions": positions, "loads": loads}, load_axis=load_axis, specs=spec_rows,
        controllers=controllers, points=points, schedules=schedules, between_points=between,
        details=details, curves=curves, warnings=_dedupe(warnings), timings=dict(timer.times),
        scenarios=scenarios, detail_rule=rule, linear_grid=lin, runs=runs,
        controller_exports=_controller_exports(designs, scheduled, controllers, specs_obj))


def _verify_all(plant, lin, points, details, controllers, designs, scheduled, scenarios, specs_obj, sensor,
                warnings, prog) -> list[VerificationRun]:
    """Run every scenario with every controller at every grid point; keep full traces at the detail points.

    Verification does not depend on ``report.detail_points`` (which decides
    only what is plotted): a point without plots gets only its closed-loop
    step data (:func:`_prediction_loop`) for the run's horizon and linear
    prediction, and keeps the run's metrics, not its trace.
    """
    by_index = {dp.index: dp for dp in details}
    runs: list[VerificationRun] = []
    for p in points:
        dp = by_index.get(p.index)
        for c in controllers:
            ctrl = scheduled.get(c)
            if ctrl is None:  # no schedule (reported above): verify the local design instead
                ctrl = _local(designs[c], p.grid_index, c).controller
            loop = dp.loops.get(c) if dp is not None else _quiet_loop(lin, designs[c], p.grid_index, c, specs_obj)
            for sc in scenarios:
                try:
                    tr = _simulate(plant, ctrl, sc, p, loop, c, sensor=sensor, signal=specs_obj.controlled)
                    runs.append(VerificationRun(p.index, c, tr.scenario, tr.label, tr.metrics, tr.signal))
                    if dp is not None:
                        dp.traces.append(tr)
                except Exception as exc:
                    warnings.append(f"point {p.index} {c} {sc.get('type')}: nonlinear run failed "
                                    f"({type(exc).__name__}: {exc})")
                prog.advance()
    return runs


def _quiet_loop(lin, grid_design, ij, method, specs) -> LoopData | None:
    """:func:`_prediction_loop` of a point without plots, or None (the run then uses the 0.3 s default horizon)."""
    try:
        return _prediction_loop(lin, grid_design, ij, method, specs)
    except Exception:  # noqa: BLE001 - a detail point reports this failure; here it only costs the prediction
        return None


def _dedupe(items: list[str]) -> list[str]:
    seen, out = set(), []
    for w in items:
        if w not in seen:
            seen.add(w)
            out.append(w)
    return out


def _versions() -> dict[str, str]:
    import control
    import scipy
    return {"servo-design": __version__, "control": control.__version__, "numpy": np.__version__,
            "scipy": scipy.__version__}


def _resolved_parameters(config) -> dict[str, Any]:
    f = getattr(config, "resolved_parameters", None)
    return f() if callable(f) else {}


# =============================================================================
# Physics curves and parameter table (system section)
# =============================================================================
def physics_curves(plant) -> Curves:
    """Evaluate valve, bulk-modulus and Stribeck curves of ``plant`` for the report."""
    th = plant.theta
    v, fl = plant.valve, plant.fluid
    ps, pt = plant.supply.pressure, plant.supply.tank_pressure
    k = plant.edge_coefficients

    def load_flow(x_v, p_l):
        # symmetric split of the load pressure around the mean of p_s and p_T
        pa, pb = (ps + pt + p_l) / 2.0, (ps + pt - p_l) / 2.0
        qa, qb = _valve.valve_flows(clip_unit(x_v), pa, pb, ps, pt, k, v.lap, v.opening_smoothing,
                                    v.transition_pressure)
        return (qa - qb) / 2.0

    p_l = np.linspace(-(ps - pt), ps - pt, 201)
    levels = np.array([0.25, 0.5, 0.75, 1.0])
    q_pq = np.array([load_flow(x, p_l) for x in levels])
    x_v = np.linspace(-1.0, 1.0, 401)
    p_levels = np.array([0.0, 1 / 3, 2 / 3]) * (ps - pt)
    q_qx = np.array([load_flow(x_v, pl_) for pl_ in p_levels])
    p = np.linspace(0.0, max(ps, 1e5) * 1.2, 200)
    from .plant import bulk_modulus
    e = np.broadcast_to(bulk_modulus(p, th)[0], p.shape).astype(float)
    from .plant import C_S, F_C, F_S, SIGMA, V_E
    # the friction the plant uses (a motor's torques are packed into the same slots)
    vmax = max(10 * th[C_S], 0.05)
    vel = np.linspace(-vmax, vmax, 801)
    f = _friction.friction_stribeck(vel, th[SIGMA], th[F_C], th[F_S], th[C_S], th[V_E])
    return Curves(p_l, levels, q_pq, x_v, p_levels, q_qx, p, e, fl.bulk_modulus_model, vel, np.asarray(f), v.lap,
                  rotary=plant.is_motor)


_SECTIONS = (("fluid", "Fluid"), ("supply", "Supply"), ("valve", "Valve"), ("cylinder", "Cylinder"),
             ("load", "Load"), ("friction", "Friction"), ("options", "Options"))


def parameter_table(plant) -> list[dict[str, Any]]:
    """Rows (section, key, description, value in display unit, unit, SI value, SI unit) of the plant."""
    from .components import specs
    from .units import from_si
    rows = []
    skip = {"cylinder", "load", "friction"} if plant.is_motor else set()
    comps = [(s, getattr(plant, s)) for s, _ in _SECTIONS if s not in skip]
    comps += [("lines.a", plant.lines.a), ("lines.b", plant.lines.b)]
    comps += [(f"lines.{k}", getattr(plant.lines, k)) for k in ("p", "t") if getattr(plant.lines, k).length > 0]
    if plant.is_motor:
        comps.insert(3, ("motor", plant.motor))
    if plant.environment.stiffness > 0 or plant.environment.damping > 0:
        comps.append(("environment", plant.environment))
    if plant.power_unit.type != "ideal":
        comps.insert(2, ("power_unit", plant.power_unit))
    for sec, comp in comps:
        for key, sp in specs(comp).items():
            val = getattr(comp, key)
            disp, unit = val, sp.unit
            if isinstance(val, (int, float)) and not isinstance(val, bool) and sp.display and sp.display != sp.unit:
                try:
                    disp, unit = from_si(val, sp.unit or "dimensionless", sp.display), sp.display
                except Exception:
                    disp, unit = val, sp.unit
            rows.append({"section": sec, "key": key, "description": sp.description, "value": _fmt(disp),
                         "unit": unit, "si": val, "si_unit": sp.unit})
    return rows


def _fmt(v) -> str:
    if isinstance(v, bool) or isinstance(v, str):
        return str(v)
    if isinstance(v, (tuple, list)):
        return ", ".join(_fmt(x) for x in v)
    if isinstance(v, (int, float)):
        if v == 0:
            return "0"
        return f"{v:.4g}"
    return str(v)


def _derived(plant) -> dict[str, Any]:
    a_a, a_b = plant.areas
    return {"area_a_m2": a_a, "area_b_m2": a_b, "area_ratio": plant.area_ratio,
            "edge_coefficients": list(plant.edge_coefficients), "base_volumes_m3": list(plant.base_volumes),
            "line_volumes_m3": list(plant.line_volumes), "moving_mass_kg": plant.moving_mass,
            "is_motor": plant.is_motor, "n_states": plant.n_states, "state_names": list(plant.state_names),
            "line_rule": plant.line_rule}


# =============================================================================
# Detail points
# =============================================================================
def select_detail_points(spec, positions, loads, points: list[PointEntry] | None = None,
                         mode: str | None = None) -> tuple[list[int], str]:
    """Flat indices of the detail points and the rule used (see module docstring).

    ``spec`` is ``"all"``, ``"corners"``, ``"centre"``, ``"none"``, a count,
    or a list of flat indices, ``(i, j)`` integer grid-index pairs or
    ``(x_p, load)`` float coordinate pairs. ``mode`` is the config layer's
    ``detail_points_mode`` (its ``spec`` is then already a list of (i, j)).
    """
    nx, nl = len(positions), len(loads)
    n = nx * nl

    def flat(i, j):
        if not (0 <= int(i) < nx and 0 <= int(j) < nl):
            raise ValueError(f"report.detail_points: [{i}, {j}]: expected indices within the {nx} x {nl} grid")
        return int(i) * nl + int(j)

    def corners_centre():
        return _unique([flat(0, 0), flat(0, nl - 1), flat(nx - 1, 0), flat(nx - 1, nl - 1),
                        flat(nx // 2, nl // 2)])

    worst = []
    if points:
        fails = [p for p in points if any(not d.meets_specs for d in p.designs.values())]
        if fails:
            pm = [(min((d.phase_margin_deg if d.phase_margin_deg is not None else -1e9)
                       for d in p.designs.values()), p.index) for p in fails]
            worst = [min(pm)[1]]
    if mode is not None:
        spec = {"all": "all", "none": "none"}.get(mode, spec)
    if spec is None or spec == "all":
        if n <= MAX_DETAIL_ALL:
            return list(range(n)), f"all {n} grid points"
        extra = [w for w in worst if w not in corners_centre()]
        return _unique(corners_centre() + worst), (
            f"'all' would give {n} points (more than {MAX_DETAIL_ALL}); shown: the grid corners and centre"
            + (" and the worst-case point" if extra else ""))
    if spec == "none":
        return [], "none"
    if spec in ("corners", "centre", "center"):
        idx = [flat(nx // 2, nl // 2)] if spec != "corners" else corners_centre()[:4]
        return _unique(idx), spec
    if isinstance(spec, int) and not isinstance(spec, bool):
        base = _unique(corners_centre() + worst + list(range(n)))
        return sorted(base[:max(1, min(spec, n))]), f"{spec} points (corners, centre, worst case first)"
    if isinstance(spec, (list, tuple)):
        out = []
        for item in spec:
            if isinstance(item, (list, tuple)) and len(item) == 2:
                if all(isinstance(v, (int, np.integer)) and not isinstance(v, bool) for v in item):
                    out.append(flat(*item))
                else:
                    i = int(np.argmin(np.abs(np.asarray(positions) - float(item[0]))))
                    j = int(np.argmin(np.abs(np.asarray(loads) - float(item[1]))))
                    out.append(flat(i, j))
            else:
                k = int(item)
                if not 0 <= k < n:
                    raise ValueError(f"report.detail_points: index {k}: expected 0 ... {n - 1}")
                out.append(k)
        label = "the grid corners" if mode == "corners" else "as configured"
        return _unique(out), label
    raise ValueError(f"report.detail_points = {spec!r}: expected 'all', 'corners', 'centre', a count or a list")


def _unique(seq):
    out = []
    for s in seq:
        if s not in out:
            out.append(s)
    return out


def point_label(p: PointEntry, load_axis: str, plant=None) -> str:
    """Human label of a point in engineering units (``plant`` a motor: load torque; with an
    environment spring: the force on it at rest, F_L)."""
    if plant is not None and plant.is_motor:
        load = f"p_L = {p.p_L / 1e5:.1f} bar" if load_axis == "p_L" else f"load torque {p.F_ext:.3g} N m"
        return f"#{p.index}: {load}"
    load = f"p_L = {p.p_L / 1e5:.1f} bar" if load_axis == "p_L" else f"F = {p.F_ext / 1e3:.2f} kN"
    if plant is not None and plant.environment.stiffness > 0:
        load += f", F_L = {_signal_at_rest(plant, p, 'F_L') / 1e3:.2f} kN"
    return f"#{p.index}: x_p = {p.x_p * 1e3:.1f} mm, {load}"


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
    return [f"trim: {int(np.sum(~conv))} grid points did not converge (indices {_short(bad)}; largest scaled "
            f"residual {worst:.3g}); their designs rest on an inexact operating point"]


def _spec_warnings(points, controllers) -> list[str]:
    out = []
    for c in controllers:
        fails = [p for p in points if c in p.designs and not p.designs[c].meets_specs]
        if fails:
            specs = sorted({s for p in fails for s in p.designs[c].failed_keys})
            out.append(f"specs failed: {CONTROLLER_LABELS.get(c, c)} misses {', '.join(specs).replace('_', ' ')} at "
                       f"{len(fails)} of {len(points)} points (indices {_short([p.index for p in fails])})")
    return out


def _short(idx, n=12):
    s = ", ".join(str(i) for i in idx[:n])
    return s + (", ..." if len(idx) > n else "")


def _trace_warnings(verification: list[VerificationRun]) -> list[str]:
    """Cavitation, saturation, end-stop and solver warnings of the verification runs, one line per controller."""
    out = []
    by_c: dict[str, list] = {}
    for tr in verification:
        by_c.setdefault(tr.controller, []).append((tr.point, tr))
    for c, runs in by_c.items():
        lab = CONTROLLER_LABELS.get(c, c)
        cav = [(i, t) for i, t in runs if t.metrics.get("cavitation")]
        if cav:
            pmin = min(min(_num(t.metrics.get("p_A_min")) or 0.0, _num(t.metrics.get("p_B_min")) or 0.0)
                       for _, t in cav)
            out.append(f"cavitation: {lab}: a chamber pressure reached the vapour pressure in {len(cav)} of "
                       f"{len(runs)} verification runs (lowest {pmin / 1e5:.2f} bar gauge; points "
                       f"{_short(_unique([i for i, _ in cav]))})")
        sat = [(i, t, _num(t.metrics.get("saturation_time_s")) or 0.0) for i, t in runs]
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
                           f"{len(runs)} verification runs (points {_short(_unique(hit))})")
    return out


# =============================================================================
# Grid-point entries and gain tables
# =============================================================================
def _point_entries(plant, lin, designs, controllers, load_axis) -> list[PointEntry]:
    ops = lin.ops
    met = lin.metrics
    nx, nl = np.shape(ops.x_p)[:2]
    out = []
    for i in range(nx):
        for j in range(nl):
            vc = {k: np.asarray(met[k])[i, j].tolist() for k in _VALVE_KEYS if k in met}
            p = PointEntry(index=i * nl + j, grid_index=(i, j), x_p=float(ops.x_p[i, j]), p_L=float(ops.p_L[i, j]),
                           p_A=float(ops.p_A[i, j]), p_B=float(ops.p_B[i, j]), x_v=float(ops.x_v[i, j]),
                           F_ext=float(ops.F_ext[i, j]),
                           natural_frequency_hz=float(np.asarray(met["omega_h"])[i, j]) / (2 * np.pi),
                           damping_ratio=float(np.asarray(met["zeta_h"])[i, j]),
                           poles=np.asarray(met["poles"])[i, j], valve_coefficients=vc)
            for c in controllers:
                p.designs[c] = _design_entry(designs[c], (i, j), c)
            out.append(p)
    return out


_VALVE_KEYS = ("K_Qx_A", "K_Qp_A", "K_px_A", "K_Qx_B", "K_Qp_B", "K_px_B", "K_Qx_edges", "K_Qp_edges")


def _gain_tables(points, c, lin) -> dict[str, np.ndarray]:
    nx, nl = np.shape(lin.ops.x_p)[:2]
    names = []
    for p in points:
        for k in p.designs[c].gains:
            if k not in names:
                names.append(k)
    tab = {k: np.full((nx, nl), np.nan) for k in names}
    for p in points:
        for k, v in p.designs[c].gains.items():
            tab[k][p.grid_index] = v
    return tab


# =============================================================================
# Adapter to the layers below (the only code that knows their signatures)
# =============================================================================
def grid_axes(config) -> tuple[np.ndarray, str, np.ndarray]:
    """(positions [m], load axis "p_L" or "F_ext", loads [Pa or N]) of a config's operating grid."""
    positions = np.asarray(config.grid_positions, float)
    lp = getattr(config, "grid_load_pressures", None)
    lf = getattr(config, "grid_load_forces", None)
    if lp is None and lf is not None:
        return positions, "F_ext", np.asarray(lf, float)
    return positions, "p_L", np.asarray(lp if lp is not None else [0.0], float)


def _controller_exports(designs, scheduled, controllers, specs) -> dict[str, dict[str, np.ndarray]]:
    """Per controller the arrays of controllers.npz (:func:`servo_design.outputs.controller_arrays`)."""
    from .outputs import controller_arrays
    return {c: controller_arrays(c, designs[c].mg, scheduled.get(c), specs.sample_time, specs.valve_command_limit)
            for c in controllers if hasattr(designs[c], "mg")}


def _trim_and_linearize(plant, positions, loads, load_axis):
    """LinearGrid over positions x loads (servo_design.linearization)."""
    from .linearization import linearize_grid
    kw = {"load_pressures": loads} if load_axis == "p_L" else {"load_forces": loads}
    return linearize_grid(plant, positions, outputs=("x_p",), **kw)


def _design(lin, specs, method):
    """Designs of ``method`` at every grid point, as an object with ``point(ij, method)``."""
    try:
        from .design.schedule import design_grid
    except ImportError:
        return _PointwiseDesign(lin, specs, method)
    return _GridDesignPoints(design_grid(lin, specs, [method]), method, lin, specs)


def _schedule(grid_design, method, plant=None):
    if isinstance(grid_design, _PointwiseDesign):
        return grid_design.schedule()
    from .design.schedule import schedule
    gd = _schedulable(grid_design.gd, grid_design.lin)
    return schedule(gd, method, filter_tau=_schedule_filter(gd, method, plant))


def scheduled_controller(config, method: str, plant=None):
    """The scheduled controller of ``method`` as :func:`compute` designs it (``servo-design simulate``).

    The same path as the run: the grid of the config trimmed and linearized,
    ``method`` designed at every point, then scheduled. Returns a
    :class:`~servo_design.controller.DiscreteController`.
    """
    plant = plant if plant is not None else config.build_plant()
    positions, load_axis, loads = grid_axes(config)
    lin = _trim_and_linearize(plant, positions, loads, load_axis)
    return _schedule(_design(lin, config.design_specs(), method), method, plant)


#: Time constant of the p_L scheduling filter, in units of 1/omega_c (the slowest crossover over
#: the grid): the scheduling variable moves an order slower than the loop.
SCHEDULE_FILTER_CROSSOVERS = 10.0


def _schedule_filter(gd, method, plant=None) -> float:
    """p_L filter time constant [s] of a loop scheduled over load (a p_L axis of 2 or more points); else 0.

    On the raw p_L the held trims step at the midpoints (design.schedule.schedule); with the
    filter they are interpolated. Every loop needs it: a motor's load step limit-cycles without
    it, and so does a cylinder's position loop between grid loads. The industrial example's
    scheduled PID, stepped 5 mm at its own load (p_L = 0, between the grid's -50 and 25 bar),
    kept a 1-4 mm, 30 Hz limit cycle on the raw p_L, as the swinging p_L crossed the -12.5 bar
    midpoint; filtered it settles (tests/test_loops_nonlinear.py). (An earlier choice kept the
    raw p_L for cylinder position loops for a lower LQI overshoot at grid points, where the
    verification ran; between them it was never checked.) ``plant`` is kept for callers.
    """
    if gd.axis_names[1] != "p_L" or len(gd.coords[1]) < 2:
        return 0.0
    wc = np.asarray(gd[method].margins.get("wc", np.nan), float)
    wc = wc[np.isfinite(wc) & (wc > 0)]
    return float(SCHEDULE_FILTER_CROSSOVERS / wc.min()) if wc.size else 0.0


def _schedulable(gd, lin):
    """The GridDesign with a measurable second axis.

    A load-force grid is scheduled on the load pressure p_L (measurable from
    p_A, p_B): the trimmed p_L of each force column must be the same at every
    position (within 1 % of p_s) and increasing.
    """
    import dataclasses
    if gd.axis_names[1] != "F_ext":
        return gd
    pl = np.asarray(lin.ops.p_L, float)
    axis = pl.mean(axis=0)
    p_s = float(np.max(np.abs(lin.scaling.x[2])))
    if pl.shape[1] > 1 and not np.all(np.diff(axis) > 0):
        raise ValueError("load-force grid: the trimmed p_L is not increasing with F_ext; cannot schedule on p_L")
    if pl.shape[1] > 1 and np.max(np.abs(pl - axis)) > 0.01 * p_s:   # (one column: no p_L axis to schedule)
        raise ValueError("load-force grid: the trimmed p_L of a force column varies with x_p by more than 1 % "
                         "of p_s; cannot schedule on p_L")
    return dataclasses.replace(gd, axis_names=("x_p", "p_L"), coords=(np.asarray(gd.coords[0], float), axis))


def _check_between(lin, grid_design, plant, method, controller=None) -> dict[str, Any]:
    """Scheduled controller (``controller``, else built here) on a grid refined to the midpoints
    between design points."""
    if isinstance(grid_design, _PointwiseDesign):
        return {}
    from .design.schedule import check_between_points
    gd = _schedulable(grid_design.gd, lin)
    pos = _refine(np.asarray(gd.coords[0], float))
    q = _refine(np.asarray(gd.coords[1], float))
    fine = _trim_and_linearize_kw(plant, pos, {"load_pressures": q})
    r = check_between_points(gd, fine, method, controller if controller is not None else
                             _schedule(grid_design, method, plant))
    w = r.worst()
    return {"ok": bool(r.safe), "n_points": int(pos.size * q.size), "n_failed": len(r.failed),
            "worst": f"PM {w['pm']:.1f} deg, GM {w['gm']:.2f} dB, Ms {w['ms']:.2f}, {w['unstable']} unstable",
            "failures": r.lines()[:20]}


def _refine(v: np.ndarray) -> np.ndarray:
    if v.size < 2:
        return v
    return np.sort(np.concatenate([v, (v[1:] + v[:-1]) / 2]))


def _trim_and_linearize_kw(plant, positions, kw):
    from .linearization import linearize_grid
    return linearize_grid(plant, positions, outputs=("x_p",), **kw)


class _GridDesignPoints:
    """Per-point view of the design layer's batched GridDesign (one method)."""

    def __init__(self, gd, method, lin, specs):
        self.gd, self.method, self.lin, self.specs = gd, method, lin, specs
        self.mg = gd[method]
        self._cache: dict = {}

    def point(self, ij, method=None):
        ij = tuple(int(v) for v in ij)
        if ij not in self._cache:
            self._cache[ij] = _PointDesign(self, ij)
        return self._cache[ij]


class _Ops:
    """Attribute bag (analysis figures of a point)."""

    def __init__(self, **kw):
        self.__dict__.update(kw)


class _PointDesign:
    """Design-like object (gains, system, controller, analysis, meets_specs, failed_specs) at one point."""

    def __init__(self, owner: _GridDesignPoints, ij):
        import control as ct
        from .controller import DiscreteController
        mg, specs, (i, j) = owner.mg, owner.specs, ij
        self.method = owner.method
        self.gains = {k: float(v[i, j]) for k, v in mg.gains.items()}
        self.info = {"inputs": list(mg.inputs)}
        self.system = ct.ss(mg.A[i, j], mg.B[i, j], mg.C[i, j], mg.D[i, j], inputs=list(mg.inputs),
                            outputs=["u_v"])
        aw = None
        if self.method in ("pi", "pid", "lqi", "state_feedback") and mg.Ad.shape[-1]:
            aw = np.zeros(mg.Ad.shape[-1])
            aw[0 if self.method in ("pi", "pid") else -1] = min(1.0, specs.sample_time * 10.0)
        if hasattr(mg, "local_controller"):
            # exact from z0 = 0 at the point's trim: observer and filter offsets enter through "one"
            self.controller = mg.local_controller(i, j, specs.sample_time, specs.valve_command_limit)
        else:
            self.controller = DiscreteController(f"{self.method}-local", specs.sample_time, tuple(mg.inputs),
                                                 mg.Ad[i, j], mg.Bd[i, j], mg.Cd[i, j], mg.Dd[i, j],
                                                 u_limit=specs.valve_command_limit,
                                                 u_offset=float(mg.u_offset[i, j]), Aw=aw)
        m = {k: np.asarray(v)[i, j] for k, v in mg.margins.items()}
        self.analysis = _Ops(gain_margin_db=float(m["gm"]), upper_gain_margin_db=float(m["gm_up"]),
                             phase_margin_deg=float(m["pm"]), crossover_hz=float(m["wc"]) / (2 * np.pi),
                             phase_crossover_hz=float(m["wpc"]) / (2 * np.pi),
                             bandwidth_hz=float(m["bw"]) / (2 * np.pi), ms=float(m["ms"]),
                             stable=bool(m["stable"]), step=None, crossings=_crossing_dicts(mg.crossings, i, j))
        md = {k: np.asarray(v)[i, j] for k, v in (mg.margins_discrete or {}).items()}
        self.sampled = None if not md else {
            "gain_margin_db": float(md["gm"]), "phase_margin_deg": float(md["pm"]),
            "crossover_hz": float(md["wc"]) / (2 * np.pi), "phase_crossover_hz": float(md["wpc"]) / (2 * np.pi),
            "bandwidth_hz": float(md["bw"]) / (2 * np.pi), "stable": bool(md["stable"]),
            "crossings": _crossing_dicts(mg.crossings_discrete, i, j)}
        self.failed_specs = list(mg.failed.get((i, j), []))
        if self.analysis.stable:
            self.analysis.step = _step_metrics(owner.lin, ij, self, getattr(specs, "controlled", "x_p"))
            self.failed_specs += _step_failures(self.analysis.step, specs, self.failed_specs)
        self.meets_specs = not self.failed_specs


def _crossing_dicts(crossings, i, j) -> list[dict]:
    """The crossings of point (i, j) as results.json dicts (empty when not computed)."""
    return [c.as_dict() for c in crossings[i][j]] if crossings is not None else []


def _step_metrics(lin, ij, d, controlled: str = "x_p"):
    """Unit-step metrics of the continuous closed loop r -> controlled output (analysis.step_metrics)."""
    import control as ct
    from . import analysis as an
    n_ref, meas = _controller_io(d, None)
    P = _plant_for(lin, ij, meas)
    A, B, C, D = an.closed_loop(P, _SS(*_ctrl_mats(d.system)), n_ref)
    k = meas.index(controlled) if controlled in meas else 0
    import warnings as _w
    try:
        with np.errstate(all="ignore"), _w.catch_warnings():
            _w.simplefilter("ignore")
            return an.step_metrics(ct.ss(A, B[:, :1], C[k:k + 1], D[k:k + 1, :1]),
                                   bandwidth=d.analysis.bandwidth_hz * 2 * np.pi or None)
    except Exception:
        return None


def _step_failures(st, specs, already: list[str]) -> list[str]:
    """Overshoot and settling-time checks the batched design layer does not make (unrounded
    values against the specs, no tolerance; the text shows digits enough to tell them apart)."""
    from .design.specs import shown
    out = []
    if st is None:
        return out
    text = " ".join(already).lower()
    ov = _num(st.overshoot_pct)
    if "overshoot" not in text and ov is not None and not (ov <= 100 * specs.overshoot):
        out.append(f"overshoot {shown(ov, '>', 100 * specs.overshoot, '%')}")
    ts = _num(st.settling_time_s)
    if "settling" not in text and specs.settling_time is not None and not (ts is not None
                                                                           and ts <= specs.settling_time):
        out.append(f"settling time {shown(ts, '>', specs.settling_time, 's')}" if ts is not None else
                   f"settling time: the step does not settle in the 2 % band (limit {specs.settling_time:g} s)")
    return out


def _local(grid_design, ij, method):
    """The per-point Design object at grid index ``ij``."""
    return grid_design.point(ij, method) if hasattr(grid_design, "point") else grid_design[ij]


_FAILED_KEYS = (("phase margin", "phase_margin"), ("gain margin", "gain_margin"), ("bandwidth", "bandwidth"),
                ("crossover", "crossover"), ("overshoot", "overshoot"), ("settling", "settling_time"),
                ("sensitivity", "sensitivity_peak"), ("unstable", "stability"))


def failed_keys(failed: Sequence[str]) -> list[str]:
    """Spec keys named by the design layer's human-readable failure texts."""
    out = []
    for text in failed:
        low = text.lower()
        hit = [k for word, k in _FAILED_KEYS if word in low]
        out += hit if hit else ["other"]
    return _dedupe(out)


def _design_entry(grid_design, ij, method) -> DesignEntry:
    d = _local(grid_design, ij, method)
    a = d.analysis
    st = getattr(a, "step", None)
    step = {"rise_time_s": _num(getattr(st, "rise_time_s", None)),
            "overshoot_pct": _num(getattr(st, "overshoot_pct", None)),
            "settling_time_s": _num(getattr(st, "settling_time_s", None))}
    sm = getattr(d, "sampled", None)
    if sm is not None:
        sm = {k: (bool(v) if k == "stable" else v if k == "crossings" else _num(v)) for k, v in sm.items()}
    return DesignEntry(controller=method, gains={k: float(v) for k, v in d.gains.items()},
                       gain_margin_db=_num(a.gain_margin_db), phase_margin_deg=_num(a.phase_margin_deg),
                       crossover_hz=_num(a.crossover_hz), bandwidth_hz=_num(a.bandwidth_hz), step=step,
                       meets_specs=bool(d.meets_specs), failed_specs=list(d.failed_specs), sampled=sm,
                       crossings=list(getattr(a, "crossings", None) or []))


def _spec_rows(specs) -> list[dict[str, Any]]:
    """Spec targets in display units (DesignSpecs: margins deg/dB, bandwidth Hz, overshoot fraction)."""
    rows = []
    if getattr(specs, "phase_margin", None) is not None:
        rows.append({"key": "phase_margin", "label": "Phase margin", "target": float(specs.phase_margin),
                     "unit": "deg", "kind": "min"})
    if getattr(specs, "gain_margin", None) is not None:
        rows.append({"key": "gain_margin", "label": "Gain margin", "target": float(specs.gain_margin),
                     "unit": "dB", "kind": "min"})
    if getattr(specs, "bandwidth", None) is not None:
        rows.append({"key": "bandwidth", "label": "Closed-loop bandwidth", "target": float(specs.bandwidth),
                     "unit": "Hz", "kind": "min"})
    if getattr(specs, "crossover", None) is not None:
        rows.append({"key": "crossover", "label": "Gain crossover", "target": float(specs.crossover),
                     "unit": "Hz", "kind": "min"})
    if getattr(specs, "overshoot", None) is not None:
        rows.append({"key": "overshoot", "label": "Step overshoot", "target": 100.0 * float(specs.overshoot),
                     "unit": "%", "kind": "max"})
    if getattr(specs, "settling_time", None) is not None:
        rows.append({"key": "settling_time", "label": "Settling time (2 %)", "target": float(specs.settling_time),
                     "unit": "s", "kind": "max"})
    return rows


def _plant_for(lin, ij, signals):
    """Scaled-state plant u_v -> measured signals (SI outputs) at grid index ``ij``."""
    i, j = ij
    tx = np.asarray(lin.scaling.x, float)
    A = lin.A[i, j] * tx[None, :] / tx[:, None]
    B = lin.B[i, j][:, :1] / tx[:, None]
    C = _output_rows(lin, signals) * tx[None, :]
    return _SS(A, B, C, np.zeros((C.shape[0], 1)))


def _output_rows(lin, signals):
    """Rows of C (SI) selecting ``signals``: states of the grid's models, or its non-state rows
    (p_L, F_L, p_S; for a grid without them, p_L = p_A - alpha p_B with alpha = A_B / A_A read
    from the piston equation, dv'/dp_B / dv'/dp_A = -A_B / A_A)."""
    A = np.asarray(lin.A)[0, 0]
    states = tuple(getattr(lin, "states", ("x_p", "v_p", "p_A", "p_B", "x_v", "v_v")))
    extra = dict(getattr(lin, "rows", None) or {})
    rows = []
    for s in signals:
        r = np.zeros(A.shape[0])
        if s in states:
            r[states.index(s)] = 1.0
        elif s in extra:
            r = np.asarray(extra[s], float).copy()
        elif s == "p_L":
            r[2], r[3] = 1.0, A[1, 3] / A[1, 2]
        else:
            raise ValueError(f"signal {s!r}: expected a state ({', '.join(states)}) or one of "
                             f"{', '.join(extra) or 'p_L'}")
        rows.append(r)
    return np.array(rows)


class _SS:
    """Plain (A, B, C, D) holder accepted by servo_design.analysis."""

    def __init__(self, A, B, C, D):
        self.A, self.B, self.C, self.D = (np.atleast_2d(np.asarray(M, float)) if np.size(M) else
                                          np.asarray(M, float) for M in (A, B, C, D))


def _controller_io(d, specs) -> tuple[int, list[str]]:
    """(number of reference inputs, measured signal names) of a design's continuous controller."""
    sysk = d.system
    labels = list(getattr(sysk, "input_labels", []) or d.info.get("inputs", []) if hasattr(d, "info") else [])
    labels = list(d.info.get("inputs", labels)) if getattr(d, "info", None) else labels
    if labels and all(isinstance(x, str) for x in labels):
        refs = [x for x in labels if x in ("r", "r_dot")]
        meas = [x for x in labels if x not in ("r", "r_dot")]
        if meas and all(m in ("x_p", "v_p", "p_A", "p_B", "p_L", "x_v", "v_v", "F_L", "one") for m in meas):
            return len(refs), meas
    meas = list(getattr(specs, "measured", None) or ("x_p",))
    return int(np.shape(sysk.D)[-1]) - len(meas), meas


def _loop_data(lin, grid_design, ij, method, specs, plant) -> LoopData:
    """Bode, root-locus, pole-zero and step data of one local loop."""
    from . import analysis as an
    d = _local(grid_design, ij, method)
    n_ref, meas = _controller_io(d, specs)
    P = _plant_for(lin, ij, meas)
    K = d.system
    a = d.analysis
    Ak, Bk, Ck, Dk = _ctrl_mats(K)
    L = _loop_ss(P, Ak, Bk[:, n_ref:], Ck, Dk[:, n_ref:])
    poles = np.linalg.eigvals(L.A) if L.A.size else np.zeros(0, complex)
    fast = max(np.max(np.abs(poles)) if poles.size else 1.0, 1.0)
    slow = np.min(np.abs(poles[np.abs(poles) > 1e-9])) if np.any(np.abs(poles) > 1e-9) else 1.0
    f = np.logspace(np.log10(max(min(slow, fast * 1e-3) / (2 * np.pi) * 0.1, 1e-2)),
                    np.log10(fast / (2 * np.pi) * 3), 500)
    resp = an.loop_response(P, K, 2 * np.pi * f, n_ref=n_ref)
    mag = 20 * np.log10(np.maximum(np.abs(resp), 1e-300))
    phase = np.unwrap(np.angle(resp)) * 180 / np.pi
    if phase[0] > 90.0:  # keep the conventional branch: start between -270 and +90 deg
        phase -= 360.0 * np.ceil((phase[0] - 90.0) / 360.0)
    gm_up = _num(getattr(a, "upper_gain_margin_db", None))
    top = np.log10(3.0) + (gm_up / 20.0 if gm_up is not None and 0 < gm_up < 80 else 1.0)
    gains = np.concatenate([[0.0], np.logspace(-2, max(top, 0.5), 100)])
    roots = _root_locus(P, Ak, Bk, Ck, Dk, n_ref, gains)
    try:
        import control as ct
        zeros = np.asarray(ct.zeros(ct.ss(L.A, L.B, L.C, L.D)))
        zeros = zeros[np.isfinite(zeros)]
    except Exception:
        zeros = np.zeros(0, complex)
    cl_poles, t, y, yf = _closed_loop_steps(lin, ij, P, (Ak, Bk, Ck, Dk), n_ref, meas, a, specs)
    gm, pm = _num(a.gain_margin_db), _num(a.phase_margin_deg)
    wc, w180 = _num(a.crossover_hz), _num(getattr(a, "phase_crossover_hz", None))
    if w180 is None and gm is not None:
        w180 = _phase_crossover(f, mag, phase, gm)
    return LoopData(method, f, mag, phase, gm, pm, wc, w180 if gm is not None else None, gains, roots, poles,
                    zeros, cl_poles, t, y, yf)


def _closed_loop_steps(lin, ij, P, K, n_ref, meas, a, specs):
    """(closed-loop poles, t, unit reference step, unit F_ext step) of the controlled signal of a local loop."""
    from . import analysis as an
    A, B, C, D = an.closed_loop(P, _SS(*K), n_ref)
    t = np.linspace(0.0, _step_horizon(a), 400)
    ctl = getattr(specs, "controlled", "x_p")
    k = meas.index(ctl) if ctl in meas else 0
    y = _step(A, B[:, :1], C[k:k + 1], D[k:k + 1, :1], t)
    # disturbance path: F_ext enters the plant only (scaled like the u_v column)
    i, j = ij
    bf = np.concatenate([lin.B[i, j][:, 1] / np.asarray(lin.scaling.x, float),
                         np.zeros(A.shape[0] - lin.B.shape[-2])])
    yf = _step(A, bf[:, None], C[k:k + 1], np.zeros((1, 1)), t)
    return np.linalg.eigvals(A), t, y, yf


def _prediction_loop(lin, grid_design, ij, method, specs) -> LoopData:
    """The step part of :func:`_loop_data` only (no Bode, root locus or zeros): what a verification run needs
    at a point without plots, its horizon and the linear prediction."""
    d = _local(grid_design, ij, method)
    n_ref, meas = _controller_io(d, specs)
    P = _plant_for(lin, ij, meas)
    cl_poles, t, y, yf = _closed_loop_steps(lin, ij, P, _ctrl_mats(d.system), n_ref, meas, d.analysis, specs)
    e = np.zeros(0)
    return LoopData(method, e, e, e, None, None, None, None, e, np.zeros((0, 0)), e, e, cl_poles, t, y, yf)


def _phase_crossover(f, mag, phase, gm_db) -> float | None:
    """Frequency [Hz] of the -180 deg (mod 360) crossing whose gain margin -|L| is closest to ``gm_db``."""
    best = None
    for k0 in range(-3, 2):
        level = -180.0 + 360.0 * k0
        idx = np.nonzero(np.diff(np.sign(phase - level)) != 0)[0]
        for n in idx:
            t = (level - phase[n]) / (phase[n + 1] - phase[n])
            fc = float(np.exp(np.log(f[n]) + t * (np.log(f[n + 1]) - np.log(f[n]))))
            m = float(mag[n] + t * (mag[n + 1] - mag[n]))
            cand = (abs(-m - gm_db), fc)
            best = cand if best is None or cand < best else best
    return None if best is None else best[1]


def _ctrl_mats(K):
    Ak, Bk, Ck, Dk = (np.asarray(M, float) for M in (K.A, K.B, K.C, K.D))
    nk = Ak.shape[0] if Ak.size else 0
    nw = Dk.reshape(1, -1).shape[1]
    Ak = Ak.reshape(nk, nk) if nk else np.zeros((0, 0))
    Bk = Bk.reshape(nk, nw) if nk else np.zeros((0, nw))
    Ck = Ck.reshape(1, nk) if nk else np.zeros((1, 0))
    return Ak, Bk, Ck, Dk.reshape(1, nw)


def _loop_ss(P, Ak, Bky, Ck, Dky) -> _SS:
    """L = -K_y P as one state space (loop broken at the plant input)."""
    Ap, Bp, Cp, Dp = P.A, P.B, P.C, P.D
    n, nk = Ap.shape[0], Ak.shape[0]
    A = np.block([[Ap, np.zeros((n, nk))], [Bky @ Cp, Ak]])
    B = np.vstack([Bp, Bky @ Dp])
    C = -np.hstack([Dky @ Cp, Ck])
    D = -Dky @ Dp
    return _SS(A, B, C, D)


def _step_horizon(a) -> float:
    st = getattr(a, "step", None)
    ts = _num(getattr(st, "settling_time_s", None))
    tr = _num(getattr(st, "rise_time_s", None))
    if ts:
        return min(max(1.5 * ts, 0.05), MAX_STEP_HORIZON_S)
    if tr:
        return min(max(10.0 * tr, 0.05), MAX_STEP_HORIZON_S)
    return 0.3


def _root_locus(P, Ak, Bk, Ck, Dk, n_ref, gains):
    """Closed-loop poles with the feedback part of the controller times ``k``, branches kept continuous."""
    from .analysis import closed_loop
    rows, prev = [], None
    for k in gains:
        Kk = _SS(Ak, np.hstack([Bk[:, :n_ref], k * Bk[:, n_ref:]]), Ck,
                 np.hstack([Dk[:, :n_ref], k * Dk[:, n_ref:]]))
        r = np.linalg.eigvals(closed_loop(P, Kk, n_ref)[0])
        if prev is not None:  # greedy matching to the previous gain
            order, used = [], set()
            for z in prev:
                dist = np.abs(r - z)
                if used:
                    dist[list(used)] = np.inf
                jx = int(np.argmin(dist))
                used.add(jx)
                order.append(jx)
            r = r[order]
        rows.append(r)
        prev = r
    return np.array(rows)


def _step(A, B, C, D, t):
    """Unit-step response on ``t``; an unstable loop overflows to inf/NaN quietly (the figure clips it)."""
    import warnings as _w
    from scipy.signal import lsim
    try:
        with np.errstate(all="ignore"), _w.catch_warnings():
            _w.simplefilter("ignore")
            _, y, _ = lsim((A, B, C, D), np.ones_like(t), t)
        return np.asarray(y, float).ravel()
    except Exception:
        return np.full(t.shape, np.nan)


def _scenario_kwargs(sc: dict, p: PointEntry, plant, horizon: float = 0.3) -> dict:
    """Config scenario (SI) -> make_scenario keywords, started at the point's position and load."""
    typ = sc["type"]
    kw: dict[str, Any] = {"start": float(sc.get("position", p.x_p)),
                          "load_force": float(p.F_ext - plant.load.force)}
    if "duration" in sc:
        kw["duration"] = float(sc["duration"])
    t0 = sc.get("time")
    if typ == "step":
        size = float(sc["size"])
        kw.update(size=abs(size), direction="extend" if size >= 0 else "retract")
        if t0 is not None:
            kw["t_step"] = float(t0)
        # a large step is slewed by the valve: give it the travel time at full opening twice over
        from .physics.valve import no_load_velocity
        a_a, _ = plant.areas
        v_max = float(no_load_velocity(plant.valve.rated_flow, plant.valve.rated_pressure_drop, a_a,
                                       plant.area_ratio, plant.supply.pressure, plant.supply.tank_pressure,
                                       size >= 0))
        slew = 2.0 * abs(size) / v_max if v_max > 0 else 0.0
        kw.setdefault("duration", kw.get("t_step", 0.0) + max(horizon, slew))
    elif typ in REFERENCE_STEPS:
        size = float(sc["size"])
        sig = REFERENCE_STEPS[typ]
        kw.update(size=abs(size), direction="extend" if size >= 0 else "retract", signal=sig,
                  base=_signal_at_rest(plant, p, sig))
        if t0 is not None:
            kw["t_step"] = float(t0)
        kw.setdefault("duration", kw.get("t_step", 0.0) + horizon)
        typ = "step"
    elif typ == "load_step":
        kw["force_step"] = float(sc["force"])
        kw["t_step"] = float(t0) if t0 is not None else 0.1 * horizon
        kw.setdefault("duration", kw["t_step"] + horizon)
    elif typ == "ramp":
        v = float(sc["velocity"])
        kw.update(rate=v, ramp_time=abs(float(sc["distance"]) / v) if v else None)
        if t0 is not None:
            kw["t_start"] = float(t0)
    elif typ == "sine":
        kw.update(amplitude=float(sc["amplitude"]), frequency=float(sc["frequency"]))
    else:
        kw.update({k: v for k, v in sc.items() if k not in ("type", "position", "time")})
    return kw


def sensor_from_config(sensor: dict | None):
    """(Sensor, seed) for the simulator from the config's ``verification.sensor`` (SI)."""
    from .sim.closed_loop import Sensor
    s = dict(sensor or {})
    pn = float(s.get("pressure_noise", 0.0) or 0.0)
    noise = {"x_p": float(s.get("position_noise", 0.0) or 0.0), "v_p": float(s.get("velocity_noise", 0.0) or 0.0),
             "p_A": pn, "p_B": pn, "p_L": pn}
    quant = {"x_p": float(s.get("position_resolution", 0.0) or 0.0)}
    sensor_obj = Sensor(noise_std={k: v for k, v in noise.items() if v > 0},
                        quantization={k: v for k, v in quant.items() if v > 0})
    return sensor_obj, int(s.get("seed", 0) or 0)


def _signal_at_rest(plant, p: PointEntry, signal: str) -> float:
    """Value of a controlled signal at the point's rest state (the reference before a step)."""
    if signal == "v_p":
        return 0.0
    if signal == "p_L":
        return float(p.p_L)
    from .plant import environment_force
    return float(environment_force(p.x_p, 0.0, plant.theta))


#: Step scenarios of the non-position loops -> the signal their reference is in.
REFERENCE_STEPS = {"velocity_step": "v_p", "speed_step": "v_p", "force_step": "F_L", "pressure_step": "p_L"}


def scenario_for(scenario: dict, p: PointEntry, plant, horizon: float = 0.3, signal: str = "x_p"):
    """The simulator's Scenario of a config scenario at point ``p`` of a loop on ``signal``.

    Loop-signal steps become steps of that signal; a load step or hold of a velocity, force or
    pressure loop holds the loop's own reference at its rest value.
    """
    from .sim.closed_loop import make_scenario
    kw = _scenario_kwargs(scenario, p, plant, horizon=horizon)
    if scenario["type"] in ("load_step", "hold") and signal != "x_p":
        kw.update(signal=signal, base=_signal_at_rest(plant, p, signal))
    return make_scenario("step" if scenario["type"] in REFERENCE_STEPS else scenario["type"], **kw)


def _simulate(plant, controller, scenario: dict, p: PointEntry, loop: LoopData | None, method,
              sensor=None, signal: str = "x_p") -> ScenarioTrace:
    from .sim.closed_loop import simulate
    sc = scenario_for(scenario, p, plant, float(loop.step_t[-1]) if loop is not None else 0.3, signal)
    sens, seed = sensor if sensor is not None else (None, 0)
    r = simulate(plant, controller, sc, sensor=sens, seed=seed)
    return _trace_from(r, scenario, p, loop, method)


def _trace_from(r, scenario, p, loop, method) -> ScenarioTrace:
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
    m = {k: _jsonable(v) for k, v in r.metrics().items()}
    if lin is not None:
        key = "max_deviation_from_linear_m" if sig == "x_p" else "max_deviation_from_linear"
        m[key] = float(np.max(np.abs(y - lin)))
    i_ps = info.get("p_S_index")
    return ScenarioTrace(method, scenario.get("type", "?"), scenario_label(scenario, info.get("is_motor", False)),
                         t, x[:, 0],
                         np.asarray(r.r), lin, x[:, 2], x[:, 3], np.asarray(r.u), m, signal=sig, y=y,
                         p_S=None if i_ps is None else x[:, int(i_ps)].copy())


def _jsonable(v):
    if isinstance(v, np.generic):
        return v.item()
    return v


def scenario_label(s: dict, motor: bool = False) -> str:
    """Short human label of a scenario dict (SI floats); ``motor``: angles and torques."""
    typ = s.get("type", "?")
    if typ == "step" and motor:
        return f"step {float(s.get('size', 0.0)) * 180 / np.pi:+.1f} deg"
    if typ == "step":
        return f"step {float(s.get('size', 0.0)) * 1e3:+.1f} mm"
    if typ == "load_step" and motor:
        return f"load-torque step {float(s.get('force', 0.0)):+.3g} N m"
    if typ == "load_step":
        return f"load step {float(s.get('force', 0.0)) / 1e3:+.1f} kN"
    if typ == "velocity_step":
        return f"velocity step {float(s.get('size', 0.0)) * 1e3:+.0f} mm/s"
    if typ == "speed_step":
        return f"speed step {float(s.get('size', 0.0)) * 60 / (2 * np.pi):+.0f} rpm"
    if typ == "force_step":
        return f"force step {float(s.get('size', 0.0)) / 1e3:+.2f} kN"
    if typ == "pressure_step":
        return f"pressure step {float(s.get('size', 0.0)) / 1e5:+.1f} bar"
    if typ == "ramp":
        return f"ramp {float(s.get('velocity', 0.0)) * 1e3:+.0f} mm/s"
    if typ == "sine":
        return f"sine {float(s.get('amplitude', 0.0)) * 1e3:.1f} mm, {float(s.get('frequency', 0.0)):g} Hz"
    if typ == "chirp":
        return (f"chirp {float(s.get('amplitude', 0.0)) * 1e3:.1f} mm, {float(s.get('f0', 0.0)):g} ... "
                f"{float(s.get('f1', 0.0)):g} Hz")
    return str(typ).replace("_", " ")


def _local_checks(plant, lin, designs, points, controllers, warnings, prog):
    """Small nonlinear step of each local design at its own point, within a time budget."""
    from .sim.closed_loop import make_scenario, simulate
    t0 = time.perf_counter()
    total = len(points) * len(controllers)
    done = 0
    size = LOCAL_STEP_FRACTION * float(plant.cylinder.stroke)
    for p in points:
        for c in controllers:
            d = _local(designs[c], p.grid_index, c)
            sc = {"type": "step", "size": size if p.grid_index[0] < lin.shape[0] - 1 else -size}
            try:
                kw = _scenario_kwargs(sc, p, plant, horizon=_step_horizon(d.analysis))
                r = simulate(plant, d.controller, make_scenario("step", **kw))
                m = r.metrics()
                p.designs[c].nonlinear = {k: _jsonable(m[k]) for k in _LOCAL_KEYS if k in m}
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


# =============================================================================
# Output writing (atomic)
# =============================================================================
OUTPUT_FILES = ("results.json", "linear_models.npz", "linear_models.mat", "gains.csv")


def write_outputs(result: RunResult, out_dir: str | os.PathLike, formats: Sequence[str] = ("html", "pdf"),
                  timer: _Timer | None = None) -> Path:
    """Write every output into a temporary sibling of ``out_dir``, then swap it into place.

    :func:`servo_design.outputs.atomic_folder`: ``out_dir`` is checked first
    (it may hold only what an earlier run wrote, unchanged), the new folder
    gets a manifest and replaces it in one atomic step; on any failure the
    temporary folder is removed and ``out_dir`` is untouched.
    """
    from .outputs import atomic_folder, check_target
    out = check_target(out_dir, option="output folder")
    with atomic_folder(out, kind="run") as tmp:
        _write_all(result, tmp, formats, timer or _Timer())
    return out


def _nonfinite_summary(paths: list[str]) -> list[str]:
    """One warning per kind of non-finite value (indices folded), instead of one per value."""
    import re
    groups: dict[str, int] = {}
    for p in paths:
        key = re.sub(r"\[\d+\]", "[*]", p.split(" = ")[0].replace("results.json: ", ""))
        groups[key] = groups.get(key, 0) + 1
    out = []
    for key, n in groups.items():
        places = f"{n} place{'s' if n > 1 else ''}"
        if key.endswith(("settling_time_s", "rise_time_s", "overshoot_pct")):
            # step figures of a run that did not settle in its simulated time, or of a scenario
            # that has none (a load step has no rise or overshoot): no number exists
            out.append(f"results.json: {key} is undefined or not reached within the simulated time at {places} "
                       "(null)")
        else:
            out.append(f"results.json: {key} is not finite (NaN/inf) at {places}; written as null")
    return out


def _confined(folder: Path, name: str) -> Path:
    """``folder/name``, refusing any name that would leave ``folder``."""
    p = (folder / name).resolve()
    if folder.resolve() not in p.parents:
        raise ValueError(f"output path {name!r}: expected a path inside {folder}")
    return p


def _write_all(result: RunResult, folder: Path, formats, timer: _Timer) -> None:
    from . import report
    from .report import plots
    figdir = _confined(folder, "figures")
    figdir.mkdir()
    with timer("figures"):
        figures = plots.make_figures(result, figdir)
    nonfinite: list[str] = []
    clean = sanitize(result.to_json(), nonfinite)
    warnings = list(result.warnings) + _nonfinite_summary(nonfinite)
    clean["warnings"] = _dedupe(warnings)
    result.warnings = clean["warnings"]
    with timer("results.json, models, gains"):
        with open(_confined(folder, "results.json"), "w", encoding="utf-8") as fh:
            json.dump(clean, fh, indent=1, allow_nan=False)
        _write_models(result, folder)
        _write_gains_csv(result, _confined(folder, "gains.csv"))
    for f in formats:
        with timer(f"report {f}"):
            report.render_report(result, figures, folder, formats=(f,))
    # run timings vary from run to run: beside results.json, so that it stays byte-identical
    with open(_confined(folder, "timings.json"), "w", encoding="utf-8") as fh:
        json.dump(sanitize({**dict(result.timings), **dict(timer.times)}), fh, indent=1, allow_nan=False)


def _write_models(result: RunResult, folder: Path) -> None:
    lin = result.linear_grid
    if lin is None:
        return
    lin = _with_measured_outputs(lin, result)
    ctrl = {k: v for arrays in result.controller_exports.values() for k, v in arrays.items()}
    lin.save_npz(_confined(folder, "linear_models.npz"))
    lin.save_mat(_confined(folder, "linear_models.mat"), extra=ctrl)
    if ctrl:
        np.savez_compressed(_confined(folder, "controllers.npz"), **ctrl)


def _with_measured_outputs(lin, result: RunResult):
    """The grid with a C/D row for every signal a controller measures (x_p first), named in ``outputs``."""
    names = list(lin.outputs)
    for arrays in result.controller_exports.values():
        for s in arrays[next(k for k in arrays if k.endswith("_inputs"))][1:]:
            if str(s) not in names:
                names.append(str(s))
    if names == list(lin.outputs):
        return lin
    from .linearization import Scaling
    n = lin.A.shape[-1]
    rows, scales = [], []
    for s in names:
        if s in lin.outputs:
            k = list(lin.outputs).index(s)
            rows.append(lin.C[..., k, :]), scales.append(lin.scaling.y[k])
        elif s in lin.states:
            k = list(lin.states).index(s)
            rows.append(np.broadcast_to(np.eye(n)[k], lin.A.shape[:2] + (n,))), scales.append(lin.scaling.x[k])
        else:           # p_L, F_L, p_S: the grid's signal rows, scaled as pressures or forces
            rows.append(np.broadcast_to(np.asarray(lin.rows[s], float), lin.A.shape[:2] + (n,)))
            scales.append(lin.scaling.u[1] if s == "F_L" else lin.scaling.x[list(lin.states).index("p_A")])
    C = np.stack(rows, axis=-2)
    D = np.zeros(C.shape[:-1] + (lin.B.shape[-1],))
    import dataclasses
    return dataclasses.replace(lin, C=C, D=D, outputs=tuple(names),
                               scaling=Scaling(lin.scaling.x, lin.scaling.u, np.asarray(scales, float)),
                               y0=None, _cache={})


def _write_gains_csv(result: RunResult, path: Path) -> None:
    with open(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        load_col = "p_L_Pa" if result.load_axis == "p_L" else "F_ext_N"
        w.writerow(["controller", "index", "i", "j", "x_p_m", load_col, "gain", "value"])
        for c in result.controllers:
            for p in result.points:
                d = p.designs.get(c)
                if d is None:
                    continue
                load = p.p_L if result.load_axis == "p_L" else p.F_ext
                for k, v in d.gains.items():
                    w.writerow([c, p.index, p.grid_index[0], p.grid_index[1], repr(p.x_p), repr(load), k, repr(v)])


# =============================================================================
# Per-point design loop (used only while servo_design.design has no design_grid)
# =============================================================================
class _PointwiseDesign:
    """One design per grid point with the per-point design functions; schedule by stacking."""

    def __init__(self, lin, specs, method):
        from . import design as dz
        nx, nl = lin.shape
        if method in ("pid", "pi", "p") and hasattr(dz, "design_pid"):
            fn = lambda m: dz.design_pid(m, specs, kind=method)  # noqa: E731
        else:
            raise ValueError(f"controller {method!r}: no design function available in servo_design.design")
        self.lin, self.specs, self.method = lin, specs, method
        self.points = {(i, j): fn(lin.model(i, j)) for i in range(nx) for j in range(nl)}

    def point(self, ij, method):
        return self.points[tuple(ij)]

    def schedule(self):
        """Multilinear interpolation of the stacked local controller matrices over (x_p, p_L)."""
        from .controller import DiscreteController
        nx, nl = self.lin.shape
        c0 = self.points[(0, 0)].controller
        mats = [np.array([[getattr(self.points[(i, j)].controller, m) for j in range(nl)] for i in range(nx)])
                for m in ("Ad", "Bd", "Cd", "Dd")]
        axis = np.asarray(self.lin.ops.p_L[0, :], float)
        if nl > 1 and np.all(np.diff(axis) > 0):
            sched, grid = ("x_p", "p_L"), (np.asarray(self.lin.positions, float), axis)
        else:
            sched, grid = ("x_p",), (np.asarray(self.lin.positions, float),)
            mats = [M[:, 0] for M in mats]
        return DiscreteController(f"{self.method}_scheduled", c0.sample_time, c0.inputs, *mats, schedule=sched,
                                  schedule_grid=grid, u_limit=c0.u_limit, u_offset=c0.u_offset, Aw=c0.Aw)


# =============================================================================
# results.json schema (a validator for the subset of JSON Schema it uses)
# =============================================================================
SCHEMA_PATH = Path(__file__).parent / "data" / "results_schema.json"

_JSON_TYPES = {"object": dict, "array": list, "string": str, "boolean": bool, "null": type(None)}


def results_schema() -> dict[str, Any]:
    """The JSON schema of results.json (servo_design/data/results_schema.json)."""
    return json.loads(SCHEMA_PATH.read_text(encoding="utf-8"))


def _is_type(v, t: str) -> bool:
    if t == "number":
        return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
    if t == "integer":
        return isinstance(v, int) and not isinstance(v, bool)
    return isinstance(v, _JSON_TYPES[t])


def validate_json(value: Any, schema: dict[str, Any], path: str = "$") -> list[str]:
    """Errors of ``value`` against ``schema`` (keywords: type, enum, minimum, required,
    properties, additionalProperties, items). An empty list means valid."""
    errs: list[str] = []
    types = schema.get("type")
    if types is not None:
        types = [types] if isinstance(types, str) else list(types)
        if not any(_is_type(value, t) for t in types):
            return [f"{path}: {type(value).__name__} {str(value)[:40]!r}: expected {' or '.join(types)}"]
    if "enum" in schema and value not in schema["enum"]:
        errs.append(f"{path}: {value!r}: expected one of {schema['enum']}")
    if "minimum" in schema and _is_type(value, "number") and value < schema["minimum"]:
        errs.append(f"{path}: {value!r}: expected >= {schema['minimum']}")
    if isinstance(value, dict):
        for k in schema.get("required", []):
            if k not in value:
                errs.append(f"{path}: missing required key {k!r}")
        props = schema.get("properties", {})
        extra = schema.get("additionalProperties")
        for k, v in value.items():
            if k in props:
                errs += validate_json(v, props[k], f"{path}.{k}")
            elif isinstance(extra, dict):
                errs += validate_json(v, extra, f"{path}.{k}")
            elif extra is False:
                errs.append(f"{path}: unexpected key {k!r}")
    if isinstance(value, list) and isinstance(schema.get("items"), dict):
        for i, v in enumerate(value):
            errs += validate_json(v, schema["items"], f"{path}[{i}]")
    return errs
