"""``servo-design identify``: read experiments, fit, make intervals and FRF estimates, write the outputs.

Orchestration only: the data (:mod:`.data`), the parameters (:mod:`.model`),
the fit and its intervals (:mod:`.fit`), the FRF (:mod:`.frf`) and the report
(:mod:`servo_design.report.identification`) do the work. Outputs are written
crash-safe through :func:`servo_design.outputs.atomic_folder`, like ``simulate``.
"""
from __future__ import annotations

import copy
import datetime
import json
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..config import ConfigError, RunConfig, plant_key_spec, read_config_bytes, read_yaml, show
from ..datafiles import write_signals
from . import fit as F
from .data import MEASURED, Experiment, noise_estimate, read_experiment
from .frf import FRF_SIGNALS, FrfEstimate, estimate, model_response
from .model import Parameter, check_acting, parameter, parse_fit_option

SCHEMA_VERSION = 1
#: |correlation| above which two parameters are reported as not separable.
RHO_MAX = 0.95


@dataclass
class IdentificationInputs:
    """A checked ``identify`` request (files read, keys checked; no simulation yet)."""

    cfg: RunConfig
    config_path: str
    experiments: list[Experiment]
    validation: list[Experiment]
    parameters: list[Parameter]
    frf_signal: str | None
    controller: str | None


@dataclass
class IdentificationRun:
    """A finished identification: estimates, intervals, fit figures, FRF; everything the outputs show."""

    inputs: IdentificationInputs
    estimates: dict[str, float] = field(default_factory=dict)
    ci95: list = field(default_factory=list)
    ci95_jacobian: list = field(default_factory=list)
    ci95_method: str = "jacobian"
    correlation: np.ndarray | None = None
    fit_stats: list[dict] = field(default_factory=list)
    validation_stats: list[dict] = field(default_factory=list)
    traces: list[dict] = field(default_factory=list)            # per experiment: measured, initial, fitted
    validation_traces: list[dict] = field(default_factory=list)
    noise: list[dict] = field(default_factory=list)
    frf: FrfEstimate | None = None
    warnings: list[str] = field(default_factory=list)
    result: Any = None
    s2: float = float("nan")


