"""One verdict per (controller, grid point): the linear, sampled, nonlinear, robustness and
schedule checks in one pass/fail rule, each failure named with its category and figures.

The judgement layer between the analyses and the result model. It reads what the analyses
computed (the design layer's linear and sampled failures, the metrics of the nonlinear runs,
the between-point checks) and adds no tolerance: a spec holds when the unrounded value meets it.

Definitions used on the nonlinear traces (:func:`trace_checks`):

- The *tail* is the last third of the trace after its last event (the last change of the
  reference or of the external force). The checks on it need a quiet tail: reference and force
  constant; a ramp, sine or chirp still moving there gets only the divergence check of
  non-finite values.
- The *significance* of an oscillation or drift is the settling band (2 % of the step) of a
  step, the recovery band of a load step (``design.specs.load_step_recovery_band`` of its peak
  deviation, default 10 %), at least the sensor's
  noise (3 standard deviations) plus its resolution.
- *Limit cycle*: over the two halves of the tail, the error's half peak-to-peak amplitude in
  the second half exceeds the significance, is at least :data:`LIMIT_CYCLE_RATIO` of the first
  half's (the envelope does not decay) and the error crosses its mean at least four times there
  (two periods at least: an oscillation, not a creep).
- *Divergence*: a non-finite value; or an envelope growing by :data:`DIVERGENCE_GROWTH` or more
  from the first to the second half of the tail (beyond the significance); or the mean error
  moving away from the reference by more than the significance between the two halves.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Iterable, Sequence

import numpy as np

from .design.specs import LOAD_RECOVERY_BAND
from .results import num_or_none as _num

#: Failure categories, in the order the report lists them.
CATEGORIES = ("linear", "sampled", "nonlinear", "robustness", "schedule")

#: Second-half over first-half envelope of the tail at or above which an oscillation "does not decay".
LIMIT_CYCLE_RATIO = 0.9
#: Envelope growth over the tail's halves at or above which the trace diverges.
DIVERGENCE_GROWTH = 1.5
#: Settling band of a step (fraction of the step size; as servo_design.sim.result.step_metrics).
SETTLING_BAND = 0.02
#: Scenario types whose reference steps (judged for overshoot, settling and steady error).
STEP_TYPES = ("step", "velocity_step", "speed_step", "force_step", "pressure_step")
#: Severity of a failure without a ratio to its limit (divergence, limit cycle, solver failure, ...).
SEVERE = 1e3


@dataclass(frozen=True)
class Failure:
    """One failed verdict item.

    Attributes
    ----------
    category : str
        One of :data:`CATEGORIES`.
    text : str
        Human-readable, with its source and figures, e.g. "nonlinear step +5.0 mm: did not
        settle within 0.900 s (spec 0.300 s)".
    severity : float
        How far off (achieved / limit for a max spec, limit / achieved for a min spec;
        :data:`SEVERE` for a failure without a ratio); the worst point has the largest.
    """

    category: str
    text: str
    severity: float = SEVERE

    def as_dict(self) -> dict[str, Any]:
        return {"category": self.category, "text": self.text, "severity": float(self.severity)}


# =============================================================================
# Linear and sampled failures of the design layer
# =============================================================================
def category_of(text: str) -> str:
    """Category of a failure text of the design layer or the analyses (by its prefix)."""
    low = text.lower()
    for cat in ("sampled", "robustness", "schedule", "nonlinear"):
        if low.startswith(cat):
            return cat
    return "linear"


def design_failures(texts: Iterable[str]) -> list[Failure]:
    """The design layer's failure texts (linear and sampled loop) as :class:`Failure` items."""
    return [Failure(category_of(t), t, _severity_of_text(t)) for t in texts]


def _severity_of_text(text: str) -> float:
    """``a op b`` in a failure text (:func:`servo_design.design.specs.shown`) as a ratio >= 1."""
    import re
    m = re.search(r"(-?[\d.]+(?:e[-+]?\d+)?)\s*\S*\s*([<>])\s*(-?[\d.]+(?:e[-+]?\d+)?)", text)
    if not m:
        return SEVERE
    a, op, b = abs(float(m.group(1))), m.group(2), abs(float(m.group(3)))
    if op == ">":
        return a / b if b > 0 else SEVERE
    return b / a if a > 0 else SEVERE


