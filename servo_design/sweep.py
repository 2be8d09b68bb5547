"""Many runs: parameter studies and Monte-Carlo robustness over one config.

A ``sweep:`` section in the YAML config describes the variants. Each variant is
the base config with some key paths replaced; it is validated by the same
config layer as a single run. Variants run on an executor (serial, local
processes, or Dask distributed); results are rows of a tidy table, identical on
every executor for the same config and seed (each sample carries its own seed,
and every task its own key, so Dask never merges equal-looking tasks).

Layout of the section::

    sweep:
      study:                       # parameter study, full design run per variant
        mode: grid                 # grid (cartesian product) or zip (lists side by side)
        parameters:
          supply.pressure: [160 bar, 210 bar, 250 bar]
          valve.rated_flow: {start: 20 l/min, stop: 60 l/min, num: 3}
      monte_carlo:                 # fixed nominal design, uncertain physics
        samples: 100
        seed: 1
        parameters:
          load.mass: {distribution: normal, mean: 500 kg, std: 50 kg, low: 300 kg}
          valve.natural_frequency: {distribution: lognormal, median: 80 Hz, sigma: 0.1}
          friction.coulomb: {distribution: uniform, low: 200 N, high: 400 N}
      objective: {maximize: min_phase_margin_deg, subject_to: all_specs}
"""
from __future__ import annotations

import copy
import csv
import hashlib
import itertools
import json
import math
import os
import shutil
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from .config import ConfigError, decode_config, parse_config, read_config_bytes, read_yaml
from .units import UnitError, to_si as _to_si

EXECUTORS = ("serial", "processes", "dask")
#: Most variants of a parameter study (each is a full design run), checked before any is built.
MAX_VARIANTS = 10_000
#: Most Monte-Carlo samples (each a fixed-design evaluation; about 4 kB of config per sample in memory).
MAX_SAMPLES = 100_000
#: Most values of one study axis given as {start, stop, num}.
MAX_AXIS_VALUES = 10_000


def to_si(value, unit, *, where):
    """:func:`servo_design.units.to_si` raising :class:`ConfigError` with the key path."""
    try:
        return _to_si(value, unit, where=where)
    except UnitError as e:
        raise ConfigError(where, str(e)) from None
DISTRIBUTIONS = ("normal", "uniform", "lognormal")
SWEEP_SCHEMA_VERSION = 1