# =============================================================================
# inputs
# =============================================================================
def prepare_identification(cfg: RunConfig, config_path: str, data: list[str], fit: list[str] | None = None,
                           frf: str | None = None, validate: list[str] | None = None,
                           controller: str | None = None) -> IdentificationInputs:
    """Check an ``identify`` request and read its files (cheap).

    Raises
    ------
    ConfigError
        One line: no --fit or --frf, a bad file, a key that is not a plant key or does not act.
    """
    from ..simulation import reference_unit
    ident = cfg.identification
    if not data:
        raise ConfigError("--data", "--data: no experiment given, expected at least one --data FILE.csv")
    if not fit and frf is None and not ident["parameters"]:
        raise ConfigError("--fit", "--fit/--frf: neither given, expected --fit KEY [KEY ...] (or an "
                                   "identification.parameters section) or --frf SIGNAL")
    plant = cfg.build_plant()
    ref_unit = reference_unit(cfg.design_specs().controlled, plant.is_motor)
    exps = [read_experiment(p, plant.is_motor, ref_unit) for p in data]
    vals = [read_experiment(p, plant.is_motor, ref_unit) for p in (validate or [])]
    short = [e for e in exps if ident["segments"] > 1 and e.t.size < 4 * ident["segments"]]
    if short:
        raise ConfigError("identification.segments", f"identification.segments: {ident['segments']}: "
                                                     f"{short[0].file} has {short[0].t.size} samples, expected at "
                                                     "least 4 per segment")
    if ident["segments"] > 1 and any(e.closed_loop for e in exps):
        raise ConfigError("identification.segments", f"identification.segments: {ident['segments']}: "
                                                     f"{next(e for e in exps if e.closed_loop).file} is a closed-loop "
                                                     "log (no u_v), expected 1 (a segment cannot restart the "
                                                     "controller's state)")
    method = None
    if any(e.closed_loop for e in exps + vals):
        method = controller if controller is not None else cfg.controllers[0]
        if method not in cfg.controllers:
            raise ConfigError("--controller", f"--controller: {method!r} is not one of design.controllers "
                                              f"({', '.join(cfg.controllers)})")
    params: list[Parameter] = []
    if fit or (frf is None and ident["parameters"]):     # --frf alone estimates, without a fit
        given = [parse_fit_option(t) for t in fit] if fit else [(k, v["min"], v["max"])
                                                                 for k, v in ident["parameters"].items()]
        keys = [k for k, _, _ in given]
        if len(set(keys)) != len(keys):
            raise ConfigError("--fit", f"--fit: {next(k for k in keys if keys.count(k) > 1)} is given twice, "
                                       "expected each key once")
        where = "--fit" if fit else "identification.parameters"
        for k, _, _ in given:
            try:
                plant_key_spec(k)
            except ValueError as e:
                raise ConfigError(where, f"{where}: {getattr(e, 'text', e)}") from None
        check_acting(cfg, keys, where)
        if "load.force" in keys and all(e.F_ext is not None for e in exps):
            raise ConfigError(where, f"{where}: load.force does not act: every --data file has F_ext, which "
                                     "replaces it")
        for k, lo, hi in given:
            sec = ident["parameters"].get(k, {})
            params.append(parameter(cfg, k, sec.get("initial"), lo if lo is not None else sec.get("min"),
                                    hi if hi is not None else sec.get("max"), where))
    if frf is not None:
        if frf not in FRF_SIGNALS:
            raise ConfigError("--frf", f"--frf: {frf!r} is not a signal with a frequency response, expected one of "
                                       f"{', '.join(FRF_SIGNALS)}")
        if exps[0].u_v is None:
            raise ConfigError("--frf", f"--frf: {exps[0].file} has no u_v, expected the valve command logged "
                                       "(the estimate is of the plant from u_v)")
        need = ("p_A", "p_B") if frf == "p_L" else (frf,)
        missing = [s for s in need if s not in exps[0].signals]
        if missing:
            raise ConfigError("--frf", f"--frf {frf}: {exps[0].file} has no column {', '.join(missing)}, expected "
                                       "the signal measured")
    return IdentificationInputs(cfg, str(config_path), exps, vals, params, frf, method)


# =============================================================================
# the run
# =============================================================================
class _Progress:
    """One line on stderr, rewritten per iteration: iteration, cost, parameters."""

    def __init__(self, params: list[Parameter], enabled: bool):
        self.params, self.enabled = params, enabled

    def __call__(self, it: int, cost: float, values: dict[str, float]) -> None:
        if not self.enabled:
            return
        shown = ", ".join(f"{p.key.split('.')[-1]} {p.display(values[p.key])}" for p in self.params)
        line = f"fit: iteration {it:3d}  cost {cost:.6g}  {shown}"
        # a terminal gets one line rewritten in place, a log file one line per iteration
        sys.stderr.write(f"\r{line}\x1b[K" if sys.stderr.isatty() else line + "\n")
        sys.stderr.flush()

    def done(self, text: str) -> None:
        if self.enabled:
            sys.stderr.write(f"\r{text}\x1b[K\n" if sys.stderr.isatty() else text + "\n")
            sys.stderr.flush()


def _noise(cfg: RunConfig, exp: Experiment) -> dict[str, float]:
    given = cfg.identification["noise"]
    return {s: (given[s] if given.get(s) is not None else noise_estimate(y)) for s, y in exp.signals.items()}