# =============================================================================
# Scenario horizon
# =============================================================================
def required_horizon(specs, linear_settling: float | None, duration: float | None, cap: float) -> float:
    """Time a scenario must run after its event [s]: max(3 x the settling spec, 3 x the linear
    settling time, its own duration), at most ``cap``.

    A linear step that does not settle (None) asks for the cap.
    """
    want = [3.0 * specs.settling_time if specs.settling_time is not None else 0.0,
            3.0 * linear_settling if linear_settling is not None and math.isfinite(linear_settling) else cap,
            duration or 0.0]
    return float(min(max(max(want), 0.05), cap))


# =============================================================================
# Trace checks: limit cycle, divergence, load-step deviation and recovery
# =============================================================================
def trace_checks(t, y, r, force=None, step_size: float | None = None, load_step: bool = False,
                 floor: float = 0.0, recovery_band: float = LOAD_RECOVERY_BAND) -> dict[str, Any]:
    """Oscillation, divergence and load-step figures of one nonlinear trace (module docstring).

    Parameters
    ----------
    t, y, r : array (n,)
        Time [s], controlled signal and its reference [SI].
    force : array (n,), optional
        External force [N] (a change is an event, like a change of ``r``).
    step_size : float, optional
        Reference step of a step scenario [SI] (its settling band is the significance).
    load_step : bool
        A load step: adds ``load_peak_deviation`` and ``load_recovery_time_s``.
    floor : float
        Smallest significant amplitude [SI] (sensor noise and resolution).
    recovery_band : float
        Recovery band of a load step, as a fraction of its peak deviation
        (``DesignSpecs.load_step_recovery_band``).

    Returns
    -------
    dict
        ``diverged``, ``limit_cycle`` (bool), ``tail_amplitude`` (half peak-to-peak of the
        error over the tail's second half), ``envelope_ratio`` (second over first half),
        ``oscillation_hz``, ``quiet_tail`` (bool), and for a load step ``load_peak_deviation``
        [SI] and ``load_recovery_time_s`` (NaN if it does not recover).
    """
    t, y, r = (np.asarray(a, float) for a in (t, y, r))
    out: dict[str, Any] = {"diverged": False, "limit_cycle": False, "tail_amplitude": float("nan"),
                           "envelope_ratio": float("nan"), "oscillation_hz": float("nan"), "quiet_tail": False}
    if not (np.all(np.isfinite(y)) and np.all(np.isfinite(r))):
        out["diverged"] = True
        return out
    n = t.size
    if n < 12:
        return out
    f = np.zeros(n) if force is None else np.asarray(force, float)
    tol_r = 1e-12 * max(float(np.max(np.abs(r))), 1e-300)
    tol_f = 1e-12 * max(float(np.max(np.abs(f))), 1e-300)
    changes = np.flatnonzero((np.abs(np.diff(r)) > tol_r) | (np.abs(np.diff(f)) > tol_f))
    k_ev = int(changes[-1]) + 1 if changes.size else 0
    e = y - r
    sig = floor
    if load_step:
        y0 = y[max(k_ev - 1, 0)]
        dev = np.abs(y[k_ev:] - y0)
        peak = float(np.max(dev)) if dev.size else 0.0
        out["load_peak_deviation"] = peak
        out["load_recovery_time_s"] = _recovery(t[k_ev:], dev, recovery_band * peak)
        sig = max(sig, recovery_band * peak)
    if step_size:
        sig = max(sig, SETTLING_BAND * abs(step_size))
    k0 = k_ev + (2 * (n - k_ev)) // 3
    if n - k0 < 8:
        return out
    quiet = bool(np.ptp(r[k0:]) <= tol_r and np.ptp(f[k0:]) <= tol_f)
    out["quiet_tail"] = quiet
    km = (k0 + n) // 2
    h1, h2 = e[k0:km], e[km:]
    a1, a2 = 0.5 * float(np.ptp(h1)), 0.5 * float(np.ptp(h2))
    out["tail_amplitude"] = a2
    out["envelope_ratio"] = a2 / a1 if a1 > 0 else (math.inf if a2 > 0 else 1.0)
    if not quiet or sig <= 0:
        return out
    c = h2 - float(np.mean(h2))
    crossings = int(np.count_nonzero(np.diff(np.signbit(c)) != 0))
    # frequency from the crossings of the mean over the whole tail: first to last, half a period apart
    k = np.flatnonzero(np.diff(np.signbit(e[k0:] - float(np.mean(h2)))) != 0)
    if k.size >= 2 and t[k0 + k[-1]] > t[k0 + k[0]]:
        out["oscillation_hz"] = (k.size - 1) / (2.0 * float(t[k0 + k[-1]] - t[k0 + k[0]]))
    grows = a2 > sig and a2 >= DIVERGENCE_GROWTH * a1
    drifts = abs(float(np.mean(h2))) - abs(float(np.mean(h1))) > sig
    out["diverged"] = bool(grows or drifts)
    out["limit_cycle"] = bool(not out["diverged"] and a2 > sig and a2 >= LIMIT_CYCLE_RATIO * a1
                              and crossings >= 4)
    return out