# =============================================================================
# Spec
# =============================================================================
@dataclass(frozen=True)
class Distribution:
    """A distribution of one uncertain parameter, SI floats, truncated to [low, high]."""

    path: str
    kind: str
    a: float                 # normal: mean; uniform: low; lognormal: median
    b: float                 # normal: std; uniform: high; lognormal: sigma (of ln)
    low: float = -math.inf
    high: float = math.inf

    def sample(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """``n`` samples, redrawn (at most 100 rounds) where they fall outside [low, high].

        Samples still outside after 100 rounds (a narrow window in a tail) are
        drawn from the truncated distribution by its inverse CDF, so any window
        that :func:`truncated_mass` accepts yields ``n`` samples.
        """
        out = self._draw(rng, n)
        for _ in range(100):
            bad = (out < self.low) | (out > self.high)
            if not bad.any():
                return out
            out[bad] = self._draw(rng, int(bad.sum()))
        bad = (out < self.low) | (out > self.high)
        if self.kind != "uniform" and self.b > 0:
            out[bad] = self._truncated(rng, int(bad.sum()))
            bad = (out < self.low) | (out > self.high)
        if bad.any():
            raise ConfigError(f"sweep.monte_carlo.parameters.{self.path}",
                              f"sweep.monte_carlo.parameters.{self.path}: bounds [{self.low:g}, {self.high:g}] "
                              "exclude almost all of the distribution, expected bounds that overlap it")
        return out

    def _z_bounds(self) -> tuple[float, float]:
        """[low, high] in standard-normal units of the (log-)normal."""
        if self.kind == "normal":
            return (self.low - self.a) / self.b, (self.high - self.a) / self.b
        lo = math.log(self.low / self.a) / self.b if self.low > 0 else -math.inf
        hi = math.log(self.high / self.a) / self.b if self.high > 0 else -math.inf
        return lo, hi

    def _truncated(self, rng: np.random.Generator, n: int) -> np.ndarray:
        from scipy.special import ndtri
        z_lo, z_hi = self._z_bounds()
        if z_lo > 0:          # upper tail: work with survival probabilities (no cancellation near 1)
            z = -ndtri(rng.uniform(_upper(z_hi), _upper(z_lo), n))
        else:
            z = ndtri(rng.uniform(_upper(-z_lo), _upper(-z_hi), n))
        z = np.clip(z, z_lo, z_hi)
        return self.a + self.b * z if self.kind == "normal" else self.a * np.exp(self.b * z)

    def truncated_mass(self) -> float:
        """Probability of [low, high] under the untruncated distribution."""
        if self.kind == "uniform":
            return 1.0
        if self.b == 0:
            return 1.0 if self.low <= self.a <= self.high else 0.0
        z_lo, z_hi = self._z_bounds()
        if z_lo > 0:
            return _upper(z_lo) - _upper(z_hi)
        return _upper(-z_hi) - _upper(-z_lo)

    def _draw(self, rng, n):
        if self.kind == "normal":
            return rng.normal(self.a, self.b, n)
        if self.kind == "uniform":
            return rng.uniform(self.a, self.b, n)
        return self.a * np.exp(rng.normal(0.0, self.b, n))


def _upper(z: float) -> float:
    """Standard-normal survival function Q(z) = P(Z > z)."""
    return 0.5 * math.erfc(z / math.sqrt(2.0))


#: Least probability a Monte-Carlo truncation window [low, high] must keep of its distribution.
MIN_TRUNCATED_MASS = 1e-6


@dataclass(frozen=True)
class SweepSpec:
    """The parsed ``sweep:`` section."""

    study: dict[str, list] = field(default_factory=dict)     # path -> raw values (strings or SI numbers)
    study_mode: str = "grid"
    samples: int = 0
    seed: int = 0
    uncertain: tuple[Distribution, ...] = ()
    objective: tuple[str, str] | None = None                 # ("maximize"|"minimize", metric or key path)
    subject_to: str = "all_specs"

    @property
    def kind(self) -> str:
        return "monte_carlo" if self.samples else "study"


def _units_of(base: dict, path: str) -> str | None:
    """The SI unit a config key path is declared in (None if unknown)."""
    from . import config as cfgmod
    try:
        return cfgmod.param_spec(path).unit
    except Exception:
        return None


def _get(d: dict, path: str):
    cur = d
    for part in path.split("."):
        if not isinstance(cur, dict) or part not in cur:
            return None
        cur = cur[part]
    return cur


def set_path(d: dict, path: str, value: Any) -> None:
    """Set ``d[a][b]... = value`` for ``path = 'a.b...'``, creating sections as needed."""
    parts = path.split(".")
    cur = d
    for p in parts[:-1]:
        nxt = cur.get(p)
        if nxt is None:
            nxt = cur[p] = {}
        if not isinstance(nxt, dict):
            raise ConfigError(path, f"sweep: {path}: {p} is not a section")
        cur = nxt
    cur[parts[-1]] = value


def _values(where: str, v: Any) -> list:
    if isinstance(v, list):
        if not v:
            raise ConfigError(where, f"{where}: empty list, expected at least one value")
        return list(v)
    if isinstance(v, dict) and set(v) >= {"start", "stop", "num"}:
        extra = set(v) - {"start", "stop", "num"}
        if extra:
            raise ConfigError(where, f"{where}: unknown key {sorted(extra)[0]!r}, expected start, stop, num")
        num = v["num"]
        if not isinstance(num, int) or isinstance(num, bool) or num < 1 or num > MAX_AXIS_VALUES:
            raise ConfigError(f"{where}.num", f"{where}.num: {num!r}, expected an integer 1 ... {MAX_AXIS_VALUES}")
        unit = _unit_of_text(v["start"])
        a = to_si(v["start"], unit, where=f"{where}.start")
        b = to_si(v["stop"], unit, where=f"{where}.stop")
        if num == 1 and a != b:
            raise ConfigError(f"{where}.num", f"{where}.num: 1 gives the one value start = {v['start']} and ignores "
                                              f"stop = {v['stop']}, expected num >= 2 (or a list for one value)")
        return [f"{float(x)!r} {unit}" if unit else float(x) for x in np.linspace(a, b, num)]
    raise ConfigError(where, f"{where}: {v!r}, expected a list of values or {{start, stop, num}}")


def _unit_of_text(v: Any) -> str:
    """The unit written in a quantity string ('160 bar' -> 'bar'), '' for a plain number."""
    if isinstance(v, str):
        from .units import Q_
        try:
            q = Q_(v)
            return str(q.units) if hasattr(q, "units") and str(q.units) != "dimensionless" else ""
        except Exception:
            return ""
    return ""


def _distribution(where: str, path: str, unit: str, v: Any) -> Distribution:
    if not isinstance(v, dict):
        raise ConfigError(where, f"{where}: {v!r}, expected {{distribution: normal|uniform|lognormal, ...}}")
    kind = v.get("distribution")
    if kind not in DISTRIBUTIONS:
        raise ConfigError(f"{where}.distribution", f"{where}.distribution: {kind!r}, expected one of "
                                                   f"{', '.join(DISTRIBUTIONS)}")
    need = {"normal": ("mean", "std"), "uniform": ("low", "high"), "lognormal": ("median", "sigma")}[kind]
    allowed = set(need) | {"distribution", "low", "high"}
    for k in v:
        if k not in allowed:
            raise ConfigError(f"{where}.{k}", f"{where}.{k}: unknown key, expected {', '.join(sorted(allowed))}")
    for k in need:
        if k not in v:
            raise ConfigError(f"{where}.{k}", f"{where}.{k}: missing, a {kind} distribution needs "
                                              f"{' and '.join(need)}")
    u = "" if need[1] == "sigma" else unit
    a = to_si(v[need[0]], unit, where=f"{where}.{need[0]}")
    b = to_si(v[need[1]], u, where=f"{where}.{need[1]}")
    low = to_si(v["low"], unit, where=f"{where}.low") if "low" in v else -math.inf
    high = to_si(v["high"], unit, where=f"{where}.high") if "high" in v else math.inf
    if kind == "uniform":
        if a > b:
            raise ConfigError(where, f"{where}: low = {a:g} must not be above high = {b:g}")
        return Distribution(path, kind, a, b, a, b)
    if b < 0:    # zero spread is allowed: it reproduces the nominal design
        raise ConfigError(f"{where}.{need[1]}", f"{where}.{need[1]}: {b:g}, expected >= 0")
    if kind == "lognormal" and not a > 0:
        raise ConfigError(f"{where}.median", f"{where}.median: {a:g}, expected > 0")
    if not low < high:
        raise ConfigError(where, f"{where}: low = {low:g} must be below high = {high:g}")
    d = Distribution(path, kind, a, b, low, high)
    mass = d.truncated_mass()
    if not mass >= MIN_TRUNCATED_MASS:
        key = "low" if "low" in v and (low > a or "high" not in v) else "high"
        u = f" {unit}" if unit else ""
        spread = f"{b:g}{u}" if kind == "normal" else f"{b:g}"
        raise ConfigError(f"{where}.{key}", f"{where}.{key}: [{low:g}, {high:g}]{u} keeps {mass:.3g} of the {kind} "
                                            f"distribution ({need[0]} {a:g}{u}, {need[1]} {spread}), expected "
                                            f"bounds that keep at least {MIN_TRUNCATED_MASS:g} of it")
    return d


def _check_path(where: str, path: str) -> None:
    """A swept key path must be a documented config key (with "did you mean" otherwise)."""
    import difflib

    from .config import schema_rows
    paths = [r[0] for r in schema_rows()]
    if path in paths:
        return
    near = difflib.get_close_matches(path, paths, n=1)
    hint = f" (did you mean {near[0]!r}?)" if near else ""
    raise ConfigError(where, f"{where}: unknown key path{hint}, expected a config key such as supply.pressure")


def _check_variant_count(study: dict[str, list], mode: str) -> None:
    """The number of study variants against :data:`MAX_VARIANTS`, before any variant is built."""
    if not study:
        return
    sizes = [len(v) for v in study.values()]
    n = math.prod(sizes) if mode == "grid" else sizes[0]
    if n > MAX_VARIANTS:
        how = " x ".join(str(k) for k in sizes) + f" = {n}" if mode == "grid" and len(sizes) > 1 else str(n)
        raise ConfigError("sweep.study.parameters", f"sweep.study.parameters: {how} variants ({mode} mode), expected "
                                                    f"at most {MAX_VARIANTS} (MAX_VARIANTS; each is a full design run)")


def parse_sweep(section: Any, base: dict) -> SweepSpec:
    """Validate a ``sweep:`` section against the base config dict.

    Raises
    ------
    ConfigError
        One line naming the key path, the value and what was expected.
    """
    if not isinstance(section, dict):
        raise ConfigError("sweep", f"sweep: {section!r}, expected a section with study and/or monte_carlo")
    allowed = {"study", "monte_carlo", "objective"}
    for k in section:
        if k not in allowed:
            import difflib
            near = difflib.get_close_matches(str(k), sorted(allowed), n=1)
            hint = f" (did you mean {near[0]!r}?)" if near else ""
            raise ConfigError(f"sweep.{k}", f"sweep.{k}: unknown key{hint}, expected one of {', '.join(sorted(allowed))}")
    study, mode = {}, "grid"
    if "study" in section:
        st = section["study"]
        if not isinstance(st, dict) or "parameters" not in st or not isinstance(st["parameters"], dict):
            raise ConfigError("sweep.study", "sweep.study: expected {mode: grid|zip, parameters: {key.path: values}}")
        mode = st.get("mode", "grid")
        if mode not in ("grid", "zip"):
            raise ConfigError("sweep.study.mode", f"sweep.study.mode: {mode!r}, expected grid or zip")
        for path, v in st["parameters"].items():
            _check_path(f"sweep.study.parameters.{path}", str(path))
            study[str(path)] = _values(f"sweep.study.parameters.{path}", v)
        if mode == "zip" and len({len(v) for v in study.values()}) > 1:
            raise ConfigError("sweep.study.parameters", "sweep.study.parameters: lists of unequal length in zip mode")
        _check_variant_count(study, mode)
    samples, seed, unc = 0, 0, []
    if "monte_carlo" in section:
        mc = section["monte_carlo"]
        if not isinstance(mc, dict):
            raise ConfigError("sweep.monte_carlo", "sweep.monte_carlo: expected {samples, seed, parameters}")
        samples = mc.get("samples", 100)
        if not isinstance(samples, int) or isinstance(samples, bool) or not 1 <= samples <= MAX_SAMPLES:
            raise ConfigError("sweep.monte_carlo.samples", f"sweep.monte_carlo.samples: {samples!r}, expected an "
                                                           f"integer 1 ... {MAX_SAMPLES}")
        seed = mc.get("seed", 0)
        if not isinstance(seed, int) or isinstance(seed, bool) or seed < 0:
            raise ConfigError("sweep.monte_carlo.seed", f"sweep.monte_carlo.seed: {seed!r}, expected an integer >= 0")
        params = mc.get("parameters")
        if not isinstance(params, dict) or not params:
            raise ConfigError("sweep.monte_carlo.parameters", "sweep.monte_carlo.parameters: expected at least one "
                                                              "uncertain parameter")
        for path, v in params.items():
            where = f"sweep.monte_carlo.parameters.{path}"
            _check_path(where, str(path))
            unit = _units_of(base, str(path))
            if unit is None:
                raise ConfigError(where, f"{where}: not a numeric model parameter (expected e.g. load.mass)")
            unc.append(_distribution(where, str(path), unit, v))
    if study and unc:
        raise ConfigError("sweep", "sweep: give either study or monte_carlo, not both")
    if not study and not unc:
        raise ConfigError("sweep", "sweep: expected study or monte_carlo")
    objective = None
    subject_to = "all_specs"
    if "objective" in section:
        ob = section["objective"]
        keys = set(ob) if isinstance(ob, dict) else set()
        sense = keys & {"maximize", "minimize"}
        if len(sense) != 1 or keys - {"maximize", "minimize", "subject_to"}:
            raise ConfigError("sweep.objective", f"sweep.objective: {ob!r}, expected {{maximize|minimize: metric, "
                                                 "subject_to: all_specs|none}")
        s = sense.pop()
        objective = (s, str(ob[s]))
        subject_to = ob.get("subject_to", "all_specs")
        if subject_to not in ("all_specs", "none"):
            raise ConfigError("sweep.objective.subject_to", f"sweep.objective.subject_to: {subject_to!r}, expected "
                                                            "all_specs or none")
    return SweepSpec(study, mode, samples, seed, tuple(unc), objective, subject_to)


# =============================================================================
# Variants
# =============================================================================
@dataclass(frozen=True)
class Variant:
    """One task: the base config with ``overrides`` applied, and its own seed."""

    index: int
    kind: str
    overrides: dict
    raw: dict
    seed: int

    @property
    def key(self) -> str:
        """Content hash: the cache name, and a unique Dask key."""
        from . import __version__
        blob = json.dumps({"o": self.overrides, "raw": self.raw, "seed": self.seed, "kind": self.kind,
                           "version": __version__}, sort_keys=True, default=str).encode()
        return f"{self.index:05d}-" + hashlib.sha256(blob).hexdigest()[:16]


def make_variants(spec: SweepSpec, base: dict) -> list[Variant]:
    """Expand the sweep into variants (deterministic for a given spec and seed)."""
    out = []
    if spec.kind == "study":
        paths = list(spec.study)
        combos = (itertools.product(*spec.study.values()) if spec.study_mode == "grid"
                  else zip(*spec.study.values()))
        for i, combo in enumerate(combos):
            raw = copy.deepcopy(base)
            ov = dict(zip(paths, combo))
            for p, v in ov.items():
                set_path(raw, p, v)
            out.append(Variant(i, "study", ov, raw, 0))
        return out
    ss = np.random.SeedSequence(spec.seed)
    rng = np.random.default_rng(ss.spawn(1)[0])
    draws = {d.path: d.sample(rng, spec.samples) for d in spec.uncertain}
    child_seeds = [int(s.generate_state(1)[0]) for s in ss.spawn(spec.samples + 1)[1:]]
    for i in range(spec.samples):
        raw = copy.deepcopy(base)
        ov = {p: float(v[i]) for p, v in draws.items()}
        for p, v in ov.items():
            set_path(raw, p, v)
        out.append(Variant(i, "monte_carlo", ov, raw, child_seeds[i]))
    return out


# =============================================================================
# Evaluation of one variant (runs in a worker: imports inside)
# =============================================================================
def _flat_summary(result) -> dict[str, Any]:
    """One row of metrics from a RunResult: per controller, the worst value of each spec."""
    row: dict[str, Any] = {"all_specs_met": bool(result.all_specs_met)}
    for r in result.summary():
        c = r["controller"]
        row[f"{c}.n_pass"] = int(r["n_pass"])
        row[f"{c}.n_points"] = int(r["n_points"])
        for s in r["specs"]:
            row[f"{c}.{s['key']}.worst"] = None if s["worst"] is None else float(s["worst"])
            row[f"{c}.{s['key']}.met"] = bool(s["met"])
    wh = [p.natural_frequency_hz for p in result.points]
    row["omega_h_min_hz"] = float(min(wh)) if wh else None
    runs = getattr(result, "verification_runs", None)   # every grid point (a RunResult); else the detail traces
    for tr in runs if runs is not None else [t for d in result.details for t in d.traces]:
        for k in ("overshoot_pct", "settling_time_s", "steady_state_error", "tracking_max", "cavitation",
                  "saturation_time_s"):
            if k in tr.metrics:
                key = f"{tr.controller}.nl.{tr.scenario}.{k}.worst"
                v = tr.metrics[k]
                v = bool(v) if isinstance(v, (bool, np.bool_)) else (None if v is None else float(np.max(v)))
                if k == "settling_time_s" and v is not None and np.isnan(v):
                    v = float("inf")        # the trace did not settle: the worst there is (nan would not order)
                old = row.get(key)
                row[key] = v if old is None else (max(old, v) if v is not None else old)
        # the lowest chamber pressure (cavitation margin) and supply pressure: the lowest is the worst
        lows = {"p_min": min((tr.metrics[k] for k in ("p_A_min", "p_B_min") if tr.metrics.get(k) is not None),
                             default=None), "p_S_min": tr.metrics.get("p_S_min")}
        for k, v in lows.items():
            if v is not None:
                key = f"{tr.controller}.nl.{tr.scenario}.{k}.worst"
                row[key] = float(v) if row.get(key) is None else min(row[key], float(v))
    return row


def evaluate_study_variant(v: Variant) -> dict[str, Any]:
    """Full design run (grid, controllers, schedule, nonlinear verification) of one study variant."""
    from .workflow import compute
    row: dict[str, Any] = {"index": v.index, "key": v.key, "ok": True, "error": ""}
    try:
        cfg = parse_config(v.raw, source=f"variant {v.index}")
        params = cfg.resolved_parameters()
        for p in v.overrides:
            val = _get(params, p)
            row[p] = float(val) if isinstance(val, (int, float)) else val
        row.update(_flat_summary(compute(cfg, plots=False)))
    except (ConfigError, ValueError, ArithmeticError, np.linalg.LinAlgError) as e:
        row.update({"ok": False, "error": str(e).splitlines()[0][:300]})
        for p, val in v.overrides.items():
            row.setdefault(p, val if isinstance(val, (int, float)) else str(val))
    return row


def evaluate_mc_sample(v: Variant, nominal: Any) -> dict[str, Any]:
    """A fixed nominal design on one sampled plant: margins at every grid point, nonlinear scenarios."""
    from .robustness import evaluate_fixed_design
    row: dict[str, Any] = {"index": v.index, "key": v.key, "seed": v.seed, "ok": True, "error": ""}
    row.update({p: float(x) for p, x in v.overrides.items()})
    try:
        raw = copy.deepcopy(v.raw)
        set_path(raw, "verification.sensor.seed", int(v.seed % (2 ** 31)))
        cfg = parse_config(raw, source=f"sample {v.index}")
        row.update(evaluate_fixed_design(cfg, nominal))
    except (ConfigError, ValueError, ArithmeticError, np.linalg.LinAlgError) as e:
        row.update({"ok": False, "error": str(e).splitlines()[0][:300]})
    return row


# =============================================================================
# Executors
# =============================================================================
def _call(args):
    fn, v, extra = args
    return fn(v) if extra is None else fn(v, extra)


def run_tasks(fn: Callable, variants: Sequence[Variant], extra: Any = None, executor: str = "processes",
              scheduler: str | None = None, workers: int | None = None,
              on_done: Callable[[dict], None] | None = None) -> list[dict]:
    """Run ``fn(variant[, extra])`` for every variant on an executor; rows sorted by index.

    Dask tasks get explicit unique keys (the variant's content hash) and
    ``pure=False``: ``client.map`` would otherwise merge tasks with equal arguments.
    No worker outlives this process (``procs.worker_pool``; Dask: see ``_run_dask``).
    """
    if executor not in EXECUTORS:
        raise ValueError(f"--executor {executor!r}: expected one of {', '.join(EXECUTORS)}")
    tasks = [(fn, v, extra) for v in variants]
    rows: list[dict] = []
    if not tasks:
        return rows
    if executor == "serial":
        for t in tasks:
            rows.append(_call(t))
            if on_done:
                on_done(rows[-1])
    elif executor == "processes":
        import concurrent.futures as cf

        from .procs import worker_pool
        n = workers or max(1, min(len(tasks), os.cpu_count() or 1))
        # workers (and so the resource tracker) die with this process: no orphans after a kill -9
        with worker_pool(n, "spawn") as pool:
            futs = [pool.submit(_call, t) for t in tasks]
            for f in cf.as_completed(futs):
                rows.append(f.result())
                if on_done:
                    on_done(rows[-1])
    else:
        rows = _run_dask(tasks, scheduler, workers, on_done)
    return sorted(rows, key=lambda r: r["index"])


def _run_dask(tasks, scheduler, workers, on_done):
    from dask.distributed import Client, LocalCluster, as_completed
    cluster = None
    if scheduler:
        client = Client(scheduler, timeout="20s")
    else:
        # the scheduler and the nannies run in this process; each worker exits at EOF on dask's
        # parent-alive pipe, so a kill -9 of this process leaves none (tests/test_reliability_procs.py)
        cluster = LocalCluster(n_workers=workers or max(1, min(len(tasks), os.cpu_count() or 1)),
                               threads_per_worker=1, processes=True, host="127.0.0.1",
                               dashboard_address=None, silence_logs=40)
        client = Client(cluster)
    try:
        keys = [f"servo-design-{t[1].key}" for t in tasks]
        futs = client.map(_call, tasks, key=keys, pure=False)
        rows = []
        for f in as_completed(futs):
            rows.append(f.result())
            if on_done:
                on_done(rows[-1])
        return rows
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


# =============================================================================
# The sweep job
# =============================================================================
@dataclass
class SweepResult:
    """Rows (one per variant or sample), the spec, and what the summary needs."""

    name: str
    kind: str
    spec: SweepSpec
    rows: list[dict]
    columns: list[str]
    best: dict | None
    stats: dict[str, Any]
    provenance: dict[str, Any]
    warnings: list[str]
    #: the nominal config's DesignSpecs (spec lines of the report); None when not known
    design_specs: Any = None


def _columns(rows: list[dict], first: Sequence[str]) -> list[str]:
    cols = list(first)
    for r in rows:
        for k in r:
            if k not in cols:
                cols.append(k)
    return cols


def pick_best(rows: list[dict], objective: tuple[str, str] | None, subject_to: str) -> dict | None:
    """The best row for ``objective`` among rows that ran (and meet all specs if required)."""
    if objective is None:
        return None
    sense, metric = objective
    ok = [r for r in rows if r.get("ok") and isinstance(r.get(metric), (int, float))
          and not isinstance(r.get(metric), bool) and math.isfinite(r[metric])
          and (subject_to == "none" or r.get("all_specs_met"))]
    if not ok:
        return None
    return (max if sense == "maximize" else min)(ok, key=lambda r: (r[metric], -r["index"]))


def mc_statistics(rows: list[dict]) -> dict[str, Any]:
    """Probability that each '.met' flag holds, and quantiles of every numeric column."""
    ok = [r for r in rows if r.get("ok")]
    stats: dict[str, Any] = {"n": len(rows), "n_ok": len(ok), "probability": {}, "quantiles": {}}
    if not ok:
        return stats
    for k in _columns(ok, []):
        vals = [r.get(k) for r in ok]
        if k.endswith(".met") or k == "all_specs_met":
            stats["probability"][k] = float(np.mean([bool(v) for v in vals]))
        elif all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in vals) and k not in ("index", "seed"):
            a = np.asarray(vals, float)
            a = a[np.isfinite(a)]
            if a.size:
                stats["quantiles"][k] = {q: float(np.quantile(a, p)) for q, p in
                                         (("min", 0.0), ("p05", 0.05), ("median", 0.5), ("p95", 0.95), ("max", 1.0))}
    return stats