def _stats(problem: F.Problem, values: dict[str, float]) -> tuple[list[dict], list[dict]]:
    """fit % and RMSE per experiment and signal, and the traces for the report."""
    stats, traces = [], []
    for e, exp in enumerate(problem.experiments):
        y = problem.predict(values, e)
        fp = {s: F.fit_percent(exp.signals[s], y[s]) for s in exp.signals}
        rmse = {s: float(np.sqrt(np.mean((exp.signals[s] - y[s]) ** 2))) for s in exp.signals}
        stats.append({"file": exp.file, "fit_pct": fp, "rmse": rmse})
        traces.append({"file": exp.file, "t": exp.t + exp.t0, "measured": exp.signals, "fitted": y,
                       "u_v": exp.u_v, "r": exp.r, "loop": problem.cfg.design_specs().controlled})
    return stats, traces


def run_identification(inputs: IdentificationInputs, progress: bool = True) -> IdentificationRun:
    """Fit (if parameters are given), make the intervals, the fit statistics and the FRF estimate."""
    cfg = inputs.cfg
    ident = cfg.identification
    run = IdentificationRun(inputs)
    controller = None
    if inputs.controller is not None:
        from ..stages import scheduled_controller
        controller = scheduled_controller(cfg, inputs.controller, cfg.build_plant())
    noise = [_noise(cfg, e) for e in inputs.experiments]
    whole = F.Problem(cfg, inputs.parameters, inputs.experiments, noise, dict(ident["weights"]), controller)
    problem = whole
    values: dict[str, float] = {}
    if inputs.parameters:
        if ident["segments"] > 1:
            problem = F.segmented(whole, ident["segments"])
        bar = _Progress(inputs.parameters, progress)
        res = F.fit(problem, max_nfev=ident["max_evaluations"], progress=bar)
        estimated = [s for s in MEASURED if ident["noise"].get(s) is None]
        if estimated:       # noise levels from the residuals of the first fit, then the fit again from there
            blocks = problem.residual_blocks(problem.values(res.z))
            for e in range(len(inputs.experiments)):        # per record (its segments share the level)
                for s in estimated:
                    r = [b[s] for k, b in enumerate(blocks) if problem.parent(k) == e and s in b]
                    if r:
                        r = np.concatenate(r)
                        noise[e][s] *= max(float(np.sqrt(np.mean(r * r))), 1e-12)
            res = F.fit(problem, res.z, max_nfev=ident["max_evaluations"], progress=bar)
        bar.done(f"fit: {res.nfev} simulations, cost {res.cost:.6g} ({res.message})")
        values = problem.values(res.z)
        problem.set_free(res.z)
        run.result, run.s2 = res, res.s2
        run.estimates = {p.key: values[p.key] for p in inputs.parameters}
        run.ci95_jacobian = F.jacobian_intervals(problem, res)
        run.correlation = F.correlation(F.covariance(res, len(inputs.parameters)))
        how = ident["intervals"]
        if how == "profile":
            run.ci95 = F.profile_intervals(problem, res)
        elif how == "bootstrap":
            run.ci95, n_ok = F.bootstrap_intervals(problem, res, ident["bootstrap_samples"],
                                                   seed=cfg.sensor.get("seed", 0))
            if n_ok < ident["bootstrap_samples"]:
                run.warnings.append(f"bootstrap: {n_ok} of {ident['bootstrap_samples']} refits succeeded")
        else:
            run.ci95 = list(run.ci95_jacobian)
        run.ci95_method = how
        run.warnings += _fit_warnings(problem, res, run)
    run.noise = noise
    if problem is not whole:        # fit % as MATLAB's compare: each record simulated whole from its start
        n_p = len(inputs.parameters)    # (the first segments' start offsets are the records', in order)
        whole.offsets = res.z[n_p:n_p + len(whole.slots())]
    run.fit_stats, run.traces = _stats(whole, values)
    if inputs.validation:
        vp = F.Problem(cfg, inputs.parameters, inputs.validation, [_noise(cfg, e) for e in inputs.validation],
                       dict(ident["weights"]), controller)
        run.validation_stats, run.validation_traces = _stats(vp, values)
    if inputs.frf_signal is not None:
        run.frf = _frf(whole, values, inputs.frf_signal)
    return run