def _recovery(t, dev, band) -> float:
    """Time from ``t[0]`` until ``dev`` stays within ``band`` [s]; NaN if it does not by the end."""
    if t.size == 0:
        return float("nan")
    outside = np.flatnonzero(dev > band)
    if outside.size == 0:
        return 0.0
    if outside[-1] >= t.size - 1:
        return float("nan")
    return float(t[outside[-1] + 1] - t[0])


# =============================================================================
# Judging one nonlinear run
# =============================================================================
def run_failures(metrics: dict[str, Any], scenario: dict[str, Any], label: str, specs, horizon: float | None = None,
                 where: str = "nonlinear", unit: tuple[str, float] = ("", 1.0)) -> list[Failure]:
    """The failures of one nonlinear run against the specs (no tolerance, unrounded values).

    Parameters
    ----------
    metrics : dict
        Its metrics (:func:`servo_design.sim.result.compute_metrics` plus :func:`trace_checks`).
    scenario : dict
        The config scenario (SI), ``type`` and ``size`` read.
    label : str
        Its label, e.g. "step +5.0 mm".
    specs : DesignSpecs
    horizon : float, optional
        Time the run lasted after its event [s] (named when it did not settle).
    where : str
        Prefix of the texts ("nonlinear" at grid points; "schedule: nonlinear at <midpoint>").
    unit : (str, float)
        Display unit and factor of the controlled signal (e.g. ("mm", 1e3)).
    """
    pre = f"{where} {label}: "
    out: list[Failure] = []
    m = metrics
    cat = "schedule" if where.startswith("schedule") else "nonlinear"
    typ = scenario.get("type")
    if m.get("solver_failed"):
        out.append(Failure(cat, pre + "the simulation failed (solver) and was truncated"))
    if m.get("diverged"):
        out.append(Failure(cat, pre + "diverges (the error grows over the last third of the run)"))
    elif m.get("limit_cycle"):
        amp, hz = _num(m.get("tail_amplitude")), _num(m.get("oscillation_hz"))
        u, k = unit
        fig = f" ±{amp * k:.3g} {u}".rstrip() if amp is not None else ""
        fig += f" at {hz:.3g} Hz" if hz is not None else ""
        out.append(Failure(cat, pre + f"limit cycle{fig} (the oscillation does not decay over the last third of "
                                      "the run)"))
    if m.get("end_stop_contact") and typ != "end_stop":
        out.append(Failure(cat, pre + "the piston reached an end stop"))
    if m.get("cavitation"):
        lo = min(v for v in (_num(m.get("p_A_min")), _num(m.get("p_B_min")), math.inf) if v is not None)
        out.append(Failure(cat, pre + f"cavitation (lowest chamber pressure {lo / 1e5:.3g} bar gauge)"))
    if typ in STEP_TYPES:
        out += _step_failures(m, scenario, specs, horizon, pre, cat)
    elif typ == "load_step":
        out += _load_failures(m, specs, horizon, pre, cat, unit)
    return out