def load_sweep(path: str | Path) -> tuple[Any, dict, SweepSpec, str]:
    """Read a config with a ``sweep:`` section: (nominal RunConfig, base dict, SweepSpec, sha256)."""
    p = Path(path)
    raw = read_config_bytes(p)          # as run: at most MAX_BYTES + 1 bytes read, strict UTF-8
    data = read_yaml(decode_config(raw, str(p)), str(p))
    if not isinstance(data, dict) or "sweep" not in data:
        raise ConfigError("sweep", f"{p}: no sweep section, expected sweep: {{study: ...}} or {{monte_carlo: ...}}")
    section = data.pop("sweep")
    sha = hashlib.sha256(raw).hexdigest()
    nominal = parse_config(copy.deepcopy(data), source=str(p), sha256=sha)
    pin_given_files(data, p)
    spec = parse_sweep(section, data)
    for v in make_variants(spec, data)[:1] if spec.kind == "study" else []:
        parse_config(v.raw, source=f"{p} (first variant)")
    _check_swept_keys_act(spec, data, str(p))
    return nominal, data, spec, sha


def pin_given_files(data: dict, path: Path) -> None:
    """The state_space files of ``design.controllers`` as absolute paths pinned by their SHA-256.

    Variants are parsed away from the config's folder, and a task's cache key is its raw
    config: with the file's hash in it, ``--resume`` recomputes the tasks when the file changes.
    """
    from .config.given import file_path
    for e in (data.get("design") or {}).get("controllers") or []:
        if isinstance(e, dict) and e.get("type") == "state_space" and isinstance(e.get("file"), str):
            f = file_path(e["file"], str(path))
            e["file"] = str(f.resolve())
            e.setdefault("sha256", hashlib.sha256(f.read_bytes()).hexdigest())   # read by parse_config above