def _fit_warnings(problem: F.Problem, res: F.FitResult, run: IdentificationRun) -> list[str]:
    out = []
    keys = problem.keys
    rho = run.correlation
    for i in range(len(keys)):
        for j in range(i + 1, len(keys)):
            if abs(rho[i, j]) > RHO_MAX:
                out.append(f"{keys[i]} and {keys[j]} are not separable in these data (correlation "
                           f"{rho[i, j]:+.3f}, |rho| > {RHO_MAX}): excite them differently or fix one")
    for p, z in zip(problem.parameters, res.z[:len(problem.parameters)]):
        lo, hi = p.z_bounds
        for b, side in ((lo, "lower"), (hi, "upper")):
            if math.isfinite(b) and abs(z - b) <= 1e-6 * max(1.0, abs(b)):
                out.append(f"{p.key} = {p.display(p.from_z(z))} sits on its {side} bound: the data want it "
                           "beyond, or the model misses something")
    if res.status <= 0:
        out.append(f"the fit stopped before converging ({res.message}); raise "
                   "identification.max_evaluations")
    return out


def _frf(problem: F.Problem, values: dict[str, float], signal: str) -> FrfEstimate:
    from .model import plant_with
    exp = problem.experiments[0]
    plant = plant_with(problem.cfg, values)
    est = estimate(exp, signal, plant.area_ratio)
    x0 = problem.start(plant, exp, 0)
    force = float(exp.F_ext[0]) if exp.F_ext is not None else plant.load.force
    est.model_H = model_response(plant, x0, float(exp.u_v[0]), force, signal, est.f)
    return est


# =============================================================================
# outputs
# =============================================================================
def results(run: IdentificationRun) -> dict[str, Any]:
    """The content of identification.json (SI)."""
    from .. import __version__
    inp = run.inputs
    params = {}
    for i, p in enumerate(inp.parameters):
        params[p.key] = {"initial": p.initial, "estimate": run.estimates[p.key], "ci95": list(run.ci95[i]),
                         "ci95_jacobian": list(run.ci95_jacobian[i]), "ci95_method": run.ci95_method,
                         "unit": p.unit, "bounds": [p.low if math.isfinite(p.low) else None,
                                                    p.high if math.isfinite(p.high) else None]}
    doc = {"schema_version": SCHEMA_VERSION,
           "provenance": {"tool": "servo-design", "version": __version__, "config": inp.config_path,
                          "config_sha256": inp.cfg.config_sha256,
                          "data": [e.file for e in inp.experiments], "validation_data": [e.file for e in inp.validation],
                          "controller": inp.controller, "created": datetime.datetime.now(datetime.timezone.utc)
                          .isoformat(timespec="seconds"),
                          "method": "output error, scipy.optimize.least_squares (trf), compiled simulator"
                                    + (f", multiple shooting in {inp.cfg.identification['segments']} segments "
                                       "per record" if inp.cfg.identification["segments"] > 1 else ""),
                          "residual_variance": None if math.isnan(run.s2) else run.s2,
                          "noise": [{"file": e.file, **n} for e, n in zip(inp.experiments, run.noise)]},
           "parameter_order": [p.key for p in inp.parameters],
           "parameters": params,
           "correlation": [] if run.correlation is None else run.correlation.tolist(),
           "fit": {"experiments": run.fit_stats},
           "validation": {"experiments": run.validation_stats},
           "warnings": list(run.warnings)}
    if run.frf is not None:
        f = run.frf
        doc["frf"] = {"signal": f.signal, "method": f.method, "file": "frf.csv", "amplitude_rms": f.amplitude,
                      "amplitude_peak": f.peak, "source": inp.experiments[0].file}
    return doc