def _step_failures(m, scenario, specs, horizon, pre, cat) -> list[Failure]:
    from .design.specs import shown
    out = []
    ov = _num(m.get("overshoot_pct"))
    lim = 100.0 * specs.overshoot
    if ov is not None and not (ov <= lim):
        out.append(Failure(cat, pre + f"overshoot {shown(ov, '>', lim, '%')}", ov / lim if lim > 0 else SEVERE))
    ts = _num(m.get("settling_time_s"))
    if specs.settling_time is not None:
        if ts is None:
            within = f" within {horizon:.3g} s" if horizon else ""
            out.append(Failure(cat, pre + f"did not settle{within} (spec {specs.settling_time:.3g} s)",
                               (horizon / specs.settling_time) if horizon else SEVERE))
        elif not (ts <= specs.settling_time):
            out.append(Failure(cat, pre + f"settling time {shown(ts, '>', specs.settling_time, 's')}",
                               ts / specs.settling_time))
    size = abs(float(scenario.get("size", 0.0) or 0.0))
    err = _num(m.get("steady_state_error"))
    if size > 0 and err is not None:
        rel = abs(err) / size
        if not (rel <= specs.steady_state_error):
            out.append(Failure(cat, pre + f"steady error {shown(100 * rel, '>', 100 * specs.steady_state_error, '%')}"
                                          " of the step", rel / specs.steady_state_error
                               if specs.steady_state_error > 0 else SEVERE))
    return out


def _load_failures(m, specs, horizon, pre, cat, unit) -> list[Failure]:
    from .design.specs import shown
    out = []
    u, k = unit
    peak = _num(m.get("load_peak_deviation"))
    if specs.load_step_deviation is not None and peak is not None and not (peak <= specs.load_step_deviation):
        out.append(Failure(cat, pre + f"peak deviation {shown(peak * k, '>', specs.load_step_deviation * k, u)}",
                           peak / specs.load_step_deviation))
    limit = recovery_limit(specs.load_step_recovery, specs.settling_time)
    band = f"band {100 * specs.load_step_recovery_band:g} % of the peak deviation"
    if limit is not None and "load_recovery_time_s" in m:
        rec = _num(m.get("load_recovery_time_s"))
        if rec is None:
            within = f" within {horizon:.3g} s" if horizon else ""
            out.append(Failure(cat, pre + f"did not recover{within} (spec {limit:.3g} s, {band})",
                               (horizon / limit) if horizon else SEVERE))
        elif not (rec <= limit):
            out.append(Failure(cat, pre + f"recovery time {shown(rec, '>', limit, 's')} ({band})", rec / limit))
    return out


# =============================================================================
# The verdict of one (controller, point)
# =============================================================================
def verdict(failures: Sequence[Failure]) -> tuple[bool, list[str], list[dict[str, Any]]]:
    """(meets_specs, failed texts, failures as dicts) of one (controller, point)."""
    seen, items = set(), []
    for f in failures:
        if f.text not in seen:
            seen.add(f.text)
            items.append(f)
    return not items, [f.text for f in items], [f.as_dict() for f in items]