def _check_swept_keys_act(spec: SweepSpec, base: dict, source: str) -> None:
    """A swept key that the chosen models do not read is a config error (its sweep would vary nothing).

    Each swept path is set alone, to its first study value or its distribution's centre,
    and the config layer's "has no effect" warning for that path becomes the error.
    """
    kind = "study" if spec.kind == "study" else "monte_carlo"
    values = ({k: v[0] for k, v in spec.study.items()} if spec.kind == "study"
              else {d.path: d.a for d in spec.uncertain})
    for path, value in values.items():
        raw = copy.deepcopy(base)
        set_path(raw, path, value)
        for w in parse_config(raw, source=f"{source} ({path} set)").warnings:
            if w.startswith(f"{path}: ") and " has no effect " in w:
                why = w.split(" has no effect ", 1)[1]
                where = f"sweep.{kind}.parameters.{path}"
                raise ConfigError(where, f"{where}: has no effect {why}, expected a key that the chosen models "
                                         "read (the sweep would vary nothing)")


def task_store(out_dir: Path) -> Path:
    """Folder that keeps every finished task at once, beside the output folder.

    Each task is one JSON file named by its key (the hash of its resolved
    inputs and the package version), written atomically, so an interrupted
    sweep (Ctrl-C, ``kill -9``) loses no finished task and ``--resume`` can
    take them up. Keys are content hashes, so a store is safe to share.
    """
    out_dir = Path(out_dir).resolve()
    return out_dir.parent / f".{out_dir.name}.tasks"