def identified_yaml(run: IdentificationRun) -> str:
    """The input config's YAML with the estimates substituted (SI with units): a valid run config."""
    import yaml
    text = read_config_bytes(run.inputs.config_path).decode("utf-8")
    data = copy.deepcopy(read_yaml(text, run.inputs.config_path))
    for key, v in run.estimates.items():
        spec = plant_key_spec(key)
        value: Any = f"{v!r} {spec.unit}" if spec.unit else float(v)
        parts = key.split(".")
        node = data
        if parts[:2] == ["fluid", "bulk_modulus"]:
            fluid = data.get("fluid") or {}
            data["fluid"] = fluid
            bm = fluid.get("bulk_modulus")
            if parts[2] == "value" and bm is not None and not isinstance(bm, dict):
                fluid["bulk_modulus"] = value           # one value: the constant model stays
                continue
            if not isinstance(bm, dict):                # not given: the resolved model, written out
                bm = {"model": run.inputs.cfg.components["fluid"].bulk_modulus_model}
                fluid["bulk_modulus"] = bm
            bm[parts[2]] = value
            continue
        for part in parts[:-1]:
            if not isinstance(node.get(part), dict):
                node[part] = {}
            node = node[part]
        node[parts[-1]] = value
    head = (f"# Identified by servo-design identify from {run.inputs.config_path}: fitted "
            + ", ".join(run.estimates) + "\n")
    out = head + yaml.safe_dump(data, sort_keys=False, allow_unicode=True)
    from ..config import load_config_text
    load_config_text(out, "identified.yaml")        # a run config, or this is a bug: fail before writing
    return out


def frf_columns(est: FrfEstimate) -> list[tuple[str, str, np.ndarray]]:
    """The columns of frf.csv (literal headers ``f [Hz]``, ``gain [<SI unit>]``, ...)."""
    u = est.unit
    return [("f", "Hz", est.f), ("gain", u, est.gain), ("phase", "deg", est.phase_deg),
            ("coherence", "-", est.coherence), ("model_gain", u, np.abs(est.model_H)),
            ("model_phase", "deg", est.model_phase_deg)]


def write_identification(run: IdentificationRun, out: str | Path, option: str = "output folder",
                         formats: tuple = ("html", "pdf")) -> Path:
    """Write identification.json, identified.yaml, frf.csv, the figures and the report, replacing ``out`` whole."""
    from ..outputs import atomic_folder
    from ..report.identification import render_page, write_figures, write_pdf
    doc = results(run)
    yaml_text = identified_yaml(run) if run.estimates else None
    with atomic_folder(out, kind="identify", option=option) as tmp:
        (tmp / "identification.json").write_text(json.dumps(doc, indent=2, allow_nan=True), encoding="utf-8")
        if yaml_text is not None:
            (tmp / "identified.yaml").write_text(yaml_text, encoding="utf-8")
        if run.frf is not None:
            write_signals(tmp / "frf.csv", frf_columns(run.frf))
        figures = write_figures(run, tmp)
        html = render_page(run, figures)
        if "html" in formats:
            (tmp / "report.html").write_text(html, encoding="utf-8")
        if "pdf" in formats:
            write_pdf(html, tmp)
    return Path(out)


def summary(run: IdentificationRun) -> list[str]:
    """Lines for stdout: each estimate with its interval, fit % per signal."""
    lines = []
    for i, p in enumerate(run.inputs.parameters):
        lo, hi = run.ci95[i]
        lines.append(f"{p.key} = {p.display(run.estimates[p.key])}  (95 %: {p.display(lo)} ... {p.display(hi)}, "
                     f"{run.ci95_method})")
    for kind, stats in (("fit", run.fit_stats), ("validation", run.validation_stats)):
        for s in stats:
            lines.append(f"{kind} {Path(s['file']).name}: " + ", ".join(f"{k} {v:.1f} %"
                                                                      for k, v in s["fit_pct"].items()))
    if run.frf is not None:
        lines.append(f"frf: {run.frf.method} estimate of {run.frf.signal}/u_v at u_v {run.frf.amplitude:.3g} RMS")
    return lines