def neighbours(ab: tuple[int, int], shape: tuple[int, int]) -> list[tuple[int, int]]:
    """Grid indices next to refined-grid index ``ab`` (grid point ``(i, j)`` sits at ``(2i, 2j)``;
    an axis of one point is not refined)."""
    def axis(a, n):
        if n == 1:
            return [0]
        return sorted({a // 2, (a + 1) // 2})
    return [(i, j) for i in axis(ab[0], shape[0]) for j in axis(ab[1], shape[1])]


def category_counts(entries) -> dict[str, dict[str, Any]]:
    """Per category: the number of (point) entries failing it and the worst point.

    ``entries``: (point index, DesignEntry) pairs of one controller; the worst point of a
    category is the one with the largest severity (ties: more failures, lower index).
    """
    out: dict[str, dict[str, Any]] = {}
    for cat in CATEGORIES:
        hits = []
        for idx, d in entries:
            fs = [f for f in (d.failures or []) if f["category"] == cat]
            if fs:
                worst = max(fs, key=lambda f: f["severity"])
                hits.append((worst["severity"], len(fs), -idx, idx, worst["text"]))
        if hits:
            sev, _, _, idx, text = max(hits)
            out[cat] = {"count": len(hits), "worst_index": idx, "worst": text}
        else:
            out[cat] = {"count": 0, "worst_index": None, "worst": None}
    return out


#: Rows of the nonlinear spec table per scenario kind: (metric key, label, display kind, words of its
#: failure texts in :func:`run_failures`, e.g. ": peak deviation", not the recovery text's "of the peak deviation").
#: Display kinds: "pct" (percent), "s" (seconds), "rel" (percent of the step), "dev" (the controlled
#: signal's display unit).
_NONLINEAR_ROWS = {
    "step": (("overshoot_pct", "overshoot", "pct", ("overshoot",)),
             ("settling_time_s", "settling time (2 %)", "s", ("settling time", "did not settle")),
             ("steady_error", "steady error", "rel", ("steady error",))),
    "load_step": (("load_peak_deviation", "peak deviation", "dev", (": peak deviation",)),
                  ("load_recovery_time_s", "recovery time", "s", ("recovery time", "did not recover"))),
}


def nonlinear_rows(runs, specs: dict, motor: bool = False) -> list[dict[str, Any]]:
    """Per scenario and spec'd metric, the worst over the grid points of one controller's nonlinear runs.

    ``runs``: its :class:`~servo_design.results.VerificationRun` at the grid points; ``specs``: the
    resolved ``design.specs`` (SI). Each row: ``scenario`` (label), ``key``, ``label``, ``target`` and
    ``unit`` (display; target None without a spec), ``worst`` (display; inf: did not settle or
    recover), ``worst_index`` (the first such point), ``within`` (that run's length after its event [s],
    where ``worst`` is inf) and ``met`` (no run failed that item: the verdict's own texts).
    """
    from .sim.scenarios import SIGNAL_DISPLAY
    rows: list[dict[str, Any]] = []
    for label in dict.fromkeys(r.label for r in runs):
        own = [r for r in runs if r.label == label]
        kind = "step" if own[0].scenario in STEP_TYPES else own[0].scenario
        for key, name, disp, words in _NONLINEAR_ROWS.get(kind, ()):
            unit, k = {"pct": ("%", 1.0), "s": ("s", 1.0), "rel": ("% of the step", 100.0)}.get(
                disp, SIGNAL_DISPLAY.get(own[0].signal, (("", 1.0),) * 2)[bool(motor)])
            vals = [(_display_value(r.metrics, key), r.point) for r in own]
            vals = [(v * k if math.isfinite(v) else v, i) for v, i in vals if v is not None]
            worst, idx = max(vals, key=lambda vi: (vi[0], -vi[1])) if vals else (None, None)
            target = _nonlinear_target(key, specs)
            met = not any(any(w in f.get("text", "") for w in words) for r in own for f in (r.failures or []))
            within = next((_num(r.metrics.get("horizon_s")) for r in own if r.point == idx), None)
            rows.append({"scenario": label, "key": key, "label": name, "unit": unit, "worst": worst,
                         "worst_index": idx, "target": None if target is None else target * k, "met": met,
                         "within": within if worst is not None and not math.isfinite(worst) else None})
    return rows


def _display_value(m: dict, key: str) -> float | None:
    """A run's metric for the nonlinear table (SI); a time that never came is inf."""
    if key == "steady_error":
        err, size = _num(m.get("steady_state_error")), _num(m.get("step_size"))
        return abs(err) / size if err is not None and size else None
    if key in ("settling_time_s", "load_recovery_time_s") and key in m:
        v = _num(m.get(key))
        return math.inf if v is None else v
    v = _num(m.get(key))
    return abs(v) if v is not None else None


def _nonlinear_target(key: str, specs: dict) -> float | None:
    """The spec of a nonlinear table row (SI; overshoot in percent), None if not set."""
    if key == "overshoot_pct":
        return None if specs.get("overshoot") is None else 100.0 * specs["overshoot"]
    if key == "settling_time_s":
        return specs.get("settling_time")
    if key == "steady_error":
        return specs.get("steady_state_error")
    if key == "load_peak_deviation":
        return specs.get("load_step_deviation")
    if key == "load_recovery_time_s":
        return recovery_limit(specs.get("load_step_recovery"), specs.get("settling_time"))
    return None


def recovery_limit(load_step_recovery: float | None, settling_time: float | None) -> float | None:
    """The load-step recovery spec [s]: ``design.specs.load_step_recovery``, else the settling time."""
    return load_step_recovery if load_step_recovery is not None else settling_time


def assemble(points, controllers, runs, midpoints, between, grid_shape, refined_label, extra=None) -> None:
    """Set the whole verdict of every (controller, grid point): ``meets_specs``, ``failed_specs``,
    ``failures`` and the per-scenario ``scenarios`` of each :class:`~servo_design.results.DesignEntry`.

    Parameters
    ----------
    points : list of PointEntry
        Their designs' ``failed_specs`` hold the design layer's linear and sampled failures.
    controllers : list of str
    runs : list of VerificationRun
        The nonlinear runs at the grid points, judged (``failures``).
    midpoints : list of MidpointRun
        The nonlinear runs between grid points; a failure is a "schedule" failure of every neighbour.
    between : dict
        Per controller the linear between-point check (``points``: refined index and failure texts);
        a failure there is a "schedule" failure of every neighbouring grid point.
    grid_shape : (int, int)
    refined_label : callable
        ``(a, b) -> str``, the operating point of a refined-grid index (for the texts).
    extra : dict, optional
        ``(point index, controller) -> list of Failure``: further checks (e.g. "robustness").
    """
    by_ij = {p.grid_index: p for p in points}
    sched: dict[tuple[int, str], list[Failure]] = {}
    for m in midpoints:
        for idx in m.neighbours:
            sched.setdefault((idx, m.controller), []).extend(Failure(**f) for f in m.failures)
    for c in controllers:
        for item in (between.get(c) or {}).get("points", []):
            ab = tuple(item["refined_index"])
            if all(a % 2 == 0 for a in ab):
                # a grid point of the refined grid: the schedule is its own design there, which its
                # linear and sampled items judge already (not a between-point failure)
                continue
            where = refined_label(ab)
            fs = [Failure("schedule", f"schedule: linear at {where}: {t}", _severity_of_text(t))
                  for t in item["failures"]]
            for ij in neighbours(ab, grid_shape):
                if ij in by_ij:
                    sched.setdefault((by_ij[ij].index, c), []).extend(fs)
    nonlinear: dict[tuple[int, str], list] = {}
    for v in runs:
        nonlinear.setdefault((v.point, v.controller), []).append(v)
    for p in points:
        for c, d in p.designs.items():
            # the design layer's own items (linear, sampled, robustness); nonlinear and schedule are re-judged here
            base = [t for t in d.failed_specs if category_of(t) not in ("nonlinear", "schedule")]
            fails = design_failures(base)
            scen = []
            for v in nonlinear.get((p.index, c), []):
                fs = [Failure(**f) for f in v.failures]
                fails += fs
                scen.append({"scenario": v.scenario, "label": v.label, "met": not fs,
                             "failures": [f.text for f in fs]})
            fails += list((extra or {}).get((p.index, c), []))
            fails += sched.get((p.index, c), [])
            d.scenarios = scen
            d.meets_specs, d.failed_specs, d.failures = verdict(fails)