def _scalar(x: Any) -> bool:
    return x is None or isinstance(x, (bool, int, float, str))


def read_cached_row(f: Path, v: Variant) -> tuple[dict | None, str]:
    """A finished task's row from the store, checked against its variant: (row, "") or (None, what is wrong).

    The row must be a JSON object of scalars (or lists of scalars) whose
    ``index`` and ``key`` (and a sample's ``seed``) are the variant's, with a
    bool ``ok`` and a str ``error``. Anything else (a torn or edited file) is
    recomputed by the caller rather than trusted.
    """
    try:
        row = json.loads(f.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError) as e:
        return None, f"not a readable JSON task file ({type(e).__name__})"
    if not isinstance(row, dict):
        return None, f"holds a JSON {type(row).__name__}, expected an object (one result row)"
    want = {"index": v.index, "key": v.key} | ({"seed": v.seed} if v.kind == "monte_carlo" else {})
    for k, value in want.items():
        if k not in row:
            return None, f"has no '{k}'"
        got = row[k]
        if isinstance(got, bool) or type(got) is not type(value) or got != value:
            return None, f"'{k}' is {json.dumps(got)[:40]}, expected {json.dumps(value)} (its variant)"
    if not isinstance(row.get("ok"), bool) or not isinstance(row.get("error"), str):
        return None, "'ok' or 'error' is missing or of the wrong type, expected a bool and a str"
    for k, value in row.items():
        if not (_scalar(value) or (isinstance(value, list) and all(_scalar(x) for x in value))):
            return None, f"'{k}' is a {type(value).__name__}, expected a number, text, bool or null"
    return row, ""


