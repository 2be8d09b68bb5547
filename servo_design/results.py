"""The result model of a design run: plain dataclasses the workflow fills and the report reads,
and the results.json schema check.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np



SCHEMA_VERSION = "2.1"


CONTROLLER_LABELS = {"pid": "PID", "pi": "PI", "p": "P", "lqi": "LQI", "lqr": "LQR",
                     "state_feedback": "State feedback"}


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
    sensitivity_peak: float | None = None
    disk_margin: float | None = None
    robustness: dict[str, Any] | None = None
    #: Every failed verdict item: {category (servo_design.verdict.CATEGORIES), text, severity}.
    failures: list[dict[str, Any]] = field(default_factory=list)
    #: The nonlinear verdict per scenario: [{scenario, label, met, failures (texts)}].
    scenarios: list[dict[str, Any]] = field(default_factory=list)

    @property
    def failed_keys(self) -> list[str]:
        """Spec keys (phase_margin, gain_margin, bandwidth, ...) of :attr:`failed_specs`."""
        return failed_keys(self.failed_specs)

    @property
    def failed_categories(self) -> list[str]:
        """The categories (linear, sampled, nonlinear, robustness, schedule) of :attr:`failures`."""
        return unique([f["category"] for f in self.failures]) or (["linear"] if self.failed_specs else [])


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
    #: |T_ry| [dB] on ``freq_hz``: reference to controlled output, the closed loop of the bandwidth.
    cl_mag_db: np.ndarray | None = None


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
    #: The sinestream check of the linear plant here (servo_design.analysis.frequency_check.FrequencyCheck).
    frequency_check: Any = None
    reason: str = ""                        # why it is a detail point (corner, worst of PID, fails: ...)


@dataclass
class VerificationRun:
    """The metrics of one nonlinear verification run (any grid point; traces are kept at detail points only)."""

    point: int
    controller: str
    scenario: str
    label: str
    metrics: dict[str, Any]
    signal: str = "x_p"
    failures: list[dict[str, Any]] = field(default_factory=list)   # servo_design.verdict.Failure dicts


@dataclass
class MidpointRun:
    """A nonlinear run of a scheduled controller at a new point of the refined grid (between grid points).

    ``refined_index``: its (a, b) in the refined grid (grid point (i, j) sits at (2i, 2j));
    ``neighbours``: the flat indices of the grid points its failures count against.
    """

    refined_index: tuple[int, int]
    neighbours: list[int]
    x_p: float
    p_L: float
    F_ext: float
    controller: str
    scenario: str
    label: str
    metrics: dict[str, Any]
    failures: list[dict[str, Any]] = field(default_factory=list)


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
    unstated: list[dict[str, Any]] = field(default_factory=list)  # values the config did not state (defaults)
    linear_grid: Any = field(default=None, repr=False)
    controller_exports: dict[str, dict[str, np.ndarray]] = field(default_factory=dict, repr=False)
    runs: list[VerificationRun] = field(default_factory=list)   # every verification run, all grid points
    midpoints: list[MidpointRun] = field(default_factory=list)  # the runs between grid points
    #: The loop of every controller at every grid point (the family figures): point index -> controller -> loop.
    loops: dict[int, dict[str, LoopData]] = field(default_factory=dict, repr=False)
    #: The first reference-step run of every controller at every grid point: index -> controller -> trace.
    family_steps: dict[int, dict[str, ScenarioTrace]] = field(default_factory=dict, repr=False)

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
                # "met" follows the verdict of the loop these values come from (linear and sampled),
                # the same strict rule, not a re-comparison; the nonlinear runs have their own rows
                met = len(vals) == len(entries) and not any(
                    s["key"] in lk or "stability" in lk for lk in (loop_keys(d) for _, d in entries))
                specs.append({**s, "worst": v, "worst_index": i, "met": met})
            worst = worst_point(entries)
            from .verdict import category_counts, nonlinear_rows
            spec_si = ((self.parameters or {}).get("design") or {}).get("specs") or {}
            rows.append({"controller": c, "label": CONTROLLER_LABELS.get(c, c), "n_points": len(entries),
                         "n_pass": n_pass, "specs": specs, "worst_index": worst,
                         "categories": category_counts([(p.index, d) for p, d in entries]),
                         "robust_worst": robust_worst(entries),
                         "nonlinear": nonlinear_rows([r for r in self.verification_runs if r.controller == c],
                                                     spec_si, self.is_motor)})
        return rows

    def to_json(self) -> dict[str, Any]:
        """The results.json document (not yet sanitized of NaN/inf; see :func:`sanitize`)."""
        pos = [float(v) for v in self.grid["positions"]]
        grid = {"positions": pos, "shape": list(self.shape),
                "load_axis": self.load_axis,
                "load_pressures": None if self.load_axis != "p_L" else [float(v) for v in self.grid["loads"]],
                "load_forces": None if self.load_axis != "F_ext" else [float(v) for v in self.grid["loads"]]}
        checks = {d.index: d.frequency_check.as_dict() for d in self.details if d.frequency_check is not None}
        return {
            "schema_version": SCHEMA_VERSION,
            "name": self.name,
            "description": self.description,
            "provenance": {"config_sha256": self.config_sha256, "created": self.created, "versions": self.versions},
            "parameters": self.parameters,
            "unstated": [{k: u[k] for k in ("path", "value", "source")} for u in self.unstated],
            "derived": self.derived,
            "grid": grid,
            "specs": [{k: s[k] for k in ("key", "label", "target", "unit", "kind")} for s in self.specs],
            "controllers": list(self.controllers),
            "all_specs_met": self.all_specs_met,
            "operating_points": [dict(point_json(p), frequency_check=checks.get(p.index)) for p in self.points],
            "summary": [{"controller": r["controller"], "n_points": r["n_points"], "n_pass": r["n_pass"],
                         "worst_index": r["worst_index"], "categories": r["categories"],
                         "robust_worst": r["robust_worst"], "nonlinear": r["nonlinear"],
                         "specs": [{"key": s["key"], "worst": s["worst"], "worst_index": s["worst_index"],
                                    "met": s["met"]} for s in r["specs"]]} for r in self.summary()],
            "between_points": self.between_points,
            "verification": [{"point": v.point, "controller": v.controller, "scenario": v.scenario,
                              "label": v.label, "met": not v.failures,
                              "failures": [f["text"] for f in v.failures], "metrics": v.metrics}
                             for v in self.verification_runs],
            "midpoints": [{"refined_index": list(m.refined_index), "neighbours": list(m.neighbours), "x_p": m.x_p,
                           "p_L": m.p_L, "F_ext": m.F_ext, "controller": m.controller, "scenario": m.scenario,
                           "label": m.label, "met": not m.failures, "failures": [f["text"] for f in m.failures],
                           "metrics": m.metrics} for m in self.midpoints],
            "detail_points": [d.index for d in self.details],
            "warnings": list(self.warnings),
        }


#: Units of tuning knobs that have one (the rest are dimensionless).
_KNOB_UNITS = {"w_hp": "rad/s"}


def _per(unit: str, extra: str = "") -> str:
    """``1/unit`` (times ``extra``), bracketed when ``unit`` is compound."""
    u = f"({unit})" if any(c in unit for c in "/* ") else unit
    if extra:
        return f"1/({unit} {extra})"
    return "-" if unit == "-" else ("s" if unit == "1/s" else f"1/{u}")


def is_tuning_knob(name: str) -> bool:
    """True for a design knob (set-point weight, weight scales, ...), not a gain of the law
    (:data:`servo_design.design.schedule.TUNING_KNOBS`)."""
    from .design.schedule import TUNING_KNOBS
    return name in TUNING_KNOBS


def split_knobs(table: dict) -> tuple[dict, dict]:
    """``table`` (name -> value, e.g. a schedule or a design's gains) split into the gains of the
    law and the tuning knobs (:func:`is_tuning_knob`), each in the table's order."""
    knobs = {n: v for n, v in table.items() if is_tuning_knob(n)}
    return {n: v for n, v in table.items() if n not in knobs}, knobs


def gain_unit(name: str, controlled: str = "x_p", motor: bool = False) -> str:
    """SI unit of a gain or tuning knob from its name; the valve command u_v is dimensionless.

    PID gains act on the error of the controlled signal (position: Kp [1/m], Ki [1/(m s)],
    Kd [s/m], Tf [s]); ``K_<signal>`` is 1/(unit of the signal); ``K_i`` like Ki and ``k_r``
    like Kp; the pressure feedback ``K_pL`` [1/Pa]; tuning knobs are dimensionless except the
    high-pass corner ``w_hp`` [rad/s].
    """
    from .linearization import OUTPUT_NAMES, signal_unit
    # the signals a gain can act on are the measurable outputs; anything else has no unit here
    units = {s: signal_unit(s, motor) for s in OUTPUT_NAMES}
    su = units.get(controlled, "SI")
    if is_tuning_knob(name):
        return _KNOB_UNITS.get(name, "-")
    if name in ("Kp", "k_r"):
        return _per(su)
    if name in ("Ki", "K_i"):
        return _per(su, "s")
    if name == "Kd":
        return f"s/({su})" if any(c in su for c in "/* ") else f"s/{su}"
    if name == "Tf":
        return "s"
    if name == "K_pL":                  # the load-pressure feedback of a PID, whatever the loop
        return "1/Pa"
    if name.startswith("K_") and name[2:] in units:
        return _per(units[name[2:]])
    return "SI"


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
    if key == "sensitivity_peak":
        return _worse_max(d.sensitivity_peak, sm.get("sensitivity_peak"))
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


def _worse_max(a, b):
    vals = [v for v in (a, b) if v is not None]
    return max(vals) if vals else None


def severity_key(d: DesignEntry) -> tuple:
    """Sort key of a design's verdict, most severe first: failed categories (more first), the largest
    severity of its failures (achieved / limit, larger first), the number of failed items, |PM|."""
    sev = max((float(f.get("severity", 0.0)) for f in d.failures), default=0.0)
    pm = abs(d.phase_margin_deg) if d.phase_margin_deg is not None else -1e9
    return (d.meets_specs, -len(d.failed_categories), -sev, -len(d.failed_specs), pm)


def worst_point(entries) -> int | None:
    """Index of the worst point of one controller's (point, design) ``entries``.

    The failing point with the most failed verdict categories, then the largest severity (how far
    its worst item is off the spec), then the most failed items, then the smallest |phase margin|;
    without failing points, the point of smallest |phase margin|. Ties: the lower index.
    """
    if not entries:
        return None
    return min(entries, key=lambda pd: (severity_key(pd[1]), pd[0].index))[0].index


def point_json(p: PointEntry) -> dict[str, Any]:
    return {"index": p.index, "grid_index": list(p.grid_index), "x_p": p.x_p, "p_L": p.p_L, "p_A": p.p_A,
            "p_B": p.p_B, "x_v": p.x_v, "F_ext": p.F_ext, "natural_frequency_hz": p.natural_frequency_hz,
            "damping_ratio": p.damping_ratio,
            "poles": [[float(z.real), float(z.imag)] for z in np.asarray(p.poles).ravel()],
            "valve_coefficients": dict(p.valve_coefficients),
            "designs": {c: {"gains": d.gains, "gain_margin_db": d.gain_margin_db,
                            "phase_margin_deg": d.phase_margin_deg, "crossover_hz": d.crossover_hz,
                            "crossings": d.crossings, "sensitivity_peak": d.sensitivity_peak,
                            "disk_margin": d.disk_margin, "robustness": d.robustness,
                            "bandwidth_hz": d.bandwidth_hz, "step": d.step, "sampled": d.sampled,
                            "nonlinear": d.nonlinear, "nonlinear_verdict": list(d.scenarios),
                            "meets_specs": d.meets_specs, "failed_specs": list(d.failed_specs),
                            "failures": [{"category": f["category"], "text": f["text"]} for f in d.failures]}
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


def num_or_none(v) -> float | None:
    """Finite float or None."""
    if v is None:
        return None
    try:
        f = float(v)
    except (TypeError, ValueError):
        return None
    return f if math.isfinite(f) else None


def dedupe(items: list[str]) -> list[str]:
    seen, out = set(), []
    for w in items:
        if w not in seen:
            seen.add(w)
            out.append(w)
    return out


def unique(seq):
    out = []
    for s in seq:
        if s not in out:
            out.append(s)
    return out


_FAILED_KEYS = (("phase margin", "phase_margin"), ("gain margin", "gain_margin"), ("bandwidth", "bandwidth"),
                ("crossover", "crossover"), ("overshoot", "overshoot"), ("settling", "settling_time"),
                ("sensitivity", "sensitivity_peak"), ("unstable", "stability"))


def loop_keys(d: DesignEntry) -> list[str]:
    """Spec keys failed by the linear and sampled loop of a design (not its nonlinear runs)."""
    if not d.failures:
        return failed_keys(d.failed_specs)
    return failed_keys([f["text"] for f in d.failures if f["category"] in ("linear", "sampled")])


def failed_keys(failed: Sequence[str]) -> list[str]:
    """Spec keys named by the design layer's human-readable failure texts."""
    out = []
    for text in failed:
        low = text.lower()
        hit = [k for word, k in _FAILED_KEYS if word in low]
        out += hit if hit else ["other"]
    return dedupe(out)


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


def robust_worst(entries) -> dict[str, Any] | None:
    """The worst robustness corner over the grid (results.json ``summary[].robust_worst``): the
    smallest |PM| (signed), the smallest |GM_dB| (signed) and the largest Ms over every point's
    stable corners, each with its point index and corner label; None without a robustness check."""
    rows = [(p.index, d.robustness) for p, d in entries if getattr(d, "robustness", None)]
    if not rows:
        return None
    out: dict[str, Any] = {}
    for key, pick, mag in (("phase_margin_deg", min, abs), ("gain_margin_db", min, abs),
                           ("sensitivity_peak", max, lambda v: v)):
        vals = [(r[key], i, r.get(key.rsplit("_", 1)[0] + "_corner") if key != "sensitivity_peak"
                 else r.get("sensitivity_peak_corner")) for i, r in rows if r.get(key) is not None]
        if vals:
            v, i, corner = pick(vals, key=lambda t: mag(t[0]))
            out[key] = {"value": v, "index": i, "corner": corner}
    return out or None