def _store_row(store: Path, row: dict) -> None:
    tmp = store / f".{row['key']}.{os.getpid()}.tmp"
    tmp.write_text(json.dumps(_jsonable(row)))      # key order kept: it sets the column order
    os.replace(tmp, store / f"{row['key']}.json")


class _SweepProgress:
    """Rich progress bar: tasks done, failed, time left (or nothing when quiet)."""

    def __init__(self, total: int, reused: int, enabled: bool):
        self.enabled, self.failed = enabled, 0
        if not enabled:
            return
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn
        self.bar = Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                            TextColumn("failed {task.fields[failed]}"), TextColumn("left"), TimeRemainingColumn())
        self.bar.start()
        self.task = self.bar.add_task("sweep tasks", total=total, completed=reused, failed=0)

    def advance(self, ok: bool) -> None:
        if self.enabled:
            self.failed += 0 if ok else 1
            self.bar.update(self.task, advance=1, failed=self.failed)

    def stop(self) -> None:
        if self.enabled:
            self.bar.stop()


def run_sweep(path: str | Path, *, executor: str = "processes", scheduler: str | None = None,
              workers: int | None = None, out: str | Path | None = None, resume: bool = False,
              progress: bool = True, formats: Sequence[str] = ("html", "pdf"),
              option: str = "output folder") -> SweepResult:
    """Run a sweep config and write sweep.csv, sweep.json and the summary report atomically.

    Every finished task is kept at once in :func:`task_store`; with ``resume``
    the tasks found there are taken as they are and only the missing ones run.
    """
    nominal, base, spec, sha = load_sweep(path)
    out_dir = Path(out) if out is not None else Path("reports") / f"{nominal.name}-sweep"
    from .outputs import check_target, output_lock
    with output_lock(out_dir, option):            # one writer; refused before any task runs
        check_target(out_dir, option=option, protect=(path,))
        return _run_sweep(nominal, base, spec, sha, out_dir, executor=executor, scheduler=scheduler,
                          workers=workers, resume=resume, progress=progress, formats=formats, option=option)


def _run_sweep(nominal, base, spec, sha, out_dir: Path, *, executor, scheduler, workers, resume, progress,
               formats, option) -> SweepResult:
    variants = make_variants(spec, base)
    store = task_store(out_dir)
    store.mkdir(parents=True, exist_ok=True)
    cached: dict[str, dict] = {}
    cache_warnings: list[str] = []
    if resume:
        for v in variants:
            f = store / f"{v.key}.json"
            if f.is_file():
                row, problem = read_cached_row(f, v)
                if problem:
                    cache_warnings.append(f"{f}: {problem}; the task is recomputed")
                else:
                    cached[v.key] = row
    if progress:
        for w in cache_warnings:
            print(f"warning: {w}", file=sys.stderr)
    todo = [v for v in variants if v.key not in cached]
    extra = None
    fn = evaluate_study_variant
    if spec.kind == "monte_carlo" and todo:
        from .robustness import nominal_design
        extra = nominal_design(nominal)
    if spec.kind == "monte_carlo":
        fn = evaluate_mc_sample
    bar = _SweepProgress(len(variants), len(cached), progress)

    def on_done(row):
        _store_row(store, row)
        bar.advance(bool(row.get("ok")))

    try:
        rows = run_tasks(fn, todo, extra, executor, scheduler, workers, on_done) + list(cached.values())
    finally:
        bar.stop()
    rows = sorted((_jsonable(r) for r in rows), key=lambda r: r["index"])
    first = ["index", "ok"] + (list(spec.study) if spec.kind == "study" else ["seed"] + [d.path for d in spec.uncertain])
    cols = _columns(rows, first)
    best = pick_best(rows, spec.objective, spec.subject_to)
    stats = mc_statistics(rows) if spec.kind == "monte_carlo" else {}
    from .workflow import versions
    warnings = cache_warnings + [f"variant {r['index']}: {r['error']}" for r in rows if not r.get("ok")]
    prov = {"config_sha256": sha, "versions": versions(), "seed": spec.seed, "n_variants": len(variants),
            "reused_tasks": len(cached)}
    result = SweepResult(nominal.name, spec.kind, spec, rows, cols, best, stats, prov, warnings,
                         nominal.design_specs())
    write_sweep_outputs(result, out_dir, store, formats, option)
    if progress:
        print(f"sweep: {len(variants)} tasks ({len(cached)} reused, {len(todo)} run, "
              f"{sum(not r.get('ok') for r in rows)} failed)")
    return result


def _jsonable(v: Any) -> Any:
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, (np.bool_, bool)):
        return bool(v)
    if isinstance(v, (np.integer,)):
        return int(v)
    if isinstance(v, (float, np.floating)):
        return float(v) if math.isfinite(v) else None
    return v


def sweep_json(result: SweepResult) -> dict[str, Any]:
    """The sweep.json document: provenance, spec, best variant, statistics, rows."""
    spec = result.spec
    return _jsonable({
        "schema_version": SWEEP_SCHEMA_VERSION, "name": result.name, "kind": result.kind,
        "provenance": result.provenance,
        "spec": {"study": spec.study, "mode": spec.study_mode, "samples": spec.samples, "seed": spec.seed,
                 "uncertain": [d.__dict__ for d in spec.uncertain], "objective": spec.objective,
                 "subject_to": spec.subject_to},
        "best": result.best, "statistics": result.stats, "warnings": result.warnings,
        "columns": result.columns, "rows": result.rows})


def write_sweep_outputs(result: SweepResult, out_dir: Path, cache: Path, formats: Sequence[str],
                        option: str = "output folder") -> Path:
    """Write sweep.csv (+ .parquet if pyarrow), sweep.json, the report and a copy of the tasks; swap in atomically.

    The folder is replaced only when it holds nothing but an earlier output,
    unchanged (:func:`servo_design.outputs.atomic_folder`).
    """
    from .outputs import atomic_folder
    out = Path(out_dir).resolve()
    with atomic_folder(out, kind="sweep", option=option) as tmp:
        with open(tmp / "sweep.csv", "w", newline="", encoding="utf-8") as fh:
            w = csv.writer(fh)
            w.writerow(result.columns)
            for r in result.rows:
                w.writerow(["" if r.get(c) is None else _jsonable(r.get(c)) for c in result.columns])
        _maybe_parquet(result, tmp / "sweep.parquet")
        with open(tmp / "sweep.json", "w", encoding="utf-8") as fh:
            json.dump(sweep_json(result), fh, indent=1, allow_nan=False)
        (tmp / "cache").mkdir()
        for r in result.rows:
            f = Path(cache) / f"{r['key']}.json"
            if f.is_file():
                shutil.copy2(f, tmp / "cache" / f.name)
        from .report.sweep import render_sweep_report
        render_sweep_report(result, tmp, formats)
    return out


def _maybe_parquet(result: SweepResult, path: Path) -> None:
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        return
    cols = {c: [(_jsonable(r.get(c)) if not isinstance(r.get(c), (dict, list)) else json.dumps(r.get(c)))
                for r in result.rows] for c in result.columns}
    pq.write_table(pa.table(cols), path)
